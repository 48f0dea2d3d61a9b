"""One frame of substeps for one world per thread: the CPU fast path.

The same ``wp.func`` physics as the per-effect kernels in ``spring_mass.py``, but a whole frame
runs inside one launch, so a frame costs one launch instead of ~5 per substep. A thread owns its
world, so the scatter needs no atomics and the result is deterministic. Particle–particle
collision needs a hash grid rebuilt per frame and is not part of this path.
"""

from __future__ import annotations

import warp as wp

from .spring_mass import PRUNED, box_contacts, drag_velocity, ground_position, ground_velocity, spring_force

# Forward only (the tape uses the per-effect kernels); fast math lets the compiler vectorise.
wp.set_module_options({"enable_backward": False, "fast_math": True})


@wp.kernel
def simulate_frame_fused(
    substeps: int, dt: float,
    q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3),
    controller_q: wp.array(dtype=wp.vec3), controller_qd: wp.array(dtype=wp.vec3),
    springs: wp.array2d(dtype=wp.int32), spring_k: wp.array(dtype=float), stiffness: wp.array(dtype=float),
    attach_particle: wp.array(dtype=wp.int32), attach_rest: wp.array(dtype=float), controller_stiffness: float,
    controller_velocity_scale: float,
    inv_mass: wp.array(dtype=float), dashpot: float, gravity: wp.vec3, drag_factor: float,
    ground_height: float, elasticity: float, friction: float,
    box_lower: wp.array(dtype=wp.vec3), box_upper: wp.array(dtype=wp.vec3), box_count: int,
    particle_count: int, controller_count: int, f: wp.array(dtype=wp.vec3),
):
    """Advance world w = tid by ``substeps`` substeps of length dt, in place on q, qd, controller_q;
    the ground, then ``box_count`` static boxes (corners [m])."""
    w = wp.tid()
    base = w * particle_count
    cbase = w * controller_count
    spring_count = springs.shape[0]
    capacity = int(0)
    if controller_count > 0:
        capacity = attach_particle.shape[0] // controller_q.shape[0]
    for _k in range(substeps):
        for c in range(controller_count):
            controller_q[cbase + c] = controller_q[cbase + c] + controller_qd[cbase + c] * dt
        for i in range(particle_count):
            f[base + i] = wp.vec3(0.0)
        for s in range(spring_count):
            y = stiffness[s]
            if y > PRUNED:
                i = springs[s, 0] + base
                j = springs[s, 1] + base
                force = spring_force(q[i], q[j], qd[i], qd[j], spring_k[s], y, dashpot)
                f[i] = f[i] + force
                f[j] = f[j] - force
        if controller_stiffness > PRUNED:
            for k in range(cbase * capacity, (cbase + controller_count) * capacity):
                p = attach_particle[k]
                if p >= 0:
                    c = k // capacity
                    i = p + base
                    force = spring_force(q[i], controller_q[c], qd[i], controller_qd[c] * controller_velocity_scale,
                                         controller_stiffness / attach_rest[k], controller_stiffness, dashpot)
                    f[i] = f[i] + force
        for i in range(particle_count):
            x = q[base + i]
            v0 = drag_velocity(qd[base + i], f[base + i], inv_mass[i], gravity, dt, drag_factor)
            v1 = ground_velocity(x, v0, ground_height, elasticity, friction, dt)
            x1, v2 = box_contacts(x, ground_position(x, v0, v1, ground_height, dt), v1, box_lower, box_upper,
                                  box_count, elasticity, friction, dt)
            q[base + i] = x1
            qd[base + i] = v2
