"""Rigid and articulated execution in the runner: grasp, object-centric TCP targets, tracking.

NovaFlow's rigid executor: the object's motion M(t) is recovered from the flow by Kabsch
(``physflow.plan.kabsch.poses_from_flow``), a grasp G is chosen on the observed object cloud
(``physflow.plan.grasp``), and the gripper follows T_ee(t) = M(t) @ G. ``cfg.rigid.executor``
picks how T_ee(t) is turned into robot motion:

* ``"trajopt"``: ``physflow.plan.rigid_executor.RigidExecutor`` (IK + collision-aware trajectory
  optimisation, phase by phase, in joint space; the env must use ``control_mode="pd_joint_pos"``),
  with the config's ``trajopt_*`` weights.
* ``"ee"``: the TCP targets are tracked in closed loop by the robot's end-effector controller
  (``physflow.rope_plant.TcpDriver``, whose IK is ManiSkill's; ``"pd_ee_delta_pose"``). For the
  drawer the grasp is then the handle bar from above, at the handle position the task spec reports.

Units: m, rad; poses (4,4) world.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass
class RigidExecution:
    """What happened: grasp pose (4,4) or None, planned TCP targets (T,4,4), per-frame tracking
    error [m] of the TCP to its target, the object's deviation from the flow's motion at the
    middle frame [m] (grasp check), the closed-loop re-plans made (phase names), and the
    failure class if any."""

    grasp: np.ndarray | None
    ee_targets: np.ndarray
    tracking_error: list = field(default_factory=list)
    object_lag: float = float("nan")
    replans: list = field(default_factory=list)
    failure: str | None = None
    message: str = ""


def object_reference(spec):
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


def control_mode_for(cfg) -> str:
    """The ManiSkill control mode a rigid / articulated run needs with ``cfg.rigid.executor``."""
    return "pd_joint_pos" if cfg.rigid.executor == "trajopt" else "pd_ee_delta_pose"


def execute_rigid(env, flow, cfg, *, on_step=None, progress=None) -> RigidExecution:
    """Grasp, follow the flow's object motion, place and release, with ``cfg.rigid.executor``.

    on_step: called with the env after every control step; progress: ``(done, total)`` per
    flow waypoint ("ee") or per planned control step ("trajopt").
    """
    if cfg.rigid.executor == "trajopt":
        return _execute_trajopt(env, flow, cfg, on_step=on_step, progress=progress)
    return _execute_ee(env, flow, cfg, on_step=on_step, progress=progress)


def _execute_ee(env, flow, cfg, *, on_step=None, progress=None) -> RigidExecution:
    """The "ee" executor: TCP targets tracked by the end-effector controller."""
    from physflow.plan.grasp import NoGraspError
    from physflow.plan.kabsch import DegenerateFlowError, poses_from_flow
    from physflow.rope_plant import TcpDriver

    u = env.unwrapped
    spec = u.task_spec()
    try:
        points = np.where(flow.visible[..., None], flow.points, 0.0)  # invisible entries may be NaN
        motion = poses_from_flow(points, flow.visible, bridge=True, chain=True, noise_factor=cfg.rigid.pose_noise_factor,
                                 hold_rotation_below=cfg.rigid.pose_hold_rotation_below, seed=cfg.seed).poses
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
    ref0 = object_reference(spec)
    mid = len(targets) // 2
    for t, target in enumerate(targets):
        for _ in range(r.steps_per_waypoint):
            d.step_toward(target[:3, 3], target[:3, :3])
        result.tracking_error.append(float(np.linalg.norm(d.tcp()[:3, 3] - target[:3, 3])))
        if t == mid:
            expected = motion[t, :3, :3] @ ref0 + motion[t, :3, 3]
            result.object_lag = float(np.linalg.norm(object_reference(u.task_spec()) - expected))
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


def _weighted_executor(robot: str, cfg):
    """A RigidExecutor whose trajectory optimisers use the config's ``trajopt_*`` weights."""
    from physflow.plan.rigid_executor import RigidExecutor, RigidExecutorSettings
    from physflow.plan.trajopt import TrajectoryOptimizer, TrajOptWeights

    r = cfg.rigid
    weights = TrajOptWeights(track_position=r.trajopt_track_position, track_rotation=r.trajopt_track_rotation,
                             smooth=r.trajopt_smooth, rest=r.trajopt_rest, limits=r.trajopt_limits,
                             collision=r.trajopt_collision)

    class _Weighted(RigidExecutor):
        # RigidExecutor builds its optimisers with the default weights; same cache, our weights.
        def _optimizer(self, horizon, spheres):
            key = (horizon, spheres.links, spheres.centers.tobytes())
            if key not in self._optimizers:
                self._optimizers[key] = TrajectoryOptimizer(
                    self.model.chain, horizon, dt=self.settings.control_dt, spheres=spheres, weights=weights,
                    safety_margin=self.settings.safety_margin, q_rest=self.model.rest)
            return self._optimizers[key]

    return _Weighted(robot, RigidExecutorSettings(seed=cfg.seed, pose_noise_factor=r.pose_noise_factor,
                                                  pose_hold_rotation_below=r.pose_hold_rotation_below,
                                                  side_grasp_fallback=r.side_grasp_fallback,
                                                  more_grasps_fallback=r.more_grasps_fallback,
                                                  follow_steps=r.follow_steps))


def _planning_failure(message: str) -> str:
    """NovaFlow's failure class of a PlanningError from RigidExecutor.plan."""
    if message.startswith("object motion cannot be recovered") or "flow moves < 1 cm" in message:
        return "tracking"
    if message.startswith("no grasp on the observed object"):
        return "grasp"
    return "execution"  # no feasible (reachable, collision-free, trackable) plan


class _SteppedEnv:
    """The env, with a callback after every ``step`` (what execute_plan calls)."""

    def __init__(self, env, after_step):
        self._env, self._after = env, after_step
        self.unwrapped = env.unwrapped

    def step(self, action):
        out = self._env.step(action)
        self._after()
        return out


def _execute_trajopt(env, flow, cfg, *, on_step=None, progress=None) -> RigidExecution:
    """The "trajopt" executor: RigidExecutor.plan on the current observation, execute_plan."""
    from physflow.plan.plan_types import ExecutorObservation, PlanningError
    from physflow.plan.rigid_executor import execute_plan, resample_poses

    u = env.unwrapped
    executor = _weighted_executor(u.robot_uids, cfg)
    seen = ExecutorObservation.from_env(env)
    try:
        plan = executor.plan(seen, flow)
    except PlanningError as err:
        return RigidExecution(None, np.zeros((0, 4, 4)), failure=_planning_failure(str(err)), message=str(err))
    before = sum(len(s.q) for s in plan.segments[:[s.name for s in plan.segments].index("follow")])
    result = RigidExecution(np.asarray(plan.grasp.pose, float), plan.ee_targets)
    ref0 = object_reference(u.task_spec())
    count = [0]
    track = {}

    hold = executor.settings.hold_steps

    def follow_of(p):  # world TCP target and object motion per follow step; the checkpoint's pause
        n = len(p.segment("follow").result.q)
        track.update(n=n, targets=resample_poses(p.ee_targets, n), motion=resample_poses(p.object_poses, n),
                     total=sum(len(s.q) for s in p.segments), cut=executor.follow_cut(p))

    follow_of(plan)

    def after_step():
        k, n, cut = count[0] - before, track["n"], track["cut"]
        if cut is not None and k >= cut:
            k = max(cut - 1, k - hold)  # held at the cut, then on along the follow
        if 0 <= k < n:
            tcp = u.agent.tcp.pose.to_transformation_matrix()
            tcp = (tcp.cpu().numpy() if hasattr(tcp, "cpu") else np.asarray(tcp))[0]
            result.tracking_error.append(float(np.linalg.norm(tcp[:3, 3] - track["targets"][k, :3, 3])))
            if k == n // 2:
                motion = track["motion"]
                expected = motion[k, :3, :3] @ ref0 + motion[k, :3, 3]
                result.object_lag = float(np.linalg.norm(object_reference(u.task_spec()) - expected))
        count[0] += 1
        if on_step is not None:
            on_step(env)
        if progress is not None and count[0] <= track["total"]:
            progress(count[0], track["total"])

    r = cfg.rigid
    checkpoint = r.checkpoint_at if r.release_at_end else None

    def on_phase_end(p, name):
        new = None
        if name == "close" and r.replan_after_grasp:
            new = _replan_after_grasp(env, executor, p, seen)
            if new is not None and checkpoint is not None:
                new = executor.split_follow(new, checkpoint)
        elif name == "follow" and checkpoint is not None:
            new = _replan_rest(env, executor, p, seen)
        if new is not None:
            follow_of(new)
            result.ee_targets = new.ee_targets
            result.replans.append(name)
        return new

    if checkpoint is not None:
        plan = executor.split_follow(plan, checkpoint)
        follow_of(plan)

    # A released object is given 3 s, then up to 8 s in all until it is at rest (a hung mug nudged
    # by the retreating fingers swings for a while); success is judged after that.
    settle, at_rest = 60, getattr(u, "object_at_rest", None)
    if not cfg.rigid.release_at_end:
        plan = _holding_plan(plan, cfg.rigid.settle_steps)
        track["total"] = sum(len(s.q) for s in plan.segments)
        settle, at_rest = 1, None  # execute_plan ends with an open-gripper settle phase; keep it to one step
    done = execute_plan(_SteppedEnv(env, after_step), plan, settle_steps=settle, at_rest=at_rest,
                        max_settle_steps=160, on_phase_end=on_phase_end if r.release_at_end else None)
    moved = float(np.linalg.norm(track["motion"][track["n"] // 2, :3, 3]))
    if not done.success and result.object_lag > max(0.03, 0.5 * moved):
        result.failure, result.message = "grasp", f"object lagged the flow by {result.object_lag:.3f} m mid-way"
    else:
        result.message = (f"trajopt plan executed: {done.steps} control steps, max joint error "
                          f"{done.max_joint_error:.3f}, planning {sum(plan.timings.values()):.1f} s")
    return result


def _replan_after_grasp(env, executor, plan, seen):
    """The plan's follow re-planned for the object's shift while the jaws closed, seen by the
    camera (``RigidExecutor.replan_after_grasp``); None to keep the plan (see ``_replan``)."""
    return _replan(env, seen, np.eye(4), lambda shift: executor.replan_after_grasp(plan, shift))


def _replan_rest(env, executor, plan, seen):
    """At the follow's checkpoint (``rigid.checkpoint_at``): the rest re-planned for the object's
    offset from the flow's pose there, seen by the camera (``RigidExecutor.replan_rest``); None
    to keep the plan (see ``_replan``)."""
    from physflow.plan.rigid_executor import resample_poses

    cut = executor.follow_cut(plan)
    expected = resample_poses(plan.object_poses, len(plan.segment("follow").result.q))[cut - 1]
    return _replan(env, seen, expected, lambda error: executor.replan_rest(plan, error))


def _replan(env, seen, expected: np.ndarray, replan, *, min_error: float = 0.001, max_error: float = 0.02,
            max_rms: float = 0.003):
    """``replan(error)`` for the object's observed offset from ``expected`` (``_observed_error``),
    or None to keep the plan: the object is within ``min_error`` [m] of it, the registration is
    implausible (over ``max_error``, residual over ``max_rms``) or the re-plan is infeasible."""
    from physflow.plan.plan_types import PlanningError

    error = _observed_error(env, seen, expected, min_error, max_error, max_rms)
    if error is None:
        return None
    try:
        return replan(error)
    except PlanningError:
        return None


def _observed_error(env, seen, expected: np.ndarray, min_error: float, max_error: float, max_rms: float):
    """(4,4) world transform E taking the object's first-seen cloud, moved by ``expected``, onto
    the cloud the camera sees now (ICP); None if it moved the cloud's centre less than
    ``min_error`` or more than ``max_error`` [m], or the fit's residual exceeds ``max_rms``."""
    from physflow.plan.grasp import object_points_from_depth
    from physflow.plan.in_hand import register_clouds
    from physflow.plan.plan_types import ExecutorObservation

    now = ExecutorObservation.from_env(env)
    first = object_points_from_depth(seen.depth, seen.object_mask, seen.K, seen.cam_to_world)
    first = first @ expected[:3, :3].T + expected[:3, 3]
    try:
        error, rms = register_clouds(first, object_points_from_depth(now.depth, now.object_mask, now.K,
                                                                     now.cam_to_world))
    except ValueError:
        return None
    c = first.mean(axis=0)
    moved = np.linalg.norm(error[:3, :3] @ c + error[:3, 3] - c)
    return error if min_error <= moved <= max_error and rms <= max_rms else None


def _holding_plan(plan, hold_steps: int):
    """``plan`` with its release and retreat phases replaced by holding the final pose closed for
    ``hold_steps`` (>= 1) control steps (``release_at_end: false``, e.g. while pouring)."""
    from dataclasses import replace

    from physflow.plan.plan_types import PlanSegment

    names = [s.name for s in plan.segments]
    kept = plan.segments[: names.index("follow") + 1]
    last = kept[-1].q[-1]
    n = max(int(hold_steps), 1)
    return replace(plan, segments=kept + [PlanSegment("hold", np.tile(last, (n, 1)), np.ones(n, bool))])
