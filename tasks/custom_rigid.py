"""``PhysflowCustomRigid-v1``: a physflow ManiSkill scene with your own rigid object.

``PhysflowCustomRigid-v1`` is the shared physflow scene (table, cameras, Panda or Spot) with one
``physflow.sim.objects.RigidObject`` standing on the table at ``start`` = (x, y, yaw) and a
goal pose ``goal`` = (x, y, z, yaw) [m, rad] for its base frame. The motion the embedded video
source imagines lifts it ``lift`` m, carries it and sets it down (or passes through your
``keyframes``); success: base within ``tolerance`` m of the goal position, at rest.

It runs from Python, with the object: ``physflow.run.custom.run_custom_rigid``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch

from mani_skill.utils.registration import register_env

from physflow.tasks import CUSTOM_TASK_ID
from physflow.tasks.rigid_base import RigidTaskEnv, yaw_quat
from physflow.tasks.spec import Pose


def _box_uvs(vertices: np.ndarray) -> np.ndarray:
    """Texture coordinates by projecting on the two widest axes (enough for a speckle texture)."""
    span = np.ptp(vertices, axis=0) + 1e-9
    axes = np.argsort(span)[-2:]
    return (vertices[:, axes] - vertices[:, axes].min(0)) / span[axes].max()


@register_env(CUSTOM_TASK_ID, max_episode_steps=400)
class CustomRigidEnv(RigidTaskEnv):
    TASK_ID = CUSTOM_TASK_ID
    INSTRUCTION = "move the object to the goal"
    OBJECT_NAME = "object"

    def __init__(self, *args, custom_object=None, start=(-0.05, -0.12, 0.0), goal=(0.05, 0.12, 0.0, 0.0),
                 lift: float = 0.12, tolerance: float = 0.02, jitter: float = 0.01, color=(0.85, 0.35, 0.1),
                 **kwargs):
        from physflow.sim.objects import RigidObject

        if not isinstance(custom_object, RigidObject):
            raise ValueError(f"{CUSTOM_TASK_ID} needs custom_object=<physflow.sim.objects.RigidObject>, "
                             f"got {type(custom_object).__name__}")
        if len(start) != 3 or len(goal) != 4:
            raise ValueError(f"{CUSTOM_TASK_ID}: start must be (x, y, yaw), goal (x, y, z, yaw); got {start}, {goal}")
        self.custom, self.start, self.goal_xyzyaw = custom_object, tuple(map(float, start)), tuple(map(float, goal))
        self.lift, self.tolerance, self.jitter, self.color = float(lift), float(tolerance), float(jitter), color
        self.OBJECT_NAME = custom_object.name
        super().__init__(*args, **kwargs)

    def _build_objects(self):
        import sapien

        from physflow.tasks.scene_assets import mesh_obj_file
        from physflow.tasks.textures import speckle_texture, textured_material

        obj = self.custom
        b = self.scene.create_actor_builder()
        mat = sapien.physx.PhysxMaterial(static_friction=1.0, dynamic_friction=1.0, restitution=0.0)
        for verts, faces in obj.hulls:
            b.add_convex_collision_from_file(mesh_obj_file(verts, faces, _box_uvs(verts)), material=mat, density=400)
        for centre, half, rot in obj.boxes:
            m = np.eye(4)
            m[:3, :3], m[:3, 3] = rot, centre
            b.add_box_collision(sapien.Pose(m), half, material=mat, density=400)
        visual = mesh_obj_file(obj.vertices, obj.faces, _box_uvs(obj.vertices))
        b.add_visual_from_file(visual, material=textured_material(speckle_texture(self.color, seed=31)))
        b.initial_pose = sapien.Pose([0, 0, 0.3])
        self.obj = b.build(name=obj.name)

    def _place_objects(self, rng, options):
        x, y, yaw = self.start
        xy = np.array([x, y]) + rng.uniform(-1, 1, 2) * self.jitter
        self._place_actor(self.obj, xy, 0.002, yaw)

    def _goal_pose(self) -> Pose:
        x, y, z, yaw = self.goal_xyzyaw
        return Pose([x, y, z + 0.002], yaw_quat(yaw))

    def _via_poses(self):
        start, goal = self.actor_pose(self.obj), self._goal_pose()
        return [Pose(start.position + [0, 0, self.lift], start.quaternion_wxyz),
                Pose(goal.position + [0, 0, self.lift], goal.quaternion_wxyz)]

    def _evaluate(self):
        goal = torch.tensor(np.array(self._goal_pose().position), dtype=torch.float32)
        err = torch.linalg.norm(self.obj.pose.p - goal, dim=-1)
        return dict(success=(err <= self.tolerance) & self._at_rest(), position_error=err)
