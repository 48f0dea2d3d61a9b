"""The rope task in the runner: the MPC's planning model, imagined rope motions, closed loop.

The planning model is a chain through the *observed* particles (rest shape = what the camera
sees), coarser in time than the env's rope (``DeformableConfig.model_dt``) with one model frame
per ManiSkill control step, so one MPC step is ``env_steps_per_mpc_step`` control steps.

``rope_motions`` imagines candidate videos of one hand pulling the rope straight by one end (the
planning model under a scripted pull, ``rope_scenario.straightening_flow``), with natural
variations (which end, how far, how high): a motion one gripper can reproduce, unlike the flow
package's both-ends motion (``flow.rope_motion: both_ends``).
"""

from __future__ import annotations

import dataclasses

import numpy as np

CONTROL_DT = 0.05  # s per ManiSkill control step of the physflow tasks (20 Hz)
# xy box [m] the pulled end must end in: seen by the sensor camera (beyond x ~0.15 or y ~0.3 the
# rope leaves its image and the tracks are lost) and within both arms' reach over the table
# (nearer than ~0.3 m to the Panda's base, x < -0.32, its TCP lags 3-4 cm)
PULL_REGION = ((-0.32, -0.40), (0.15, 0.28))
REACH = np.array([1.25, 1.4])  # rope lengths from the far end the pulled end ends at (uniform)
MAX_STEP_Z = 0.02  # m per MPC step: the imagined pulls rise at most 5 cm in 2.5 s
LIFT_MARGIN = 0.02  # m the TCP may rise above the flow's highest point
FLOW_OVERHANG = 0.02  # m the imagined gripper closes beyond the end: straightened, the rope then
# has no hook (held particles keep their curve; centred on the end: 2 cm hook, measured)
TAUT_PULL = 0.05  # m the held end is drawn on along the rope after the flow (the dragged rope's bow)
GRIP_FLOOR = 0.017  # m: the pinch point stays 5 mm above its grasp height, the held particles off the table


def planning_model(points: np.ndarray, cfg, ground_height: float):
    """(builder, SimParams) of a chain through ``points`` (N,3) [m] for ``DeformableConfig`` ``cfg``."""
    from physflow.plan.rope_scenario import chain_on_curve
    from physflow.sim import SimParams

    substeps = max(1, int(round(CONTROL_DT / cfg.model_dt)))
    params = SimParams(dt=CONTROL_DT / substeps, substeps=substeps, controller_Y=1e3, ground_friction=0.5,
                       ground_elasticity=0.0, ground_height=ground_height)
    return chain_on_curve(np.asarray(points, float), stiffness=cfg.model_stiffness), params


def pull_direction(points: np.ndarray, grasp: int, reach: float) -> tuple[np.ndarray, float]:
    """((2,) unit direction, distance [m] outside ``PULL_REGION``) to pull end ``grasp`` of the
    rope ``points`` (N,3) [m] along.

    Straight away from the far end unless that ends the pull (``reach`` rope lengths from the
    far end) outside ``PULL_REGION``: then the smallest turn (15 degree steps, up to 90) that
    ends inside, else the turn ending nearest to it.
    """
    far = points[-1] if grasp < len(points) // 2 else points[0]
    length = float(np.sum(np.linalg.norm(np.diff(points, axis=0), axis=1)))
    away = points[grasp, :2] - far[:2]
    heading = np.arctan2(away[1], away[0])
    low, high = np.asarray(PULL_REGION, float)
    best = (np.inf, None)
    for turn in sorted(np.deg2rad(np.arange(-90, 91, 15)), key=lambda a: (abs(a), a)):
        d = np.array([np.cos(heading + turn), np.sin(heading + turn)])
        goal = far[:2] + reach * length * d
        outside = float(np.linalg.norm(np.maximum(low - goal, 0) + np.maximum(goal - high, 0)))
        if outside == 0.0:
            return d, 0.0
        best = min(best, (outside, d), key=lambda b: b[0])
    return best[1], best[0]


def rope_motions(spec, cfg_flow, cfg_deform, seed: int):
    """``CandidateMotion`` list: the planning rope pulled straight, ``cfg_flow.candidates`` variations.

    The end, grasped ``FLOW_OVERHANG`` beyond it, is drawn ``REACH`` (1.25-1.4) rope lengths from
    the far end, so the whole rope is dragged and lies straight behind it (planning model on the
    task's curves, 8 seeds: deviation 2-18 mm at 1.3 lengths; at 1.0 the middle keeps its bend,
    6-7 cm), along ``pull_direction`` (in view and reach).
    Candidates alternate between the ends whose pull ends inside ``PULL_REGION`` (the nearest
    one if neither does).

    Implausible kinds are made from the first natural motion: ``through_table`` sinks it by 3 cm,
    ``jump`` skips ahead mid-way, ``wrong_way`` plays it backwards (rope curling up).
    """
    from physflow.flow.candidates import CandidateMotion, skip_ahead
    from physflow.plan.rope_scenario import straightening_flow

    start = np.asarray(spec.goal.start_particles, float)
    ground = float(start[:, 2].min())
    builder, params = planning_model(start, cfg_deform, ground)
    rng = np.random.default_rng(seed)
    duration = (cfg_flow.frame_count - 1) / cfg_flow.fps
    motions = []
    misses = {e: pull_direction(start, e, REACH.mean())[1] for e in (0, len(start) - 1)}
    ends = [e for e, miss in misses.items() if miss == 0.0] or [min(misses, key=misses.get)]
    for i in range(cfg_flow.candidates):
        end = ends[i % len(ends)]
        lift, reach = float(rng.uniform(0.02, 0.05)), float(rng.uniform(*REACH))
        positions, _ = straightening_flow(builder, params, grasp_particle=end, duration=duration, lift=lift,
                                          reach=reach, direction=pull_direction(start, end, reach)[0],
                                          overhang=FLOW_OVERHANG)
        idx = np.round(np.linspace(0, len(positions) - 1, cfg_flow.frame_count)).astype(int)
        motions.append(CandidateMotion(f"natural-{i}", True, particles=positions[idx].astype(np.float64)))
    base = motions[0].particles
    for kind in cfg_flow.implausible:
        if kind == "through_table":
            sink = np.linspace(0, 0.03, len(base))[:, None, None] * np.array([0, 0, 1.0])
            motions.append(CandidateMotion(kind, False, particles=base - sink))
        elif kind == "jump":
            motions.append(CandidateMotion(kind, False, particles=skip_ahead(base, rng)))
        else:
            motions.append(CandidateMotion(kind, False, particles=base[::-1].copy()))
    return motions


def pulled_end(targets, positions: np.ndarray, span: int | None = None) -> int:
    """The rope end (0 or N - 1) the flow pulls, for the observed particles ``positions`` (N,3).

    With flow pairs near both ends (within ``span`` particles, default N / 8): the end whose
    pairs move more (mean of each pair's largest displacement from t = 0, where seen). The
    tracks can cover part of the rope only (then the pairs near one end are all there is, and
    that end may be the dragged one): the leading end along the pairs' mean displacement,
    since a pulled rope trails behind the end that pulls it.
    """
    count = len(positions)
    span = max(1, count // 8) if span is None else int(span)
    seen = (targets.weights > 0) & (targets.weights[:1] > 0)
    step = np.where(seen[..., None], targets.targets - targets.targets[:1], 0.0)
    moved = np.linalg.norm(step, axis=2).max(axis=0)
    index = targets.particle_index.astype(int)
    near = [np.abs(index - end) <= span for end in (0, count - 1)]
    if near[0].any() and near[1].any():
        return 0 if moved[near[0]].mean() >= moved[near[1]].mean() else count - 1
    last = seen.shape[0] - 1 - np.argmax(seen[::-1], axis=0)  # last step each pair is seen
    shift = step[last, np.arange(step.shape[1])][:, :2].mean(axis=0)
    ends = np.asarray(positions, float)[[0, -1], :2]
    return 0 if ends[0] @ shift >= ends[1] @ shift else count - 1


def video_source(env, cfg, keyframes=None):
    """The embedded video source of ``physflow.flow.task_video`` for this config; for the rope
    with ``flow.rope_motion: one_end`` its motions are :func:`rope_motions`."""
    from physflow.flow.task_video import ImaginedTaskVideoSource

    source = ImaginedTaskVideoSource(env, frame_count=cfg.flow.frame_count, fps=cfg.flow.fps,
                                     count=cfg.flow.candidates, implausible=tuple(cfg.flow.implausible),
                                     keyframes=keyframes, seed=cfg.seed)
    if source.spec.object_kind == "deformable" and cfg.flow.rope_motion == "one_end":
        source.motions = lambda: rope_motions(source.spec, cfg.flow, cfg.deformable, cfg.seed)
    return source


def execute_rope(env, flow, cfg, *, on_step=None, progress=None):
    """Closed-loop MPC of the env's rope toward ``flow``; returns (ExecutionLog, plant, grasped count).

    progress: an optional callable ``(done_steps, total_steps)``.
    """
    from physflow.plan.deformable_executor import DeformableExecutor, DeformableMPCConfig
    from physflow.plan.gripper import GripperSpec
    from physflow.rope_plant import ManiSkillRopePlant

    u = env.unwrapped
    d = cfg.deformable
    spec = u.task_spec()
    plant = ManiSkillRopePlant(env, env_steps=d.env_steps_per_mpc_step, on_step=on_step)
    obs = plant.observe()
    builder, params = planning_model(obs.positions, d, float(obs.positions[:, 2].min()))
    table = spec.table_height  # the TCP box below is within both arms' reach over the table
    from physflow.plan.correspondence import flow_arrays

    points, visible, _ = flow_arrays(flow)
    # no higher than the flow goes: above the rope the cost hardly sees the height, so the
    # sampled height would random-walk up and the lifted rope sag off the line
    top = max(float(points[visible][:, 2].max()) if visible.any() else table, table + 0.03) + LIFT_MARGIN
    mpc = DeformableMPCConfig(
        planner=d.planner, cost=d.cost, num_samples=d.num_samples, iterations=d.iterations, horizon=d.horizon,
        frames_per_step=d.env_steps_per_mpc_step, max_step=d.max_step, max_step_z=min(MAX_STEP_Z, d.max_step),
        noise_scale=d.noise_scale, temperature=d.temperature, workspace_low=(-0.45, -0.45, table + GRIP_FLOOR),
        workspace_high=(0.35, 0.45, top),
        gripper=GripperSpec(half_size=0.01, grasp_radius=u.rope_config.grasp_radius), extra_steps=d.extra_steps,
        release_at_end=False, seed=cfg.seed)
    executor = DeformableExecutor(builder, flow, config=mpc, params=params)
    executor.start(obs)
    # hold the rope by the end the flow moves more: every held particle keeps its initial shape
    # in the gripper, so a grasp inside the rope leaves a bent tail
    end = pulled_end(executor.targets, obs.positions)
    executor.config = dataclasses.replace(mpc, grasp_particle=end)
    grasp_tcp = executor.start(obs)
    held = plant.grasp_at(grasp_tcp)
    from physflow.plan.deformable_executor import ExecutionLog

    log = ExecutionLog()
    if held == 0:
        return log, plant, 0
    obs = plant.observe()
    executor.grasp(obs)
    log.positions.append(obs.positions)
    log.tcp.append(obs.tcp)
    log.tracking_error.append(executor.tracking_error(obs.positions, 0))
    total = min(executor.total_steps, d.max_steps)
    import time

    for k in range(total):
        t0 = time.perf_counter()
        action = executor.step(obs)
        log.step_seconds.append(time.perf_counter() - t0)
        log.planned_cost.append(float(executor.planner.result.cost))
        plant.apply(action)
        obs = plant.observe()
        log.actions.append(action)
        log.positions.append(obs.positions)
        log.tcp.append(obs.tcp)
        log.tracking_error.append(executor.tracking_error(obs.positions))
        if progress is not None:
            progress(k + 1, total)
    if TAUT_PULL > 0:
        plant.pull_taut(TAUT_PULL, low=np.asarray(mpc.workspace_low), high=np.asarray(mpc.workspace_high))
    if d.release_at_end:
        plant.set_down()  # a held end dropped from the air lands off the line
        plant.release()
    return log, plant, held
