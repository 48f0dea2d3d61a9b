"""Synthetic identification problems: a rope with hidden parameters, moved along known paths.

The rope is a chain of particles (structural and next-but-one springs) lying on the ground; one
controller point above its first particle grips it. Each path drags the end along the ground
(friction), lifts it with a sudden start and stop (stretch: stiffness and dashpot) and holds it
while the rope swings (drag). The training path and the held-out path differ in direction,
speed and height, so the held-out error measures the fitted model, not a memorised motion.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.sim.builder import SpringMassBuilder
from physflow.sim.identify.loss import MotionObservation
from physflow.sim.params import SimParams

__all__ = ["RopeProblem", "rope_problem", "waypoint_path", "TRAIN_WAYPOINTS", "HELDOUT_WAYPOINTS",
           "observe", "far_half_springs", "recovery_config", "recovery_space", "initial_guess", "recovery_report"]

# (time [s], controller displacement from its start [m]) — piecewise linear between them
TRAIN_WAYPOINTS = [(0.0, (0.0, 0.0, 0.0)), (0.06, (0.0, 0.0, 0.0)), (0.42, (0.02, 0.16, 0.0)),
                   (0.62, (0.06, 0.18, 0.20)), (0.66, (0.06, 0.18, 0.20)), (0.76, (0.04, 0.17, 0.14))]
HELDOUT_WAYPOINTS = [(0.0, (0.0, 0.0, 0.0)), (0.05, (0.0, 0.0, 0.0)), (0.35, (0.10, -0.10, 0.0)),
                     (0.50, (0.12, -0.10, 0.16)), (0.75, (0.12, 0.0, 0.18)), (0.80, (0.12, 0.0, 0.18))]


def waypoint_path(waypoints, start, frame_count: int, frame_dt: float) -> np.ndarray:
    """Controller positions (T, 1, 3) [m]: ``start`` plus the piecewise-linear displacement; held after the last."""
    times = np.array([w[0] for w in waypoints])
    disp = np.array([w[1] for w in waypoints], dtype=np.float64)
    t = np.arange(frame_count) * frame_dt
    out = np.stack([np.interp(t, times, disp[:, a]) for a in range(3)], axis=1)
    return (np.asarray(start, dtype=np.float64) + out)[:, None, :]


@dataclass
class RopeProblem:
    """A hidden-parameter rope and its observed motions.

    Attributes:
        builder: the true rope (per-spring Y set), with its controller attached.
        params: the true ``SimParams`` (dashpot, drag, ground friction, ...).
        true_stiffness: (spring_count,) true Y [N].
        train, heldout: observations along ``TRAIN_WAYPOINTS`` and ``HELDOUT_WAYPOINTS``.
    """

    builder: SpringMassBuilder
    params: SimParams
    true_stiffness: np.ndarray
    train: MotionObservation
    heldout: MotionObservation

    def guess_builder(self, stiffness: float) -> SpringMassBuilder:
        """The same topology with every spring at ``stiffness`` Y [N] (an initial guess)."""
        return rope_builder(self.builder.particle_count, stiffness)

    def far_half(self) -> np.ndarray:
        """(spring_count,) bool: springs of the far half (the one ``halves_ratio`` scales)."""
        return far_half_springs(self.builder.particle_count)


def chain_springs(count: int) -> list[tuple[int, int]]:
    """Spring pairs of a chain: (k, k+1) and (k, k+2), in builder order."""
    pairs = []
    for k in range(count - 1):
        pairs.append((k, k + 1))
        if k + 2 < count:
            pairs.append((k, k + 2))
    return pairs


def far_half_springs(count: int) -> np.ndarray:
    """(spring_count,) bool: chain springs whose midpoint lies in the half away from the grip."""
    return np.array(chain_springs(count)).mean(axis=1) >= (count - 1) / 2.0


GRIP_HEIGHT = 0.015  # [m] controller point above particle 0 (controller springs of rest >= 1.5 cm stay stable)


def rope_builder(count: int, stiffness, *, length: float = 0.5, height: float = 0.002) -> SpringMassBuilder:
    """A chain of ``count`` particles along x on the ground, gripped above particle 0 by one controller.

    ``stiffness`` is one Y [N] or a per-spring array in the chain's spring order.
    """
    b = SpringMassBuilder()
    ids = b.add_particles(np.linspace((0.0, 0.0, height), (length, 0.0, height), count))
    pairs = chain_springs(count)
    y = np.broadcast_to(np.asarray(stiffness, dtype=np.float64), (len(pairs),))
    for (i, j), value in zip(pairs, y):
        b.add_spring(ids[i], ids[j], stiffness=float(value))
    c = b.add_controller((0.0, 0.0, height + GRIP_HEIGHT))
    b.attach_controller(c, ids[:3])
    return b


def observe(builder: SpringMassBuilder, params: SimParams, controller_path: np.ndarray,
            backend: str = "warp") -> MotionObservation:
    """Simulate ``builder`` along ``controller_path`` (T, C, 3) and observe every particle, always visible."""
    from physflow.sim.identify.fit import simulate_path

    model = builder.finalize("cpu", params=params)
    traj = simulate_path(model, controller_path, backend=backend)
    T, N = traj.shape[:2]
    return MotionObservation(points=traj, visible=np.ones((T, N), dtype=bool), controller_points=controller_path,
                             fps=1.0 / params.frame_dt)


def rope_problem(*, count: int = 40, stiffness=2e3, halves_ratio: float = 1.0, frames: int = 26,
                 params: SimParams | None = None) -> RopeProblem:
    """A rope whose springs have Y = ``stiffness`` [N], the second half ``halves_ratio`` times that.

    ``params`` holds the hidden globals (default: dashpot 100, drag 1.5, ground friction 0.5 at
    dt 2.5e-4 and 128 substeps per frame, 31.25 fps). The dashpot damps in proportion to the
    strain rate, so it shows only if it is large against Y/L: 100 against k ~ 1.6e5 N/m here.
    """
    params = params or SimParams(dt=2.5e-4, substeps=128, dashpot_damping=100.0, drag_damping=1.5,
                                 ground_friction=0.5, ground_elasticity=0.3, controller_Y=1e4, spring_Y_max=1e5)
    y = np.full(len(chain_springs(count)), float(stiffness))
    y[far_half_springs(count)] *= halves_ratio
    builder = rope_builder(count, y)
    start = builder.positions()[0] + (0.0, 0.0, GRIP_HEIGHT)
    fdt = params.frame_dt
    train = observe(builder, params, waypoint_path(TRAIN_WAYPOINTS, start, frames, fdt))
    heldout = observe(builder, params, waypoint_path(HELDOUT_WAYPOINTS, start, frames, fdt))
    return RopeProblem(builder=builder, params=params, true_stiffness=y, train=train, heldout=heldout)


RECOVERY_RANGES = (("spring_Y", 1e2, 3e4, True), ("dashpot_damping", 0.0, 500.0, False),
                   ("drag_damping", 0.05, 20.0, True), ("ground_friction", 0.0, 2.0, False))


def recovery_space():
    """The four hidden globals of ``rope_problem`` and their search ranges."""
    from physflow.sim.identify.params import ParamRange, ParamSpace

    return ParamSpace([ParamRange(n, lo, hi, log=lg) for n, lo, hi, lg in RECOVERY_RANGES])


def recovery_config(halves: bool, *, seed: int = 0, progress: bool = False):
    """The ``IdentifyConfig`` that recovers ``rope_problem``'s globals from a 3x guess.

    Uniform rope: one global Y. Halves rope: stage 1 also searches two stiffness regions (k-means
    on a straight rope: its two halves), since one global Y cannot represent the rope and CMA-ES
    then trades stiffness against the dashpot; the six coordinates need a larger budget. Stage 2
    then refines per spring with a small learning rate (the truncated one-frame gradient is
    biased, and a large step walks away from stage 1's fit).
    """
    from physflow.sim.identify.fit import IdentifyConfig

    if halves:
        return IdentifyConfig(cma_iterations=60, cma_population=16, cma_sigma=0.2, stiffness_regions=2,
                              adam_epochs=4, adam_lr=2e-3, seed=seed, progress=progress)
    return IdentifyConfig(cma_iterations=35, cma_population=12, cma_sigma=0.2, adam_epochs=1, adam_lr=2e-3,
                          seed=seed, progress=progress)


def true_globals(problem: RopeProblem) -> dict:
    """The hidden globals; ``spring_Y`` is the geometric mean of the true per-spring Y."""
    p = problem.params
    return {"spring_Y": float(np.exp(np.mean(np.log(problem.true_stiffness)))),
            "dashpot_damping": p.dashpot_damping, "drag_damping": p.drag_damping,
            "ground_friction": p.ground_friction}


def initial_guess(problem: RopeProblem, factor: float = 3.0) -> dict:
    """Globals off by ``factor``: stiffness and drag too high, dashpot and friction too low."""
    t = true_globals(problem)
    return {"spring_Y": t["spring_Y"] * factor, "dashpot_damping": t["dashpot_damping"] / factor,
            "drag_damping": t["drag_damping"] * factor, "ground_friction": t["ground_friction"] / factor}


def recovery_report(problem: RopeProblem, initial: dict, result) -> dict:
    """Rows {param, true, initial, fitted, rel_error}: per global (``params``) and per rope half for
    the median spring Y (``half_median_Y``: near, far); tracking errors [m] of the initial guess,
    the stage-1 model (first round, with its stiffness regions if any) and the final model, on the
    training and the held-out path."""
    from physflow.sim.identify.fit import simulate_path
    from physflow.sim.identify.loss import tracking_error

    truth = true_globals(problem)
    rows = [{"param": k, "true": truth[k], "initial": initial[k], "fitted": result.fitted[k],
             "rel_error": abs(result.fitted[k] - truth[k]) / abs(truth[k])} for k in truth]
    halves = []
    guess_model = problem.guess_builder(initial["spring_Y"]).finalize(
        "cpu", params=problem.params.replace(**{k: v for k, v in initial.items() if k != "spring_Y"}))
    stage1 = result.info["stage1_values"]
    stage1_model = problem.guess_builder(stage1["spring_Y"]).finalize(
        "cpu", params=problem.params.replace(**{k: v for k, v in stage1.items() if k != "spring_Y"}))
    if result.info.get("stage1_log_stiffness") is not None:
        stage1_model.set_spring_stiffness(np.exp(np.asarray(result.info["stage1_log_stiffness"])))
    far = problem.far_half()
    for name, mask in (("Y_near_half_median", ~far), ("Y_far_half_median", far)):
        true, fitted = float(np.median(problem.true_stiffness[mask])), float(np.median(result.stiffness[mask]))
        halves.append({"param": name, "true": true, "initial": initial["spring_Y"], "fitted": fitted,
                       "rel_error": abs(fitted - true) / true})
    fitted_model = result.finalize("cpu", controllers=True)
    idx = np.arange(problem.builder.particle_count)
    errors = {}
    for name, model in (("initial", guess_model), ("stage1", stage1_model), ("fitted", fitted_model)):
        for split in ("train", "heldout"):
            obs = getattr(problem, split)
            errors[f"{split}_{name}"] = tracking_error(simulate_path(model, obs.controller_points), obs, idx)
    return {"params": rows, "half_median_Y": halves, "tracking_error_m": errors}
