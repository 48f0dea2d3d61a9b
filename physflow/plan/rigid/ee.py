"""The end-effector variant of the rigid executor: TCP targets for a pose controller to track.

NovaFlow's object-centric targets without trajectory optimisation: the object's motion M(t)
from the flow (Kabsch, ``physflow.plan.rigid.kabsch.poses_from_flow``), a grasp G on the
observed object cloud, and T_ee(t) = M(t) @ G. A drawer (articulated) translates with the mean
displacement of its tracked points and is grasped on its handle bar from above. The TCP targets
are then tracked in closed loop by the robot's end-effector controller
(``physflow.run.rigid``). Units: m, rad; poses (4,4) world.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.types import ExecutorObservation, PlanningError


def top_down_rotation(closing_xy, uid: str = "panda") -> np.ndarray:
    """(3,3) TCP rotation with the approach pointing down and the fingers closing along
    ``closing_xy``. TCP axes: Panda approach z, closing y; Spot approach x, closing z."""
    c = np.r_[np.asarray(closing_xy, float)[:2], 0.0]
    c /= np.linalg.norm(c)
    a = np.array([0.0, 0.0, -1.0])
    if uid == "spot_arm":
        return np.stack([a, np.cross(c, a), c], axis=1)
    return np.stack([np.cross(c, a), c, a], axis=1)


class EeExecutor:
    """Object-centric TCP targets for ``robot_uid`` ("panda" or "spot_arm").

    mirror_cloud: complete the camera's one-sided object cloud by mirroring it (upright boxes
    and cylinders); pose_noise_factor, pose_hold_rotation_below: ``poses_from_flow`` options.
    """

    def __init__(self, robot_uid: str, *, mirror_cloud: bool = True, pose_noise_factor: float | None = None,
                 pose_hold_rotation_below: float = 0.0, seed: int = 0):
        self.robot_uid, self.mirror_cloud = robot_uid, bool(mirror_cloud)
        self.pose_noise_factor, self.pose_hold_rotation_below = pose_noise_factor, float(pose_hold_rotation_below)
        self.seed = int(seed)

    def motion(self, flow, articulated: bool) -> np.ndarray:
        """(T,4,4) object motion from frame 0; raises PlanningError(kind="tracking")."""
        from physflow.plan.rigid.kabsch import DegenerateFlowError, poses_from_flow, translations_from_flow

        points = np.where(flow.visible[..., None], flow.points, 0.0)  # invisible entries may be NaN
        try:
            motion = poses_from_flow(points, flow.visible, bridge=True, chain=True, noise_factor=self.pose_noise_factor,
                                     hold_rotation_below=self.pose_hold_rotation_below, seed=self.seed).poses
        except DegenerateFlowError as err:
            raise PlanningError(str(err), kind="tracking") from err
        if articulated:  # a drawer translates
            motion = translations_from_flow(points, flow.visible)
        return motion

    def grasp(self, observation: ExecutorObservation, *, handle=None) -> np.ndarray:
        """(4,4) TCP grasp pose: on the handle (``handle`` = (position (3,), opening direction
        (3,)) of an articulated object) from above, else the best antipodal grasp on the
        observed cloud; raises PlanningError(kind="grasp")."""
        from physflow.plan.rigid.grasp import (PANDA_HAND, SPOT_GRIPPER, NoGraspError, complete_by_symmetry,
                                               estimate_normals, object_points_from_depth, sample_grasps)

        if observation.object_kind == "articulated":
            if handle is None:
                raise ValueError("EeExecutor.grasp: an articulated object needs handle=(position, direction)")
            pose = np.eye(4)
            pose[:3, :3] = top_down_rotation(np.asarray(handle[1], float)[:2], self.robot_uid)
            pose[:3, 3] = np.asarray(handle[0], float) + [0, 0, 0.005]
            return pose
        obs = observation
        points = object_points_from_depth(obs.depth, obs.object_mask, obs.K, obs.cam_to_world)
        pts, nrm = estimate_normals(points, obs.cam_to_world[:3, 3])
        if self.mirror_cloud:
            pts, nrm, _ = complete_by_symmetry(pts, nrm)
        gripper = PANDA_HAND if self.robot_uid == "panda" else SPOT_GRIPPER
        try:
            grasps = sample_grasps(pts, nrm, gripper, table_height=obs.table_height, seed=self.seed)
        except NoGraspError as err:
            raise PlanningError(str(err), kind="grasp") from err
        return np.asarray(grasps[0].pose, float)

    def approach(self, grasp: np.ndarray) -> np.ndarray:
        """(3,) world direction the gripper approaches along at ``grasp`` (4,4)."""
        return grasp[:3, :3] @ np.array([0.0, 0.0, 1.0]) if self.robot_uid == "panda" else grasp[:3, 0]
