"""A deformable object as the planner perceives it: three depth sensors, a twin, a state estimator.

The rope's estimate (``physflow.run.rope_sensing.PerceivedRope``) and that of any other
spring-mass object of a coupled task (the plush toy: :class:`PerceivedObject`) share the step
from one estimate to the next (:class:`SensedTwin`): the twin is simulated through the
gripper's motion since the last estimate (its controller cube grasping and releasing as the
robot's gripper is commanded): the prediction; ``CloudStateEstimator.register`` corrects it
toward the sensors' clouds, with the table (plus a particle radius) as the floor, and the twin
relaxes from the corrected positions for ``RELAX`` s (the correction's spring strain let out).
Velocities: the estimate's change over the elapsed time.

:class:`PerceivedObject`'s twin is built from its first look: particles on a lattice of
``TWIN_PITCH`` inside the convex hull of the three fused clouds (the sensors see the object's
top and sides; the hull closes it down to the table), joined by PhysTwin's radius springs and
registered once to the clouds; the registered positions are its rest shape (the object lies at
rest in the shape it is seen in). A thin sheet (the towel, ``sheet=True``) is no volume: its
particles are one layer (``sheet_lattice``: a grid of ``SHEET_PITCH`` along the sides of the
fused cloud's smallest enclosing rectangle, inside its 2-D convex hull grown by a particle
radius and ``SHEET_SLACK``, half the seen thickness over the table), joined as PhysTwin joins a cloth
(``sheet_twin``: every neighbour within ``SHEET_REACH`` pitches: structural, shear and bending
springs, the bending ones ``SHEET_BEND`` as stiff). PhysTwin's default parameters (``TWIN_VALUES``), not the plant's
draws. Nothing here reads the plant's particles. Units: m, s.
"""

from __future__ import annotations

import numpy as np

__all__ = ["TWIN_VALUES", "TWIN_PITCH", "RELAX", "GRIPPER_RADIUS", "SensedTwin", "hull_lattice", "object_twin",
           "bounding_rectangle", "sheet_lattice", "sheet_twin", "PerceivedObject"]

# PhysTwin's configs/real.yaml defaults (spring Y, dashpot, drag, ground friction and
# elasticity, object radius and neighbours) and its unit particle mass: the twin before
# identification
TWIN_VALUES = dict(spring_Y=3e4, spring_spread=0.0, dashpot_damping=100.0, drag_damping=3.0, ground_friction=0.3,
                   ground_elasticity=0.5, particle_mass=1.0, spring_radius=0.02, max_neighbours=30)
GRIPPER_RADIUS = 0.03  # m: the occluder the sensors' view loses around the pinch point
RELAX = 0.005  # s of the twin at rest after each registration (``SensedTwin._relaxed``)
TWIN_PITCH = 0.015  # m: the perceived object twin's lattice (the plush: ~90 particles against the plant's 259)
SPRING_REACH = 1.8  # lattice pitches: the twin's spring radius (the diagonal neighbours, as the plant's)
TWIN_DT = 5e-5  # s: the twin's substep (the plants')
SHEET_PITCH = 0.02  # m: a perceived sheet's grid (the towel: 13 x 13 as the plant's)
SHEET_REACH = 2.05  # pitches: a sheet's spring radius (structural 1, shear 1.41, bending 2: tasks/cloth.py's rule)
# a sheet's bending springs over its stretch ones: a towel folds flat under its own weight, so it
# bends far more easily than it stretches (tasks/cloth.py: stiff bending springs open a fold flat)
SHEET_BEND = 1e-3
# m the sheet's hull is grown by beyond a particle radius: the sensors' noise and sampling gaps
# leave a corner particle's near side unseen (seed 0: one of 169 was lost at a radius alone)
SHEET_SLACK = 0.005


class SensedTwin:
    """The step from one estimate to the next (module docstring). Subclasses set ``env`` (the
    unwrapped task env), ``sim`` (a ``GripperCoupling`` of the twin), ``estimator`` (a
    ``CloudStateEstimator``), ``eyes`` (the sensors' positions), ``positions`` /
    ``velocities`` (N,3), ``_step`` (the control step of the last estimate) and give
    ``_clouds(grip)``: the sensors' clouds now, the gripper at ``grip`` (4,4).

    ``diverged`` counts the twin's steps that diverged (a registration that left springs too
    strained for the twin's substep): a prediction that diverges is the last estimate, a
    relaxation that does keeps the registered positions."""

    diverged = 0

    def _clouds(self, grip: np.ndarray) -> list:
        raise NotImplementedError

    def _clock(self) -> int:
        return int(np.asarray(self.env.elapsed_steps).reshape(-1)[0])

    def update(self, closed: bool) -> None:
        """Estimate the object now, the gripper ``closed`` as commanded; a no-op when no control
        step ran since the last estimate."""
        now = self._clock()
        if now == self._step:
            if closed != self.sim.grasped:
                self._hold(closed)
            return
        elapsed = (now - self._step) / self.env.control_freq
        grip = self.env.grip_matrix()
        self.sim.state.set_positions(self.positions)
        self.sim.state.set_velocities(self.velocities)
        # the controllers from their last pose to the pinch point now
        prediction = self.sim.positions().astype(np.float64) if self._advance(grip, elapsed) else self.positions
        self.last_clouds = self._clouds(grip)
        x, _, self.residual = self.estimator.register(prediction, self.last_clouds, self.eyes)
        x = self._relaxed(x, grip)
        self.velocities, self.positions, self._step = (x - self.positions) / elapsed, x, now
        self.sim.state.set_positions(x)
        self.sim.state.set_velocities(self.velocities)
        self._hold(closed)

    def _relaxed(self, x: np.ndarray, grip: np.ndarray) -> np.ndarray:
        """``x`` after ``RELAX`` s of the twin from it at rest, the gripper still at ``grip``: the
        registration's corrections strain the twin's springs, and where friction holds the
        particles on the table that strain cannot slide out; fed on, it kicks them off the
        table (measured on a rope's 6 cm pull of seed 2 at friction 0.9: 100+ mm off within
        0.4 s; relaxed, 2.7-5.3 mm)."""
        self.sim.state.set_positions(x)
        self.sim.state.set_velocities(np.zeros_like(x))
        return self.sim.positions().astype(np.float64) if self._advance(grip, RELAX) else x

    def _advance(self, grip: np.ndarray, duration: float) -> bool:
        """The twin simulated ``duration`` s toward ``grip``; False (and counted in ``diverged``)
        where it diverged, the controllers then put at ``grip`` (the caller sets the particles)."""
        from physflow.sim.errors import SimulationDivergedError

        try:
            self.sim.advance(grip, duration)
        except SimulationDivergedError:
            self.diverged += 1
            self.sim.state.set_controller_positions(self.sim.controller_points(grip))
            return False
        return True

    def _hold(self, closed: bool) -> None:
        if closed and not self.sim.grasped:
            self.sim.grasp()
        elif not closed and self.sim.grasped:
            self.sim.release()

    def held(self) -> int:
        """Twin particles the gripper holds (what the planner believes it grasped)."""
        return int((self.sim.control.attach_particle.numpy() >= 0).sum())


def hull_lattice(cloud: np.ndarray, pitch: float, floor: float) -> np.ndarray:
    """(N,3) [m] the points of a lattice of ``pitch`` [m] (offset to the cloud's centroid in xy,
    its lowest layer at ``floor``) inside the convex hull of ``cloud`` (M,3) [m] grown down to
    ``floor`` (the hull of the cloud and its shadow on that plane: what the sensors cannot see
    under the object is filled), sorted by (z, y, x)."""
    from scipy.spatial import Delaunay

    pts = np.asarray(cloud, float)
    if len(pts) < 8:
        raise ValueError(f"hull_lattice: {len(pts)} cloud points are too few for a hull")
    base = np.c_[pts[:, :2], np.full(len(pts), float(floor))]
    hull = Delaunay(np.concatenate([pts, base]))
    lo, hi = pts.min(axis=0), pts.max(axis=0)
    centre = pts[:, :2].mean(axis=0)
    axes = [centre[k] + np.arange(np.floor((lo[k] - centre[k]) / pitch), np.ceil((hi[k] - centre[k]) / pitch) + 1)
            * pitch for k in range(2)]
    axes.append(floor + np.arange(0.0, np.ceil((hi[2] - floor) / pitch) + 1) * pitch)
    z, y, x = np.meshgrid(axes[2], axes[1], axes[0], indexing="ij")
    lattice = np.c_[x.ravel(), y.ravel(), z.ravel()]
    inside = lattice[hull.find_simplex(lattice) >= 0]
    if len(inside) < 4:
        raise ValueError(f"hull_lattice: only {len(inside)} lattice points of pitch {pitch} m lie inside the hull")
    return inside


def object_twin(points: np.ndarray, pitch: float, values: dict = TWIN_VALUES):
    """(builder, springs (S,2)) of a twin on the particles ``points`` (N,3) [m] at rest, springs
    to the neighbours within ``SPRING_REACH`` pitches (at most ``values['max_neighbours']``),
    every spring of Y ``values['spring_Y']``, every particle of ``values['particle_mass']``."""
    from physflow.sim.objects import connect_springs
    from physflow.tasks.volumetric_rope import spring_builder

    pts = np.asarray(points, float)
    springs = connect_springs(pts, SPRING_REACH * pitch, int(values["max_neighbours"]))
    builder = spring_builder(pts, springs, np.full(len(springs), float(values["spring_Y"])),
                             float(values["particle_mass"]))
    return builder, springs


def bounding_rectangle(xy: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(centre (2,), axes (2,2): rows the long side's then the short side's unit direction, half
    sizes (2,)) [m] of the smallest-area rectangle around the points ``xy`` (M,2) [m] (a side
    along one of their convex hull's edges)."""
    from scipy.spatial import ConvexHull

    pts = np.asarray(xy, float)
    hull = pts[ConvexHull(pts).vertices]
    best = None
    for edge in np.diff(np.r_[hull, hull[:1]], axis=0):
        u = edge / max(np.linalg.norm(edge), 1e-12)
        axes = np.array([u, [-u[1], u[0]]])
        local = hull @ axes.T
        lo, hi = local.min(axis=0), local.max(axis=0)
        if best is None or np.prod(hi - lo) < best[0]:
            best = (np.prod(hi - lo), axes, lo, hi)
    _, axes, lo, hi = best
    if hi[1] - lo[1] > hi[0] - lo[0]:
        axes, lo, hi = axes[::-1], lo[::-1], hi[::-1]
    return ((lo + hi) / 2) @ axes, axes, (hi - lo) / 2


def sheet_lattice(cloud: np.ndarray, pitch: float, height: float, grow: float = 0.0, *, outlier: float = 0.01,
                  neighbours: int = 8) -> np.ndarray:
    """(N,3) [m] one layer of a grid of ``pitch`` [m] at z = ``height`` [m], along the sides of the
    smallest rectangle around ``cloud`` (M,3)'s xy and through its centre: the grid points inside
    the cloud's 2-D convex hull grown by ``grow`` [m] (a particle radius: the sensors see the
    outermost particles' near sides, not their centres), row-major along the rectangle's first axis.
    Cloud points with fewer than ``neighbours`` others within ``outlier`` [m] in xy (the sensors'
    stray returns) are left out first."""
    from scipy.spatial import ConvexHull, cKDTree

    pts = np.asarray(cloud, float)
    if len(pts) > neighbours:
        dist, _ = cKDTree(pts[:, :2]).query(pts[:, :2], k=neighbours + 1)
        pts = pts[dist[:, -1] <= outlier]
    if len(pts) < 8:
        raise ValueError(f"sheet_lattice: {len(pts)} cloud points are too few for a hull")
    centre, axes, half = bounding_rectangle(pts[:, :2])
    ticks = [np.arange(-np.ceil(h / pitch), np.ceil(h / pitch) + 1) * pitch for h in half]
    b, a = np.meshgrid(ticks[1], ticks[0], indexing="ij")
    grid = centre + np.c_[a.ravel(), b.ravel()] @ axes
    hull = ConvexHull(pts[:, :2])
    inside = (grid @ hull.equations[:, :2].T + hull.equations[:, 2] <= float(grow) + 1e-9).all(axis=1)
    if inside.sum() < 4:
        raise ValueError(f"sheet_lattice: only {int(inside.sum())} grid points of pitch {pitch} m lie inside the hull")
    return np.c_[grid[inside], np.full(int(inside.sum()), float(height))]


def sheet_twin(points: np.ndarray, pitch: float, values: dict = TWIN_VALUES):
    """(builder, springs (S,2), stiffness (S,) Y [N]) of a sheet's twin on ``points`` (N,3) [m] at
    rest: springs to the neighbours within ``SHEET_REACH`` pitches (at most
    ``values['max_neighbours']``), those longer than 1.5 pitches (the bending ones) of
    ``values['spring_Y'] * SHEET_BEND``, the rest of ``values['spring_Y']``."""
    from physflow.sim.objects import connect_springs
    from physflow.tasks.volumetric_rope import spring_builder

    pts = np.asarray(points, float)
    springs = connect_springs(pts, SHEET_REACH * pitch, int(values["max_neighbours"]))
    rest = np.linalg.norm(pts[springs[:, 1]] - pts[springs[:, 0]], axis=1)
    stiffness = float(values["spring_Y"]) * np.where(rest > 1.5 * pitch, SHEET_BEND, 1.0)
    return spring_builder(pts, springs, stiffness, float(values["particle_mass"])), springs, stiffness


def twin_springs(points: np.ndarray, pitch: float, values: dict, sheet: bool = False):
    """(builder, springs (S,2), stiffness (S,) Y [N]) of an object's twin on ``points`` (N,3) [m]:
    ``sheet_twin``, or ``object_twin`` (every spring of ``values['spring_Y']``)."""
    if sheet:
        return sheet_twin(points, pitch, values)
    builder, springs = object_twin(points, pitch, values)
    return builder, springs, np.full(len(springs), float(values["spring_Y"]))


def twin_params(values: dict, ground: float):
    """The twin's ``SimParams`` for ``values`` over a ground at ``ground`` [m]."""
    from physflow.sim import SimParams

    return SimParams(dashpot_damping=values["dashpot_damping"], drag_damping=values["drag_damping"],
                     ground_friction=values["ground_friction"], ground_elasticity=values["ground_elasticity"],
                     ground_height=float(ground))


class PerceivedObject(SensedTwin):
    """A coupled task's object (the plush toy, the towel) from the env's three depth sensors through its
    twin (see the module docstring).

    Args:
        env: the task env (unwrapped, a ``CoupledObjectEnv`` with ``object_clouds``), reset,
            its gripper open and away from the object.
        table_height: the table top [m] (the twin's ground and the estimator's floor are a
            particle radius above it).
        seed: seeds the sensors' noise.
        pitch: the lattice's [m] (default ``SHEET_PITCH`` for a sheet, else ``TWIN_PITCH``).
        sheet: the object is a thin sheet (the towel): one layer, ``sheet_lattice`` and ``sheet_twin``.
        estimator: ``EstimatorSettings`` keywords beyond the particle radius and the floor.
    """

    def __init__(self, env, *, table_height: float, seed: int = 0, pitch: float | None = None, sheet: bool = False,
                 **estimator) -> None:
        from physflow.plan.deformable.state_estimate import CloudStateEstimator, EstimatorSettings
        from physflow.tasks.gripper_coupling import GripperCoupling
        from physflow.tasks.rope_sensors import sensors_around

        self.env, self.sheet = env, bool(sheet)
        self.pitch = float(pitch if pitch is not None else SHEET_PITCH if sheet else TWIN_PITCH)
        self.table = float(table_height)
        self.sensors = sensors_around((0.0, 0.0, self.table))
        self.eyes = [s.position for s in self.sensors]
        self.rng = np.random.default_rng([int(seed), 37])
        grip = env.grip_matrix()
        clouds = self._clouds(grip)
        cloud = np.concatenate(clouds)
        if self.sheet:  # one layer, half its seen thickness over the table, in the hull grown by that radius
            self.radius = float(np.clip(np.median(cloud[:, 2] - self.table) / 2, 0.001, self.pitch / 2))
            lattice = sheet_lattice(cloud, self.pitch, self.table + self.radius, grow=self.radius + SHEET_SLACK)
        else:
            self.radius = self.pitch / 2
            lattice = hull_lattice(cloud, self.pitch, self.table + self.radius)
        floor = self.table + self.radius
        self.settings = EstimatorSettings(particle_radius=self.radius, floor=floor, **estimator)
        self.values = dict(TWIN_VALUES)
        _, self.springs, self.stiffness = twin_springs(lattice, self.pitch, self.values, self.sheet)
        look = CloudStateEstimator(lattice, self.springs, frame_dt=1.0, settings=self.settings)
        # the object lies at rest in the shape it is seen in: the registered lattice is the twin's rest shape
        self.rest, _, self.residual = look.register(lattice, clouds, self.eyes)
        self.params = twin_params(self.values, floor)
        self.sim = GripperCoupling(self.builder(), self.params, dt=TWIN_DT, grasp_radius=env.grasp_radius)
        self.sim.reset(self.rest, grip)
        self.estimator = CloudStateEstimator(self.rest, self.springs, frame_dt=1.0, settings=self.settings)
        self.positions, self.velocities = self.rest.copy(), np.zeros_like(self.rest)
        self.last_clouds = clouds
        self._step = self._clock()

    def _clouds(self, grip: np.ndarray) -> list:
        from physflow.tasks.rope_sensors import Occluder

        return self.env.object_clouds(self.sensors, rng=self.rng,
                                      occluders=[Occluder(tuple(grip[:3, 3]), GRIPPER_RADIUS)])

    def builder(self):
        """A ``SpringMassBuilder`` of the twin at rest (its first look's shape: the lattice's springs,
        their rest lengths from the registered positions)."""
        from physflow.tasks.volumetric_rope import spring_builder

        return spring_builder(self.rest, self.springs, self.stiffness, float(self.values["particle_mass"]))
