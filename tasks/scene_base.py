"""Shared scene of every physflow task: textured table, floor, cameras, robot layout.

World frame: the table top is z = 0, the table's long side faces the robot at -x. The floor is
at z = -table_height (0.75 m for the Panda, which stands on the table edge as in ManiSkill's
tabletop tasks; 0.45 m for Spot, which stands on the floor in front of the lower table).
Cameras: ``base_camera`` (sensor, 640x480 by default, RGB + depth + segmentation, looking at
the workspace from the front-right) and ``render_camera`` (human render, 512x512, shows the robot).
Resolution is overridable the ManiSkill way: ``gym.make(..., sensor_configs=dict(width=, height=))``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import sapien
import torch

from mani_skill.envs.sapien_env import BaseEnv
from mani_skill.sensors.camera import CameraConfig
from mani_skill.utils import sapien_utils
from mani_skill.utils.structs import Pose as MSPose

from physflow.robots import CONTROL_DT, robot_description
from physflow.robots import spot as _spot  # noqa: F401  (registers "spot_arm")

from .spec import Box, Pose, TaskSpec
from .textures import checker_texture, textured_material, wood_texture


@dataclass(frozen=True)
class RobotLayout:
    """Where a robot stands: table height [m], table x range [m], robot base pose, keyframe."""

    table_height: float
    table_x: tuple[float, float]
    table_half_y: float
    robot_xyz: tuple[float, float, float]
    keyframe: str


LAYOUTS = {
    "panda": RobotLayout(0.75, (-0.75, 0.45), 0.6, (-0.615, 0.0, 0.0), "rest"),
    "spot_arm": RobotLayout(0.45, (-0.40, 0.45), 0.6, (-0.86, 0.0, -0.45), "arm_ready"),
}
TABLE_THICKNESS = 0.04
SENSOR_EYE, SENSOR_TARGET = (0.42, 0.30, 0.38), (-0.02, 0.0, 0.03)
RENDER_EYE, RENDER_TARGET = (0.45, -1.05, 0.65), (-0.25, 0.0, 0.05)


def _to_np(x) -> np.ndarray:
    return x.detach().cpu().numpy() if hasattr(x, "detach") else np.asarray(x)


class PhysflowTaskEnv(BaseEnv):
    """Base of the physflow tasks. Subclasses define ``_build_objects``, ``_place_objects``,
    ``_evaluate``, ``_goal`` (for ``task_spec``), ``_object_seg_ids``, ``_task_obstacles``,
    ``_reach_point`` and ``_goal_distance`` (for the dense reward)."""

    SUPPORTED_ROBOTS = ["panda", "spot_arm"]
    SUPPORTED_REWARD_MODES = ["normalized_dense", "dense", "sparse", "none"]
    TASK_ID = ""
    INSTRUCTION = ""
    OBJECT_NAME = ""
    OBJECT_KIND = "rigid"
    SENSOR_EYE, SENSOR_TARGET = SENSOR_EYE, SENSOR_TARGET  # per task: the object's visible side

    def __init__(self, *args, robot_uids="panda", scene_variation: bool = False, **kwargs):
        if robot_uids not in LAYOUTS:
            raise ValueError(f"{type(self).__name__}: robot_uids={robot_uids!r}; supported {list(LAYOUTS)}")
        self.layout = LAYOUTS[robot_uids]
        self.scene_variation = bool(scene_variation)
        kwargs.setdefault("sim_backend", "physx_cpu")
        super().__init__(*args, robot_uids=robot_uids, **kwargs)

    @property
    def _default_sim_config(self):
        from mani_skill.utils.structs.types import SimConfig

        return SimConfig(control_freq=round(1.0 / CONTROL_DT))

    # ---- cameras -------------------------------------------------------------------------
    @property
    def _default_sensor_configs(self):
        pose = sapien_utils.look_at(eye=list(self.SENSOR_EYE), target=list(self.SENSOR_TARGET))
        return [CameraConfig("base_camera", pose=pose, width=640, height=480, fov=0.9, near=0.01, far=10.0)]

    @property
    def _default_human_render_camera_configs(self):
        pose = sapien_utils.look_at(eye=list(RENDER_EYE), target=list(RENDER_TARGET))
        return CameraConfig("render_camera", pose=pose, width=512, height=512, fov=1.0, near=0.01, far=10.0)

    # ---- loading -------------------------------------------------------------------------
    def _load_agent(self, options: dict):
        super()._load_agent(options, sapien.Pose(p=list(self.layout.robot_xyz)))

    def _load_scene(self, options: dict):
        self._build_table()
        self._build_objects()

    def _build_table(self):
        lay = self.layout
        x0, x1 = lay.table_x
        hx, hy, ht = (x1 - x0) / 2, lay.table_half_y, TABLE_THICKNESS / 2
        top = self.scene.create_actor_builder()
        mat = textured_material(wood_texture(seed=11, size=512, rings=60), roughness=0.8)
        top.add_box_collision(sapien.Pose([0, 0, -ht]), [hx, hy, ht])
        top.add_box_visual(sapien.Pose([0, 0, -ht]), [hx, hy, ht], material=mat)
        leg_h = (lay.table_height - TABLE_THICKNESS) / 2
        for sx in (-1, 1):
            for sy in (-1, 1):
                p = [sx * (hx - 0.05), sy * (hy - 0.05), -TABLE_THICKNESS - leg_h]
                top.add_box_visual(sapien.Pose(p), [0.025, 0.025, leg_h], material=mat)
        top.initial_pose = sapien.Pose([(x0 + x1) / 2, 0, 0])
        self.table = top.build_static(name="table")
        floor = self.scene.create_actor_builder()
        fmat = textured_material(checker_texture([0.55, 0.55, 0.58], [0.35, 0.36, 0.4], seed=12, squares=16))
        floor.add_plane_collision(sapien.Pose(q=[np.cos(-np.pi / 4), 0, np.sin(-np.pi / 4), 0]))
        floor.add_box_visual(sapien.Pose([0, 0, -0.01]), [3.0, 3.0, 0.01], material=fmat)
        floor.initial_pose = sapien.Pose([0, 0, -lay.table_height])
        self.floor = floor.build_static(name="floor")

    def _build_objects(self):
        raise NotImplementedError

    # ---- episodes ------------------------------------------------------------------------
    def _initialize_episode(self, env_idx: torch.Tensor, options: dict):
        with torch.device(self.device):
            key = self.agent.keyframes[self.layout.keyframe]
            self.agent.reset(torch.as_tensor(key.qpos, dtype=torch.float32))
            self.agent.robot.set_pose(sapien.Pose(p=list(self.layout.robot_xyz)))
            self._place_objects(self._batched_episode_rng[0], options)
            if self.scene_variation:  # drawn after the placement: the objects' poses stay the seed's
                self._vary_scene(self._batched_episode_rng[0])

    def _vary_scene(self, rng) -> None:
        """Per episode: the sensor camera moved by up to +-2 cm per axis and turned by up to 2 deg
        about a random axis, and the ambient light scaled by 0.7-1.3."""
        from scipy.spatial.transform import Rotation

        base = sapien_utils.look_at(eye=list(self.SENSOR_EYE), target=list(self.SENSOR_TARGET)).sp
        eye = np.asarray(base.p, float) + rng.uniform(-0.02, 0.02, 3)
        axis = rng.normal(size=3)
        turn = Rotation.from_rotvec(np.deg2rad(rng.uniform(0, 2)) * axis / np.linalg.norm(axis))
        q = (turn * Rotation.from_quat(np.r_[base.q[1:], base.q[0]])).as_quat()  # xyzw
        self.scene.sensors["base_camera"].camera.set_local_pose(sapien.Pose(eye, [q[3], q[0], q[1], q[2]]))
        ambient = float(rng.uniform(0.7, 1.3)) * 0.3  # ManiSkill's default ambient is 0.3
        for sub in self.scene.sub_scenes:
            sub.ambient_light = [ambient] * 3

    def _place_objects(self, rng: np.random.RandomState, options: dict):
        raise NotImplementedError

    # ---- evaluation & reward -------------------------------------------------------------
    def evaluate(self) -> dict:
        return self._evaluate()

    def compute_sparse_reward(self, obs, action, info):
        return info["success"].float()

    def compute_dense_reward(self, obs, action, info):
        """reach (<=1) + progress to goal (<=1) + 1 at success; maximum 3."""
        reach = torch.linalg.norm(self.agent.tcp.pose.p - self._reach_point(), dim=-1)
        reward = (1 - torch.tanh(5 * reach)) + (1 - torch.tanh(5 * self._goal_distance()))
        reward[info["success"]] = 3.0
        return reward

    def compute_normalized_dense_reward(self, obs, action, info):
        return self.compute_dense_reward(obs, action, info) / 3.0

    def _get_obs_extra(self, info: dict):
        obs = dict(tcp_pose=self.agent.tcp.pose.raw_pose)
        if self.obs_mode_struct.use_state:
            obs.update(self._privileged_obs())
        return obs

    def _privileged_obs(self) -> dict:
        return {}

    # ---- interfaces for the flow generator and the planners -----------------------------
    def task_spec(self) -> TaskSpec:
        """The ``TaskSpec`` of the current episode (see ``physflow.tasks.spec``)."""
        lay = self.layout
        x0, x1 = lay.table_x
        table = Box("table", [(x0 + x1) / 2, 0, -TABLE_THICKNESS / 2],
                    [(x1 - x0) / 2, lay.table_half_y, TABLE_THICKNESS / 2])
        return TaskSpec(
            task_id=self.TASK_ID, instruction=self.INSTRUCTION, object_name=self.OBJECT_NAME,
            object_kind=self.OBJECT_KIND, segmentation_ids=tuple(self._object_seg_ids()),
            goal=self._goal(), obstacles=(table,) + tuple(self._task_obstacles()), table_height=0.0,
            camera_name="base_camera", robot_uid=self.robot_uids,
        )

    def robot_description(self):
        """``physflow.robots.RobotDescription`` of this env's robot; its base pose is ``robot_base_pose()``."""
        return robot_description(self.robot_uids)

    def robot_base_pose(self) -> Pose:
        """World pose of the robot's root (the mount frame of its base joints)."""
        p = self.agent.robot.pose
        return Pose(_to_np(p.p)[0], _to_np(p.q)[0])

    def set_robot_visible(self, visible: bool) -> None:
        """Show or hide every robot link to all cameras (physics unchanged; CPU sim)."""
        for link in self.agent.robot.links:
            for obj in link._objs:
                body = obj.entity.find_component_by_type(sapien.render.RenderBodyComponent)
                if body is not None:
                    body.visibility = 1.0 if visible else 0.0

    def _set_actor_pose(self, actor, position, quaternion_wxyz) -> None:
        pose = Pose(position, quaternion_wxyz)  # validates shapes and the quaternion norm
        actor.set_pose(MSPose.create_from_pq(torch.tensor(pose.position, dtype=torch.float32)[None],
                                             torch.tensor(pose.quaternion_wxyz, dtype=torch.float32)[None]))
        if actor.px_body_type == "dynamic":
            actor.set_linear_velocity(torch.zeros(1, 3))
            actor.set_angular_velocity(torch.zeros(1, 3))

    @staticmethod
    def actor_seg_ids(actor) -> list[int]:
        return [int(o.per_scene_id) for o in actor._objs]

    @staticmethod
    def link_seg_ids(link) -> list[int]:
        return [int(o.entity.per_scene_id) for o in link._objs]

    @staticmethod
    def actor_pose(actor) -> Pose:
        return Pose(_to_np(actor.pose.p)[0], _to_np(actor.pose.q)[0])

    def _task_obstacles(self) -> list[Box]:
        return []
