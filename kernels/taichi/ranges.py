"""A whole frame with each world's particles split into contiguous ranges, one CPU thread per range:
the few-worlds (interactive) fast path of the Taichi backend on a multi-core CPU.

A thread owns the forces and the state of its particles. A spring whose ends share an owner is
stored once, at its lower end: its force is kept in a register for that end and subtracted from
the upper end in memory. A spring that crosses ranges is stored at both ends and adds to the
owner's end only. So once a thread reaches a particle in index order its force is complete and it
is integrated at once. State is double-buffered (slot a·M + i, M = worlds·particles), so a
substep needs one barrier: the threads count up a shared atomic counter and spin until all have.
The sums run in a fixed order: the result does not depend on the thread timing, nor on the
number of threads that run the ranges (``threads`` ranges or one thread running all of them in
turn), nor on how a frame is cut into launches.

Array arguments (``N`` particles and ``K`` controllers per world, ``B`` worlds, ``T`` threads):
    q, qd: (2·B·N,) particle positions [m] / velocities [m/s], slot ``start`` on entry;
    cq: (2·B·K,) controller positions [m], slot ``start`` on entry; cqd: (B·K,) [m/s];
    bounds: (R+1,) particle ranges (R >= T; thread t runs ranges t, t+T, ...);
    offsets (N+1,), split (N,), partner, entry_spring: per particle i, entries offsets[i]..split[i]
        are springs owned whole, split[i]..offsets[i+1] own end only;
    entry_k, entry_y: scratch (per entry), filled from spring_k / stiffness at each launch's start;
    f: scratch (B·N,); sync: (2,) int32: [0] the barrier counter, [1] set to 1 if a spin timed out.
Returns sync[1] (non-zero: the threads did not run together and the result is invalid).
"""

import taichi as ti

from .spring_mass import F1, I1, PRUNED, V3, drag_velocity, ground_and_boxes, spring_force, vec3

SPIN_LIMIT = 1 << 26  # about a second of spinning: only a thread that never runs gets there
# Taichi's CPU range-for hands out blocks of at least 512 iterations (``loop_config(block_dim)``
# is ignored there), so a loop of threads·512 iterations runs as one block per thread.
BLOCK = 512


@ti.kernel
def simulate_frame_ranges(
    threads: ti.template(), substeps: ti.i32, dt: ti.f32, sync_base: ti.i32, start: ti.i32,
    q: V3, qd: V3, cq: V3, cqd: V3, bounds: I1, offsets: I1, split: I1, partner: I1, entry_spring: I1,
    spring_k: F1, stiffness: F1, entry_k: F1, entry_y: F1, attach_particle: I1, attach_rest: F1,
    controller_stiffness: ti.f32, controller_velocity_scale: ti.f32, inv_mass: F1, dashpot: ti.f32, gravity: vec3,
    drag_factor: ti.f32, ground_height: ti.f32, elasticity: ti.f32, friction: ti.f32,
    box_lower: V3, box_upper: V3, box_count: ti.i32, particle_count: ti.i32, controller_count: ti.i32,
    f: V3, sync: I1,
) -> ti.i32:
    """Advance every world by ``substeps`` substeps of dt [s]; the result is in slot (start + substeps) % 2.

    The controller dashpot damps ((s·v_c − v_i)·d)·d, s = ``controller_velocity_scale`` (1: the true
    relative velocity, 0: PhysTwin's convention); a pinned particle (inv_mass 0) keeps v = 0."""
    N, K = particle_count, controller_count
    M = f.shape[0]
    B = M // N
    KB = B * K
    capacity = attach_particle.shape[0] // ti.max(KB, 1)
    R = bounds.shape[0] - 1
    for tt in range(threads * BLOCK):
        if tt % BLOCK != 0:
            continue
        t = tt // BLOCK
        for rr in range((R - t + threads - 1) // threads):
            r = t + rr * threads
            for e in range(offsets[bounds[r]], offsets[bounds[r + 1]]):  # log Y may change between frames
                s = entry_spring[e]
                entry_k[e] = spring_k[s]
                entry_y[e] = stiffness[s]
        a = start
        failed = 0
        for step in range(substeps):
            if failed == 0:
                b = 1 - a
                if t == 0:
                    for c in range(KB):
                        cq[b * KB + c] = cq[a * KB + c] + cqd[c] * dt
                for w in range(B):
                    base = w * N
                    for rr in range((R - t + threads - 1) // threads):
                        r = t + rr * threads
                        lo, hi = bounds[r], bounds[r + 1]
                        if controller_stiffness > PRUNED:
                            for slot in range(w * K * capacity, (w + 1) * K * capacity):
                                p = attach_particle[slot]
                                if p >= lo and p < hi:
                                    c = slot // capacity
                                    i = base + p
                                    f[i] = f[i] + spring_force(q[a * M + i], cq[a * KB + c] + cqd[c] * dt,
                                                               qd[a * M + i], cqd[c] * controller_velocity_scale,
                                                               controller_stiffness / attach_rest[slot],
                                                               controller_stiffness, dashpot)
                        for i in range(lo, hi):
                            g = base + i
                            xi, vi = q[a * M + g], qd[a * M + g]
                            acc = f[g]
                            f[g] = vec3(0.0)  # f is all zero between substeps
                            for e in range(offsets[i], split[i]):
                                y = entry_y[e]
                                if y > PRUNED:
                                    j = a * M + base + partner[e]
                                    d = spring_force(xi, q[j], vi, qd[j], entry_k[e], y, dashpot)
                                    acc += d
                                    f[base + partner[e]] = f[base + partner[e]] - d  # not "-=": that is atomic
                            for e in range(split[i], offsets[i + 1]):
                                y = entry_y[e]
                                if y > PRUNED:
                                    j = a * M + base + partner[e]
                                    acc += spring_force(xi, q[j], vi, qd[j], entry_k[e], y, dashpot)
                            v0 = drag_velocity(vi, acc, inv_mass[i], gravity, dt, drag_factor)
                            xv = ground_and_boxes(xi, v0, ground_height, elasticity, friction, dt, box_lower,
                                                 box_upper, box_count)
                            q[b * M + g] = vec3(xv[0], xv[1], xv[2])
                            qd[b * M + g] = vec3(xv[3], xv[4], xv[5])
                ti.atomic_add(sync[0], 1)
                target = sync_base + threads * (step + 1)
                spins = 0
                while ti.atomic_add(sync[0], 0) < target:  # an atomic read: never hoisted out of the loop
                    spins += 1
                    if spins > SPIN_LIMIT:
                        failed = 1
                        ti.atomic_max(sync[1], 1)
                        break
                a = b
    return sync[1]
