"""PhysTwin-style system identification of a spring-mass model from observed motion.

    result = identify(builder, observation, params=SimParams(...), space=ParamSpace([...]),
                      initial={"spring_Y": 3e4, ...}, config=IdentifyConfig())
    result.save("rope_twin.npz")              # parameters plus topology (physflow.sim.identify.io)
    model = result.finalize("cpu", world_count=64)
    executor = DeformableExecutor(result.finalize("cpu"), flow, params=result.params)

Stage 1 (``fit_globals``): CMA-ES over normalised global parameters (``ParamSpace``), each
candidate one forward simulation of the whole observed motion (any registered backend; the Warp
backend's fused CPU kernel by default); objective = mean tracking distance (+ Chamfer).
Optionally (``IdentifyConfig.stiffness_regions``) stage 1 also searches a coarse stiffness field,
one log-offset per k-means region of springs.
Stage 2 (``fit_springs`` in ``physflow.sim.identify.stage2``): Adam on per-spring log-stiffness (and
optionally the dashpot, drag and ground contact scalars) through ``wp.Tape``, backpropagating
through one frame of substeps at a time as PhysTwin does (``FrameTape``), or through the whole
motion (``window_frames=0``: the exact gradient); loss = tracking + Chamfer + acceleration
(``physflow.sim.identify.loss``).
Only the Warp backend has gradients: Taichi or Newton backends are refused for stage 2.
"""

from __future__ import annotations

import logging
import math
import time
from dataclasses import dataclass, field

import numpy as np

from physflow.sim.builder import SpringMassBuilder
from physflow.sim.errors import SimulationDivergedError
from physflow.sim.identify.loss import LossWeights, MotionObservation, ObservationError, trajectory_loss
from physflow.sim.identify.params import GLOBAL_STIFFNESS, TOPOLOGY_PARAMS, ParamSpace, StiffnessRegions
from physflow.sim.identify.stage2 import STAGE2_GLOBALS, _progress, check_gradient_backend, fit_springs
from physflow.sim.params import SimParams

__all__ = ["IdentifyConfig", "identify", "fit_globals", "simulate_path", "DIVERGED_LOSS"]

log = logging.getLogger("physflow.identify")
DIVERGED_LOSS = 10.0  # [m] stage-1 objective of a candidate whose simulation diverged


@dataclass(frozen=True, kw_only=True)
class IdentifyConfig:
    """Settings of both stages.

    Attributes:
        cma_iterations: stage-1 CMA-ES generations (PhysTwin: ~20).
        cma_population: candidates per generation (None: CMA-ES's default 4 + 3 ln D).
        cma_sigma: initial step in unit coordinates (PhysTwin: 1/6).
        seed: CMA-ES seed.
        adam_epochs: stage-2 passes over the observed frames (one Adam step per frame).
        adam_lr: Adam learning rate of log Y (PhysTwin: 1e-3 for long real sequences).
        stiffness_regions: stage 1 also searches this many region log-stiffness offsets
            (``StiffnessRegions``; 0: one global Y, as PhysTwin), from round 2 on when ``rounds``
            > 1 (round 1 then finds the globals in few dimensions). Needs ``spring_Y`` searched
            and a fixed topology.
        rounds: stage 1 + stage 2 repeated; from round 2 on, CMA-ES searches the globals with
            ``spring_Y`` scaling the per-spring pattern of the previous stage 2 (PhysTwin: 1).
        window_frames: frames per taped window; backpropagation is truncated to it (PhysTwin: 1;
            0: the whole observation, the exact gradient of the summed loss).
        step_every: "frame" (PhysTwin: an Adam step after every taped window) or "epoch" (one
            step per pass with the windows' truncated gradients summed).
        smoothing_length: [m] Gaussian width over spring midpoints by which the per-spring
            gradient is averaged before Adam (``spring_smoother``; 0: off).
        lr_decay: both learning rates are multiplied by this after every epoch (1: constant).
        global_lr: Adam learning rate of the stage-2 globals (log dashpot, log drag, e, mu).
        stage2_globals: the globals stage 2 also fits (of ``STAGE2_GLOBALS``, e.g. PhysTwin's
            contact scalars). Off by default: through stick-slip ground contact the one-frame
            gradient of friction and restitution disagrees with finite differences by tens of
            percent, and stage 1 already fits them well.
        keep_best: stage 2 returns the parameters (at its start or after an epoch) whose forward
            simulation tracks the observation best, not the last (PhysTwin keeps its best checkpoint).
        weights: loss weights.
        backend: forward backend of stage 1; stage 2 needs one of ``GRADIENT_BACKENDS``.
        progress: show a tqdm bar with the loss (logging at INFO happens either way).
    """

    cma_iterations: int = 20
    cma_population: int | None = None
    cma_sigma: float = 1.0 / 6.0
    seed: int = 0
    adam_epochs: int = 10
    adam_lr: float = 1e-3
    global_lr: float = 1e-2
    step_every: str = "frame"
    window_frames: int = 1
    rounds: int = 1
    stiffness_regions: int = 0
    stage2_globals: tuple = ()
    smoothing_length: float = 0.0
    lr_decay: float = 1.0
    keep_best: bool = True
    weights: LossWeights = field(default_factory=LossWeights)
    backend: str = "warp"
    progress: bool = False

    def __post_init__(self):
        if self.cma_iterations < 0 or self.adam_epochs < 0:
            raise ValueError(f"cma_iterations and adam_epochs must be >= 0, got {self.cma_iterations}, "
                             f"{self.adam_epochs}")
        if self.cma_population is not None and self.cma_population < 2:
            raise ValueError(f"cma_population must be >= 2, got {self.cma_population}")
        if not (0 < self.cma_sigma <= 1):
            raise ValueError(f"cma_sigma must lie in (0, 1], got {self.cma_sigma}")
        if not (self.adam_lr >= 0 and self.global_lr >= 0):
            raise ValueError(f"learning rates must be >= 0, got {self.adam_lr}, {self.global_lr}")
        if self.rounds < 1:
            raise ValueError(f"rounds must be >= 1, got {self.rounds}")
        if not (math.isfinite(self.smoothing_length) and self.smoothing_length >= 0):
            raise ValueError(f"smoothing_length must be finite and >= 0 [m], got {self.smoothing_length!r}")
        if not (0 < self.lr_decay <= 1):
            raise ValueError(f"lr_decay must lie in (0, 1], got {self.lr_decay!r}")
        if self.window_frames < 0:
            raise ValueError(f"window_frames must be >= 0 (0: whole observation), got {self.window_frames}")
        if self.stiffness_regions < 0 or self.stiffness_regions == 1:
            raise ValueError(f"stiffness_regions must be 0 (off) or >= 2, got {self.stiffness_regions}")
        if self.step_every not in ("frame", "epoch"):
            raise ValueError(f"step_every must be 'frame' or 'epoch', got {self.step_every!r}")
        unknown = [n for n in self.stage2_globals if n not in STAGE2_GLOBALS]
        if unknown:
            raise ValueError(f"stage2_globals {unknown} cannot be fitted by gradient; choose from {STAGE2_GLOBALS}")


# -- forward simulation of an observed motion -----------------------------------------------------
def simulate_path(model, controller_path: np.ndarray, *, backend: str = "warp", solver=None) -> np.ndarray:
    """Simulate ``model`` (world 0, from rest) along ``controller_path`` (T, C, 3) [m]; returns (T, N, 3) [m].

    Within a frame the controllers move at constant velocity; at each frame start they are put
    exactly on the path. Raises ``SimulationDivergedError`` if the simulation blows up.
    """
    from physflow.sim.solver import Solver

    path = np.asarray(controller_path, dtype=np.float64)
    if path.ndim != 3 or path.shape[1] != model.controller_count or path.shape[2] != 3:
        raise ObservationError(f"controller path must have shape (T, {model.controller_count}, 3), got {path.shape}")
    solver = solver or Solver(model, backend=backend)
    state, control = model.state(), model.control()
    fdt = model.params.frame_dt
    traj = np.empty((len(path), model.particle_count, 3))
    traj[0] = state.positions()[0]
    for t in range(len(path) - 1):
        if model.controller_count:
            state.set_controller_positions(path[t])
            control.set_controller_velocity((path[t + 1] - path[t]) / fdt)
        solver.simulate(state, control, frames=1)
        traj[t + 1] = state.positions()[0]
    return traj


# -- stage 1 --------------------------------------------------------------------------------------
def _candidate(builder_for, base: SimParams, space: ParamSpace, values: dict, device: str, log_y=None):
    """The model of one candidate: topology (rebuilt if searched), params and stiffness.

    Without ``log_y`` every spring gets the global ``spring_Y``; with a per-spring ``log_y`` (a
    later round) ``spring_Y`` scales that pattern (its geometric mean becomes ``spring_Y``).
    """
    topo = tuple(values.get(n) for n in TOPOLOGY_PARAMS) if space.has_topology else None
    builder = builder_for(topo)
    model = builder.finalize(device, params=ParamSpace.sim_params(base, values))
    if log_y is not None and len(log_y) == model.spring_count:
        scale = math.log(values[GLOBAL_STIFFNESS]) - float(np.mean(log_y)) if GLOBAL_STIFFNESS in values else 0.0
        model.set_spring_stiffness(np.exp(np.asarray(log_y) + scale))
    elif GLOBAL_STIFFNESS in values:
        model.set_spring_stiffness(values[GLOBAL_STIFFNESS])
    return model


def fit_globals(builder_for, observation: MotionObservation, *, params: SimParams, space: ParamSpace,
                initial: dict, config: IdentifyConfig = IdentifyConfig(), device: str = "cpu", log_y=None,
                regions: StiffnessRegions | None = None):
    """Stage 1: CMA-ES over ``space`` from ``initial`` values; returns (best values, history, pattern).

    ``log_y``: a per-spring stiffness pattern that ``spring_Y`` scales (see ``_candidate``).
    ``regions``: also search region log-offsets on top of that pattern (or of a uniform one);
    pattern is then the best (S,) log-stiffness pattern for ``_candidate``, else ``log_y``.

    ``builder_for(topology)`` returns the builder to simulate (``topology`` is None or the
    (object_radius, object_max_neighbours) candidate). history: per generation, the best
    objective so far [m].
    """
    import cma

    D = len(space)
    x0 = space.to_unit(initial)
    if regions is not None:
        x0 = np.concatenate([x0, np.full(regions.count, 0.5)])

    def pattern(u):
        if regions is None:
            return log_y
        base = np.zeros(len(regions.label)) if log_y is None else np.asarray(log_y, dtype=np.float64)
        return base + regions.offsets(u[D:])

    def objective(u) -> float:
        values = space.to_values(u[:D])
        model = _candidate(builder_for, params, space, values, device, pattern(u))
        idx = observation.check_model(model.rest_positions, model.controller_count, model.params.frame_dt)
        try:
            traj = simulate_path(model, observation.controller_points, backend=config.backend)
        except SimulationDivergedError:
            return DIVERGED_LOSS
        loss = trajectory_loss(traj, observation, idx, config.weights)
        return loss if math.isfinite(loss) else DIVERGED_LOSS

    best_u, best_f = x0.copy(), objective(x0)
    history = [best_f]
    log.info("stage 1: initial objective %.6g m", best_f)
    if config.cma_iterations == 0:
        return space.to_values(best_u[:D]), history, pattern(best_u)
    opts = {"bounds": [0.0, 1.0], "seed": int(config.seed) + 1, "verbose": -9, "maxiter": config.cma_iterations}
    if config.cma_population:
        opts["popsize"] = int(config.cma_population)
    es = cma.CMAEvolutionStrategy(x0, config.cma_sigma, opts)
    bar = _progress(config.cma_iterations, "identify stage 1 (CMA-ES)", config.progress)
    for it in range(config.cma_iterations):
        xs = es.ask()
        fs = [objective(x) for x in xs]
        es.tell(xs, fs)
        k = int(np.argmin(fs))
        if fs[k] < best_f:
            best_u, best_f = np.asarray(xs[k]).copy(), fs[k]
        history.append(best_f)
        log.info("stage 1 iteration %d: best %.6g m (generation min %.6g)", it + 1, best_f, fs[k])
        if bar is not None:
            bar.set_postfix(loss=f"{best_f:.3e}")
            bar.update(1)
    if bar is not None:
        bar.close()
    return space.to_values(best_u[:D]), history, pattern(best_u)


# -- both stages ----------------------------------------------------------------------------------
def identify(builder: SpringMassBuilder, observation: MotionObservation, *, params: SimParams, space: ParamSpace,
             initial: dict, config: IdentifyConfig = IdentifyConfig(), rebuild=None, device: str = "cpu"):
    """Fit ``builder``'s object to ``observation``: stage 1 (CMA-ES on ``space``), then stage 2 (Adam).

    Args:
        builder: topology from the first observed frame, with the controllers attached.
        observation: the observed motion (frame 0 = the builder's rest pose, at rest).
        params: known settings (dt, substeps, gravity, ...) and the values of unsearched globals.
        space: the searched globals; ``initial``: their starting values by name.
        rebuild: ``rebuild(object_radius, object_max_neighbours) -> SpringMassBuilder``, needed
            when ``space`` searches the topology.
    Returns an ``IdentifiedModel``; ``info`` holds the loss histories, seconds per stage and the
    first stage-1 result (``stage1_values``; ``stage1_log_stiffness``: its (S,) per-spring log Y).
    """
    from physflow.sim.identify.io import IdentifiedModel

    if config.adam_epochs:
        check_gradient_backend("warp")
    if space.has_topology and rebuild is None:
        raise ValueError(f"space searches {[n for n in space.names if n in TOPOLOGY_PARAMS]}: pass rebuild="
                         "callable(object_radius, object_max_neighbours) -> SpringMassBuilder")
    regions = None
    if config.stiffness_regions:
        if GLOBAL_STIFFNESS not in space.names or space.has_topology:
            raise ValueError(f"stiffness_regions={config.stiffness_regions} needs {GLOBAL_STIFFNESS!r} in the searched "
                             f"space and a fixed topology (no {TOPOLOGY_PARAMS}); space: {space.names}")
        topo = builder.finalize(device, params=params)
        regions = StiffnessRegions(topo.rest_positions, topo.spring_indices.numpy(), config.stiffness_regions,
                                   seed=config.seed)
    if GLOBAL_STIFFNESS in space.names:
        r = space.ranges[space.names.index(GLOBAL_STIFFNESS)]
        if r.high > params.spring_Y_max or r.low <= params.spring_Y_min:
            raise ValueError(f"spring_Y search range [{r.low}, {r.high}] must lie inside (spring_Y_min, spring_Y_max]"
                             f" = ({params.spring_Y_min}, {params.spring_Y_max}] of params")
    observation.check_model(builder.positions(), builder.controller_count, params.frame_dt)
    cache: dict = {}

    def builder_for(topology):
        if topology is None:
            return builder
        key = (round(float(topology[0]), 4), int(topology[1]))
        if key not in cache:
            cache[key] = rebuild(*key)
        return cache[key]

    seconds1 = seconds2 = 0.0
    hist1, hist2, log_y, start, stage1_values, stage1_log_y = [], [], None, dict(initial), None, None
    for round_index in range(config.rounds):
        t0 = time.perf_counter()
        values, h1, pattern = fit_globals(builder_for, observation, params=params, space=space, initial=start,
                                          config=config, device=device, log_y=log_y,
                                          regions=regions if round_index or config.rounds == 1 else None)
        stage1_values = stage1_values or dict(values)
        t1 = time.perf_counter()
        model = _candidate(builder_for, params, space, values, device, pattern)
        log_y, h2 = model.spring_log_stiffness.numpy().astype(np.float64), []
        stage1_log_y = stage1_log_y if stage1_log_y is not None else log_y.tolist()
        if config.adam_epochs:
            log_y, learned, h2 = fit_springs(model, observation, config=config)
            learned = {k: v for k, v in learned.items() if k in config.stage2_globals}
            model.params = model.params.replace(**learned)
            values = {**values, **learned}
        seconds1, seconds2 = seconds1 + t1 - t0, seconds2 + time.perf_counter() - t1
        hist1, hist2 = hist1 + h1, hist2 + h2
        start = dict(values)
        if GLOBAL_STIFFNESS in start:
            r = space.ranges[space.names.index(GLOBAL_STIFFNESS)]
            start[GLOBAL_STIFFNESS] = float(np.clip(np.exp(np.mean(log_y)), r.low, r.high))
        log.info("round %d of %d done: %s", round_index + 1, config.rounds, start)
    fitted = dict(values)
    if GLOBAL_STIFFNESS in fitted:
        fitted[GLOBAL_STIFFNESS] = float(np.exp(np.mean(log_y)))  # geometric mean after stage 2
    info = {"stage1_seconds": seconds1, "stage2_seconds": seconds2, "stage1_history": hist1,
            "stage2_history": hist2, "stage1_values": stage1_values,
            "stage1_log_stiffness": stage1_log_y, "rounds": config.rounds}
    return IdentifiedModel.from_model(model, log_stiffness=log_y, fitted=fitted, info=info)
