"""The Taichi backend: the kernels of ``kernels/taichi`` on ``ti.cpu`` (multi-threaded) or ``ti.cuda``.

The model, state and control stay physflow's (Warp arrays); the backend keeps Taichi ndarrays
of the same data and copies the state in and out once per ``simulate_frame`` call (once per
``step`` call), never per substep. Taichi is initialised lazily, once per process, on the
device of the first model; asking for another architecture later raises ``RuntimeError``.
A backend frees its Taichi arrays when it is collected (Taichi itself frees only scalar ones).
"""

from __future__ import annotations

import math
import os
import weakref

import numpy as np

from physflow.kernels.reference import controller_stiffness as _controller_stiffness

from physflow.sim.backends.gather import spring_csr
from physflow.sim.model import Control, SpringMassModel, State
from physflow.sim.solver import register_backend

MODES = ("lanes", "gather", "eager", "ranges")
LANE_WIDTHS = (1, 2, 4, 8, 16)
_initialised_arch: list[str] = []  # the Taichi arch of this process ("cpu" or "cuda"), set once


def init_taichi(device) -> str:
    """Initialise Taichi for a Warp ``device`` (cpu -> ti.cpu, cuda:0 -> ti.cuda) once per process.

    Returns the arch name. Raises ``RuntimeError`` if Taichi already runs on another arch and
    ``ValueError`` for a CUDA ordinal other than 0 (Taichi uses the first visible GPU).
    """
    import taichi as ti

    want = "cuda" if device.is_cuda else "cpu"
    if device.is_cuda and device.ordinal != 0:
        raise ValueError(f"the taichi backend runs on the first visible GPU only, got device {device}; "
                         "select the GPU with CUDA_VISIBLE_DEVICES instead")
    if not _initialised_arch:
        runtime = ti.lang.impl.get_runtime()
        if runtime.prog is not None:  # someone called ti.init already: adopt its arch
            _initialised_arch.append(str(ti.lang.impl.current_cfg().arch).split(".")[-1])
        else:
            ti.init(arch=ti.cuda if want == "cuda" else ti.cpu, default_fp=ti.f32, default_ip=ti.i32,
                    log_level=ti.WARN, offline_cache=True)
            _initialised_arch.append(want)
    have = _initialised_arch[0]
    if have != want:
        raise RuntimeError(f"Taichi is already initialised on '{have}' in this process and cannot also run on "
                           f"'{want}' (device {device}); use one device per process for the taichi backend")
    return have


def _vector_ndarray(ti, owned: list, width: int, n: int):
    """An ndarray of ``n`` (at least 1) vectors of ``width`` floats, recorded in ``owned`` to be freed."""
    nd = ti.Vector.ndarray(width, ti.f32, max(n, 1))
    owned.append(nd)
    return nd


def _free_vector_ndarrays(prog, arrays: list) -> None:
    """Free the device memory of Taichi vector ndarrays (made under ``prog``).

    Taichi 1.7 frees a scalar ndarray when Python collects it, but ``VectorNdarray`` has no
    ``__del__``: without this each backend's state arrays stay allocated until the process ends.
    A class that frees itself, or a program that was reset meanwhile, is left alone.
    """
    from taichi.lang import impl

    runtime = impl.get_runtime()
    if runtime is None or runtime.prog is not prog:
        return
    for nd in arrays:
        if getattr(type(nd), "__del__", None) is None:
            prog.delete_ndarray(nd.arr)
    arrays.clear()


def _nd(ti, dtype, values: np.ndarray, fill):
    """An ndarray holding ``values`` (at least one element: Taichi has no empty ndarrays)."""
    arr = np.asarray(values)
    if arr.shape[0] == 0:
        arr = np.full((1,) + arr.shape[1:], fill, dtype=arr.dtype)
    nd = ti.ndarray(dtype, arr.shape)
    nd.from_numpy(np.ascontiguousarray(arr))
    return nd


def _refuse_boxes_in_lanes(params) -> None:
    if params.boxes:
        raise ValueError(f"taichi mode='lanes' does not run box obstacles (SimParams.boxes holds {len(params.boxes)}); "
                         "use mode 'gather', 'ranges' or 'eager'")


def default_lanes(world_count: int) -> int:
    """Widest lane count (<= 16) that still gives each CPU core a chunk of worlds."""
    cores = max(os.cpu_count() or 1, 1)
    for width in reversed(LANE_WIDTHS):
        if world_count >= width * cores:
            return width
    return 1


def to_lanes(x: np.ndarray, lanes: int) -> np.ndarray:
    """(B, n, 3) -> (3, chunks·n, lanes): world b goes to chunk b // lanes, lane b % lanes (padded by copies)."""
    B, n, _ = x.shape
    chunks = -(-B // lanes)
    pad = np.concatenate([x, np.broadcast_to(x[:1], (chunks * lanes - B, n, 3))]) if chunks * lanes > B else x
    return np.ascontiguousarray(pad.reshape(chunks, lanes, n, 3).transpose(3, 0, 2, 1).reshape(3, chunks * n, lanes))


def from_lanes(parts, world_count: int, n: int) -> np.ndarray:
    """Inverse of ``to_lanes``: three (chunks·n, lanes) arrays -> (B·n, 3)."""
    x = np.stack(parts)  # (3, chunks·n, lanes)
    chunks, lanes = x.shape[1] // n, x.shape[2]
    x = x.reshape(3, chunks, n, lanes).transpose(1, 3, 2, 0).reshape(chunks * lanes, n, 3)
    return np.ascontiguousarray(x[:world_count].reshape(-1, 3))


@register_backend("taichi")
class TaichiBackend:
    """Taichi kernels of ``kernels/taichi``.

    mode:
        "lanes": one launch per frame; the worlds of a chunk are the lanes of Taichi vectors (SIMD)
            and a thread runs a chunk through every substep (``kernels/taichi/lanes.py``);
            deterministic; no particle collision. The CPU fast path.
        "gather": one launch per substep, a thread per particle (controllers, CSR gather of the
            springs, drag, ground); deterministic; no particle collision. The GPU path.
        "eager": one launch per effect, the springs scattered with atomic adds (as Warp's eager),
            with particle collision on a hashed grid rebuilt per frame.
        "ranges": one launch per frame; each world's particles split into ``threads`` contiguous
            ranges, a CPU thread each, one spin barrier per substep (``kernels/taichi/ranges.py``);
            deterministic; no particle collision; CPU only. The fast path for fewer worlds than cores.
        Default: "eager" with particle collision, else "gather" on CUDA and on CPU "ranges" for
        fewer worlds than cores, "lanes" otherwise ("gather" with boxes: "lanes" has none).
    lanes: worlds per chunk in mode "lanes" (1, 2, 4, 8 or 16); default: the widest that still
        gives every CPU core a chunk.
    threads: threads of mode "ranges"; default: Taichi's CPU thread count (the core count), at
        most one per 128 particles of a world (narrower ranges are mostly crossing springs).
    """

    def __init__(self, model: SpringMassModel, *, mode: str | None = None, lanes: int | None = None,
                 threads: int | None = None):
        p = model.params
        if mode is None:
            cpu = "ranges" if model.world_count < (os.cpu_count() or 1) else ("gather" if p.boxes else "lanes")
            mode = "eager" if p.particle_collision else ("gather" if model.device.is_cuda else cpu)
        if mode not in MODES:
            raise ValueError(f"unknown taichi mode {mode!r}; choose one of {MODES}")
        if mode == "lanes":
            _refuse_boxes_in_lanes(p)
        if lanes is not None and (mode != "lanes" or lanes not in LANE_WIDTHS):
            raise ValueError(f"lanes={lanes!r} needs mode='lanes' and one of {LANE_WIDTHS}")
        if threads is not None and (mode != "ranges" or threads < 1):
            raise ValueError(f"threads={threads!r} needs mode='ranges' and at least 1")
        if mode == "ranges" and model.device.is_cuda:
            raise ValueError("taichi mode='ranges' runs on the CPU only; use mode='gather' on CUDA")
        if mode in ("lanes", "gather", "ranges") and p.particle_collision:
            raise ValueError(f"taichi mode={mode!r} does not run particle collision ({p.collision_switches}); "
                             "use mode='eager'")
        self.arch = init_taichi(model.device)
        import taichi as ti

        from physflow.kernels.taichi import fused, grid, lanes as lanes_kernels, spring_mass

        self._K, self._F, self._G, self._L, self._ti = spring_mass, fused, grid, lanes_kernels, ti
        self.model, self.mode = model, mode
        B, N, C = model.world_count, model.particle_count, model.controller_count
        h = model.host_arrays()
        owned: list = []
        weakref.finalize(self, _free_vector_ndarrays, ti.lang.impl.get_runtime().prog, owned)
        vec3 = lambda n: _vector_ndarray(ti, owned, 3, n)  # noqa: E731
        self._q = [vec3(B * N) for _ in range(2)]
        self._qd = [vec3(B * N) for _ in range(2)]
        self._cq = [vec3(B * C) for _ in range(2)]
        self._cqd = vec3(B * C)
        self._f, self._v, self._v2 = (vec3(B * N) for _ in range(3))
        self._attach_particle = _nd(ti, ti.i32, model._attach_particle0, -1)
        self._attach_rest = _nd(ti, ti.f32, model._attach_rest0.astype(np.float32), 1.0)
        self._springs = _nd(ti, ti.i32, h["spring_indices"].astype(np.int32).reshape(-1, 2), 0)
        self._rest = _nd(ti, ti.f32, h["spring_rest_length"].astype(np.float32), 1.0)
        self._log_y = _nd(ti, ti.f32, h["spring_log_stiffness"].astype(np.float32), -1e30)  # dummy: pruned
        self._stiffness = _nd(ti, ti.f32, np.zeros(model.spring_count, np.float32), 0.0)
        self._spring_k = _nd(ti, ti.f32, np.zeros(model.spring_count, np.float32), 0.0)
        offsets, partner, entry = spring_csr(h["spring_indices"], N)
        self._offsets = _nd(ti, ti.i32, offsets, 0)
        self._partner = _nd(ti, ti.i32, partner, 0)
        self._entry = _nd(ti, ti.i32, entry, 0)
        self._inv_mass = _nd(ti, ti.f32, h["particle_inv_mass"].astype(np.float32), 1.0)
        self._box_key, self._box_count = None, 0
        self._box_lower, self._box_upper = vec3(len(p.boxes)), vec3(len(p.boxes))
        self._object = _nd(ti, ti.i32, h["particle_object"].astype(np.int32), 0)
        if p.particle_collision:
            table = 1 << max(10, int(math.ceil(math.log2(2 * B * N))))
            self._cell_start, self._cell_count, self._cell_cursor = (ti.ndarray(ti.i32, table) for _ in range(3))
            self._cell_particles = ti.ndarray(ti.i32, B * N)
            self._rest_q = vec3(N)
            self._rest_q.from_numpy(model.rest_positions.astype(np.float32))
        if mode == "lanes":
            self._lanes = lanes or default_lanes(B)
            chunks = -(-B // self._lanes)
            self._chunks = chunks
            vec = lambda n: _vector_ndarray(ti, owned, self._lanes, n)  # noqa: E731
            self._lane_q = [vec(chunks * N) for _ in range(6)]   # qx, qy, qz, vx, vy, vz
            self._lane_f = [vec(chunks * N) for _ in range(3)]
            self._lane_c = [vec(chunks * C) for _ in range(6)]   # controller x, y, z, vx, vy, vz
            cap = model.attach_capacity
            self._lane_attach = ti.ndarray(ti.i32, max(chunks * C * cap * self._lanes, 1))
            self._lane_rest = ti.ndarray(ti.f32, max(chunks * C * cap * self._lanes, 1))
        if mode == "ranges":
            from physflow.sim.backends.taichi_ranges import RangesFrame

            pool = ti.lang.impl.current_cfg().cpu_max_num_threads
            if (threads or 1) > pool:
                raise ValueError(f"threads={threads} exceeds Taichi's CPU thread pool ({pool} threads)")
            self._ranges = RangesFrame(self, threads or min(pool, max(1, model.particle_count // 128)))

    # -- boundary: physflow arrays <-> Taichi ndarrays ----------------------------------------
    def boxes(self) -> tuple:
        """(lower, upper, count) of ``params.boxes`` as Taichi arrays [m], refilled when the boxes change."""
        p = self.model.params
        if self._box_key != p.boxes:
            if len(p.boxes) > self._box_lower.shape[0]:
                raise ValueError(f"this taichi backend was built for {self._box_lower.shape[0]} box(es); "
                                 f"SimParams.boxes now holds {len(p.boxes)}: build a new Solver")
            for nd, corners in zip((self._box_lower, self._box_upper), p.box_bounds()):
                pad = np.zeros((nd.shape[0], 3), np.float32)
                pad[:len(corners)] = corners
                nd.from_numpy(pad)
            self._box_key, self._box_count = p.boxes, len(p.boxes)
        return self._box_lower, self._box_upper, self._box_count

    def _load(self, state: State, control: Control) -> None:
        m = self.model
        self._q[0].from_numpy(state.particle_q.numpy())
        self._qd[0].from_numpy(state.particle_qd.numpy())
        if m.controller_count:
            self._cq[0].from_numpy(state.controller_q.numpy())
            self._cqd.from_numpy(control.controller_qd.numpy())
            self._attach_particle.from_numpy(control.attach_particle.numpy())
            self._attach_rest.from_numpy(control.attach_rest.numpy())
        if m.spring_count:  # log Y may be changed between frames (identification)
            self._log_y.from_numpy(m.spring_log_stiffness.numpy())
        p = m.params
        self._K.compute_spring_stiffness(self._log_y, self._rest, p.spring_Y_min, p.spring_Y_max, self._stiffness,
                                         self._spring_k)
        if p.particle_collision:
            self._G.build_grid(self._q[0], p.collision_dist, m.particle_count, self._cell_start, self._cell_count,
                               self._cell_cursor, self._cell_particles)

    def _frame_lanes(self, state: State, control: Control, substeps: int) -> None:
        """Pack state and control into lanes, run the frame kernel, unpack into ``state``."""
        m, p = self.model, self.model.params
        _refuse_boxes_in_lanes(p)  # the params may have been replaced since the backend was built
        B, N, C, L = m.world_count, m.particle_count, m.controller_count, self._lanes
        for k, arr in enumerate((state.particle_q, state.particle_qd)):
            packed = to_lanes(arr.numpy().reshape(B, N, 3), L)
            for d in range(3):
                self._lane_q[3 * k + d].from_numpy(packed[d])
        if C:
            for k, arr in enumerate((state.controller_q, control.controller_qd)):
                packed = to_lanes(arr.numpy().reshape(B, C, 3), L)
                for d in range(3):
                    self._lane_c[3 * k + d].from_numpy(packed[d])
            cap = m.attach_capacity
            for nd, src, fill in ((self._lane_attach, control.attach_particle, -1),
                                  (self._lane_rest, control.attach_rest, 1)):
                a = src.numpy().reshape(B, C * cap)
                a = np.concatenate([a, np.full((self._chunks * L - B, C * cap), fill, a.dtype)])
                nd.from_numpy(np.ascontiguousarray(a.reshape(self._chunks, L, C * cap).transpose(0, 2, 1)).ravel())
        if m.spring_count:
            self._log_y.from_numpy(m.spring_log_stiffness.numpy())
        self._K.compute_spring_stiffness(self._log_y, self._rest, p.spring_Y_min, p.spring_Y_max, self._stiffness,
                                         self._spring_k)
        cy = _controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
        g = p.gravity
        self._L.simulate_frame_lanes(
            L, substeps, p.dt, *self._lane_q, *self._lane_c, self._springs, self._spring_k, self._stiffness,
            self._lane_attach, self._lane_rest, cy, p.controller_velocity_scale, self._inv_mass, p.dashpot_damping,
            g[0], g[1], g[2],
            math.exp(-p.dt * p.drag_damping), p.ground_height, p.ground_elasticity, p.ground_friction, N, C,
            *self._lane_f)
        state.particle_q.assign(from_lanes([a.to_numpy() for a in self._lane_q[:3]], B, N))
        state.particle_qd.assign(from_lanes([a.to_numpy() for a in self._lane_q[3:]], B, N))
        if C:
            state.controller_q.assign(from_lanes([a.to_numpy() for a in self._lane_c[:3]], B, C))

    def _store(self, state: State, slot: int) -> None:
        state.particle_q.assign(self._q[slot].to_numpy())
        state.particle_qd.assign(self._qd[slot].to_numpy())
        if self.model.controller_count:
            state.controller_q.assign(self._cq[slot].to_numpy())

    # -- the Solver backend interface ----------------------------------------------------------
    def step(self, state_in: State, state_out: State, control: Control, dt: float) -> None:
        self._load(state_in, control)
        self._substep(0, 1, float(dt))
        self._store(state_out, 1)

    def simulate_frame(self, state: State, control: Control, substeps: int) -> None:
        if self.mode == "lanes":
            self._frame_lanes(state, control, substeps)
            return
        if self.mode == "ranges":
            self._ranges.run(state, control, substeps)
            return
        self._load(state, control)
        a = 0
        for _ in range(substeps):
            self._substep(a, 1 - a, self.model.params.dt)
            a = 1 - a
        self._store(state, a)

    def _substep(self, a: int, b: int, dt: float) -> None:
        m, p, K = self.model, self.model.params, self._K
        cy = _controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
        drag = math.exp(-dt * p.drag_damping)
        g = self._ti.Vector(list(p.gravity), dt=self._ti.f32)
        N, C = m.particle_count, m.controller_count
        if self.mode in ("lanes", "gather", "ranges"):  # a lone substep (``step``) runs as "gather"
            self._F.simulate_substep_gather(
                dt, self._q[a], self._qd[a], self._cq[a], self._cqd, self._offsets, self._partner, self._entry,
                self._spring_k, self._stiffness, self._attach_particle, self._attach_rest, cy,
                p.controller_velocity_scale, self._inv_mass,
                p.dashpot_damping, g, drag, p.ground_height, p.ground_elasticity, p.ground_friction, *self.boxes(),
                N, C, self._f, self._q[b], self._qd[b], self._cq[b])
            return
        K.move_controllers(self._cq[a], self._cqd, dt, self._cq[b])
        self._f.fill(0.0)
        K.eval_springs(self._q[a], self._qd[a], self._springs, self._spring_k, self._stiffness, p.dashpot_damping, N,
                       self._f)
        K.eval_controller_springs(self._q[a], self._qd[a], self._cq[b], self._cqd, self._attach_particle,
                                  self._attach_rest, cy, p.dashpot_damping, p.controller_velocity_scale, N, C, self._f)
        K.integrate_velocity(self._qd[a], self._f, self._inv_mass, N, g, dt, drag, self._v)
        v = self._v
        if p.particle_collision:
            K.eval_particle_collisions(self._cell_start, self._cell_count, self._cell_particles, p.collision_dist,
                                       self._q[a], self._v, self._object, self._inv_mass, N, p.collision_dist,
                                       p.object_elasticity, p.object_friction, self._rest_q, int(p.self_collision),
                                       p.self_collision_rest_dist, self._v2)
            v = self._v2
        K.integrate_ground(self._q[a], v, p.ground_height, p.ground_elasticity, p.ground_friction, dt, *self.boxes(),
                           self._q[b], self._qd[b])
