"""The "warp-gather" backend: Warp kernels with the deterministic CSR gather of the springs.

Same physics and modes ("graph", "eager") as the "warp" backend, but no atomics anywhere in a
substep: each particle sums its own springs (``kernels/warp/gather.py``) and the controller
springs run one thread per world. Two runs give identical bits on CPU and GPU.
"""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from physflow.kernels.reference import controller_stiffness as _controller_stiffness
from physflow.kernels.warp import gather as G
from physflow.kernels.warp import spring_mass as K

from physflow.sim.backends.warp import WarpBackend
from physflow.sim.model import Control, SpringMassModel, State
from physflow.sim.solver import register_backend

GATHER_MODES = ("graph", "eager")


def spring_csr(spring_indices, particle_count: int):
    """CSR adjacency of the springs: per particle, its partners and spring ids in spring order.

    Args:
        spring_indices: (S, 2) int pairs (i, j).
        particle_count: N.
    Returns:
        offsets (N+1,) int32, partner (2S,) int32, entry_spring (2S,) int32: particle i owns
        entries offsets[i]..offsets[i+1]; entry e is the spring entry_spring[e] to partner[e].
    """
    sp = np.asarray(spring_indices, dtype=np.int64).reshape(-1, 2)
    S = len(sp)
    owner = np.concatenate([sp[:, 0], sp[:, 1]])
    partner = np.concatenate([sp[:, 1], sp[:, 0]])
    spring = np.concatenate([np.arange(S), np.arange(S)])
    order = np.lexsort((spring, owner))  # by owner, then by spring id: a fixed order
    counts = np.bincount(owner, minlength=particle_count)
    offsets = np.concatenate([[0], np.cumsum(counts)]).astype(np.int32)
    return offsets, partner[order].astype(np.int32), spring[order].astype(np.int32)


@register_backend("warp-gather")
class WarpGatherBackend(WarpBackend):
    """Warp per-effect kernels with the gather spring kernel.

    mode: "graph" (one frame captured and replayed: a CUDA graph or Warp's CPU replay; default)
        or "eager" (launches from Python; differentiable with ``wp.Tape``).
    """

    def __init__(self, model: SpringMassModel, *, mode: str | None = None):
        mode = mode or "graph"
        if mode not in GATHER_MODES:
            raise ValueError(f"unknown warp-gather mode {mode!r}; choose one of {GATHER_MODES}")
        super().__init__(model, mode=mode)
        offsets, partner, entry = spring_csr(model.spring_indices.numpy(), model.particle_count)
        d = model.device
        self._offsets = wp.array(offsets, dtype=wp.int32, device=d)
        self._partner = wp.array(partner, dtype=wp.int32, device=d)
        self._entry = wp.array(entry, dtype=wp.int32, device=d)

    def _substep(self, a: State, b: State, control: Control, dt: float) -> None:
        m, p, d = self.model, self.model.params, self.model.device
        B, N = m.world_count, m.particle_count
        self._f.zero_()
        if m.controller_count:
            wp.launch(K.move_controllers, dim=B * m.controller_count, device=d,
                      inputs=[a.controller_q, control.controller_qd, dt], outputs=[b.controller_q])
            cy = _controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
            wp.launch(G.eval_controller_springs_per_world, dim=B, device=d,
                      inputs=[a.particle_q, a.particle_qd, b.controller_q, control.controller_qd,
                              control.attach_particle, control.attach_rest, cy, p.dashpot_damping,
                              p.controller_velocity_scale, N, m.controller_count], outputs=[self._f])
        csr = [self._offsets, self._partner, self._entry, self._spring_k, self._stiffness, p.dashpot_damping, N]
        drag = math.exp(-dt * p.drag_damping)
        g = wp.vec3(*p.gravity)
        if self._grid is None:
            wp.launch(G.integrate_gather, dim=B * N, device=d,
                      inputs=[a.particle_q, a.particle_qd, *csr, self._f, m.particle_inv_mass, g, dt, drag,
                              p.ground_height, p.ground_elasticity, p.ground_friction, *m.box_arrays()],
                      outputs=[b.particle_q, b.particle_qd])
            return
        wp.launch(G.eval_springs_gather, dim=B * N, device=d, inputs=[a.particle_q, a.particle_qd, *csr],
                  outputs=[self._f])
        wp.launch(K.integrate_velocity, dim=B * N, device=d,
                  inputs=[a.particle_qd, self._f, m.particle_inv_mass, N, g, dt, drag], outputs=[self._v])
        wp.launch(K.eval_particle_collisions, dim=B * N, device=d, inputs=self.collision_inputs(a, self._v),
                  outputs=[self._v2])
        wp.launch(K.integrate_ground, dim=B * N, device=d,
                  inputs=[a.particle_q, self._v2, p.ground_height, p.ground_elasticity, p.ground_friction, dt,
                          *m.box_arrays()], outputs=[b.particle_q, b.particle_qd])
