"""Open a drawer: a low cabinet articulation (fixed base, one prismatic drawer with a bar handle).

The cabinet's front faces the robot (-x); the drawer slides out along the cabinet's -x axis,
joint ``drawer_joint`` with limits [0, 0.22] m. Randomisation (per seed): cabinet xy in
(0.16, 0.0) +- (0.03, 0.06) m, yaw in [-pi/12, pi/12]; the drawer starts closed.
Goal: opening 0.15 m. Success: opening >= 0.12 m. Metrics: opening [m].
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from .scene_assets import add_disk_collision, add_revolved_visual, disk_profile
from .scene_base import PhysflowTaskEnv, _to_np
from .spec import ArticulatedGoal, Box
from .textures import WOOD_DARK, WOOD_LIGHT, speckle_texture, textured_material, wood_texture

CAB = dict(depth=0.30, width=0.36, height=0.13, wall=0.015)
DRAWER = dict(depth=0.27, width=0.32, z0=0.025, z1=0.11, wall=0.01)
# bar near the panel top, so a top-down hand clears the cabinet top
HANDLE = dict(radius=0.008, length=0.12, standoff=0.06, z=0.07)
LIMIT, GOAL_OPENING, SUCCESS_OPENING = 0.22, 0.15, 0.12
CAB_REGION = ((0.16, 0.0), (0.03, 0.06))
DRAWER_COLOUR = (0.25, 0.5, 0.6)  # the drawer's paint
CABINET_COLOUR = tuple(float(a + b) / 2 for a, b in zip(WOOD_LIGHT, WOOD_DARK))  # its wood, on average


def _box(builder, centre, half, mat):
    builder.add_box_collision(sapien.Pose(centre), half)
    builder.add_box_visual(sapien.Pose(centre), half, material=mat)


def handle_local() -> np.ndarray:
    """Grasp point of the handle bar in the drawer link frame (3,) m."""
    return np.array([-HANDLE["standoff"], 0.0, HANDLE["z"]])


@register_env("PhysflowOpenDrawer-v1", max_episode_steps=400)
class OpenDrawerEnv(PhysflowTaskEnv):
    TASK_ID = "PhysflowOpenDrawer-v1"
    INSTRUCTION = "open the drawer"
    OBJECT_NAME = "drawer"
    OBJECT_KIND = "articulated"
    SENSOR_EYE, SENSOR_TARGET = (-0.22, -0.52, 0.40), (0.10, 0.0, 0.06)  # sees the drawer front

    def _build_objects(self):
        c, d, w = CAB, DRAWER, CAB["wall"]
        ab = self.scene.create_articulation_builder()
        body = ab.create_link_builder()
        body.set_name("cabinet_body")
        wood = textured_material(wood_texture(seed=61, rings=30))
        hx, hy, h = c["depth"] / 2, c["width"] / 2, c["height"]
        _box(body, [0, 0, w / 2], [hx, hy, w / 2], wood)                        # bottom
        _box(body, [0, 0, h - w / 2], [hx, hy, w / 2], wood)                    # top
        _box(body, [0, hy - w / 2, h / 2], [hx, w / 2, h / 2], wood)             # sides
        _box(body, [0, -hy + w / 2, h / 2], [hx, w / 2, h / 2], wood)
        _box(body, [hx - w / 2, 0, h / 2], [w / 2, hy, h / 2], wood)             # back
        _box(body, [-hx + w / 2, 0, (d["z1"] + 0.005 + h) / 2], [w / 2, hy, (h - d["z1"] - 0.005) / 2], wood)  # rail
        drawer = ab.create_link_builder(body)
        drawer.set_name("drawer")
        drawer.set_joint_name("drawer_joint")
        paint = textured_material(speckle_texture(DRAWER_COLOUR, seed=62))
        dh, dd, dw, dz = (d["z1"] - d["z0"]), d["depth"] / 2, d["width"] / 2, d["wall"]
        # drawer frame: origin at its front face's bottom centre, box extends to +x
        _box(drawer, [dd, 0, dz / 2], [dd, dw, dz / 2], paint)                   # floor
        _box(drawer, [dd, dw - dz / 2, dh / 2], [dd, dz / 2, dh / 2], paint)
        _box(drawer, [dd, -dw + dz / 2, dh / 2], [dd, dz / 2, dh / 2], paint)
        _box(drawer, [2 * dd - dz / 2, 0, dh / 2], [dz / 2, dw, dh / 2], paint)
        _box(drawer, [dz / 2, 0, dh / 2 + 0.005], [dz / 2, hy - w, dh / 2 + 0.005], paint)  # front panel
        metal = textured_material(speckle_texture((0.75, 0.75, 0.78), seed=63, contrast=0.2), roughness=0.3, metallic=0.6)
        hl = handle_local()
        bar = sapien.Pose(hl, [np.cos(np.pi / 4), np.sin(np.pi / 4), 0, 0]) * sapien.Pose([0, 0, -HANDLE["length"] / 2])
        add_revolved_visual(drawer, disk_profile(HANDLE["radius"], HANDLE["length"]), metal, pose=bar, segments=24)
        add_disk_collision(drawer, HANDLE["radius"], 0.0, HANDLE["length"], pose=bar)
        for sy in (-1, 1):
            _box(drawer, [hl[0] / 2, sy * 0.045, hl[2]], [abs(hl[0]) / 2, 0.006, 0.006], metal)
        front_x = -hx + 0.002
        drawer.set_joint_properties(
            "prismatic", limits=[[0.0, LIMIT]],
            pose_in_parent=sapien.Pose([front_x, 0, d["z0"]], [0, 0, 0, 1]),  # joint x = cabinet -x
            pose_in_child=sapien.Pose([0, 0, 0], [0, 0, 0, 1]), friction=0.0, damping=2.0)
        ab.initial_pose = sapien.Pose([0.2, 0, 0])
        self.cabinet = ab.build(name="cabinet", fix_root_link=True)
        self.drawer_link = self.cabinet.links_map["drawer"]
        self.drawer_joint = self.cabinet.joints_map["drawer_joint"]

    def _place_objects(self, rng, options):
        xy = np.asarray(CAB_REGION[0]) + rng.uniform(-1, 1, 2) * np.asarray(CAB_REGION[1])
        yaw = rng.uniform(-np.pi / 12, np.pi / 12)
        self.cabinet.set_pose(sapien.Pose([xy[0], xy[1], 0.0], [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)]))
        self.set_drawer_opening(0.0)

    def opening(self) -> torch.Tensor:
        """(B,) drawer opening [m]."""
        return self.cabinet.get_qpos()[:, 0]

    def set_drawer_opening(self, opening_m: float) -> None:
        """Set the drawer's joint position kinematically (zero velocity), clipped to [0, 0.22] m."""
        if not np.isfinite(opening_m):
            raise ValueError(f"set_drawer_opening: opening {opening_m} is not finite")
        q = torch.tensor([[float(np.clip(opening_m, 0.0, LIMIT))]])
        self.cabinet.set_qpos(q)
        self.cabinet.set_qvel(torch.zeros_like(q))

    def _cabinet_yaw_matrix(self) -> np.ndarray:
        q = _to_np(self.cabinet.pose.q)[0]
        return sapien.Pose(q=q).to_transformation_matrix()[:3, :3]

    def handle_position(self) -> np.ndarray:
        m = _to_np(self.drawer_link.pose.to_transformation_matrix())[0]
        return m[:3, :3] @ handle_local() + m[:3, 3]

    def _goal(self) -> ArticulatedGoal:
        return ArticulatedGoal(
            articulation_name="cabinet", joint_name="drawer_joint", handle_link="drawer",
            start_opening=float(self.opening()[0]), goal_opening=GOAL_OPENING,
            open_direction=self._cabinet_yaw_matrix() @ np.array([-1.0, 0, 0]),
            handle_position=self.handle_position())

    def _object_seg_ids(self):
        return self.link_seg_ids(self.drawer_link)

    def _task_obstacles(self):
        p = _to_np(self.cabinet.pose.p)[0]
        r = np.hypot(CAB["depth"], CAB["width"]) / 2
        return [Box("cabinet", [p[0], p[1], CAB["height"] / 2], [r, r, CAB["height"] / 2])]

    def _reach_point(self) -> torch.Tensor:
        return torch.tensor(self.handle_position(), dtype=torch.float32)[None]

    def _goal_distance(self) -> torch.Tensor:
        return torch.clamp(GOAL_OPENING - self.opening(), min=0.0)

    def _privileged_obs(self) -> dict:
        return dict(drawer_opening=self.opening()[:, None],
                    handle_pos=torch.tensor(self.handle_position(), dtype=torch.float32)[None])

    def _evaluate(self):
        opening = self.opening()
        return dict(success=opening >= SUCCESS_OPENING, opening=opening)
