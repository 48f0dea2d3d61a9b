"""Base of the rigid-object tasks: one dynamic object ``self.obj`` moved to a goal pose."""

from __future__ import annotations

import numpy as np
import torch

from .scene_base import PhysflowTaskEnv, _to_np
from .spec import Pose, RigidGoal


def yaw_quat(yaw: float) -> np.ndarray:
    """wxyz quaternion of a rotation by ``yaw`` rad about world z."""
    return np.array([np.cos(yaw / 2), 0.0, 0.0, np.sin(yaw / 2)])


def quat_mul(a, b) -> np.ndarray:
    """Hamilton product of wxyz quaternions."""
    w1, x1, y1, z1 = a
    w2, x2, y2, z2 = b
    return np.array([w1 * w2 - x1 * x2 - y1 * y2 - z1 * z2, w1 * x2 + x1 * w2 + y1 * z2 - z1 * y2,
                     w1 * y2 - x1 * z2 + y1 * w2 + z1 * x2, w1 * z2 + x1 * y2 - y1 * x2 + z1 * w2])


def up_axis(q: torch.Tensor) -> torch.Tensor:
    """World direction of the body z axis for wxyz quaternions (B,4) -> (B,3)."""
    w, x, y, z = q.unbind(-1)
    return torch.stack([2 * (x * z + w * y), 2 * (y * z - w * x), 1 - 2 * (x * x + y * y)], dim=-1)


class RigidTaskEnv(PhysflowTaskEnv):
    """Subclasses build ``self.obj`` and define ``_goal_pose()`` / ``_via_poses()``."""

    OBJECT_KIND = "rigid"
    REST_SPEED = 0.03  # m/s (and rad/s): "at rest" below this
    INSERTION = False  # the last via is a pre-insertion pose (see RigidGoal)

    def set_object_pose(self, position, quaternion_wxyz) -> None:
        """Place the task object kinematically (zero velocity, no physics step); world frame, wxyz."""
        self._set_actor_pose(self.obj, position, quaternion_wxyz)

    def _object_seg_ids(self):
        return self.actor_seg_ids(self.obj)

    def _goal(self) -> RigidGoal:
        return RigidGoal(start=self.actor_pose(self.obj), goal=self._goal_pose(), via=tuple(self._via_poses()),
                         insertion=self.INSERTION)

    def _goal_pose(self) -> Pose:
        raise NotImplementedError

    def _via_poses(self) -> list[Pose]:
        return []

    def _reach_point(self) -> torch.Tensor:
        return self.obj.pose.p

    def _goal_distance(self) -> torch.Tensor:
        goal = torch.tensor(np.array(self._goal_pose().position), dtype=torch.float32, device=self.device)
        return torch.linalg.norm(self.obj.pose.p - goal, dim=-1)

    def _at_rest(self) -> torch.Tensor:
        lin = torch.linalg.norm(self.obj.linear_velocity, dim=-1)
        ang = torch.linalg.norm(self.obj.angular_velocity, dim=-1)
        return (lin < self.REST_SPEED) & (ang < 10 * self.REST_SPEED)

    def object_at_rest(self) -> bool:
        """Whether the task object (of sub-env 0) moves slower than REST_SPEED."""
        return bool(self._at_rest()[0])

    def _privileged_obs(self) -> dict:
        goal = self._goal_pose()
        return dict(obj_pose=self.obj.pose.raw_pose,
                    goal_pose=torch.tensor(np.r_[goal.position, goal.quaternion_wxyz], dtype=torch.float32)[None])

    @staticmethod
    def sample_xy_yaw(rng, centre, half_range, yaw_range) -> tuple[np.ndarray, float]:
        """Uniform xy in centre +- half_range (2,) and yaw in yaw_range (lo, hi) rad."""
        xy = np.asarray(centre, float) + rng.uniform(-1, 1, 2) * np.asarray(half_range, float)
        return xy, float(rng.uniform(*yaw_range))

    def _place_actor(self, actor, xy, z, yaw) -> None:
        self._set_actor_pose(actor, [xy[0], xy[1], z], yaw_quat(yaw))

    def object_pose_np(self) -> Pose:
        return Pose(_to_np(self.obj.pose.p)[0], _to_np(self.obj.pose.q)[0])
