"""A whole frame with worlds as SIMD lanes: the CPU fast path of the Taichi backend.

All worlds share the topology, so the worlds of a chunk of ``lanes`` worlds are packed into
Taichi vectors of length ``lanes``: ``qx[c·N + i]`` holds the x coordinate of particle i in
the chunk's worlds. A spring then costs one vector sqrt and division for all its lanes (LLVM
turns the unrolled vector code into AVX), a thread runs one chunk for all substeps (one launch
per frame) and chunks run in parallel. A chunk owns its worlds, so the scatter needs no atomics
and the result is deterministic. The equations are those of ``spring_mass.py`` written lane-wise
(per-lane branches become selects). Particle–particle collision is not part of this path.

Array arguments (``c`` = chunk, ``N`` particles, ``K`` controllers per world):
    qx, qy, qz, vx, vy, vz, fx, fy, fz: (chunks·N,) vectors of ``lanes`` floats [m], [m/s], [N];
    cx, cy, cz, cvx, cvy, cvz: (chunks·K,) controller positions [m] / velocities [m/s];
    attach_particle, attach_rest: (chunks·K·capacity·lanes,) slot-major, lane-minor.
"""

import taichi as ti

from .spring_mass import F1, I1, I2, PRUNED

A = ti.types.ndarray(ndim=1)


@ti.kernel
def simulate_frame_lanes(
    lanes: ti.template(), substeps: ti.i32, dt: ti.f32,
    qx: A, qy: A, qz: A, vx: A, vy: A, vz: A, cx: A, cy: A, cz: A, cvx: A, cvy: A, cvz: A,
    springs: I2, spring_k: F1, stiffness: F1, attach_particle: I1, attach_rest: F1, controller_stiffness: ti.f32,
    controller_velocity_scale: ti.f32, inv_mass: F1, dashpot: ti.f32, gx: ti.f32, gy: ti.f32, gz: ti.f32, drag_factor: ti.f32,
    ground_height: ti.f32, elasticity: ti.f32, friction: ti.f32, particle_count: ti.i32, controller_count: ti.i32,
    fx: A, fy: A, fz: A,
):
    """Advance every chunk of ``lanes`` worlds by ``substeps`` substeps of dt [s], in place."""
    N, K = particle_count, controller_count
    capacity = 0
    if K > 0:
        capacity = attach_particle.shape[0] // (cx.shape[0] * lanes)
    e = ti.math.clamp(elasticity, 0.0, 1.0)
    mu = ti.math.clamp(friction, 0.0, 2.0)
    for c in range(qx.shape[0] // N):
        base, cbase = c * N, c * K
        for _k in range(substeps):
            for a in range(cbase, cbase + K):
                cx[a] = cx[a] + cvx[a] * dt
                cy[a] = cy[a] + cvy[a] * dt
                cz[a] = cz[a] + cvz[a] * dt
            for i in range(base, base + N):
                fx[i] = ti.Vector.zero(ti.f32, lanes)
                fy[i] = ti.Vector.zero(ti.f32, lanes)
                fz[i] = ti.Vector.zero(ti.f32, lanes)
            for s in range(springs.shape[0]):
                y = stiffness[s]
                if y > PRUNED:  # the same for every lane: topology and stiffness are shared
                    i, j, k = springs[s, 0] + base, springs[s, 1] + base, spring_k[s]
                    dx, dy, dz = qx[j] - qx[i], qy[j] - qy[i], qz[j] - qz[i]
                    inv_len = 1.0 / ti.sqrt(ti.max(dx * dx + dy * dy + dz * dz, 1.0e-12))
                    dv = (vx[j] - vx[i]) * dx + (vy[j] - vy[i]) * dy + (vz[j] - vz[i]) * dz
                    scale = k - y * inv_len + dashpot * dv * inv_len * inv_len
                    ax, ay, az = dx * scale, dy * scale, dz * scale
                    fx[i] = fx[i] + ax
                    fy[i] = fy[i] + ay
                    fz[i] = fz[i] + az
                    fx[j] = fx[j] - ax
                    fy[j] = fy[j] - ay
                    fz[j] = fz[j] - az
            if controller_stiffness > PRUNED:
                for slot in range(cbase * capacity, (cbase + K) * capacity):
                    a = slot // capacity
                    for l in ti.static(range(lanes)):
                        p = attach_particle[slot * lanes + l]
                        if p >= 0:
                            i = p + base
                            dx, dy, dz = cx[a][l] - qx[i][l], cy[a][l] - qy[i][l], cz[a][l] - qz[i][l]
                            inv_len = 1.0 / ti.sqrt(ti.max(dx * dx + dy * dy + dz * dz, 1.0e-12))
                            vs = controller_velocity_scale
                            dv = ((vs * cvx[a][l] - vx[i][l]) * dx + (vs * cvy[a][l] - vy[i][l]) * dy
                                  + (vs * cvz[a][l] - vz[i][l]) * dz)
                            yk = controller_stiffness
                            scale = yk / attach_rest[slot * lanes + l] - yk * inv_len + dashpot * dv * inv_len * inv_len
                            fx[i][l] += dx * scale
                            fy[i][l] += dy * scale
                            fz[i][l] += dz * scale
            for i in range(base, base + N):
                w = inv_mass[i - base]
                ux = (vx[i] + (fx[i] * w + gx) * dt) * drag_factor
                uy = (vy[i] + (fy[i] * w + gy) * dt) * drag_factor
                uz = (vz[i] + (fz[i] * w + gz) * dt) * drag_factor
                if w == 0.0:  # pinned: holds its position
                    ux = ti.Vector.zero(ti.f32, lanes)
                    uy = ti.Vector.zero(ti.f32, lanes)
                    uz = ti.Vector.zero(ti.f32, lanes)
                z = qz[i] - ground_height
                hit = (z + uz * dt < 0.0) & (uz < -1.0e-4)
                tangential = ti.sqrt(ux * ux + uy * uy)
                keep = ti.max(0.0, 1.0 - mu * (1.0 + e) * ti.abs(uz) / ti.max(tangential, 1.0e-6))
                wx = ti.select(hit, ux * keep, ux)
                wy = ti.select(hit, uy * keep, uy)
                wz = ti.select(hit, -e * uz, uz)
                toi = ti.select(hit, -z / ti.select(hit, uz, -1.0), 0.0)
                qx[i] = qx[i] + ux * toi + wx * (dt - toi)
                qy[i] = qy[i] + uy * toi + wy * (dt - toi)
                qz[i] = qz[i] + uz * toi + wz * (dt - toi)
                vx[i], vy[i], vz[i] = wx, wy, wz
