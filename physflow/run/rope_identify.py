"""The rope's twin identified on the run path, from the probes' sensed clouds (PhysTwin's stage 1).

``identify_twin`` fits the perceived twin's globals to a ``ProbeRecord``: the twin, laid where
the probe began (the rope at rest in its rest shape), its 8 controller points attached at the
grasp as the gripper's, is simulated along the pinch point's recorded poses; CMA-ES
(``physflow.sim.identify.fit_globals``) minimises the Chamfer distance from the sensors' clouds
to the twin's particles over the frames (cloud to particle only: the clouds are partial views).
The sensors give clouds, not tracks, so the tracking term is empty. The twin's particle mass
stays PhysTwin's unit mass: what is identified is the stiffness per unit mass (``per_unit_mass``
puts a plant's draws in the same terms) and the ground friction. The dashpot and the drag stay
PhysTwin's defaults: at a probe's speeds they hardly move the rope (on a twin-structured plant,
3x either changes the probe's motion by 0.1-0.35 mm mean, against 1.6 mm for 1.5x the friction and
2-3 mm for 2x the stiffness), so no probe this short determines them and searching them only
adds noise to the two that matter.

``predict`` runs a twin open loop along another record's poses from its first estimate (the
held-out check: a model that only memorised the training probe predicts it badly).
Units: m, s, N (for unit mass).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

__all__ = ["SEARCH", "IDENTIFIED", "TwinFit", "identify_twin", "predict", "per_unit_mass", "centreline_distances",
           "prediction_error", "identify_on_probes"]

# what stage 1 searches: (name, low, high, log) inside PhysTwin's CMA-ES bounds, wide enough for
# RANGES' draws per unit mass (tasks.volumetric_rope: Y/m 1.5e3-7.1e4, friction 0.2-1.2)
SEARCH = (("spring_Y", 1e3, 1e5, True), ("ground_friction", 0.05, 1.5, False))
IDENTIFIED = tuple(name for name, *_ in SEARCH)


@dataclass
class TwinFit:
    """values: the identified globals (``IDENTIFIED`` names); history: best Chamfer [m] per
    generation (the first: the starting values'); seconds: wall time of the fit."""

    values: dict
    history: list = field(default_factory=list)
    seconds: float = 0.0

    def record(self) -> dict:
        return {"values": dict(self.values), "chamfer_start_mm": 1e3 * self.history[0],
                "chamfer_end_mm": 1e3 * self.history[-1], "generations": len(self.history) - 1,
                "seconds": self.seconds}


def per_unit_mass(values: dict) -> dict:
    """A plant's draws (``volumetric_rope.RANGES`` names) as the unit-mass twin identifies them."""
    m = float(values.get("particle_mass", 1.0))
    return {"spring_Y": values["spring_Y"] / m, "ground_friction": values["ground_friction"]}


def _space():
    from physflow.sim.identify import ParamRange, ParamSpace

    return ParamSpace([ParamRange(name, lo, hi, log=log) for name, lo, hi, log in SEARCH])


def _builder(twin, start: np.ndarray, grip: np.ndarray, grasp_radius: float):
    """The twin at rest at ``start`` (N,3) [m] with the gripper's 8 controller points at ``grip`` (4,4),
    attached to the particles within ``grasp_radius`` (as ``RopeCoupling.grasp``)."""
    b = twin.builder(positions=start, rest=start)  # at rest where the probe began (the rope yields)
    for point in _controller_path(grip[None])[0]:
        c = b.add_controller(point)
        if (np.linalg.norm(start - point, axis=1) <= grasp_radius).any():  # a point the grasp reached
            b.attach_controller(c, radius=grasp_radius, max_neighbours=16)
    return b


def _params(twin, fps: float, dt: float, grasp_radius: float):
    substeps = max(1, int(round(1.0 / (fps * dt))))
    return twin.params.replace(dt=1.0 / (fps * substeps), substeps=substeps, controller_radius=grasp_radius,
                               controller_max_neighbours=16, max_speed=20.0)


def _controller_path(grips: np.ndarray) -> np.ndarray:
    from physflow.tasks.gripper_coupling import cube_offsets

    off = cube_offsets()
    return np.einsum("kj,tij->tki", off, grips[:, :3, :3]) + grips[:, None, :3, 3]


def identify_twin(twin, record, *, grasp_radius: float, dt: float = 5e-5, generations: int = 10,
                  population: int = 6, sigma: float = 0.25, seed: int = 0, start: dict | None = None) -> TwinFit:
    """Stage 1 on ``record`` (a ``ProbeRecord``) for ``twin`` (a ``HiddenRope`` of the twin's
    geometry); ``start``: the starting values (default: the twin's). CMA-ES: ``generations`` of
    ``population`` rollouts from a step ``sigma`` in unit coordinates (a quarter of each range: at
    PhysTwin's 1/6, six generations of six stopped 31 % short of a stiffness 3.75x off the start)."""
    from physflow.sim.identify import IdentifyConfig, LossWeights, MotionObservation, fit_globals

    frames = record.frame_count
    obs = MotionObservation(points=np.zeros((frames, 1, 3)), visible=np.zeros((frames, 1), bool),
                            controller_points=_controller_path(record.grips), fps=record.fps,
                            tracked_particles=np.zeros(1, np.int64), clouds=record.fused_clouds())
    builder = _builder(twin, record.estimates[0], record.grips[0], grasp_radius)
    params = _params(twin, record.fps, dt, grasp_radius)
    space = _space()
    initial = {name: float(np.clip((start or twin.values)[name], lo, hi)) for name, lo, hi, _ in SEARCH}
    config = IdentifyConfig(cma_iterations=int(generations), cma_population=int(population), cma_sigma=float(sigma),
                            seed=int(seed),
                            adam_epochs=0, weights=LossWeights(chamfer=1.0))
    t0 = time.perf_counter()
    values, history, _ = fit_globals(lambda topology: builder, obs, params=params, space=space, initial=initial,
                                     config=config)
    return TwinFit({k: float(values[k]) for k in IDENTIFIED}, [float(h) for h in history], time.perf_counter() - t0)


def predict(twin, record, values: dict, *, grasp_radius: float, dt: float = 5e-5) -> np.ndarray:
    """(T, N, 3) [m]: ``twin`` with globals ``values`` simulated open loop along ``record``'s
    pinch-point poses from its first estimate."""
    from physflow.sim.identify import ParamSpace, simulate_path

    builder = _builder(twin, record.estimates[0], record.grips[0], grasp_radius)
    model = builder.finalize("cpu", params=ParamSpace.sim_params(_params(twin, record.fps, dt, grasp_radius), values))
    model.set_spring_stiffness(float(values["spring_Y"]))
    return simulate_path(model, _controller_path(record.grips))


def centreline_distances(particles: np.ndarray, weights: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(T, C) [m]: each frame's twin particles (T, N, 3) reduced to evenly spaced centreline
    points by ``weights`` (C, N; ``rope_sensing.even_weights``), against the plant's true
    centreline (T, C, 3), run reversed where frame 0 says the two run opposite ways."""
    from physflow.run.rope_sensing import even_weights

    a = np.stack([even_weights(weights, x) @ x for x in particles])
    b = np.asarray(truth, dtype=np.float64)
    if np.linalg.norm(a[0] - b[0, ::-1], axis=1).mean() < np.linalg.norm(a[0] - b[0], axis=1).mean():
        b = b[:, ::-1]
    return np.linalg.norm(a - b, axis=2)


def prediction_error(predicted: np.ndarray, weights: np.ndarray, truth: np.ndarray, fps: float,
                     horizons=(1.0, 3.0)) -> dict:
    """{"1s": (mean, max), ...} [mm]: ``centreline_distances`` of a twin's prediction (T, N, 3)
    over the frames within each horizon [s] (frame 0 excluded)."""
    d = centreline_distances(predicted, weights, truth)
    out = {}
    for h in horizons:
        last = min(len(d) - 1, int(round(h * fps)))
        if last >= 1:
            out[f"{h:g}s"] = (float(1e3 * d[1:last + 1].mean()), float(1e3 * d[1:last + 1].max()))
    return out


def _probe_twice(plant, perceived, waypoints, end, witness):
    """``run_probe``, once more after a fresh look if its grasp missed; the rope looked at again after."""
    from physflow.run.rope_probe import ProbeMissed, run_probe

    try:
        record = run_probe(plant, perceived, waypoints, end=end, witness=witness)
    except ProbeMissed:
        plant.release()
        perceived.look_again(fresh=True)
        record = run_probe(plant, perceived, waypoints, end=end, witness=witness)
    perceived.look_again()
    return record


def identify_on_probes(plant, perceived, *, seed: int = 0, witness=None) -> dict:
    """Before the task: probe the rope (``TRAIN_PROBE``), look again, probe it differently
    (``HELDOUT_PROBE``, the same end), look again; identify the twin on the first probe and
    ``perceived.adopt`` it unless it predicts the held-out probe's clouds worse than the default
    twin does (then the default stays: ``adopted``). A probe whose grasp misses is tried once
    more after a fresh look; a second miss (or a twin that diverges) leaves the default twin,
    the record saying why (``failed``). Returns ``results.json``'s ``twin`` record: the fit, the default
    values, and both twins' open-loop prediction of the held-out probe — its Chamfer distance to
    the sensors' clouds [mm] and, with an evaluation's ``witness`` (the plant's true centreline
    (C, 3) each frame), its error against the truth (``prediction_error``).
    """
    from physflow.run.rope_probe import HELDOUT_PROBE, TRAIN_PROBE, ProbeMissed
    from physflow.sim.errors import SimulationDivergedError
    from physflow.sim.identify.loss import chamfer_to_clouds

    t0 = time.perf_counter()
    default = {k: float(perceived.twin.values[k]) for k in IDENTIFIED}
    try:
        train = _probe_twice(plant, perceived, TRAIN_PROBE, None, witness)
        held = _probe_twice(plant, perceived, HELDOUT_PROBE, train.end, witness)
    except (ProbeMissed, SimulationDivergedError) as err:  # no probe, no fit: the default twin stays
        plant.release()
        perceived.look_again(fresh=True)
        return {"failed": str(err), "default": default, "adopted": "default", "adopted_values": dict(default),
                "probe_seconds": time.perf_counter() - t0}
    radius = plant.u.rope_config.grasp_radius
    record = {"probe_seconds": time.perf_counter() - t0, "probe_end": train.end, "default": default}
    fit = identify_twin(perceived.twin, train, grasp_radius=radius, seed=seed)
    record["identified"] = fit.record()
    weights = perceived.twin.centreline_weights(perceived.count)
    for name, values in (("default", record["default"]), ("identified", fit.values)):
        predicted = predict(perceived.twin, held, values, grasp_radius=radius)
        record[f"heldout_chamfer_mm_{name}"] = 1e3 * chamfer_to_clouds(predicted, held.fused_clouds())
        if held.truth is not None:
            record[f"heldout_error_mm_{name}"] = prediction_error(predicted, weights, held.truth, held.fps)
    # the held-out probe's clouds validate the fit: a fit that predicts them worse than the
    # default twin (a probe that misled it) is not adopted
    better = record["heldout_chamfer_mm_identified"] <= record["heldout_chamfer_mm_default"]
    record["adopted"] = "identified" if better else "default"
    record["adopted_values"] = dict(fit.values if better else record["default"])
    perceived.adopt(record["adopted_values"])
    return record
