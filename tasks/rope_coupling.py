"""A physflow spring-mass rope driven by a robot gripper (one-way coupling), for the rope task.

The default rope is a chain of ``count`` particles (mass 1, PhysTwin's convention) joined by
springs between neighbours only, so it has no shape memory: any curve with the rest spacing is
at rest. Given a ``HiddenRope`` (``physflow.tasks.volumetric_rope``) the coupling simulates that
volumetric rope instead, with its own springs (and their plastic yield), masses, damping and
friction. The gripper is PhysTwin-MPC's: 8 controller points on a +-1 cm cube around the TCP,
following the TCP pose. ``grasp()`` attaches each point to the particles within
``grasp_radius`` (controller springs), ``release()`` removes them. The ground plane (the table
top) is at ``ground_height``; the rope does not push back on the robot or collide with objects.
Units: m, s; poses are 4x4 world transforms.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from .volumetric_rope import spring_slices, yielded_rest_lengths

CUBE = 0.01  # half edge of the controller cube [m]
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


def cube_offsets() -> np.ndarray:
    """(8,3) controller offsets in the TCP frame [m]."""
    s = np.array([-CUBE, CUBE])
    return np.stack(np.meshgrid(s, s, s, indexing="ij"), -1).reshape(-1, 3)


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


class RopeCoupling:
    """The rope model, its state and the gripper controllers (one world, CPU)."""

    def __init__(self, cfg: RopeConfig = RopeConfig(), device: str = "cpu", hidden=None):
        """hidden: a ``HiddenRope`` to simulate (its particles, springs and ``params``; the
        substep, grasp radius and speed limit are this coupling's), else the chain of ``cfg``."""
        from physflow.sim import SimParams, Solver, SpringMassBuilder

        self.cfg = cfg
        coupling = dict(dt=cfg.dt, substeps=1000, controller_radius=cfg.grasp_radius, controller_max_neighbours=16,
                        max_speed=20.0)
        if hidden is None:
            b = SpringMassBuilder()
            h = cfg.ground_height
            b.add_chain((-cfg.length / 2, 0, h), (cfg.length / 2, 0, h), cfg.count, stiffness=cfg.stiffness,
                        bending=False)
            params = SimParams(ground_height=h, ground_friction=cfg.ground_friction,
                               ground_elasticity=cfg.ground_elasticity, drag_damping=cfg.drag_damping,
                               dashpot_damping=cfg.dashpot_damping, **coupling)
        else:
            b = hidden.builder()
            params = hidden.params.replace(**coupling)
        # a hidden rope drawn with a yield flows plastically between control steps
        self._plastic = None
        if hidden is not None and "yield_strain" in hidden.values:
            self._plastic = (np.asarray(hidden.springs), *spring_slices(hidden), hidden.values["yield_strain"],
                             hidden.values["plastic_time"])
        self.offsets = cube_offsets()
        for off in self.offsets:
            b.add_controller(off + [0, 0, 0.5])
        self.particle_count = b.particle_count
        self.model = b.finalize(device=device, params=params)
        if self._plastic is not None:  # a yield within 40 % of the built rest lengths: a fibre
            # squeezed to a fraction of its length (a registration pushing particles together) would
            # make its spring too stiff for the time step
            built = self.model.spring_rest_length.numpy().astype(np.float64)
            self._rest_bounds = (YIELD_BOUNDS[0] * built, YIELD_BOUNDS[1] * built)
        self.state = self.model.state()
        self.control = self.model.control()
        self.solver = Solver(self.model, backend="warp")
        self.grasped = False

    # -- state ----------------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        """(N,3) particle positions [m]."""
        return self.state.positions()[0]

    def controller_points(self, tcp: np.ndarray) -> np.ndarray:
        """(8,3) world controller positions for a TCP pose ``tcp`` (4,4)."""
        return self.offsets @ tcp[:3, :3].T + tcp[:3, 3]

    def reset(self, points: np.ndarray, tcp: np.ndarray) -> None:
        """Place the rope at ``points`` (N,3) at rest, gripper open at ``tcp`` (4,4)."""
        pts = np.asarray(points, float)
        if pts.shape != (self.particle_count, 3):
            raise ValueError(f"RopeCoupling.reset: points must be ({self.particle_count}, 3), got {pts.shape}")
        self.state.set_positions(pts)
        self.state.set_velocities(np.zeros_like(pts))
        self.state.set_controller_positions(self.controller_points(tcp))
        self.release()

    def grasp(self) -> int:
        """Attach every controller point to the particles within grasp_radius; returns how many springs."""
        total = sum(self.control.attach(self.state, controller=c, radius=self.cfg.grasp_radius)
                    for c in range(len(self.offsets)))
        self.grasped = total > 0
        return total

    def release(self) -> None:
        for c in range(len(self.offsets)):
            self.control.detach(controller=c)
        self.grasped = False

    def advance(self, tcp: np.ndarray, duration: float) -> None:
        """Simulate ``duration`` s while the controllers move linearly to the TCP pose ``tcp`` (4,4)."""
        n = max(int(round(duration / self.cfg.dt)), 1)
        start = self.state.controller_positions()[0]
        target = self.controller_points(tcp)
        self.control.set_controller_velocity((target - start) / (n * self.cfg.dt))
        self.solver.simulate(self.state, self.control, frames=1, substeps=n)
        self.state.set_controller_positions(target)  # remove the float drift of the integration
        if self._plastic is not None:
            springs, slices, cos2, yield_strain, plastic_time = self._plastic
            x = self.positions()
            lengths = np.linalg.norm(x[springs[:, 1]] - x[springs[:, 0]], axis=1)
            rest = yielded_rest_lengths(self.model.spring_rest_length.numpy(), lengths, yield_strain, plastic_time,
                                        n * self.cfg.dt, slices, cos2)
            rest = np.clip(rest, *self._rest_bounds)
            self.model.spring_rest_length.assign(rest.astype(np.float32))

    def get_state(self) -> dict:
        """Copyable arrays: positions (N,3), velocities (N,3), controllers (8,3), attachments (8,cap) int,
        rest (8,cap), spring_rest (S,) the springs' rest lengths (which a yield changes)."""
        return dict(positions=self.positions().copy(), velocities=self.state.velocities()[0].copy(),
                    controllers=self.state.controller_positions()[0].copy(),
                    attach_particle=self.control.attach_particle.numpy().copy(),
                    attach_rest=self.control.attach_rest.numpy().copy(),
                    spring_rest=self.model.spring_rest_length.numpy().copy())

    def set_state(self, st: dict) -> None:
        for key in ("positions", "velocities", "controllers", "attach_particle", "attach_rest"):
            if key not in st:
                raise KeyError(f"RopeCoupling.set_state: missing {key!r}")
        self.state.set_positions(np.asarray(st["positions"]))
        self.state.set_velocities(np.asarray(st["velocities"]))
        self.state.set_controller_positions(np.asarray(st["controllers"]))
        ap = np.asarray(st["attach_particle"], dtype=np.int32).reshape(-1)
        if ap.shape != self.control.attach_particle.shape:
            raise ValueError(f"RopeCoupling.set_state: attach_particle has {ap.shape}, want {self.control.attach_particle.shape}")
        self.control.attach_particle.assign(ap)
        self.control.attach_rest.assign(np.asarray(st["attach_rest"], dtype=np.float32).reshape(-1))
        if "spring_rest" in st:  # optional: states saved before the yield kept none
            rest = np.asarray(st["spring_rest"], dtype=np.float32).reshape(-1)
            if rest.shape != self.model.spring_rest_length.shape:
                raise ValueError(f"RopeCoupling.set_state: spring_rest has {rest.shape}, "
                                 f"want {self.model.spring_rest_length.shape}")
            self.model.spring_rest_length.assign(rest)
        self.grasped = bool((ap >= 0).any())
