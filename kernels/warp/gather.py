"""Deterministic gather formulation of the spring forces: each particle sums its own springs.

The scatter kernel of ``spring_mass.py`` adds every spring's force to both ends with atomics, so
on a GPU the summation order (and the last bits) change from run to run. Here a particle walks
its springs through a CSR adjacency built once from the topology (``offsets`` (N+1,),
``partner`` and ``entry_spring`` (2S,), see ``physflow.sim.backends.gather.spring_csr``) in a
fixed order: no atomics, bit-for-bit the same on every run. Each spring is evaluated twice
(once per end), which costs compute but no synchronisation. The force on i is
``spring_force(x_i, x_j, ...)``, the very value the scatter kernel adds to i.
"""

from __future__ import annotations

import warp as wp

from .spring_mass import PRUNED, box_contacts, drag_velocity, ground_position, ground_velocity, spring_force


@wp.func
def gather_spring_force(t: int, particle_count: int, q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3),
                        offsets: wp.array(dtype=wp.int32), partner: wp.array(dtype=wp.int32),
                        entry_spring: wp.array(dtype=wp.int32), spring_k: wp.array(dtype=float),
                        stiffness: wp.array(dtype=float), dashpot: float):
    """Sum of the spring forces [N] on flat particle t = world·N + i, in CSR order."""
    base = (t // particle_count) * particle_count
    i = t - base
    xi = q[t]
    vi = qd[t]
    acc = wp.vec3(0.0)
    for e in range(offsets[i], offsets[i + 1]):
        s = entry_spring[e]
        y = stiffness[s]
        if y > PRUNED:
            j = partner[e] + base
            acc = acc + spring_force(xi, q[j], vi, qd[j], spring_k[s], y, dashpot)
    return acc


@wp.kernel
def eval_springs_gather(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int32),
                        partner: wp.array(dtype=wp.int32), entry_spring: wp.array(dtype=wp.int32),
                        spring_k: wp.array(dtype=float), stiffness: wp.array(dtype=float), dashpot: float,
                        particle_count: int, f: wp.array(dtype=wp.vec3)):
    """f[t] += sum of the spring forces on particle t [N]; launched over world_count·particle_count."""
    t = wp.tid()
    f[t] = f[t] + gather_spring_force(t, particle_count, q, qd, offsets, partner, entry_spring, spring_k, stiffness,
                                      dashpot)


@wp.kernel
def eval_controller_springs_per_world(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3),
                                      controller_q: wp.array(dtype=wp.vec3), controller_qd: wp.array(dtype=wp.vec3),
                                      attach_particle: wp.array(dtype=wp.int32), attach_rest: wp.array(dtype=float),
                                      controller_stiffness: float, dashpot: float,
                                      controller_velocity_scale: float, particle_count: int,
                                      controller_count: int, f: wp.array(dtype=wp.vec3)):
    """Controller-spring forces [N], one thread per world walking its slots in order (no atomics).

    Same arguments as ``spring_mass.eval_controller_springs``; launched over world_count.
    """
    w = wp.tid()
    if controller_stiffness > PRUNED:
        capacity = attach_particle.shape[0] // controller_q.shape[0]
        for k in range(w * controller_count * capacity, (w + 1) * controller_count * capacity):
            p = attach_particle[k]
            if p >= 0:
                c = k // capacity
                i = p + w * particle_count
                f[i] = f[i] + spring_force(q[i], controller_q[c], qd[i], controller_qd[c] * controller_velocity_scale,
                                           controller_stiffness / attach_rest[k], controller_stiffness, dashpot)


@wp.kernel
def integrate_gather(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), offsets: wp.array(dtype=wp.int32),
                     partner: wp.array(dtype=wp.int32), entry_spring: wp.array(dtype=wp.int32),
                     spring_k: wp.array(dtype=float), stiffness: wp.array(dtype=float), dashpot: float,
                     particle_count: int, f: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
                     gravity: wp.vec3, dt: float, drag_factor: float, ground_height: float, elasticity: float,
                     friction: float, box_lower: wp.array(dtype=wp.vec3), box_upper: wp.array(dtype=wp.vec3),
                     box_count: int, q_out: wp.array(dtype=wp.vec3), qd_out: wp.array(dtype=wp.vec3)):
    """Springs (gathered), drag velocity update, ground, position update and boxes of particle t in one pass.

    ``f`` holds the other forces [N] on t (the controller springs); positions [m], velocities [m/s].
    """
    t = wp.tid()
    force = f[t] + gather_spring_force(t, particle_count, q, qd, offsets, partner, entry_spring, spring_k,
                                       stiffness, dashpot)
    x = q[t]
    v0 = drag_velocity(qd[t], force, inv_mass[t % particle_count], gravity, dt, drag_factor)
    v1 = ground_velocity(x, v0, ground_height, elasticity, friction, dt)
    x1, v2 = box_contacts(x, ground_position(x, v0, v1, ground_height, dt), v1, box_lower, box_upper, box_count,
                          elasticity, friction, dt)
    q_out[t] = x1
    qd_out[t] = v2
