"""Rigid and articulated execution in the runner: grasp, object-centric TCP targets, tracking.

NovaFlow's rigid executor: the object's motion M(t) is recovered from the flow by Kabsch
(``physflow.plan.rigid.kabsch.poses_from_flow``), a grasp G is chosen on the observed object cloud
(``physflow.plan.rigid.grasp``), and the gripper follows T_ee(t) = M(t) @ G. ``cfg.rigid.executor``
picks how T_ee(t) is turned into robot motion:

* ``"trajopt"``: ``physflow.plan.rigid.executor.RigidExecutor`` (IK + collision-aware trajectory
  optimisation, phase by phase, in joint space; the env must use ``control_mode="pd_joint_pos"``),
  with the config's ``trajopt_*`` weights.
* ``"ee"``: ``physflow.plan.rigid.ee.EeExecutor``'s TCP targets, tracked in closed loop by the
  robot's end-effector controller (``physflow.run.plants.TcpDriver``, whose IK is ManiSkill's;
  ``"pd_ee_delta_pose"``). For the drawer the grasp is then the handle bar from above, at the
  handle position the task spec reports.

Units: m, rad; poses (4,4) world.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

MAX_SETTLE_STEPS = 160  # control steps (8 s) the released object is given to come to rest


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


def control_mode_for(cfg) -> str:
    """The ManiSkill control mode a rigid / articulated run needs with ``cfg.rigid.executor``."""
    return "pd_joint_pos" if cfg.rigid.executor == "trajopt" else "pd_ee_delta_pose"


def execute_rigid(env, flow, cfg, perception, *, on_step=None, progress=None) -> RigidExecution:
    """Grasp, follow the flow's object motion, place and release, with ``cfg.rigid.executor``.

    perception: the run's ``physflow.run.perception.Perception`` (camera, object, obstacles, and
    the oracle switches).
    on_step: called with the env after every control step; progress: ``(done, total)`` per
    flow waypoint ("ee") or per planned control step ("trajopt").
    """
    if cfg.rigid.executor == "trajopt":
        return _execute_trajopt(env, flow, cfg, perception, on_step=on_step, progress=progress)
    return _execute_ee(env, flow, cfg, perception, on_step=on_step, progress=progress)


def _execute_ee(env, flow, cfg, perception, *, on_step=None, progress=None) -> RigidExecution:
    """The "ee" executor: EeExecutor's TCP targets tracked by the end-effector controller."""
    from physflow.plan.rigid.ee import EeExecutor
    from physflow.plan.types import PlanningError
    from physflow.run.observe import executor_observation
    from physflow.run.plants import TcpDriver

    u = env.unwrapped
    spec = u.task_spec()
    r = cfg.rigid
    executor = EeExecutor(u.robot_uids, mirror_cloud=r.mirror_cloud, pose_noise_factor=r.pose_noise_factor,
                          pose_hold_rotation_below=r.pose_hold_rotation_below, seed=cfg.seed)
    articulated = spec.object_kind == "articulated"
    try:
        motion = executor.motion(flow, articulated)
    except PlanningError as err:
        return RigidExecution(None, np.zeros((0, 4, 4)), failure=err.kind, message=str(err))
    handle = None
    if articulated:
        perception.truths.require("handle_pose", "the ee executor's drawer grasp")
        handle = (spec.goal.handle_position, spec.goal.open_direction)
    try:
        grasp = executor.grasp(executor_observation(env, perception), handle=handle)
    except PlanningError as err:
        return RigidExecution(None, motion, failure=err.kind, message=str(err))
    targets = motion @ grasp
    result = RigidExecution(grasp, targets)
    d = TcpDriver(env, on_step=on_step)
    approach = executor.approach(grasp)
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


def _trajopt_weights(cfg):
    from physflow.plan.rigid.trajopt import TrajOptWeights

    r = cfg.rigid
    return TrajOptWeights(track_position=r.trajopt_track_position, track_rotation=r.trajopt_track_rotation,
                          smooth=r.trajopt_smooth, rest=r.trajopt_rest, limits=r.trajopt_limits,
                          collision=r.trajopt_collision)


def rigid_executor(robot: str, cfg):
    """The config's RigidExecutor (its ``rigid.*`` settings and trajectory-optimisation weights)."""
    from physflow.plan.rigid.executor import RigidExecutor, RigidExecutorSettings

    r = cfg.rigid
    return RigidExecutor(robot, RigidExecutorSettings(seed=cfg.seed, pose_noise_factor=r.pose_noise_factor,
                                                      pose_hold_rotation_below=r.pose_hold_rotation_below,
                                                      side_grasp_fallback=r.side_grasp_fallback,
                                                      more_grasps_fallback=r.more_grasps_fallback,
                                                      follow_steps=r.follow_steps, held_object=r.held_object,
                                                      held_object_margin=r.held_object_margin,
                                                      trajopt_weights=_trajopt_weights(cfg)))


class _SteppedEnv:
    """The env, with a callback after every ``step`` (what execute_plan calls)."""

    def __init__(self, env, after_step):
        self._env, self._after = env, after_step
        self.unwrapped = env.unwrapped

    def step(self, action):
        out = self._env.step(action)
        self._after()
        return out


def _execute_trajopt(env, flow, cfg, perception, *, on_step=None, progress=None) -> RigidExecution:
    """The "trajopt" executor: RigidExecutor.plan on the current observation, execute_plan."""
    from physflow.plan.rigid.closed_loop import follow_cut, split_follow
    from physflow.plan.rigid.kabsch import resample_poses
    from physflow.plan.types import PlanningError
    from physflow.run.joint_plan import execute_plan
    from physflow.run.observe import executor_observation, tcp_pose

    u = env.unwrapped
    executor = rigid_executor(u.robot_uids, cfg)
    hold = executor.settings.hold_steps
    seen = executor_observation(env, perception)
    try:
        plan = executor.plan(seen, flow)
    except PlanningError as err:
        return RigidExecution(None, np.zeros((0, 4, 4)), failure=err.kind, message=str(err))
    before = sum(len(s.q) for s in plan.segments[:[s.name for s in plan.segments].index("follow")])
    result = RigidExecution(np.asarray(plan.grasp.pose, float), plan.ee_targets)
    ref0, where_now = _object_probe(u, perception, seen)
    count = [0]
    track = {}

    def follow_of(p):  # world TCP target and object motion per follow step; the checkpoint's pause
        n = len(p.segment("follow").result.q)
        track.update(n=n, targets=resample_poses(p.ee_targets, n), motion=resample_poses(p.object_poses, n),
                     total=sum(len(s.q) for s in p.segments), cut=follow_cut(p, hold))

    follow_of(plan)

    def after_step():
        k, n, cut = count[0] - before, track["n"], track["cut"]
        if cut is not None and k >= cut:
            k = max(cut - 1, k - hold)  # held at the cut, then on along the follow
        if 0 <= k < n:
            tcp = tcp_pose(u)
            result.tracking_error.append(float(np.linalg.norm(tcp[:3, 3] - track["targets"][k, :3, 3])))
            if k == n // 2:
                motion = track["motion"]
                expected = motion[k, :3, :3] @ ref0 + motion[k, :3, 3]
                result.object_lag = float(np.linalg.norm(where_now(expected) - expected))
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
            new = _replan_after_grasp(env, executor, p, seen, perception)
            if new is not None and checkpoint is not None:
                new = split_follow(new, checkpoint, hold)
        elif name == "follow" and checkpoint is not None:
            new = _replan_rest(env, executor, p, seen, perception)
        if new is not None:
            follow_of(new)
            result.ee_targets = new.ee_targets
            result.replans.append(name)
        return new

    if checkpoint is not None:
        plan = split_follow(plan, checkpoint, hold)
        follow_of(plan)

    # A released object is given 3 s, then up to 8 s in all until it is at rest (a hung mug nudged
    # by the retreating fingers swings for a while); success is judged after that. Without the
    # simulator's word on rest, the whole 8 s.
    settle, at_rest = 60, None
    if not cfg.rigid.release_at_end:
        plan = _holding_plan(plan, cfg.rigid.settle_steps)
        track["total"] = sum(len(s.q) for s in plan.segments)
        settle = 1  # execute_plan ends with an open-gripper settle phase; keep it to one step
    elif getattr(u, "object_at_rest", None) is not None:
        if perception.truths.use("object_at_rest"):
            at_rest = u.object_at_rest
        else:
            settle = MAX_SETTLE_STEPS
    done = execute_plan(_SteppedEnv(env, after_step), plan, settle_steps=settle, at_rest=at_rest,
                        max_settle_steps=MAX_SETTLE_STEPS, on_phase_end=on_phase_end if r.release_at_end else None)
    moved = float(np.linalg.norm(track["motion"][track["n"] // 2, :3, 3]))
    if not done.success and result.object_lag > max(0.03, 0.5 * moved):
        result.failure, result.message = "grasp", f"object lagged the flow by {result.object_lag:.3f} m mid-way"
    else:
        result.message = (f"trajopt plan executed: {done.steps} control steps, max joint error "
                          f"{done.max_joint_error:.3f}, planning {sum(plan.timings.values()):.1f} s")
    return result


def _object_probe(u, perception, seen):
    """(a point (3,) on the object now, ``where_now(expected (3,)) -> (3,)``: that point later)
    for the grasp check (does the object follow the flow?). Without the ``grounding`` oracle
    the camera finds it: the centre of the object's visible points, seen near ``expected`` (the
    drawer: its first look's points slid out along its front's normal onto the cabinet's cluster
    seen now, ``physflow.flow.front_part.slide_along``: its sides, seen once it is out, would
    pull a centre back); with it, the simulator's position (``object_reference``)."""
    if perception.truths.switches["grounding"]:
        return object_reference(u.task_spec()), lambda expected: object_reference(u.task_spec())
    from physflow.plan.rigid.grasp import object_points_from_depth

    first = object_points_from_depth(seen.depth, seen.object_mask, seen.K, seen.cam_to_world)
    start = first.mean(axis=0)
    if perception.is_part:  # the drawer: how far its first look has slid out onto the cabinet seen now
        from physflow.flow.front_part import slide_along

        normal = perception.object_part(perception.first_view).normal

        def slid(expected):
            view = perception.observe()
            k = perception.object_cluster(view)
            now = perception.parse(view).clusters[k].points if k is not None else np.zeros((0, 3))
            return start + slide_along(first, now, normal) * normal

        return start, slid

    def where_now(expected):
        view = perception.observe()
        points = view.backproject(perception.object_mask(view, near=expected))
        return points.mean(axis=0) if len(points) else np.full(3, np.nan)

    return start, where_now


def _replan_after_grasp(env, executor, plan, seen, perception):
    """The plan's follow re-planned for the object's shift while the jaws closed, seen by the
    camera (``RigidExecutor.replan_after_grasp``); None to keep the plan (see ``_replan``)."""
    return _replan(env, seen, np.eye(4), lambda shift: executor.replan_after_grasp(plan, shift), perception)


def _replan_rest(env, executor, plan, seen, perception):
    """At the follow's checkpoint (``rigid.checkpoint_at``): the rest re-planned for the object's
    offset from the flow's pose there, seen by the camera (``RigidExecutor.replan_rest``); None
    to keep the plan (see ``_replan``)."""
    from physflow.plan.rigid.closed_loop import follow_cut
    from physflow.plan.rigid.kabsch import resample_poses

    cut = follow_cut(plan, executor.settings.hold_steps)
    expected = resample_poses(plan.object_poses, len(plan.segment("follow").result.q))[cut - 1]
    return _replan(env, seen, expected, lambda error: executor.replan_rest(plan, error), perception)


def _replan(env, seen, expected: np.ndarray, replan, perception):
    """``replan(error)`` for the object's offset from ``expected`` that the camera sees now
    (``physflow.plan.rigid.closed_loop.observed_offset``), or None to keep the plan: no
    plausible offset, or the re-plan is infeasible."""
    from physflow.plan.rigid.closed_loop import observed_offset
    from physflow.plan.types import PlanningError
    from physflow.run.observe import executor_observation

    from physflow.plan.rigid.grasp import object_points_from_depth

    start = object_points_from_depth(seen.depth, seen.object_mask, seen.K, seen.cam_to_world).mean(axis=0)
    near = expected[:3, :3] @ start + expected[:3, 3]  # where the held object should be seen now
    error = observed_offset(seen, executor_observation(env, perception, near), expected)
    if error is None:
        return None
    try:
        return replan(error)
    except PlanningError:
        return None


def _holding_plan(plan, hold_steps: int):
    """``plan`` with its release and retreat phases replaced by holding the final pose closed for
    ``hold_steps`` (>= 1) control steps (``release_at_end: false``, e.g. while pouring)."""
    from dataclasses import replace

    from physflow.plan.types import PlanSegment

    names = [s.name for s in plan.segments]
    kept = plan.segments[: names.index("follow") + 1]
    last = kept[-1].q[-1]
    n = max(int(hold_steps), 1)
    return replace(plan, segments=kept + [PlanSegment("hold", np.tile(last, (n, 1)), np.ones(n, bool))])
