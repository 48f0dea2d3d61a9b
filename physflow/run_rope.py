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


def planning_model(points: np.ndarray, cfg, ground_height: float):
    """(builder, SimParams) of a chain through ``points`` (N,3) [m] for ``DeformableConfig`` ``cfg``."""
    from physflow.plan.rope_scenario import chain_on_curve
    from physflow.sim import SimParams

    substeps = max(1, int(round(CONTROL_DT / cfg.model_dt)))
    params = SimParams(dt=CONTROL_DT / substeps, substeps=substeps, controller_Y=1e3, ground_friction=0.5,
                       ground_elasticity=0.0, ground_height=ground_height)
    return chain_on_curve(np.asarray(points, float), stiffness=cfg.model_stiffness), params


def rope_motions(spec, cfg_flow, cfg_deform, seed: int):
    """``CandidateMotion`` list: the planning rope pulled straight, ``cfg_flow.candidates`` variations.

    The end is drawn 1.4-1.6 rope lengths beyond the far end, so the whole rope is dragged and
    lies straight behind it (measured on the task's curves: deviation <= 2 cm; at 1.0 lengths
    the middle keeps its bend, 6-7 cm).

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
    for i in range(cfg_flow.candidates):
        end = 0 if i % 2 == 0 else len(start) - 1
        positions, _ = straightening_flow(builder, params, grasp_particle=end, duration=duration,
                                          lift=float(rng.uniform(0.02, 0.05)), reach=float(rng.uniform(1.4, 1.6)))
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
    mpc = DeformableMPCConfig(
        planner=d.planner, cost=d.cost, num_samples=d.num_samples, iterations=d.iterations, horizon=d.horizon,
        frames_per_step=d.env_steps_per_mpc_step, max_step=d.max_step, noise_scale=d.noise_scale,
        temperature=d.temperature, workspace_low=(-0.45, -0.45, table + 0.012), workspace_high=(0.35, 0.45, table + 0.4),
        gripper=GripperSpec(half_size=0.01, grasp_radius=u.rope_config.grasp_radius), extra_steps=d.extra_steps,
        release_at_end=False, seed=cfg.seed)
    executor = DeformableExecutor(builder, flow, config=mpc, params=params)
    executor.start(obs)
    # hold the rope by its end nearest the most-moving keypoint: every held particle keeps its
    # initial shape in the gripper, so a grasp inside the rope leaves a bent tail
    n = len(obs.positions)
    end = 0 if executor.targets.grasp_particle < n / 2 else n - 1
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
    if d.release_at_end:
        plant.release()
    return log, plant, held
