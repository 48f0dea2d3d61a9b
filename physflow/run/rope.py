"""The rope task in the runner: the MPC's planning model and the closed loop in the env.

The planning model is a chain through the *observed* particles (rest shape = what the camera
sees), coarser in time than the env's rope (``DeformableConfig.model_dt``) with one model frame
per ManiSkill control step, so one MPC step is ``env_steps_per_mpc_step`` control steps. The
imagined rope videos are ``physflow.run.rope_video``'s.
"""

from __future__ import annotations

import numpy as np

from physflow.robots import CONTROL_DT

MAX_STEP_Z = 0.02  # m per MPC step: the imagined pulls rise at most 5 cm in 2.5 s
LIFT_MARGIN = 0.02  # m the TCP may rise above the flow's highest point
FAR_END_PULL = 0.02  # m the far end is drawn out after the re-grasp (the rope is already taut)
GRIP_FLOOR = 0.017  # m: the pinch point stays 5 mm above its grasp height, the held particles off the table


def planning_model(points: np.ndarray, cfg, ground_height: float, friction: float | None = None):
    """(builder, SimParams) of a chain through ``points`` (N,3) [m] for ``DeformableConfig`` ``cfg``;
    ``friction``: the ground's (None: 0.5, the chain plant's)."""
    from physflow.plan.deformable.rope_model import chain_on_curve
    from physflow.sim import SimParams

    substeps = max(1, int(round(CONTROL_DT / cfg.model_dt)))
    params = SimParams(dt=CONTROL_DT / substeps, substeps=substeps, controller_Y=1e3,
                       ground_friction=0.5 if friction is None else float(friction),
                       ground_elasticity=0.0, ground_height=ground_height)
    return chain_on_curve(np.asarray(points, float), stiffness=cfg.model_stiffness), params


# how much more the pairs on the far half of the rope must move than those near the one end
# that has pairs for the far end to be the pulled one (``pulled_end``)
FOLD_RATIO = 2.0


def pulled_end(targets, positions: np.ndarray, span: int | None = None) -> int:
    """The rope end (0 or N - 1) the flow pulls, for the observed particles ``positions`` (N,3).

    With flow pairs near both ends (within ``span`` particles, default N / 8): the end whose
    pairs move more (mean of each pair's largest displacement from t = 0, where seen). The
    tracks can cover part of the rope only (the robot's arm hides one end, or it lies out of
    view). With pairs near one end only: the other end where the pairs on the other half of the
    rope move more than ``FOLD_RATIO`` times those near it (a fold: the swung end comes back
    along the rope while the end that stays barely moves); else the leading end along the
    pairs' mean displacement, since a dragged rope trails behind the end that pulls it.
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
    for k, end in enumerate((0, count - 1)):
        far = np.abs(index - end) > count // 2
        if near[k].any() and far.any() and moved[far].mean() > FOLD_RATIO * moved[near[k]].mean():
            return count - 1 - end
    last = seen.shape[0] - 1 - np.argmax(seen[::-1], axis=0)  # last step each pair is seen
    shift = step[last, np.arange(step.shape[1])][:, :2].mean(axis=0)
    ends = np.asarray(positions, float)[[0, -1], :2]
    return 0 if ends[0] @ shift >= ends[1] @ shift else count - 1


def identify_before_task(env, cfg, perception, *, witness=None) -> None:
    """``deformable.twin: identified``: probe the rope and identify its twin
    (``physflow.run.rope_identify.identify_on_probes``) before the flow is generated, so the
    flow starts from the rope as the probes left it; the record goes to ``perception.twin``.
    The TCP goes back to where it was, out of the camera's view of the rope. witness: an
    evaluation's callable returning the plant's true centreline, for that record only."""
    from physflow.run.plants import ManiSkillRopePlant
    from physflow.run.rope_identify import identify_on_probes
    from physflow.run.rope_sensing import rope_sensing

    perceived = rope_sensing(perception)
    plant = ManiSkillRopePlant(env, env_steps=cfg.deformable.env_steps_per_mpc_step, perceived=perceived,
                               table_height=perception.table_top())
    home = plant.driver.tcp()
    perception.twin = identify_on_probes(plant, perceived, seed=cfg.seed, witness=witness)
    plant.driver.move(home[:3, 3], home[:3, :3], steps=80, tol=0.01)
    perceived.update(False)


def execute_rope(env, flow, cfg, perception, *, on_step=None, progress=None):
    """Closed-loop MPC of the env's rope toward ``flow``; returns (ExecutionLog, plant).

    perception: the run's ``physflow.run.perception.Perception``: the MPC observes the rope's
    true particles (``rope_particles``) over the task's table (``table_height``), or, with the
    volumetric plant and that oracle off, its centreline estimated from three depth sensors
    (``physflow.run.rope_sensing``); with ``deformable.twin: identified`` the estimate's twin
    was identified before the flow (``identify_before_task``) and the planning chain takes its
    ground friction.

    The rope is held by the end the flow moves more (``pulled_end``); ``log.particles_held`` is 0
    when the gripper closed on none. progress: an optional callable ``(done_steps, total_steps)``.
    """
    from physflow.plan.deformable.correspondence import flow_arrays
    from physflow.plan.deformable.executor import DeformableExecutor
    from physflow.run.plants import ManiSkillRopePlant, held_end_first

    u = env.unwrapped
    d = cfg.deformable
    perceived = None
    if getattr(u, "rope_plant", "chain") == "volumetric" and not perception.truths.use("rope_particles"):
        from physflow.run.rope_sensing import rope_sensing

        perceived = rope_sensing(perception)
    else:
        perception.truths.require("rope_particles", "the rope MPC with the chain plant")
    table = perception.table_top()
    plant = ManiSkillRopePlant(env, env_steps=d.env_steps_per_mpc_step, on_step=on_step, perceived=perceived,
                               table_height=table)
    friction = perception.twin["adopted_values"]["ground_friction"] if perception.twin else None
    obs = plant.observe()
    builder, params = planning_model(obs.positions, d, float(obs.positions[:, 2].min()), friction=friction)
    points, visible, _ = flow_arrays(flow)
    mpc = mpc_config(cfg, table, points[visible], u.rope_config.grasp_radius)
    executor = DeformableExecutor(builder, flow, config=mpc, params=params)
    executor.start(obs)
    # hold the rope by the end the flow moves more: every held particle keeps its initial shape
    # in the gripper, so a grasp inside the rope leaves a bent tail
    end = pulled_end(executor.targets, obs.positions)
    log = executor.run(plant, steps=min(executor.total_steps, d.max_steps), grasp_particle=end, progress=progress)
    if log.particles_held == 0:
        return log, plant
    box = dict(low=np.asarray(mpc.workspace_low), high=np.asarray(mpc.workspace_high), align=d.align_held_end)
    if u.TAUT_PULL > 0:  # the task's (StraightenRope: the dragged rope's bow pulled out)
        plant.pull_taut(u.TAUT_PULL, **box)
    if d.release_at_end:
        plant.set_down()  # a held end dropped from the air lands off the line
        plant.release()
        if u.TAUT_PULL > 0 and d.taut_pull_ends == 2:
            # the free end keeps the curl it started with (no tension reaches it): hold it and pull
            far = held_end_first(plant.observe().positions, plant.grip_point())[-1]
            if plant.grasp_at(far) > 0:
                plant.pull_taut(FAR_END_PULL, **box)
            plant.set_down()
            plant.release()
    return log, plant


def mpc_config(cfg, table_height: float, flow_points: np.ndarray, grasp_radius: float, *, grip_floor: float = GRIP_FLOOR,
               lift_margin: float = LIFT_MARGIN, min_top: float = 0.03, max_step_z: float | None = MAX_STEP_Z):
    """The ``DeformableMPCConfig`` of a rope run: the config's ``deformable`` keys, the TCP box
    over the table (within both arms' reach, ``grip_floor`` m above it), no higher than
    ``lift_margin`` over the flow's highest point (``flow_points`` (M,3) its seen points [m];
    at least ``min_top`` m over the table): above the rope the cost hardly sees the height, so a
    sampled height would random-walk up and the lifted rope sag off the line. ``max_step_z``
    [m]: the vertical step bound (None: ``max_step``). PlushToBin's passes its own values."""
    from physflow.plan.deformable.settings import DeformableMPCConfig
    from physflow.plan.deformable.gripper import GripperSpec

    d = cfg.deformable
    table = float(table_height)
    top = max(float(flow_points[:, 2].max()) if len(flow_points) else table, table + min_top) + lift_margin
    tuned = {k: getattr(d, k) for k in ("planner", "cost", "num_samples", "iterations", "horizon", "max_step",
                                        "noise_scale", "temperature", "extra_steps")}
    return DeformableMPCConfig(
        **tuned, frames_per_step=d.env_steps_per_mpc_step,
        max_step_z=None if max_step_z is None else min(max_step_z, d.max_step),
        workspace_low=(-0.45, -0.45, table + grip_floor), workspace_high=(0.35, 0.45, top),
        gripper=GripperSpec(half_size=0.01, grasp_radius=grasp_radius), release_at_end=False, seed=cfg.seed)
