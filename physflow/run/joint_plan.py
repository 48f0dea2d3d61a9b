"""A joint-space ``physflow.plan.types.Plan`` executed in a physflow task env (``pd_joint_pos``)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.plan.types import Plan
from physflow.run.observe import robot_qpos


@dataclass(frozen=True)
class ExecutionResult:
    """success and the env's final evaluate() info; steps run; max_joint_error [rad or m]:
    the largest gap between commanded and reached joint values at the end of each phase."""

    success: bool
    info: dict
    steps: int
    max_joint_error: float


def _controller_action(controller, targets: dict, closed: bool, desc) -> np.ndarray:
    """One controller's slice of a pd_joint_pos action for the given joint targets."""
    names = [j.name for j in controller.joints]
    cfg = controller.config
    if set(names) <= set(desc.gripper_joint_names):
        lo, hi = np.atleast_1d(cfg.lower)[0], np.atleast_1d(cfg.upper)[0]
        # Closed: the end of the range beyond the closed value (squeezes with force).
        closed_target = lo if desc.gripper_closed < desc.gripper_open else hi
        value = np.array([closed_target if closed else desc.gripper_open])
        lower, upper = np.atleast_1d(cfg.lower)[:1], np.atleast_1d(cfg.upper)[:1]
    else:
        missing = [n for n in names if n not in targets]
        if missing:
            raise KeyError(f"plan has no targets for joints {missing} of controller {type(controller).__name__}")
        value = np.array([targets[n] for n in names])
        lower, upper = cfg.lower, cfg.upper
    if getattr(cfg, "normalize_action", False):
        lower = np.broadcast_to(np.asarray(lower, float), value.shape)
        upper = np.broadcast_to(np.asarray(upper, float), value.shape)
        value = 2 * (value - lower) / (upper - lower) - 1
    return value


def _step(env, desc, targets: dict, closed: bool) -> None:
    """One ``pd_joint_pos`` control step toward ``targets`` ({joint: value}; the gripper closed or
    open); ``desc``: the robot's ``RobotDescription``."""
    import torch

    u = getattr(env, "unwrapped", env)
    controllers = u.agent.controller.controllers.values()
    action = np.concatenate([_controller_action(c, targets, closed, desc) for c in controllers])
    env.step(torch.as_tensor(action, dtype=torch.float32)[None])


def _joint_error(u, desc, targets: dict) -> float:
    """The largest gap [rad or m] between the joints' values now and ``targets`` ({joint: value})."""
    reached = dict(zip(desc.qpos_joint_names, robot_qpos(u)))
    return float(np.max(np.abs([reached[n] - v for n, v in targets.items()])))


def move_joints(env, qpos: np.ndarray, *, steps: int, settle_steps: int = 10) -> float:
    """Drive the robot (``pd_joint_pos``) in a straight joint-space line from where it stands to
    ``qpos`` ((n,) in ``robot_description().qpos_joint_names`` order, the gripper open) over
    ``steps`` control steps, then hold it ``settle_steps``; returns the largest joint error
    [rad or m] left at the end."""
    u = getattr(env, "unwrapped", env)
    if u.control_mode != "pd_joint_pos":
        raise ValueError(f"move_joints needs control_mode='pd_joint_pos'; the env uses {u.control_mode!r}")
    desc = u.robot_description()
    names = desc.qpos_joint_names
    start, goal = robot_qpos(u), np.asarray(qpos, float)
    for s in np.r_[np.linspace(0.0, 1.0, max(int(steps), 1) + 1)[1:], np.ones(int(settle_steps))]:
        _step(env, desc, dict(zip(names, start + s * (goal - start))), False)
    return _joint_error(u, desc, dict(zip(names, goal)))


def execute_plan(env, plan: Plan, *, settle_steps: int = 60, at_rest=None,
                 max_settle_steps: int | None = None, on_phase_end=None) -> ExecutionResult:
    """Run ``plan`` in a physflow task env made with ``control_mode="pd_joint_pos"``.

    ``on_phase_end`` (plan, phase name -> Plan or None), when given, is called after each phase;
    a plan it returns (the same phases up to this one) replaces the phases after it (closed
    loop: ``RigidExecutor.replan_after_grasp``, ``RigidExecutor.replan_rest``).

    Each plan step is one control step. The plan's last targets are then held (gripper open) for
    ``settle_steps`` (a hung mug nudged by the retreating fingers needs ~2 s to come to rest);
    with ``at_rest`` (a callable -> bool), for as long as it says False, up to
    ``max_settle_steps`` in all (default 3 x settle_steps). Returns the env's success after that.
    """
    u = getattr(env, "unwrapped", env)
    if u.control_mode != "pd_joint_pos":
        raise ValueError(f"execute_plan needs control_mode='pd_joint_pos'; the env uses {u.control_mode!r}")
    if max_settle_steps is None:
        max_settle_steps = 3 * settle_steps
    desc = u.robot_description()
    steps, max_err = 0, 0.0
    names = list(plan.joint_names)

    def step(q, closed: bool) -> None:
        _step(env, desc, dict(zip(names, q)), closed)

    def joint_error(q_end) -> float:
        return _joint_error(u, desc, dict(zip(names, q_end)))

    segments, k = list(plan.segments), 0
    while k < len(segments):
        seg = segments[k]
        for q, closed in zip(seg.q, seg.closed):
            step(q, bool(closed))
            steps += 1
        max_err = max(max_err, joint_error(seg.q[-1]))
        if on_phase_end is not None:
            new = on_phase_end(plan, seg.name)
            if new is not None:
                if [sg.name for sg in new.segments[: k + 1]] != [sg.name for sg in segments[: k + 1]]:
                    raise ValueError(f"on_phase_end after {seg.name!r} changed the phases already run")
                plan, segments = new, list(new.segments)
        k += 1
    q_last = segments[-1].q[-1]
    settled = 0
    while settled < settle_steps or (at_rest is not None and settled < max_settle_steps and not at_rest()):
        step(q_last, False)
        steps += 1
        settled += 1
    if settled:
        max_err = max(max_err, joint_error(q_last))
    info = {k: (v.cpu().numpy()[0] if hasattr(v, "cpu") else v) for k, v in u.evaluate().items()}
    return ExecutionResult(bool(info["success"]), info, steps, max_err)
