"""Rigid and articulated execution in the runner: grasp, object-centric TCP targets, tracking.

NovaFlow's rigid executor: the object's motion M(t) is recovered from the flow by Kabsch
(``physflow.plan.kabsch.poses_from_flow``), a grasp G is chosen on the observed object cloud
(``physflow.plan.grasp``), and the gripper follows T_ee(t) = M(t) @ G. Here the TCP targets are
tracked in closed loop by the robot's end-effector controller (``physflow.rope_plant.TcpDriver``,
whose IK is ManiSkill's).

For the drawer the grasp is the handle bar from above (fingers across the bar), at the
handle position the task spec reports. Units: m, rad; poses (4,4) world.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RigidExecution:
    """What happened: grasp pose (4,4) or None, planned TCP targets (T,4,4), per-frame tracking
    error [m] of the TCP to its target, the object's deviation from the flow's motion at the
    middle frame [m] (grasp check), and the failure class if any."""

    grasp: np.ndarray | None
    ee_targets: np.ndarray
    tracking_error: list = field(default_factory=list)
    object_lag: float = float("nan")
    failure: str | None = None
    message: str = ""


def _object_reference(spec):
    """A point (3,) that moves with the object: rigid -> its position, drawer -> its handle."""
    g = spec.goal
    return np.asarray(g.handle_position if spec.object_kind == "articulated" else g.start.position, float)


def choose_grasp(env, cfg) -> np.ndarray:
    """(4,4) TCP grasp pose for the env's object (see module docstring); raises NoGraspError."""
    from physflow.plan.grasp import (PANDA_HAND, SPOT_GRIPPER, complete_by_symmetry, estimate_normals,
                                     object_points_from_depth, sample_grasps)
    from physflow.plan.plan_types import ExecutorObservation
    from physflow.rope_plant import top_down_rotation

    u = env.unwrapped
    spec = u.task_spec()
    if spec.object_kind == "articulated":
        pose = np.eye(4)
        pose[:3, :3] = top_down_rotation(spec.goal.open_direction[:2], u.robot_uids)
        pose[:3, 3] = np.asarray(spec.goal.handle_position) + [0, 0, 0.005]
        return pose
    obs = ExecutorObservation.from_env(env)
    points = object_points_from_depth(obs.depth, obs.object_mask, obs.K, obs.cam_to_world)
    pts, nrm = estimate_normals(points, obs.cam_to_world[:3, 3])
    if cfg.rigid.mirror_cloud:
        pts, nrm, _ = complete_by_symmetry(pts, nrm)
    gripper = PANDA_HAND if u.robot_uids == "panda" else SPOT_GRIPPER
    grasps = sample_grasps(pts, nrm, gripper, table_height=spec.table_height, seed=cfg.seed)
    return np.asarray(grasps[0].pose, float)


def execute_rigid(env, flow, cfg, *, on_step=None, progress=None) -> RigidExecution:
    """Grasp, follow the flow's object motion with the TCP, place and release."""
    from physflow.plan.grasp import NoGraspError
    from physflow.plan.kabsch import DegenerateFlowError, poses_from_flow
    from physflow.rope_plant import TcpDriver

    u = env.unwrapped
    spec = u.task_spec()
    try:
        points = np.where(flow.visible[..., None], flow.points, 0.0)  # invisible entries may be NaN
        motion = poses_from_flow(points, flow.visible, bridge=True, seed=cfg.seed).poses
    except DegenerateFlowError as err:
        return RigidExecution(None, np.zeros((0, 4, 4)), failure="tracking", message=str(err))
    if spec.object_kind == "articulated":  # a drawer translates: mean displacement of the tracked points
        both = flow.visible & flow.visible[:1]
        disp = np.where(both[..., None], points - points[:1], 0.0).sum(1) / np.maximum(both.sum(1), 1)[:, None]
        motion = np.tile(np.eye(4), (len(points), 1, 1))
        motion[:, :3, 3] = disp
    try:
        grasp = choose_grasp(env, cfg)
    except NoGraspError as err:
        return RigidExecution(None, motion, failure="grasp", message=str(err))
    targets = motion @ grasp
    result = RigidExecution(grasp, targets)
    r = cfg.rigid
    d = TcpDriver(env, on_step=on_step)
    approach = grasp[:3, :3] @ np.array([0.0, 0.0, 1.0]) if u.robot_uids == "panda" else grasp[:3, 0]
    d.move(grasp[:3, 3] - r.approach_height * approach, grasp[:3, :3], steps=80, tol=0.006)
    d.move(grasp[:3, 3], grasp[:3, :3], steps=50, tol=0.003)
    d.set_gripper(True, steps=10)
    ref0 = _object_reference(spec)
    mid = len(targets) // 2
    for t, target in enumerate(targets):
        for _ in range(r.steps_per_waypoint):
            d.step_toward(target[:3, 3], target[:3, :3])
        result.tracking_error.append(float(np.linalg.norm(d.tcp()[:3, 3] - target[:3, 3])))
        if t == mid:
            expected = motion[t, :3, :3] @ ref0 + motion[t, :3, 3]
            result.object_lag = float(np.linalg.norm(_object_reference(u.task_spec()) - expected))
        if progress is not None:
            progress(t + 1, len(targets))
    d.move(targets[-1][:3, 3], targets[-1][:3, :3], steps=40, tol=0.004)
    if r.release_at_end:
        d.set_gripper(False, steps=10)
        d.move(d.tcp()[:3, 3] - 0.08 * approach, targets[-1][:3, :3], steps=20)
    d.hold(r.settle_steps)
    moved = float(np.linalg.norm(motion[mid, :3, 3]))
    if result.object_lag > max(0.03, 0.5 * moved):
        result.failure, result.message = "grasp", f"object lagged the flow by {result.object_lag:.3f} m mid-way"
    return result
