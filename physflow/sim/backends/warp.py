"""The Warp backend: per-effect kernels (eager or graph-captured), the fused CPU frame kernel and
the tiled frame kernel (a block per world, particles in shared memory)."""

from __future__ import annotations

import math

import numpy as np
import warp as wp

from physflow.kernels.reference import controller_stiffness as _controller_stiffness
from physflow.kernels.warp import spring_mass as K
from physflow.kernels.warp.fused import simulate_frame_fused
from physflow.kernels.warp.tiled import TiledFrame

from physflow.sim.model import Control, SpringMassModel, State
from physflow.sim.solver import register_backend

MODES = ("fused", "graph", "eager", "tiled")
CUDA_DEFAULT_MODE = "graph"  # the mode a CUDA model gets when none is named (and particle collision is off)


@register_backend("warp")
class WarpBackend:
    """Warp kernels of ``kernels/warp``.

    mode:
        "eager": launch the per-effect kernels each substep (differentiable with ``wp.Tape``);
        "graph": the same launches, one frame captured as a graph (CUDA graph, or Warp's CPU
            replay) and replayed;
        "fused": one launch per frame, a thread per world looping over substeps (fastest on CPU;
            no particle collision).
        "tiled": one launch per frame, a block of ``block_dim`` threads per world with the
            world's particles in shared memory (``kernels/warp/tiled.py``; no particle collision).
        Default: "fused" on CPU without particle collision, "graph" on CUDA, else "eager".
    block_dim, row_width, min_blocks_per_sm, split: "tiled" mode only: threads per world
        (default: split x the particle count rounded up to a multiple of 32, at most 1024, on
        CUDA; 1 on CPU unless ``wp.config.enable_cpu_blocks``), floats per particle in the state
        tile (6 or 7), a CUDA launch bound capping registers, and threads per particle (1 or 2;
        see ``kernels/warp/tiled.py``).
    """

    def __init__(self, model: SpringMassModel, *, mode: str | None = None, block_dim: int | None = None,
                 row_width: int | None = None, min_blocks_per_sm: int | None = None, split: int | None = None):
        p = model.params
        if mode is None:
            if model.device.is_cuda:
                mode = "graph" if p.particle_collision else CUDA_DEFAULT_MODE
            else:
                mode = "eager" if p.particle_collision else "fused"
        if mode not in MODES:
            raise ValueError(f"unknown warp mode {mode!r}; choose one of {MODES}")
        if mode in ("fused", "tiled") and p.particle_collision:
            raise ValueError(f"warp mode={mode!r} does not run particle collision ({p.collision_switches}); "
                             "use mode='eager' or 'graph'")
        tiled_options = {"block_dim": block_dim, "row_width": row_width, "min_blocks_per_sm": min_blocks_per_sm,
                         "split": split}
        tiled_options = {k: v for k, v in tiled_options.items() if v is not None}
        if tiled_options and mode != "tiled":
            raise ValueError(f"{', '.join(tiled_options)} apply to mode='tiled' only, not {mode!r}")
        self.model = model
        self.mode = mode
        d = model.device
        n = model.world_count * model.particle_count
        self._f = wp.zeros(n, dtype=wp.vec3, device=d, requires_grad=model.requires_grad)
        self._v = wp.zeros(n, dtype=wp.vec3, device=d, requires_grad=model.requires_grad)
        self._v2 = wp.zeros(n, dtype=wp.vec3, device=d, requires_grad=model.requires_grad)
        self._stiffness = wp.zeros(model.spring_count, dtype=float, device=d, requires_grad=model.requires_grad)
        self._spring_k = wp.zeros(model.spring_count, dtype=float, device=d, requires_grad=model.requires_grad)
        self._grid = None
        if p.particle_collision:
            self._grid = wp.HashGrid(128, 128, 128, device=d)
            self._rest_q = wp.array(model.rest_positions.astype(np.float32), dtype=wp.vec3, device=d)
        self._scratch: State | None = None
        self._graphs: dict = {}
        self._tiled = TiledFrame(model, **tiled_options) if mode == "tiled" else None

    # -- one substep -------------------------------------------------------------------------
    def update_stiffness(self) -> None:
        """Effective spring Y from log Y (constant within a frame; recomputed per frame)."""
        p, m = self.model.params, self.model
        if m.spring_count:
            wp.launch(K.compute_spring_stiffness, dim=m.spring_count, device=m.device,
                      inputs=[m.spring_log_stiffness, m.spring_rest_length, p.spring_Y_min, p.spring_Y_max],
                      outputs=[self._stiffness, self._spring_k])

    def step(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        self.update_stiffness()
        if self._grid is not None:
            self._grid.build(state_in.particle_q, self.model.params.collision_dist)
        self._substep(state_in, state_out, control, dt)

    def _substep(self, a: State, b: State, control: Control, dt: float) -> None:
        m, p, d = self.model, self.model.params, self.model.device
        B, N = m.world_count, m.particle_count
        if m.controller_count:
            wp.launch(K.move_controllers, dim=B * m.controller_count, device=d,
                      inputs=[a.controller_q, control.controller_qd, dt], outputs=[b.controller_q])
        self._f.zero_()
        if m.spring_count:
            wp.launch(K.eval_springs, dim=(B, m.spring_count), device=d,
                      inputs=[a.particle_q, a.particle_qd, m.spring_indices, self._spring_k, self._stiffness,
                              p.dashpot_damping, N], outputs=[self._f])
        if m.controller_count:
            cy = _controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
            wp.launch(K.eval_controller_springs, dim=len(control.attach_particle), device=d,
                      inputs=[a.particle_q, a.particle_qd, b.controller_q, control.controller_qd,
                              control.attach_particle, control.attach_rest, cy, p.dashpot_damping,
                              p.controller_velocity_scale, N, m.controller_count], outputs=[self._f])
        drag = math.exp(-dt * p.drag_damping)
        wp.launch(K.integrate_velocity, dim=B * N, device=d,
                  inputs=[a.particle_qd, self._f, m.particle_inv_mass, N, wp.vec3(*p.gravity), dt, drag],
                  outputs=[self._v])
        v = self._v
        if self._grid is not None:
            wp.launch(K.eval_particle_collisions, dim=B * N, device=d,
                      inputs=self.collision_inputs(a, self._v), outputs=[self._v2])
            v = self._v2
        wp.launch(K.integrate_ground, dim=B * N, device=d,
                  inputs=[a.particle_q, v, p.ground_height, p.ground_elasticity, p.ground_friction, dt,
                          *m.box_arrays()], outputs=[b.particle_q, b.particle_qd])

    def collision_inputs(self, a: State, v: wp.array) -> list:
        """The inputs of ``eval_particle_collisions`` for state ``a`` and velocities ``v``."""
        m, p = self.model, self.model.params
        return [self._grid.id, a.particle_q, v, m.particle_object, m.particle_inv_mass, m.particle_count,
                p.collision_dist, p.object_elasticity, p.object_friction, self._rest_q, int(p.self_collision),
                p.self_collision_rest_dist]

    # -- one frame ---------------------------------------------------------------------------
    def simulate_frame(self, state: State, control: Control, substeps: int) -> None:
        if self.mode == "fused":
            self._frame_fused(state, control, substeps)
        elif self.mode == "tiled":
            self.update_stiffness()
            self._tiled.launch(state, control, substeps, self._spring_k, self._stiffness)
        elif self.mode == "graph":
            key = (id(state), id(control), substeps)
            graph = self._graphs.get(key)
            if graph is None:
                self._frame_launches(state, control, substeps)  # also loads the modules before capture
                with wp.ScopedCapture(device=self.model.device) as cap:
                    self._frame_launches(state, control, substeps)
                graph = self._graphs[key] = cap.graph
                self._graph_refs = (state, control)  # keep captured buffers alive
                return
            wp.capture_launch(graph)
        else:
            self._frame_launches(state, control, substeps)

    def invalidate(self) -> None:
        """Forget captured graphs (after changing params or model arrays' identity)."""
        self._graphs.clear()

    def _frame_launches(self, state: State, control: Control, substeps: int) -> None:
        if self._scratch is None:
            self._scratch = self.model.state()
        self.update_stiffness()
        if self._grid is not None:
            self._grid.build(state.particle_q, self.model.params.collision_dist)
        a, b = state, self._scratch
        for _ in range(substeps):
            self._substep(a, b, control, self.model.params.dt)
            a, b = b, a
        if a is not state:
            state.assign(a)

    def _frame_fused(self, state: State, control: Control, substeps: int) -> None:
        m, p = self.model, self.model.params
        self.update_stiffness()
        cy = _controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
        wp.launch(simulate_frame_fused, dim=m.world_count, device=m.device,
                  inputs=[substeps, p.dt, state.particle_q, state.particle_qd, state.controller_q,
                          control.controller_qd, m.spring_indices, self._spring_k, self._stiffness,
                          control.attach_particle, control.attach_rest, cy, p.controller_velocity_scale,
                          m.particle_inv_mass,
                          p.dashpot_damping, wp.vec3(*p.gravity), math.exp(-p.dt * p.drag_damping),
                          p.ground_height, p.ground_elasticity, p.ground_friction, *m.box_arrays(),
                          m.particle_count, m.controller_count, self._f])
