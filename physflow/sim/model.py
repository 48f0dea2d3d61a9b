"""The static ``SpringMassModel`` and its per-step ``State`` and ``Control``."""

from __future__ import annotations

import numpy as np
import warp as wp

from .params import SimParams

__all__ = ["SpringMassModel", "State", "Control"]


def _vec3(arr, device, requires_grad=False):
    return wp.array(np.ascontiguousarray(arr, dtype=np.float32).reshape(-1, 3), dtype=wp.vec3, device=device,
                    requires_grad=requires_grad)


class SpringMassModel:
    """Static description of B worlds of one spring-mass object (Newton's Model role).

    Per-world arrays are flat and world-major (index = world · particle_count + i); topology is
    shared. Warp arrays:
        particle_q: initial positions [m], (world_count·particle_count,) vec3
        particle_inv_mass: 1/m [1/kg], (particle_count,); 0 for a pinned particle
        particle_object: object id per particle, (particle_count,) int32
        spring_indices: (spring_count, 2) int32
        spring_rest_length: [m], (spring_count,)
        spring_log_stiffness: log Y, Y in [N], (spring_count,)
        controller_q: initial controller positions [m], (world_count·controller_count,) vec3
    NumPy: ``particle_mass`` [kg] (N,) as built (pinned ones too), ``particle_pinned`` (N,) bool.

    Pinned particles: inverse mass 0, the way Newton pins. Every backend sets a pinned particle's
    velocity to zero in each substep, so no force, gravity, drag, contact or velocity set on the
    state moves it: it stays where the state puts it. (Newton's own integrator keeps a zero-mass
    particle's velocity instead, so the two agree for a pinned particle at rest.) A free
    particle colliding with a pinned one takes the whole impulse instead of half.
    """

    def __init__(self, *, device, world_count, params: SimParams, rest_positions, mass, particle_object,
                 spring_indices, spring_rest_length, spring_log_stiffness, controller_positions, attachments,
                 pinned=None, requires_grad=False):
        self.device = wp.get_device(device)
        self.world_count = int(world_count)
        self.params = params
        self.particle_count = int(len(rest_positions))
        self.spring_count = int(len(spring_indices))
        self.controller_count = int(len(controller_positions))
        self.attach_capacity = int(params.controller_max_neighbours)
        self.requires_grad = requires_grad
        B = self.world_count
        self.rest_positions = np.asarray(rest_positions, dtype=np.float64)
        self.particle_q = _vec3(np.tile(self.rest_positions, (B, 1)), self.device)
        self.particle_mass = np.asarray(mass, dtype=np.float64).copy()
        self.particle_pinned = (np.zeros(self.particle_count, bool) if pinned is None
                                else np.asarray(pinned, dtype=bool).copy())
        inv_mass = np.where(self.particle_pinned, 0.0, 1.0 / self.particle_mass)
        self.particle_inv_mass = wp.array(inv_mass.astype(np.float32), dtype=float, device=self.device)
        self.particle_object = wp.array(np.asarray(particle_object, dtype=np.int32), dtype=wp.int32, device=self.device)
        self.spring_indices = wp.array(np.asarray(spring_indices, dtype=np.int32).reshape(-1, 2), dtype=wp.int32,
                                       device=self.device)
        self.spring_rest_length = wp.array(np.asarray(spring_rest_length, dtype=np.float32), dtype=float,
                                           device=self.device)
        self.spring_log_stiffness = wp.array(np.asarray(spring_log_stiffness, dtype=np.float32), dtype=float,
                                             device=self.device, requires_grad=requires_grad)
        self.controller_q = _vec3(np.tile(np.asarray(controller_positions).reshape(-1, 3), (B, 1)), self.device)
        cap = self.attach_capacity
        particle = np.full((self.controller_count, cap), -1, dtype=np.int32)
        rest = np.zeros((self.controller_count, cap), dtype=np.float32)
        for c, lst in enumerate(attachments):
            for k, (p, r) in enumerate(lst):
                particle[c, k], rest[c, k] = p, r
        self._attach_particle0 = np.tile(particle.ravel(), B)
        self._attach_rest0 = np.tile(rest.ravel(), B)

    # -- per-step data -----------------------------------------------------------------------
    def state(self, requires_grad: bool | None = None) -> "State":
        """A new state at the initial positions, at rest."""
        rg = self.requires_grad if requires_grad is None else requires_grad
        return State(self, requires_grad=rg)

    def control(self) -> "Control":
        """A new control: controllers at rest, with the attachments given to the builder."""
        return Control(self)

    def host_arrays(self) -> dict:
        """NumPy copies of the topology, for the reference step and for other backends."""
        return {
            "particle_count": self.particle_count,
            "controller_count": self.controller_count,
            "spring_indices": self.spring_indices.numpy(),
            "spring_rest_length": self.spring_rest_length.numpy().astype(np.float64),
            "spring_log_stiffness": self.spring_log_stiffness.numpy().astype(np.float64),
            "particle_inv_mass": self.particle_inv_mass.numpy().astype(np.float64),
            "particle_mass": self.particle_mass.copy(),
            "particle_pinned": self.particle_pinned.copy(),
            "particle_object": self.particle_object.numpy(),
            "particle_rest_q": self.rest_positions.copy(),
        }

    def box_arrays(self) -> tuple[wp.array, wp.array, int]:
        """Device arrays of ``params.boxes``: lower and upper corners [m] (vec3, at least one entry,
        as Warp launches need) and the box count. Refilled in place when the boxes change and
        their count does not (captured graphs keep reading the same arrays), else rebuilt."""
        boxes = self.params.boxes
        cached = getattr(self, "_boxes", None)
        if cached is None or cached[0] != boxes:
            corners = [np.zeros((max(len(boxes), 1), 3)) for _ in range(2)]
            for pad, values in zip(corners, self.params.box_bounds()):
                pad[:len(boxes)] = values
            if cached is not None and cached[3] == len(boxes):
                for arr, pad in zip(cached[1:3], corners):
                    arr.assign(pad.astype(np.float32))
                self._boxes = (boxes, *cached[1:])
            else:
                self._boxes = (boxes, *(_vec3(pad, self.device) for pad in corners), len(boxes))
        return self._boxes[1:]

    def set_spring_stiffness(self, stiffness) -> None:
        """Set Y [N] of every spring: a scalar or (spring_count,). Re-capture graphs afterwards."""
        y = np.broadcast_to(np.asarray(stiffness, dtype=np.float64), (self.spring_count,))
        if not np.isfinite(y).all() or (y <= 0).any():
            raise ValueError("spring stiffness must be finite and > 0")
        self.spring_log_stiffness.assign(np.log(y).astype(np.float32))

    def __repr__(self):
        return (f"SpringMassModel(worlds={self.world_count}, particles={self.particle_count}, "
                f"springs={self.spring_count}, controllers={self.controller_count}, device={self.device})")


class State:
    """Per-substep data: particle positions and velocities, and the controller positions.

    particle_q [m], particle_qd [m/s]: (world_count·particle_count,) vec3;
    controller_q [m]: (world_count·controller_count,) vec3.
    """

    def __init__(self, model: SpringMassModel, requires_grad: bool = False):
        self.model = model
        d = model.device
        self.particle_q = wp.clone(model.particle_q, requires_grad=requires_grad)
        self.particle_qd = wp.zeros_like(model.particle_q, requires_grad=requires_grad)
        self.controller_q = wp.clone(model.controller_q, requires_grad=requires_grad)
        assert self.particle_q.device == d

    def _shape(self, n):
        return (self.model.world_count, n, 3)

    # .numpy() of a CPU array is a view of the live buffer: hand out copies.
    def positions(self) -> np.ndarray:
        """A copy of the particle positions [m], (world_count, particle_count, 3)."""
        return self.particle_q.numpy().reshape(self._shape(self.model.particle_count)).copy()

    def velocities(self) -> np.ndarray:
        """A copy of the particle velocities [m/s], (world_count, particle_count, 3)."""
        return self.particle_qd.numpy().reshape(self._shape(self.model.particle_count)).copy()

    def controller_positions(self) -> np.ndarray:
        """A copy of the controller positions [m], (world_count, controller_count, 3)."""
        return self.controller_q.numpy().reshape(self._shape(self.model.controller_count)).copy()

    def _set(self, arr: wp.array, values, n: int, name: str):
        v = np.asarray(values, dtype=np.float32)
        B = self.model.world_count
        if v.shape == (n, 3):
            v = np.broadcast_to(v, (B, n, 3))
        if v.shape != (B, n, 3):
            raise ValueError(f"{name} must have shape ({n}, 3) or ({B}, {n}, 3), got {v.shape}")
        if not np.isfinite(v).all():
            raise ValueError(f"{name} contains non-finite values")
        arr.assign(np.ascontiguousarray(v).reshape(-1, 3))

    def set_positions(self, q) -> None:
        """Set particle positions [m] from (N, 3) (every world) or (B, N, 3)."""
        self._set(self.particle_q, q, self.model.particle_count, "positions")

    def set_velocities(self, qd) -> None:
        """Set particle velocities [m/s] from (N, 3) or (B, N, 3)."""
        self._set(self.particle_qd, qd, self.model.particle_count, "velocities")

    def set_controller_positions(self, cq) -> None:
        """Set controller positions [m] from (C, 3) or (B, C, 3)."""
        self._set(self.controller_q, cq, self.model.controller_count, "controller positions")

    def assign(self, other: "State") -> None:
        """Copy another state of the same model into this one (device copy)."""
        wp.copy(self.particle_q, other.particle_q)
        wp.copy(self.particle_qd, other.particle_qd)
        wp.copy(self.controller_q, other.controller_q)

    def copy(self) -> "State":
        s = State(self.model)
        s.assign(self)
        return s


class Control:
    """Per-frame inputs: controller velocities and grasp attachments (controller springs).

    controller_qd [m/s]: (world_count·controller_count,) vec3, constant within a frame;
    attach_particle: (world_count·controller_count·capacity,) int32, −1 for an empty slot;
    attach_rest [m]: rest lengths of those springs.
    """

    def __init__(self, model: SpringMassModel):
        self.model = model
        d = model.device
        n = max(model.world_count * model.controller_count, 0)
        self.controller_qd = wp.zeros(n, dtype=wp.vec3, device=d)
        self.attach_particle = wp.array(model._attach_particle0, dtype=wp.int32, device=d)
        self.attach_rest = wp.array(model._attach_rest0, dtype=float, device=d)

    def set_controller_velocity(self, qd) -> None:
        """Controller velocities [m/s] for the coming frame: (C, 3) for every world, or (B, C, 3)."""
        m = self.model
        v = np.asarray(qd, dtype=np.float32)
        if v.shape == (m.controller_count, 3):
            v = np.broadcast_to(v, (m.world_count, m.controller_count, 3))
        if v.shape != (m.world_count, m.controller_count, 3):
            raise ValueError(f"controller velocity must have shape ({m.controller_count}, 3) or "
                             f"({m.world_count}, {m.controller_count}, 3), got {v.shape}")
        if not np.isfinite(v).all():
            raise ValueError("controller velocity contains non-finite values")
        self.controller_qd.assign(np.ascontiguousarray(v).reshape(-1, 3))

    def _slots(self, controller: int, world: int | None):
        m = self.model
        if not 0 <= controller < m.controller_count:
            raise ValueError(f"controller {controller} does not exist (model has {m.controller_count})")
        worlds = range(m.world_count) if world is None else [world]
        cap = m.attach_capacity
        return [((w * m.controller_count + controller) * cap) for w in worlds], worlds

    def attach(self, state: State, *, controller: int, radius: float | None = None,
               max_neighbours: int | None = None, world: int | None = None) -> int:
        """Grasp: attach ``controller`` to the particles within ``radius`` of it in ``state``.

        Rest lengths are the current distances. Returns the number of particles attached (summed
        over the worlds). Replaces the controller's previous attachments.
        """
        m = self.model
        radius = m.params.controller_radius if radius is None else radius
        k = min(m.params.controller_max_neighbours if max_neighbours is None else max_neighbours, m.attach_capacity)
        q = state.positions()
        cq = state.controller_positions()
        ap, ar = self.attach_particle.numpy(), self.attach_rest.numpy()
        starts, worlds = self._slots(controller, world)
        total = 0
        for start, w in zip(starts, worlds):
            d = np.linalg.norm(q[w] - cq[w, controller], axis=1)
            idx = np.argsort(d)[:k]
            idx = idx[d[idx] <= radius]
            ap[start:start + m.attach_capacity] = -1
            ap[start:start + len(idx)] = idx
            ar[start:start + len(idx)] = np.maximum(d[idx], 1e-4)
            total += len(idx)
        self.attach_particle.assign(ap)
        self.attach_rest.assign(ar)
        return total

    def detach(self, *, controller: int, world: int | None = None) -> None:
        """Release: remove every spring of ``controller`` (in one world or all)."""
        ap = self.attach_particle.numpy()
        starts, _ = self._slots(controller, world)
        for start in starts:
            ap[start:start + self.model.attach_capacity] = -1
        self.attach_particle.assign(ap)

    def attached_particles(self, controller: int, world: int = 0) -> np.ndarray:
        """Indices of the particles ``controller`` holds in ``world``."""
        (start,), _ = self._slots(controller, world)
        ap = self.attach_particle.numpy()[start:start + self.model.attach_capacity]
        return ap[ap >= 0]

    def assign(self, other: "Control") -> None:
        wp.copy(self.controller_qd, other.controller_qd)
        wp.copy(self.attach_particle, other.attach_particle)
        wp.copy(self.attach_rest, other.attach_rest)
