"""A physflow spring-mass rope driven by a robot gripper (one-way coupling), for the rope task.

The default rope is a chain of ``count`` particles (mass 1, PhysTwin's convention) joined by
springs between neighbours only, so it has no shape memory: any curve with the rest spacing is
at rest. Given a ``HiddenRope`` (``physflow.tasks.volumetric_rope``) the coupling simulates that
volumetric rope instead, with its own springs (and their plastic yield), masses, damping and
friction. The gripper, grasp and release are ``gripper_coupling.GripperCoupling``'s; the ground
plane (the table top) is at ``ground_height``.
Units: m, s; poses are 4x4 world transforms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .gripper_coupling import GripperCoupling
from .volumetric_rope import spring_slices, yielded_rest_lengths

YIELD_BOUNDS = (0.6, 1.4)  # a yielding spring's rest length within these factors of its built one
# the rope's colour bands, RGB in [0, 1] (the task env draws them striped, its ends dark): what a
# user says of its look
BAND_COLOURS = ((0.85, 0.2, 0.15), (0.95, 0.85, 0.75), (0.15, 0.35, 0.8), (0.95, 0.75, 0.1))
# xy box [m] a rope task's pulled end must stay in: seen by the sensor camera (beyond x ~0.15 or
# y ~0.3 the rope leaves its image and the tracks are lost) and within both arms' reach over the
# table (nearer than ~0.3 m to the Panda's base, x < -0.32, its TCP lags 3-4 cm)
REACH_REGION = ((-0.32, -0.40), (0.15, 0.28))


@dataclass(frozen=True)
class RopeConfig:
    """Rope and coupling settings.

    length [m], count (particles), stiffness Y [N], ground_height [m] (bead radius above the
    table so beads rest on it), dt [s] substep, grasp_radius [m] per controller point.
    """

    length: float = 0.40
    count: int = 100
    radius: float = 0.006
    stiffness: float = 3e4
    ground_height: float = 0.006
    ground_friction: float = 0.5
    ground_elasticity: float = 0.0
    dt: float = 5e-5
    grasp_radius: float = 0.02
    drag_damping: float = 3.0
    dashpot_damping: float = 100.0

    def __post_init__(self):
        for name in ("length", "radius", "stiffness", "dt", "grasp_radius"):
            if not getattr(self, name) > 0:
                raise ValueError(f"RopeConfig.{name} must be > 0, got {getattr(self, name)}")
        if self.count < 3:
            raise ValueError(f"RopeConfig.count must be >= 3, got {self.count}")

    @property
    def spacing(self) -> float:
        return self.length / (self.count - 1)


def curve_points(rng: np.random.Generator, cfg: RopeConfig, centre, max_end_ratio: float = 0.75) -> np.ndarray:
    """A random planar curve of ``cfg.count`` points with arc spacing ``cfg.spacing`` (C or S shape).

    Heading theta(s) = yaw + a1 sin(pi s/L) + a2 sin(2 pi s/L + phi); amplitudes are raised until
    the end-to-end distance is <= ``max_end_ratio`` x length. Centred (centroid) at ``centre`` (2,).
    """
    s = np.arange(cfg.count - 1) * cfg.spacing + cfg.spacing / 2
    yaw, a1, a2, phi = rng.uniform(-np.pi, np.pi), rng.uniform(1.2, 2.2), rng.uniform(-1.2, 1.2), rng.uniform(0, 2 * np.pi)
    for _ in range(20):
        th = yaw + a1 * np.sin(np.pi * s / cfg.length) + a2 * np.sin(2 * np.pi * s / cfg.length + phi)
        steps = cfg.spacing * np.stack([np.cos(th), np.sin(th)], 1)
        xy = np.vstack([np.zeros(2), np.cumsum(steps, 0)])
        if np.linalg.norm(xy[-1] - xy[0]) <= max_end_ratio * cfg.length:
            break
        a1 *= 1.2
    xy += np.asarray(centre, float) - xy.mean(0)
    return np.c_[xy, np.full(cfg.count, cfg.ground_height)]


def straightness(points: np.ndarray) -> tuple[float, float]:
    """(end-to-end distance [m], max distance of any point from the line through the ends [m])."""
    a, b = points[0], points[-1]
    d = np.linalg.norm(b - a)
    u = (b - a) / max(d, 1e-9)
    rel = points - a
    dev = np.linalg.norm(rel - (rel @ u)[:, None] * u, axis=1)
    return float(d), float(dev.max())


class RopeCoupling(GripperCoupling):
    """The rope model, its state and the gripper controllers (one world, CPU)."""

    def __init__(self, cfg: RopeConfig = RopeConfig(), device: str = "cpu", hidden=None):
        """hidden: a ``HiddenRope`` to simulate (its particles, springs and ``params``; the
        substep, grasp radius and speed limit are this coupling's), else the chain of ``cfg``."""
        from physflow.sim import SimParams, SpringMassBuilder

        self.cfg = cfg
        if hidden is None:
            b = SpringMassBuilder()
            h = cfg.ground_height
            b.add_chain((-cfg.length / 2, 0, h), (cfg.length / 2, 0, h), cfg.count, stiffness=cfg.stiffness,
                        bending=False)
            params = SimParams(ground_height=h, ground_friction=cfg.ground_friction,
                               ground_elasticity=cfg.ground_elasticity, drag_damping=cfg.drag_damping,
                               dashpot_damping=cfg.dashpot_damping)
        else:
            b = hidden.builder()
            params = hidden.params
        # a hidden rope drawn with a yield flows plastically between control steps
        self._plastic = None
        if hidden is not None and "yield_strain" in hidden.values:
            self._plastic = (np.asarray(hidden.springs), *spring_slices(hidden), hidden.values["yield_strain"],
                             hidden.values["plastic_time"])
        super().__init__(b, params, dt=cfg.dt, grasp_radius=cfg.grasp_radius, device=device)
        if self._plastic is not None:  # a yield within 40 % of the built rest lengths: a fibre
            # squeezed to a fraction of its length (a registration pushing particles together) would
            # make its spring too stiff for the time step
            built = self.model.spring_rest_length.numpy().astype(np.float64)
            self._rest_bounds = (YIELD_BOUNDS[0] * built, YIELD_BOUNDS[1] * built)

    def _after_advance(self, duration: float) -> None:
        """The hidden rope's plastic yield over the step's ``duration`` [s]."""
        if self._plastic is None:
            return
        springs, slices, cos2, yield_strain, plastic_time = self._plastic
        x = self.positions()
        lengths = np.linalg.norm(x[springs[:, 1]] - x[springs[:, 0]], axis=1)
        rest = yielded_rest_lengths(self.model.spring_rest_length.numpy(), lengths, yield_strain, plastic_time,
                                    duration, slices, cos2)
        rest = np.clip(rest, *self._rest_bounds)
        self.model.spring_rest_length.assign(rest.astype(np.float32))
