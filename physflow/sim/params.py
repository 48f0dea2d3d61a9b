"""Global simulation parameters of the PhysTwin spring-mass model."""

from __future__ import annotations

import dataclasses
import math

import numpy as np

__all__ = ["SimParams", "CONTROLLER_DAMPING", "SELF_COLLISION_REST_FACTOR"]

CONTROLLER_DAMPING = ("relative", "phystwin")
SELF_COLLISION_REST_FACTOR = 2.0  # same-object pairs closer than this x collision_dist at rest never collide


@dataclasses.dataclass(kw_only=True)
class SimParams:
    """Scalars shared by every particle and spring of a model (PhysTwin ``configs/real.yaml``).

    Attributes:
        dt: substep length [s].
        substeps: substeps per frame (PhysTwin: 667 at 30 fps and dt 5e-5).
        gravity: gravity [m/s^2], z up.
        dashpot_damping: spring dashpot coefficient c [N·s/m per unit mass].
        drag_damping: exponential drag rate [1/s]: v <- v·exp(-dt·drag).
        spring_Y_min, spring_Y_max: clamp of exp(log Y); a spring with exp(log Y) <= Y_min is pruned.
        controller_Y: stiffness Y of the springs that attach particles to controller points.
        controller_damping: the velocity the dashpot of a controller spring damps [m/s]:
            "relative" (default): the true relative velocity along the spring, ((v_c − v_i)·d)·d,
            so a particle carried along with its controller is not braked;
            "phystwin": the controller's velocity taken as zero, (−v_i·d)·d, as PhysTwin's
            simulator does (its published parameters were fitted that way). The two differ
            by c·((v_c·d)·d) per spring [N per unit mass], c = dashpot_damping.
        controller_radius, controller_max_neighbours: default attachment search for grasps.
        ground_height: height of the ground plane (the table surface) [m].
        ground_elasticity, ground_friction: restitution e in [0,1] and friction mu in [0,2].
        object_elasticity, object_friction: the same for particle-particle collisions.
        collision_dist: particle-particle contact distance [m].
        particle_collision: collide particles of different objects (hash grid; off by default).
        self_collision: with ``particle_collision``, collide particles of the same object too (a
            folded cloth's layers), by the same impulse rule, except pairs whose distance in the
            rest shape (the builder's particle positions, ``SpringMassModel.rest_positions``) is
            below ``SELF_COLLISION_REST_FACTOR`` (2) x ``collision_dist``: neighbours in the sheet,
            joined by springs, which would otherwise be pushed apart all the time. Build such an
            object in its rest shape, not already folded. Off by default; PhysTwin's cloth sets it.
        max_speed: a particle faster than this [m/s] counts as diverged.
        boxes: static axis-aligned box obstacles, ``((cx, cy, cz), (hx, hy, hz))`` each: centre and
            half extents [m], world frame (default none). A particle meets a box the way it meets
            the ground (no particle radius; ``ground_elasticity`` and ``ground_friction``): the box
            face its substep's motion enters through is its contact plane (``reference.integrate_boxes``).
    """

    dt: float = 5e-5
    substeps: int = 667
    gravity: tuple[float, float, float] = (0.0, 0.0, -9.8)
    dashpot_damping: float = 100.0
    drag_damping: float = 3.0
    spring_Y_min: float = 0.0
    spring_Y_max: float = 1e5
    controller_Y: float = 3e4
    controller_damping: str = "relative"
    controller_radius: float = 0.04
    controller_max_neighbours: int = 50
    ground_height: float = 0.0
    ground_elasticity: float = 0.5
    ground_friction: float = 0.3
    object_elasticity: float = 0.7
    object_friction: float = 0.3
    collision_dist: float = 0.02
    particle_collision: bool = False
    self_collision: bool = False
    max_speed: float = 50.0
    boxes: tuple[tuple[tuple[float, float, float], tuple[float, float, float]], ...] = ()

    def __post_init__(self):
        self.validate()

    @property
    def frame_dt(self) -> float:
        """Duration of one frame [s]."""
        return self.dt * self.substeps

    @property
    def controller_velocity_scale(self) -> float:
        """Weight of the controller's velocity in its springs' dashpot: 1 ("relative") or 0 ("phystwin")."""
        return 1.0 if self.controller_damping == "relative" else 0.0

    @property
    def self_collision_rest_dist(self) -> float:
        """Rest distance [m] below which two particles of one object never collide:
        ``SELF_COLLISION_REST_FACTOR`` x ``collision_dist``."""
        return SELF_COLLISION_REST_FACTOR * self.collision_dist

    @property
    def collision_switches(self) -> str:
        """The particle collision switches that are on, as refusals name them."""
        on = [f"SimParams.{name}=True" for name in ("particle_collision", "self_collision") if getattr(self, name)]
        return " and ".join(on) or "no particle collision"

    def validate(self) -> None:
        """Raise ``ValueError`` naming the first parameter outside its valid range."""
        checks = [
            ("dt", self.dt > 0 and math.isfinite(self.dt), "must be a finite number > 0"),
            ("substeps", int(self.substeps) == self.substeps and self.substeps >= 1, "must be an integer >= 1"),
            ("gravity", len(self.gravity) == 3 and all(math.isfinite(g) for g in self.gravity), "must be 3 finite numbers"),
            ("dashpot_damping", self.dashpot_damping >= 0, "must be >= 0"),
            ("drag_damping", self.drag_damping >= 0, "must be >= 0"),
            ("spring_Y_min", self.spring_Y_min >= 0, "must be >= 0"),
            ("spring_Y_max", self.spring_Y_max > self.spring_Y_min, "must be > spring_Y_min"),
            ("controller_Y", self.controller_Y >= 0, "must be >= 0"),
            ("controller_damping", self.controller_damping in CONTROLLER_DAMPING,
             f"must be one of {CONTROLLER_DAMPING}"),
            ("controller_radius", self.controller_radius > 0, "must be > 0"),
            ("controller_max_neighbours", self.controller_max_neighbours >= 1, "must be >= 1"),
            ("ground_elasticity", 0.0 <= self.ground_elasticity <= 1.0, "must lie in [0, 1]"),
            ("ground_friction", 0.0 <= self.ground_friction <= 2.0, "must lie in [0, 2]"),
            ("object_elasticity", 0.0 <= self.object_elasticity <= 1.0, "must lie in [0, 1]"),
            ("object_friction", 0.0 <= self.object_friction <= 2.0, "must lie in [0, 2]"),
            ("collision_dist", self.collision_dist > 0, "must be > 0"),
            ("self_collision", isinstance(self.self_collision, (bool, np.bool_)), "must be a bool"),
            ("self_collision", not self.self_collision or self.particle_collision,
             "needs particle_collision=True (it extends the particle collisions to the same object)"),
            ("max_speed", self.max_speed > 0, "must be > 0"),
        ]
        for name, ok, rule in checks:
            if not ok:
                raise ValueError(f"SimParams.{name} = {getattr(self, name)!r} {rule}")
        self.substeps = int(self.substeps)
        self.gravity = tuple(float(g) for g in self.gravity)
        if not isinstance(self.boxes, (tuple, list)):
            raise ValueError(f"SimParams.boxes = {self.boxes!r} must be a tuple of ((cx, cy, cz), (hx, hy, hz))")
        self.boxes = tuple(_checked_box(k, box) for k, box in enumerate(self.boxes))

    def box_bounds(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners [m] of the boxes, two (box_count, 3) float64 arrays."""
        centre = np.array([c for c, _ in self.boxes], dtype=np.float64).reshape(-1, 3)
        half = np.array([h for _, h in self.boxes], dtype=np.float64).reshape(-1, 3)
        return centre - half, centre + half

    def replace(self, **changes) -> "SimParams":
        """A copy with some fields changed (validated)."""
        return dataclasses.replace(self, **changes)


def _checked_box(index: int, box) -> tuple[tuple[float, float, float], tuple[float, float, float]]:
    """Box ``index`` as ((cx, cy, cz), (hx, hy, hz)) floats; ``ValueError`` naming it when malformed."""
    try:
        centre, half = box
        centre, half = tuple(float(c) for c in centre), tuple(float(h) for h in half)
    except (TypeError, ValueError):
        centre = half = ()
    if len(centre) != 3 or len(half) != 3 or not all(math.isfinite(c) for c in centre):
        raise ValueError(f"SimParams.boxes[{index}] = {box!r} must be ((cx, cy, cz), (hx, hy, hz)) of finite numbers")
    if not all(h > 0 and math.isfinite(h) for h in half):
        raise ValueError(f"SimParams.boxes[{index}] = {box!r} must have finite half extents > 0")
    return centre, half
