"""The rope as the planner perceives it: three depth sensors, a twin, a state estimator.

With the volumetric plant and ``oracle.rope_particles`` off, nothing on the planner's side reads
the plant's particles. Three depth sensors around the rope's region see it
(``physflow.tasks.rope_sensors``, rendered by the env's ``rope_clouds`` as a camera renders its
image: z-buffered sphere clouds, depth noise, flying pixels, the gripper as an occluder). The
planner's twin is a volumetric rope of the task's nominal geometry (length and thickness, as a
task states its object's size) with PhysTwin's default parameters (``TWIN_VALUES``, not the
plant's draws) on a regular lattice, its springs yielding in bending (``ROPE_YIELD``,
``physflow.tasks.volumetric_rope.yielded_rest_lengths``): a rope stays in the shape it is laid
in, where PhysTwin's elastic springs remember the first look's shape and unroll every fold.

1. First look (rope at rest, gripper away): the fused cloud's centreline (``cloud_centreline``),
   the twin laid on it and registered once to the clouds; the twin is then built at rest on the
   registered centreline (the rope lies at rest in its own shape).
2. ``update`` (``physflow.run.object_sensing.SensedTwin``): the twin simulated through the
   gripper's motion since the last estimate, corrected toward the clouds and relaxed.
3. The MPC's particles: the twin's centreline at the planning chain's count (``centreline``:
   slice means of the estimated twin particles, ``volumetric_rope.centreline_weights``); its
   velocities the same weights applied to the twin's.
Units: m, s.
"""

from __future__ import annotations

import numpy as np

from physflow.run.object_sensing import GRIPPER_RADIUS, TWIN_VALUES, SensedTwin

__all__ = ["TWIN_VALUES", "ROPE_YIELD", "ROPE_TWIN_VALUES", "GRIPPER_RADIUS", "cloud_centreline", "even_weights",
           "PerceivedRope", "rope_sensing"]

CELL = 0.01  # m: the table-plane cells of the first look's centreline
# m: the twin's lattice pitch. Coarser than the plant's 4 mm: 205 particles and 1.7k springs
# simulate 4.5x faster than 456 and 7k, which the probes' identification (tens of candidate
# rollouts) needs on a CPU.
TWIN_SPACING = 0.005
PLACEMENT_MARGIN = 5e-4  # m above the table the twin's lattice is laid (as the plant's)
# The twin's bending yield: past a strain of 2e-4 a spring's rest length creeps to its length
# within 0.01 s, so the twin keeps the shape the gripper and the clouds leave it in (stretch
# stays elastic). Chosen on RopeToShape's tuning seeds 0-3 by replaying their recorded clouds
# through the estimator (benchmarks/rope_estimate_replay.py): off the true rope 0.23-0.49 cm on
# average over the laying, against 2.7-3.7 cm for the elastic twin, whose folds unroll between
# looks; a yield of 5e-4 in 0.02 s: 0.20-0.59 cm.
ROPE_YIELD = dict(yield_strain=2e-4, plastic_time=0.01)
ROPE_TWIN_VALUES = {**TWIN_VALUES, **ROPE_YIELD}


def _exact_length(points: np.ndarray, length: float) -> np.ndarray:
    """The polyline ``points`` (M,3) with every segment rescaled to length / (M − 1), from its middle."""
    seg = np.diff(points, axis=0)
    seg = seg / np.maximum(np.linalg.norm(seg, axis=1, keepdims=True), 1e-12) * (length / (len(points) - 1))
    out = np.vstack([np.zeros(3), np.cumsum(seg, axis=0)])
    return out + (points.mean(0) - out.mean(0))


def cloud_centreline(cloud: np.ndarray, length: float, height: float, radius: float, count: int = 100) -> np.ndarray:
    """(count,3) centreline [m] of a rope lying on a table, from its fused cloud (M,3) [m].

    The cloud is binned in ``CELL`` squares of the table plane; the cells' centroids, joined
    within 1.6 cells, give a minimum spanning tree whose longest path runs end to end (the bands
    of cells across the rope are its side branches). The path is smoothed (5 cells); each end
    of the axis lies ``radius`` [m] inside the cloud's tip there (the 98th percentile of the
    points within 2 cm, along the path's end direction: flying pixels aside); the path is
    extended or cut to ``length`` about the middle between them, resampled to ``count`` points
    and laid at ``height``.
    """
    from scipy.sparse.csgraph import minimum_spanning_tree, shortest_path
    from scipy.spatial import cKDTree

    xy = np.asarray(cloud, dtype=np.float64)[:, :2]
    _, cell = np.unique(np.floor(xy / CELL).astype(np.int64), axis=0, return_inverse=True)
    cell = cell.ravel()
    sizes = np.bincount(cell)
    centres = np.stack([np.bincount(cell, xy[:, a]) for a in range(2)], 1) / sizes[:, None]
    tree = cKDTree(centres)
    tree = minimum_spanning_tree(tree.sparse_distance_matrix(tree, 1.6 * CELL, output_type="coo_matrix").tocsr())

    def farthest(start: int):
        dist, before = shortest_path(tree, directed=False, indices=start, return_predecessors=True)
        return int(np.argmax(np.where(np.isfinite(dist), dist, -1.0))), before

    a, _ = farthest(int(np.argmax(sizes)))
    b, before = farthest(a)
    path = [b]
    while path[-1] != a:
        path.append(int(before[path[-1]]))
    pts = centres[path]
    if len(pts) >= 5:  # a moving average of five; the end cells kept
        smooth = np.stack([np.convolve(pts[:, k], np.ones(5) / 5, mode="valid") for k in range(2)], 1)
        pts = np.vstack([pts[:1], smooth, pts[-1:]])
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))]
    outward = []
    for inner, outer in ((1, 0), (-2, -1)):
        direction = (pts[outer] - pts[inner]) / max(np.linalg.norm(pts[outer] - pts[inner]), 1e-12)
        near = np.linalg.norm(xy - pts[outer], axis=1) < 0.02
        beyond = np.percentile((xy[near] - pts[outer]) @ direction, 98) if near.any() else radius
        outward.append((direction, beyond - radius))  # how far the axis end lies past the path's end
    middle = (cum[-1] + outward[1][1] - outward[0][1]) / 2
    s = np.linspace(middle - length / 2, middle + length / 2, int(count))
    out = np.stack([np.interp(s, cum, pts[:, k]) for k in range(2)], 1)
    for end, (outer, (direction, _)) in ((s < 0, (0, outward[0])), (s > cum[-1], (-1, outward[1]))):
        past = np.where(s < 0, -s, s - cum[-1])  # continue the path straight beyond its ends
        out[end] = pts[outer] + past[end, None] * direction
    return _exact_length(np.c_[out, np.full(int(count), float(height))], float(length))


def even_weights(weights: np.ndarray, positions: np.ndarray) -> np.ndarray:
    """(C, N) ``weights`` (C, N) remade so that ``result @ positions`` is the same centreline
    resampled at even arc lengths, ends kept: a volumetric twin's slice means come unevenly
    spaced (1.4-8 mm at a 5 mm lattice pitch for 4 mm points), and a chain through them has
    springs too short for its time step."""
    raw = weights @ positions
    cum = np.r_[0.0, np.cumsum(np.linalg.norm(np.diff(raw, axis=0), axis=1))]
    s = np.linspace(0.0, cum[-1], len(raw))
    i = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(raw) - 2)
    t = np.clip((s - cum[i]) / np.maximum(cum[i + 1] - cum[i], 1e-12), 0.0, 1.0)
    even = np.zeros((len(raw), len(raw)))
    even[np.arange(len(raw)), i] = 1.0 - t
    even[np.arange(len(raw)), i + 1] += t
    return even @ weights


class PerceivedRope(SensedTwin):
    """The rope's state from the env's depth sensors through the twin (see the module docstring).

    Args:
        env: the rope task env (unwrapped), reset, its gripper open and away from the rope.
        table_height: the table top [m] (the estimator's floor is a particle radius above it).
        seed: seeds the sensors' noise.
        estimator: ``EstimatorSettings`` keywords beyond the particle radius and the floor.
    """

    def __init__(self, env, *, table_height: float, seed: int = 0, **estimator) -> None:
        from physflow.plan.deformable.state_estimate import CloudStateEstimator, EstimatorSettings
        from physflow.tasks.rope_coupling import RopeCoupling
        from physflow.tasks.rope_sensors import sensors_around
        from physflow.tasks.volumetric_rope import RopeGeometry, build_hidden_rope

        self.env = env
        cfg = env.rope_config  # the task's public rope settings: count, grasp radius, length
        self.geometry = RopeGeometry(length=cfg.length, spacing=TWIN_SPACING, jitter=0.0)
        self.count, self.table = int(cfg.count), float(table_height)
        floor = self.table + self.geometry.particle_radius
        self.sensors = sensors_around((0.0, 0.0, self.table))
        self.eyes = [s.position for s in self.sensors]
        self.rng = np.random.default_rng([int(seed), 31])
        settings = EstimatorSettings(particle_radius=self.geometry.particle_radius, floor=floor, **estimator)
        grip = env.grip_matrix()
        clouds = self._clouds(grip)
        height = self.table + self.geometry.radius + PLACEMENT_MARGIN

        self.settings, self.height = settings, height
        self.twin = build_hidden_rope(ROPE_TWIN_VALUES, centreline=self._look(clouds), geometry=self.geometry,
                                      ground_height=floor)
        self.weights = self.twin.centreline_weights(self.count)
        self.sim = RopeCoupling(cfg, hidden=self.twin)
        self.sim.reset(self.twin.points, grip)
        self.estimator = CloudStateEstimator(self.twin.points, self.twin.springs, frame_dt=1.0, settings=settings)
        x, _, self.residual = self.estimator.register(self.twin.points, clouds, self.eyes)
        self.positions, self.velocities = x, np.zeros_like(x)
        self.last_clouds = clouds  # what the sensors saw at the last estimate
        self._step = self._clock()
        self.identified: dict | None = None

    def _look(self, clouds) -> np.ndarray:
        """(count,3) the centreline [m] of the rope at rest on the table in ``clouds``: the fused
        cloud's centreline, a twin laid on it and registered once to the clouds."""
        from physflow.plan.deformable.state_estimate import CloudStateEstimator
        from physflow.tasks.volumetric_rope import build_hidden_rope

        line = cloud_centreline(np.concatenate(clouds), self.geometry.length, self.height, self.geometry.radius,
                                self.count)
        first = build_hidden_rope(TWIN_VALUES, centreline=line, geometry=self.geometry, ground_height=self.settings.floor)
        look = CloudStateEstimator(first.points, first.springs, frame_dt=1.0, settings=self.settings)
        seen = first.centreline_weights(self.count) @ look.register(first.points, clouds, self.eyes)[0]
        seen[:, 2] = self.height
        return _exact_length(seen, self.geometry.length)

    def look_again(self, *, fresh: bool = False) -> None:
        """Re-estimate the rope at rest, gripper open and away (after a probe): the twin rebuilt
        at rest on a first look's centreline (the rope keeps the shape a probe left: it yields),
        its values and ends kept, registered to the clouds. fresh: the twin's last state is not
        to be stepped on (it diverged, or still holds what the robot let go): only the clouds count."""
        from physflow.plan.deformable.state_estimate import CloudStateEstimator
        from physflow.tasks.rope_coupling import RopeCoupling
        from physflow.tasks.volumetric_rope import build_hidden_rope

        if not fresh:
            if self.sim.grasped:
                raise RuntimeError("PerceivedRope.look_again: the twin still holds the rope; release it first")
            self.update(False)
        self._step = self._clock()
        clouds = self._clouds(self.env.grip_matrix())
        line, before = self._look(clouds), self.centreline()
        if np.linalg.norm(line[::-1] - before, axis=1).mean() < np.linalg.norm(line - before, axis=1).mean():
            line = line[::-1]  # keep each end the twin's end
        self.twin = build_hidden_rope(self.twin.values, centreline=line, geometry=self.geometry,
                                      ground_height=self.twin.params.ground_height)
        self.sim = RopeCoupling(self.env.rope_config, hidden=self.twin)
        self.sim.reset(self.twin.points, self.env.grip_matrix())
        self.estimator = CloudStateEstimator(self.twin.points, self.twin.springs, frame_dt=1.0, settings=self.settings)
        x, _, self.residual = self.estimator.register(self.twin.points, clouds, self.eyes)
        self.positions, self.velocities, self.last_clouds = x, np.zeros_like(x), clouds
        self.sim.state.set_positions(x)
        self.sim.state.set_velocities(self.velocities)

    def adopt(self, values: dict) -> None:
        """Predict with identified globals ``values`` (``physflow.run.rope_identify.IDENTIFIED``
        names) from now on: the twin rebuilt with them (same rest shape and springs), its state
        and grasp kept."""
        from physflow.tasks.rope_coupling import RopeCoupling
        from physflow.tasks.volumetric_rope import build_hidden_rope

        kept = self.sim.get_state()
        self.twin = build_hidden_rope({**self.twin.values, **values}, centreline=self.twin.centreline,
                                      geometry=self.geometry, ground_height=self.twin.params.ground_height)
        self.sim = RopeCoupling(self.env.rope_config, hidden=self.twin)
        self.sim.set_state(kept)
        self.identified = dict(values)

    def _clouds(self, grip: np.ndarray) -> list:
        from physflow.tasks.rope_sensors import Occluder

        return self.env.rope_clouds(self.sensors, rng=self.rng, occluders=[Occluder(tuple(grip[:3, 3]), GRIPPER_RADIUS)])

    def _even(self) -> np.ndarray:
        return even_weights(self.weights, self.positions)

    def centreline(self) -> np.ndarray:
        """(count,3) the estimated centreline [m], evenly spaced: the planning chain's particles."""
        return self._even() @ self.positions

    def centreline_velocities(self) -> np.ndarray:
        """(count,3) [m/s] the estimated velocities under the same weights."""
        return self._even() @ self.velocities


def rope_sensing(perception) -> PerceivedRope:
    """The run's ``PerceivedRope`` (made at the first call: the first look; ``perception``: the
    run's ``Perception``, which keeps it)."""
    if perception.rope_sensing is None:
        perception.rope_sensing = PerceivedRope(perception.u, table_height=perception.table_top(),
                                                seed=perception.cfg.seed)
    return perception.rope_sensing
