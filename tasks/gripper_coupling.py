"""A physflow spring-mass object driven by a robot gripper (one-way coupling), for the deformable tasks.

The gripper is PhysTwin-MPC's: 8 controller points on a +-1 cm cube around the pinch point,
following its pose. ``grasp()`` attaches each point to the object's particles within
``grasp_radius`` (controller springs), ``release()`` removes them. The ground plane (the table
top) is the object's ``SimParams.ground_height``; the object does not push back on the robot
or collide with other objects. Any ``SpringMassBuilder`` works: the rope tasks pass their
chain or volumetric rope (``rope_coupling.RopeCoupling``), FoldCloth its sheet.
Units: m, s; poses are 4x4 world transforms.
"""

from __future__ import annotations

import numpy as np

CUBE = 0.01  # half edge of the controller cube [m]
SUBSTEPS = 1000  # substeps per frame the model is built with (advance sets its own count)
MAX_SPEED = 20.0  # m/s: a particle faster than this counts as diverged
MAX_GRASPED = 16  # particles each controller point may hold


def cube_offsets() -> np.ndarray:
    """(8,3) controller offsets in the pinch frame [m]."""
    s = np.array([-CUBE, CUBE])
    return np.stack(np.meshgrid(s, s, s, indexing="ij"), -1).reshape(-1, 3)


class GripperCoupling:
    """An object's model, its state and the gripper controllers (one world).

    builder: the object's ``SpringMassBuilder`` (its particles and springs; the controllers are
    added here); params: its ``SimParams`` (the substep ``dt`` [s] and ``grasp_radius`` [m]
    replace theirs).
    """

    def __init__(self, builder, params, *, dt: float, grasp_radius: float, device: str = "cpu"):
        from physflow.sim import Solver

        self.dt, self.grasp_radius = float(dt), float(grasp_radius)
        params = params.replace(dt=self.dt, substeps=SUBSTEPS, controller_radius=self.grasp_radius,
                                controller_max_neighbours=MAX_GRASPED, max_speed=MAX_SPEED)
        self.offsets = cube_offsets()
        for off in self.offsets:
            builder.add_controller(off + [0, 0, 0.5])
        self.particle_count = builder.particle_count
        self.model = builder.finalize(device=device, params=params)
        self.state = self.model.state()
        self.control = self.model.control()
        self.solver = Solver(self.model, backend="warp")
        self.grasped = False

    # -- state ----------------------------------------------------------------------------
    def positions(self) -> np.ndarray:
        """(N,3) particle positions [m]."""
        return self.state.positions()[0]

    def controller_points(self, tcp: np.ndarray) -> np.ndarray:
        """(8,3) world controller positions for a pinch pose ``tcp`` (4,4)."""
        return self.offsets @ tcp[:3, :3].T + tcp[:3, 3]

    def reset(self, points: np.ndarray, tcp: np.ndarray) -> None:
        """Place the object at ``points`` (N,3) at rest, gripper open at ``tcp`` (4,4)."""
        pts = np.asarray(points, float)
        if pts.shape != (self.particle_count, 3):
            raise ValueError(f"{type(self).__name__}.reset: points must be ({self.particle_count}, 3), got {pts.shape}")
        self.state.set_positions(pts)
        self.state.set_velocities(np.zeros_like(pts))
        self.state.set_controller_positions(self.controller_points(tcp))
        self.release()

    def grasp(self) -> int:
        """Attach every controller point to the particles within grasp_radius; returns how many springs."""
        total = sum(self.control.attach(self.state, controller=c, radius=self.grasp_radius)
                    for c in range(len(self.offsets)))
        self.grasped = total > 0
        return total

    def release(self) -> None:
        for c in range(len(self.offsets)):
            self.control.detach(controller=c)
        self.grasped = False

    def held(self) -> int:
        """How many controller springs hold the object."""
        return int((self.control.attach_particle.numpy() >= 0).sum())

    def advance(self, tcp: np.ndarray, duration: float) -> None:
        """Simulate ``duration`` s while the controllers move linearly to the pinch pose ``tcp`` (4,4)."""
        n = max(int(round(duration / self.dt)), 1)
        start = self.state.controller_positions()[0]
        target = self.controller_points(tcp)
        self.control.set_controller_velocity((target - start) / (n * self.dt))
        self.solver.simulate(self.state, self.control, frames=1, substeps=n)
        self.state.set_controller_positions(target)  # remove the float drift of the integration
        self._after_advance(n * self.dt)

    def _after_advance(self, duration: float) -> None:
        """What the object does between control steps besides the simulation (``duration`` [s])."""

    def get_state(self) -> dict:
        """Copyable arrays: positions (N,3), velocities (N,3), controllers (8,3), attachments (8,cap) int,
        rest (8,cap), spring_rest (S,) the springs' rest lengths (which a yield changes)."""
        return dict(positions=self.positions().copy(), velocities=self.state.velocities()[0].copy(),
                    controllers=self.state.controller_positions()[0].copy(),
                    attach_particle=self.control.attach_particle.numpy().copy(),
                    attach_rest=self.control.attach_rest.numpy().copy(),
                    spring_rest=self.model.spring_rest_length.numpy().copy())

    def set_state(self, st: dict) -> None:
        name = f"{type(self).__name__}.set_state"
        for key in ("positions", "velocities", "controllers", "attach_particle", "attach_rest"):
            if key not in st:
                raise KeyError(f"{name}: missing {key!r}")
        self.state.set_positions(np.asarray(st["positions"]))
        self.state.set_velocities(np.asarray(st["velocities"]))
        self.state.set_controller_positions(np.asarray(st["controllers"]))
        ap = np.asarray(st["attach_particle"], dtype=np.int32).reshape(-1)
        if ap.shape != self.control.attach_particle.shape:
            raise ValueError(f"{name}: attach_particle has {ap.shape}, want {self.control.attach_particle.shape}")
        self.control.attach_particle.assign(ap)
        self.control.attach_rest.assign(np.asarray(st["attach_rest"], dtype=np.float32).reshape(-1))
        if "spring_rest" in st:  # optional: states saved before the yield kept none
            rest = np.asarray(st["spring_rest"], dtype=np.float32).reshape(-1)
            if rest.shape != self.model.spring_rest_length.shape:
                raise ValueError(f"{name}: spring_rest has {rest.shape}, want {self.model.spring_rest_length.shape}")
            self.model.spring_rest_length.assign(rest)
        self.grasped = bool((ap >= 0).any())
