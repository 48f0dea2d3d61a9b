"""One substep in one Taichi launch: the CPU/GPU fast path of the Taichi backend.

The same ``ti.func`` physics as ``spring_mass.py`` in four parallel loops of one kernel (Taichi
runs a kernel's top-level loops one after another, each in parallel): move the controllers,
controller springs (a thread per world), then per particle the CSR gather of its springs, the
drag velocity update and the ground with time of impact. No atomics, so the result does not
depend on the thread count. Particle–particle collision is not part of this path.
"""


import taichi as ti

from .spring_mass import F1, I1, PRUNED, V3, drag_velocity, ground_and_boxes, spring_force, vec3


@ti.kernel
def simulate_substep_gather(
    dt: ti.f32, q: V3, qd: V3, controller_q: V3, controller_qd: V3,
    offsets: I1, partner: I1, entry_spring: I1, spring_k: F1, stiffness: F1,
    attach_particle: I1, attach_rest: F1, controller_stiffness: ti.f32, controller_velocity_scale: ti.f32,
    inv_mass: F1,
    dashpot: ti.f32, gravity: vec3, drag_factor: ti.f32, ground_height: ti.f32, elasticity: ti.f32, friction: ti.f32,
    box_lower: V3, box_upper: V3, box_count: ti.i32,
    particle_count: ti.i32, controller_count: ti.i32, f: V3, q_out: V3, qd_out: V3, controller_q_out: V3,
):
    """Advance every world by one substep of dt [s] from (q, qd, controller_q) into the *_out arrays.

    ``f`` [N] is scratch (B·N,); it holds the controller-spring forces when the gather starts.
    """
    world_count = q.shape[0] // particle_count
    for c in range(controller_q.shape[0]):
        controller_q_out[c] = controller_q[c] + controller_qd[c] * dt
    for t in range(q.shape[0]):
        f[t] = vec3(0.0)
    capacity = attach_particle.shape[0] // ti.max(controller_q.shape[0], 1)
    for w in range(world_count):
        if controller_stiffness > PRUNED:
            for k in range(w * controller_count * capacity, (w + 1) * controller_count * capacity):
                p = attach_particle[k]
                if p >= 0:
                    c = k // capacity
                    i = p + w * particle_count
                    vc = controller_qd[c] * controller_velocity_scale
                    f[i] += spring_force(q[i], controller_q_out[c], qd[i], vc,
                                         controller_stiffness / attach_rest[k], controller_stiffness, dashpot)
    for t in range(q.shape[0]):
        base = (t // particle_count) * particle_count
        i = t - base
        xi, vi = q[t], qd[t]
        acc = f[t]
        for e in range(offsets[i], offsets[i + 1]):
            s = entry_spring[e]
            y = stiffness[s]
            if y > PRUNED:
                j = partner[e] + base
                acc += spring_force(xi, q[j], vi, qd[j], spring_k[s], y, dashpot)
        v0 = drag_velocity(vi, acc, inv_mass[i], gravity, dt, drag_factor)
        xv = ground_and_boxes(xi, v0, ground_height, elasticity, friction, dt, box_lower, box_upper, box_count)
        q_out[t] = vec3(xv[0], xv[1], xv[2])
        qd_out[t] = vec3(xv[3], xv[4], xv[5])

