"""Host side of the Taichi "ranges" mode (``kernels/taichi/ranges.py``): the spring tables of the
particle ranges, and one frame launch with the state copied in and out."""

from __future__ import annotations

import time
import warnings

import numpy as np

from physflow.kernels.reference import controller_stiffness as _controller_stiffness


def range_bounds(spring_indices, particle_count: int, threads: int) -> np.ndarray:
    """Contiguous particle ranges of about equal spring work (degree), (threads+1,) int32."""
    sp = np.asarray(spring_indices, dtype=np.int64).reshape(-1, 2)
    work = np.bincount(sp.ravel(), minlength=particle_count).astype(np.float64) + 1.0  # + integration
    cum = np.concatenate([[0.0], np.cumsum(work)])
    cuts = np.searchsorted(cum, np.linspace(0.0, cum[-1], threads + 1)[1:-1])
    return np.concatenate([[0], np.clip(cuts, 0, particle_count), [particle_count]]).astype(np.int32)


def range_tables(spring_indices, particle_count: int, bounds: np.ndarray):
    """Per particle i: the springs it owns whole (partner j > i in its range) then those crossing ranges.

    Returns offsets (N+1,), split (N,), partner (E,), entry_spring (E,) int32, in spring order
    within each part.
    """
    sp = np.asarray(spring_indices, dtype=np.int64).reshape(-1, 2)
    S = len(sp)
    owner_of = np.searchsorted(bounds, np.arange(particle_count), side="right") - 1
    lo, hi = sp.min(axis=1), sp.max(axis=1)
    same = owner_of[lo] == owner_of[hi]
    ids = np.arange(S)
    # whole springs at the lower end; crossing springs at both ends
    owner = np.concatenate([lo[same], sp[~same, 0], sp[~same, 1]])
    partner = np.concatenate([hi[same], sp[~same, 1], sp[~same, 0]])
    spring = np.concatenate([ids[same], ids[~same], ids[~same]])
    part = np.concatenate([np.zeros(same.sum(), np.int64), np.ones(2 * (~same).sum(), np.int64)])
    order = np.lexsort((spring, part, owner))
    counts = np.bincount(owner, minlength=particle_count)
    offsets = np.concatenate([[0], np.cumsum(counts)])
    whole = np.bincount(owner[part == 0], minlength=particle_count)
    split = offsets[:-1] + whole
    return (offsets.astype(np.int32), split.astype(np.int32), partner[order].astype(np.int32),
            spring[order].astype(np.int32))


class RangesFrame:
    """Runs frames of a model with ``simulate_frame_ranges``, its particles in ``threads`` ranges.

    Ranges that spin at a barrier while another process holds a core lose far more than they
    gain, so each frame runs on ``threads`` threads or on one (which computes the same bits),
    whichever ran faster per substep lately: the first frames time ``PROBE_SUBSTEPS`` substeps of
    each, and then every few frames (an interval that doubles while the choice holds) the first
    ``PROBE_SUBSTEPS`` substeps of a frame try the other.
    """

    PROBE_SUBSTEPS = 64
    PROBE_EVERY = (8, 512)  # first and longest interval between probes [frames]

    def __init__(self, backend, threads: int):
        ti, m = backend._ti, backend.model
        from physflow.kernels.taichi import ranges

        from physflow.sim.backends.taichi import _nd

        self._kernel, self._b, self.threads = ranges.simulate_frame_ranges, backend, threads
        sp, N, B, C = m.host_arrays()["spring_indices"], m.particle_count, m.world_count, m.controller_count
        bounds = range_bounds(sp, N, threads)
        offsets, split, partner, entry = range_tables(sp, N, bounds)
        nd = lambda dtype, a: _nd(ti, dtype, a, 0)
        self._bounds, self._offsets, self._split = nd(ti.i32, bounds), nd(ti.i32, offsets), nd(ti.i32, split)
        self._partner, self._entry = nd(ti.i32, partner), nd(ti.i32, entry)
        self._entry_k = ti.ndarray(ti.f32, max(len(entry), 1))
        self._entry_y = ti.ndarray(ti.f32, max(len(entry), 1))
        vec = lambda n: ti.Vector.ndarray(3, ti.f32, max(n, 1))
        self._q, self._qd, self._cq, self._cqd = vec(2 * B * N), vec(2 * B * N), vec(2 * B * C), vec(B * C)
        self._f = vec(B * N)
        self._sync = ti.ndarray(ti.i32, 2)
        self._reset()
        # seconds per substep last measured on `threads` threads and on one; the frame count to the next probe
        self.seconds = {threads: None, 1: None}
        self._compiled: set[int] = set()  # a variant's first launch compiles it: not timed
        self._interval = self._countdown = self.PROBE_EVERY[0]

    @property
    def active(self) -> int:
        """The thread count the next frame runs on (without a probe)."""
        t, one = self.seconds[self.threads], self.seconds[1]
        return self.threads if t is None or one is None or t <= one else 1

    def _reset(self) -> None:
        self._f.from_numpy(np.zeros((self._f.shape[0], 3), np.float32))
        self._sync.from_numpy(np.zeros(2, np.int32))
        self._sync_base = 0

    def run(self, state, control, substeps: int) -> None:
        b, m = self._b, self._b.model
        p, M, KB = m.params, m.world_count * m.particle_count, m.world_count * m.controller_count
        self._q.from_numpy(_two_slots(state.particle_q.numpy(), M))
        self._qd.from_numpy(_two_slots(state.particle_qd.numpy(), M))
        if KB:
            self._cq.from_numpy(_two_slots(state.controller_q.numpy(), KB))
            self._cqd.from_numpy(control.controller_qd.numpy())
            b._attach_particle.from_numpy(control.attach_particle.numpy())
            b._attach_rest.from_numpy(control.attach_rest.numpy())
        if m.spring_count:
            b._log_y.from_numpy(m.spring_log_stiffness.numpy())
        b._K.compute_spring_stiffness(b._log_y, b._rest, p.spring_Y_min, p.spring_Y_max, b._stiffness, b._spring_k)
        cy = _controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
        args = (b._spring_k, b._stiffness, self._entry_k, self._entry_y, b._attach_particle, b._attach_rest, cy,
                p.controller_velocity_scale, b._inv_mass, p.dashpot_damping, b._ti.Vector(list(p.gravity), dt=b._ti.f32),
                float(np.exp(-p.dt * p.drag_damping)), p.ground_height, p.ground_elasticity, p.ground_friction,
                *b.boxes(), m.particle_count, m.controller_count, self._f, self._sync)
        done, before = 0, self.active
        for threads, n in self._plan(substeps):
            if self._sync_base + threads * n >= 1 << 30:  # keep the int32 counter far from overflow
                self._reset()
            t0 = time.perf_counter()
            failed = self._kernel(threads, n, p.dt, self._sync_base, done % 2, self._q, self._qd, self._cq, self._cqd,
                                  self._bounds, self._offsets, self._split, self._partner, self._entry, *args)
            if threads in self._compiled:
                self.seconds[threads] = (time.perf_counter() - t0) / n
            self._compiled.add(threads)
            self._sync_base += threads * n
            if failed:  # a thread never ran: one thread from now on, this frame again from its start
                warnings.warn(f"taichi mode 'ranges': its {threads} threads did not run at the same time; "
                              "running on one thread from now on", RuntimeWarning, stacklevel=3)
                self._reset()
                self.seconds, self._countdown = {self.threads: float("inf"), 1: 0.0}, 1 << 62
                return self.run(state, control, substeps)
            done += n
        if self.active != before:
            self._interval = self.PROBE_EVERY[0]
        slot = substeps % 2
        state.particle_q.assign(self._q.to_numpy()[slot * M:(slot + 1) * M])
        state.particle_qd.assign(self._qd.to_numpy()[slot * M:(slot + 1) * M])
        if KB:
            state.controller_q.assign(self._cq.to_numpy()[slot * KB:(slot + 1) * KB])

    def _plan(self, substeps: int) -> list[tuple[int, int]]:
        """(threads, substeps) launches of one frame: a probe of the other count first when due."""
        active, k = self.active, self.PROBE_SUBSTEPS
        if self.threads == 1:
            return [(1, substeps)]
        if None in self.seconds.values():  # not both timed yet: short runs of each, the rest on one thread
            if substeps <= 2 * k:
                return [(1, substeps)]
            return [(1, k), (self.threads, k), (1, substeps - 2 * k)]
        self._countdown -= 1
        if self._countdown > 0 or substeps < 2 * k:
            return [(active, substeps)]
        other = 1 if active == self.threads else self.threads
        self._interval = min(2 * self._interval, self.PROBE_EVERY[1])
        self._countdown = self._interval
        return [(other, k), (active, substeps - k)]


def _two_slots(x: np.ndarray, n: int) -> np.ndarray:
    """(n, 3) -> (2n, 3): x in slot 0 (slot 1 is written before it is read)."""
    out = np.zeros((2 * max(n, 1), 3), np.float32)
    out[:n] = x
    return out

