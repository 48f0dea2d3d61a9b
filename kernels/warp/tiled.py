"""One frame per launch with each world's particles on chip: the GPU fast path ("tiled" mode).

A block of threads owns one world for a whole frame. Positions and velocities live in a
shared-memory tile, double-buffered by substep parity (read ``src``, write ``dst = 1 - src``),
so a substep needs a block barrier only after its writes. Spring forces are *gathered*: the
thread of particle i loops over i's springs in an ELL table (slot-major, so a warp's reads are
coalesced) and evaluates ``spring_force`` itself, so no two threads write the same force and no
atomics are needed for springs. Controller springs (few, and a particle may hang from several
controllers) are scattered with shared-memory atomics into a force tile.

The physics is the same ``wp.func``s as ``spring_mass.py`` and ``fused.py``; only the order of
the force sums differs (float32 rounding). Swapping i and j negates ``spring_force`` exactly,
so the force j receives is bit-for-bit minus the force i receives, as in the scatter kernels.

On CPU the same kernel runs with one lane per block (Warp's default) or, with
``wp.config.enable_cpu_blocks = True``, with ``block_dim`` cooperative fibers and real barriers,
which the tests use to exercise the barrier logic.
"""

from __future__ import annotations

import numpy as np
import warp as wp

from .spring_mass import PRUNED, box_contacts, drag_velocity, ground_position, ground_velocity, spring_force

__all__ = ["TiledFrame", "SpringTable", "frame_kernel", "fill_spring_table", "build_spring_slots", "default_block_dim",
           "ROW_WIDTHS"]



def build_spring_slots(spring_indices: np.ndarray, particle_count: int, multiple: int = 2):
    """Static ELL layout of the springs seen from each particle.

    Returns (slot_spring, slot_other, degree): int32 arrays of shape (slots, particle_count),
    (slots, particle_count) and (particle_count,). Column i lists i's springs (by spring id and
    other end), sorted by the other end; ``degree[i]`` is rounded up to a ``multiple`` (even) so
    the kernel can take two springs per iteration, and split them over threads; padding slots
    hold spring −1 and other end i itself (the spring (i, i) has zero length and so exactly
    zero force).
    """
    springs = np.asarray(spring_indices, dtype=np.int64).reshape(-1, 2)
    n = int(particle_count)
    ends = np.concatenate([springs[:, 0], springs[:, 1]])
    others = np.concatenate([springs[:, 1], springs[:, 0]])
    ids = np.concatenate([np.arange(len(springs))] * 2)
    order = np.lexsort((others, ends))
    ends, others, ids = ends[order], others[order], ids[order]
    count = np.bincount(ends, minlength=n)
    if multiple < 2 or multiple % 2:
        raise ValueError(f"multiple must be an even number >= 2, got {multiple}")
    degree = -(-count // multiple) * multiple
    slots = max(int(degree.max(initial=0)), multiple)
    slot_spring = np.full((slots, n), -1, dtype=np.int32)
    slot_other = np.tile(np.arange(n, dtype=np.int32), (slots, 1))
    start = np.concatenate([[0], np.cumsum(count)[:-1]])
    rank = np.arange(len(ends)) - start[ends]
    slot_spring[rank, ends] = ids
    slot_other[rank, ends] = others
    return slot_spring, slot_other, degree.astype(np.int32)


@wp.kernel(enable_backward=False)
def fill_spring_table(slot_spring: wp.array2d(dtype=wp.int32), slot_other: wp.array2d(dtype=wp.int32),
                      spring_k: wp.array(dtype=float), stiffness: wp.array(dtype=float),
                      other: wp.array2d(dtype=wp.int32), ky: wp.array2d(dtype=wp.vec2)):
    """Per-frame values of the ELL table: (k = Y/L [N/m], Y [N]); a pruned spring points at i itself."""
    s, i = wp.tid()
    sid = slot_spring[s, i]
    j = i
    k = float(0.0)
    y = float(0.0)
    if sid >= 0:
        if stiffness[sid] > PRUNED:
            j = slot_other[s, i]
            k = spring_k[sid]
            y = stiffness[sid]
    other[s, i] = j
    ky[s, i] = wp.vec2(k, y)


class SpringTable:
    """Device arrays of the ELL spring table of a model (static layout, per-frame values)."""

    def __init__(self, spring_indices: np.ndarray, particle_count: int, device, multiple: int = 2):
        slot_spring, slot_other, degree = build_spring_slots(spring_indices, particle_count, multiple)
        self.slots = slot_spring.shape[0]
        self.slot_spring = wp.array(slot_spring, dtype=wp.int32, device=device)
        self.slot_other = wp.array(slot_other, dtype=wp.int32, device=device)
        self.degree = wp.array(degree, dtype=wp.int32, device=device)
        self.other = wp.zeros(slot_spring.shape, dtype=wp.int32, device=device)
        self.ky = wp.zeros(slot_spring.shape, dtype=wp.vec2, device=device)

    def fill(self, spring_k: wp.array, stiffness: wp.array) -> None:
        wp.launch(fill_spring_table, dim=self.other.shape, device=self.other.device,
                  inputs=[self.slot_spring, self.slot_other, spring_k, stiffness],
                  outputs=[self.other, self.ky])


vec6 = wp.types.vector(length=6, dtype=float)
vec7 = wp.types.vector(length=7, dtype=float)


@wp.func
def pack6(x: wp.vec3, v: wp.vec3):
    return vec6(x[0], x[1], x[2], v[0], v[1], v[2])


@wp.func
def pack7(x: wp.vec3, v: wp.vec3):
    return vec7(x[0], x[1], x[2], v[0], v[1], v[2], 0.0)


@wp.func
def position6(r: vec6):
    return wp.vec3(r[0], r[1], r[2])


@wp.func
def velocity6(r: vec6):
    return wp.vec3(r[3], r[4], r[5])


@wp.func
def position7(r: vec7):
    return wp.vec3(r[0], r[1], r[2])


@wp.func
def velocity7(r: vec7):
    return wp.vec3(r[3], r[4], r[5])


ROW_WIDTHS = (6, 7)
_KERNELS: dict = {}


def frame_kernel(particle_slots: int, controller_slots: int, row_width: int = 7,
                 launch_bounds: tuple[int, int] | None = None, split: int = 1):
    """The frame kernel for tiles of ``particle_slots`` particles and ``controller_slots`` controllers.

    Tile shapes are compile-time constants, so one kernel is built (and cached) per size.
    row_width: floats per particle in the state tile: 6 (x, v) or 7 (x, v, pad; an odd stride
        spreads a warp's reads of neighbouring particles over all 32 shared-memory banks).
    launch_bounds: CUDA ``(threads, min blocks per SM)``, to cap registers (None: compiler's choice).
    split: threads per particle (1 or 2). With 2, the second half of the block sums the second
        half of each particle's springs and hands its partial force over through shared memory
        (one more barrier per substep, half the serial spring loop: for few worlds per GPU).
    """
    if split not in (1, 2):
        raise ValueError(f"split must be 1 or 2, got {split}")
    if row_width not in ROW_WIDTHS:
        raise ValueError(f"row_width must be one of {ROW_WIDTHS}, got {row_width}")
    key = (int(particle_slots), int(controller_slots), int(row_width), launch_bounds, int(split))
    if key not in _KERNELS:
        _KERNELS[key] = _make_frame_kernel(*key)
    return _KERNELS[key]


def _make_frame_kernel(NP: int, NC: int, width: int, launch_bounds, SPLIT: int):
    row = vec7 if width == 7 else vec6
    pack = pack7 if width == 7 else pack6
    position = position7 if width == 7 else position6
    velocity = velocity7 if width == 7 else velocity6
    extra = {} if launch_bounds is None else {"launch_bounds": tuple(launch_bounds)}
    NPART = NP if SPLIT > 1 else 1  # partial forces handed over between the threads of a particle

    @wp.kernel(enable_backward=False, module="unique", module_options={"fast_math": True}, **extra)
    def simulate_frame_tiled(
        substeps: int, dt: float,
        q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3),
        controller_q: wp.array(dtype=wp.vec3), controller_qd: wp.array(dtype=wp.vec3),
        degree: wp.array(dtype=wp.int32), other: wp.array2d(dtype=wp.int32), ky: wp.array2d(dtype=wp.vec2),
        attach_particle: wp.array(dtype=wp.int32), attach_rest: wp.array(dtype=float), controller_stiffness: float,
        controller_velocity_scale: float,
        inv_mass: wp.array(dtype=float), dashpot: float, gravity: wp.vec3, drag_factor: float,
        ground_height: float, elasticity: float, friction: float,
        box_lower: wp.array(dtype=wp.vec3), box_upper: wp.array(dtype=wp.vec3), box_count: int,
        particle_count: int, controller_count: int,
    ):
        """Advance world w (one block) by ``substeps`` substeps of dt [s], in place on q, qd, controller_q."""
        w, lane = wp.tid()
        nb = wp.block_dim()
        base = w * particle_count
        cbase = w * controller_count
        state = wp.tile_zeros(shape=(2, NP), dtype=row, storage="shared")
        fctrl = wp.tile_zeros(shape=(2, NP), dtype=wp.vec3, storage="shared")
        cpos = wp.tile_zeros(shape=(2, NC), dtype=wp.vec3, storage="shared")
        fpart = wp.tile_zeros(shape=NPART, dtype=wp.vec3, storage="shared")
        rounds = (particle_count + nb - 1) // nb
        parts = wp.min(SPLIT, nb)  # one lane per block (CPU default) cannot split a particle
        half = nb // parts
        prounds = (particle_count + half - 1) // half
        crounds = (controller_count + nb - 1) // nb
        capacity = int(0)
        if controller_count > 0:
            capacity = attach_particle.shape[0] // controller_q.shape[0]
        slot_count = controller_count * capacity
        srounds = (slot_count + nb - 1) // nb
        use_ctrl = slot_count > 0 and controller_stiffness > PRUNED

        # load the world into tile 0; controller positions for substep 0
        for r in range(rounds):
            p = lane + r * nb
            active = p < particle_count
            m = row()
            if active:
                m = pack(q[base + p], qd[base + p])
            wp.tile_scatter_masked(state, 0, wp.where(active, p, 0), m, active)
        for r in range(crounds):
            c = lane + r * nb
            active = c < controller_count
            x = wp.vec3(0.0)
            if active:
                x = controller_q[cbase + c] + controller_qd[cbase + c] * dt
            wp.tile_scatter_masked(cpos, 0, wp.where(active, c, 0), x, active)

        for step in range(substeps):
            src = step % 2
            dst = 1 - src
            # controller springs: scatter with shared atomics (a particle may hang from several)
            if use_ctrl:
                for r in range(srounds):
                    slot = lane + r * nb
                    p = int(-1)
                    if slot < slot_count:
                        p = attach_particle[cbase * capacity + slot]
                    force = wp.vec3(0.0)
                    if p >= 0:
                        c = slot // capacity
                        me = state[src, p]
                        force = spring_force(position(me), cpos[src, c], velocity(me),
                                             controller_qd[cbase + c] * controller_velocity_scale,
                                             controller_stiffness / attach_rest[cbase * capacity + slot],
                                             controller_stiffness, dashpot)
                    wp.tile_scatter_add(fctrl, src, wp.max(p, 0), force, p >= 0)
            # springs (gathered, two per iteration; SPLIT threads per particle) and the integration
            for r in range(prounds):
                h = lane // half  # which part of the particle's springs this thread sums
                p = lane - h * half + r * half
                active = p < particle_count and h < parts
                m = row()
                fsum = wp.vec3(0.0)
                xi = wp.vec3(0.0)
                vi = wp.vec3(0.0)
                if active:
                    me = state[src, p]
                    xi = position(me)
                    vi = velocity(me)
                    f0 = wp.vec3(0.0)
                    if h == 0:
                        f0 = fctrl[src, p]
                    f1 = wp.vec3(0.0)
                    deg = degree[p]
                    for s in range((h * deg) // parts, ((h + 1) * deg) // parts, 2):
                        a = state[src, other[s, p]]
                        b = state[src, other[s + 1, p]]
                        ka = ky[s, p]
                        kb = ky[s + 1, p]
                        f0 = f0 + spring_force(xi, position(a), vi, velocity(a), ka[0], ka[1], dashpot)
                        f1 = f1 + spring_force(xi, position(b), vi, velocity(b), kb[0], kb[1], dashpot)
                    fsum = f0 + f1
                if wp.static(SPLIT == 2):
                    handover = active and h == 1
                    wp.tile_scatter_masked(fpart, wp.where(handover, p, 0), fsum, handover)
                    active = active and h == 0
                    if active:
                        fsum = fsum + fpart[p]
                if active:
                    v0 = drag_velocity(vi, fsum, inv_mass[p], gravity, dt, drag_factor)
                    v1 = ground_velocity(xi, v0, ground_height, elasticity, friction, dt)
                    x1, v2 = box_contacts(xi, ground_position(xi, v0, v1, ground_height, dt), v1, box_lower,
                                          box_upper, box_count, elasticity, friction, dt)
                    m = pack(x1, v2)
                wp.tile_scatter_masked(state, dst, wp.where(active, p, 0), m, active)
                if use_ctrl:
                    wp.tile_scatter_masked(fctrl, dst, wp.where(active, p, 0), wp.vec3(0.0), active)
            if controller_count > 0:
                for r in range(crounds):
                    c = lane + r * nb
                    active = c < controller_count
                    x = wp.vec3(0.0)
                    if active:
                        x = cpos[src, c] + controller_qd[cbase + c] * dt
                    wp.tile_scatter_masked(cpos, dst, wp.where(active, c, 0), x, active)

        final = substeps % 2
        for r in range(rounds):
            p = lane + r * nb
            if p < particle_count:
                m = state[final, p]
                q[base + p] = position(m)
                qd[base + p] = velocity(m)
        for r in range(crounds):
            c = lane + r * nb
            if c < controller_count:
                controller_q[cbase + c] = cpos[1 - final, c]

    return simulate_frame_tiled

def default_block_dim(device, particle_count: int) -> int:
    """Threads per world: on CUDA one per particle (a multiple of 32, at most 1024); 1 on CPU.

    On CPU with ``wp.config.enable_cpu_blocks`` the same rule as CUDA applies but capped at 64
    fibers, which is enough to exercise the barriers.
    """
    lanes = min(1024, max(32, -(-int(particle_count) // 32) * 32))
    if wp.get_device(device).is_cuda:
        return lanes
    return min(lanes, 64) if wp.config.enable_cpu_blocks else 1


class TiledFrame:
    """Launches ``simulate_frame_tiled`` for a ``SpringMassModel``: one block per world.

    Raises ``ValueError`` when the world's tiles do not fit the device's shared memory.
    """

    def __init__(self, model, block_dim: int | None = None, row_width: int = 7,
                 min_blocks_per_sm: int | None = None, split: int = 1):
        self.model = model
        d = model.device
        if split not in (1, 2):
            raise ValueError(f"split must be 1 or 2, got {split}")
        self.block_dim = (min(1024, split * default_block_dim(d, model.particle_count)) if block_dim is None
                          else int(block_dim))
        if not 1 <= self.block_dim <= 1024:
            raise ValueError(f"block_dim must lie in [1, 1024], got {self.block_dim}")
        self.particle_slots = max(1, model.particle_count)
        self.controller_slots = max(1, model.controller_count)
        need = 2 * self.particle_slots * (4 * row_width + 12) + 2 * self.controller_slots * 12 + 12 * self.particle_slots
        if d.is_cuda and need > d.max_shared_memory_per_block:
            raise ValueError(f"mode='tiled' needs {need} bytes of shared memory per world ({model.particle_count} "
                             f"particles); {d.name} allows {d.max_shared_memory_per_block}: use mode='graph'")
        self.table = SpringTable(model.spring_indices.numpy(), model.particle_count, d, multiple=2 * split)
        bounds = None if min_blocks_per_sm is None else (self.block_dim, int(min_blocks_per_sm))
        if bounds is None and d.is_cuda and self.block_dim > 512:
            bounds = (self.block_dim, 1)  # cap registers so that one block of this size can launch
        self.kernel = frame_kernel(self.particle_slots, self.controller_slots, row_width, bounds, split)

    def launch(self, state, control, substeps: int, spring_k: wp.array, stiffness: wp.array) -> None:
        """Advance every world by ``substeps`` substeps in place; k and Y from this frame's stiffness."""
        m, p = self.model, self.model.params
        from physflow.kernels.reference import controller_stiffness

        self.table.fill(spring_k, stiffness)
        cy = controller_stiffness(p.controller_Y, p.spring_Y_min, p.spring_Y_max)
        wp.launch_tiled(
            self.kernel, dim=[m.world_count], block_dim=self.block_dim, device=m.device,
            inputs=[int(substeps), p.dt, state.particle_q, state.particle_qd, state.controller_q,
                    control.controller_qd, self.table.degree, self.table.other, self.table.ky,
                    control.attach_particle, control.attach_rest, cy, p.controller_velocity_scale,
                    m.particle_inv_mass, p.dashpot_damping,
                    wp.vec3(*p.gravity), float(np.exp(-p.dt * p.drag_damping)), p.ground_height,
                    p.ground_elasticity, p.ground_friction, *m.box_arrays(), m.particle_count, m.controller_count])
