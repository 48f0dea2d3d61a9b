"""Warp kernels that identification adds to the substep kernels of ``kernels/warp/spring_mass``.

* ``substep_gather``: one whole substep in one launch, a thread per particle gathering its
  springs (no atomics), with the dashpot, drag and ground contact scalars read from an array
  so the tape gives their gradients too;
* the stage-2 loss terms, accumulated into a one-element array ``loss`` [m^2]: tracking,
  acceleration and Chamfer (``nearest_particle`` finds the pairs outside the tape).
"""

from __future__ import annotations

import warp as wp

from physflow.kernels.warp.spring_mass import (PRUNED, drag_velocity, ground_position, ground_velocity,
                                               spring_force)


@wp.kernel
def substep_gather(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3),
                   controller_q: wp.array(dtype=wp.vec3), controller_offset: int,
                   controller_qd: wp.array(dtype=wp.vec3), controller_qd_offset: int, adj_offset: wp.array(dtype=wp.int32), adj_spring: wp.array(dtype=wp.int32),
                   adj_other: wp.array(dtype=wp.int32), spring_k: wp.array(dtype=float),
                   stiffness: wp.array(dtype=float), att_offset: wp.array(dtype=wp.int32),
                   att_controller: wp.array(dtype=wp.int32), att_rest: wp.array(dtype=float),
                   controller_stiffness: float, controller_velocity_scale: float, inv_mass: wp.array(dtype=float),
                   gravity: wp.vec3, dt: float,
                   ground_height: float, globals: wp.array(dtype=float),
                   q_out: wp.array(dtype=wp.vec3), qd_out: wp.array(dtype=wp.vec3)):
    """One substep of particle i (world 0): the same equations as the per-effect kernels.

    Springs of i are adj_spring[adj_offset[i]:adj_offset[i+1]] with the other end adj_other;
    controller springs att_*[att_offset[i]:att_offset[i+1]] to controller_q[controller_offset + k]
    (the controllers already moved to the end of the substep), their dashpot damping
    ((s·v_c − v_i)·d)·d with s = ``controller_velocity_scale`` (``SimParams.controller_damping``).
    globals = [dashpot c, drag [1/s], ground restitution e, ground friction mu].
    """
    i = wp.tid()
    x = q[i]
    v = qd[i]
    c = globals[0]
    f = wp.vec3(0.0)
    for a in range(adj_offset[i], adj_offset[i + 1]):
        s = adj_spring[a]
        y = stiffness[s]
        if y > PRUNED:
            j = adj_other[a]
            f = f + spring_force(x, q[j], v, qd[j], spring_k[s], y, c)
    if controller_stiffness > PRUNED:
        for a in range(att_offset[i], att_offset[i + 1]):
            k = att_controller[a]
            vc = controller_qd[controller_qd_offset + k] * controller_velocity_scale
            f = f + spring_force(x, controller_q[controller_offset + k], v, vc, controller_stiffness / att_rest[a],
                                 controller_stiffness, c)
    v0 = drag_velocity(v, f, inv_mass[i], gravity, dt, wp.exp(-dt * globals[1]))
    v1 = ground_velocity(x, v0, ground_height, globals[2], globals[3], dt)
    q_out[i] = ground_position(x, v0, v1, ground_height, dt)
    qd_out[i] = v1


@wp.kernel
def tracking_acceleration_loss(q_next: wp.array(dtype=wp.vec3), q_now: wp.array(dtype=wp.vec3),
                               q_prev: wp.array(dtype=wp.vec3), particle_index: wp.array(dtype=wp.int32),
                               target: wp.array(dtype=wp.vec3), track_weight: wp.array(dtype=float),
                               target_accel: wp.array(dtype=wp.vec3), accel_weight: wp.array(dtype=float),
                               loss: wp.array(dtype=float)):
    """loss += w_k·|x_p(k) − y_k|² + a_k·|(x_next − 2x_now + x_prev)_p(k) − Δ²y_k|²  [m²], per tracked point k."""
    k = wp.tid()
    p = particle_index[k]
    x = q_next[p]
    d = x - target[k]
    acc = x - 2.0 * q_now[p] + q_prev[p] - target_accel[k]
    wp.atomic_add(loss, 0, track_weight[k] * wp.dot(d, d) + accel_weight[k] * wp.dot(acc, acc))


@wp.kernel
def nearest_particle(q: wp.array(dtype=wp.vec3), cloud: wp.array(dtype=wp.vec3), particle_count: int,
                     nearest: wp.array(dtype=wp.int32)):
    """nearest[m] = argmin_i |q_i − cloud_m| over the first ``particle_count`` particles (world 0)."""
    m = wp.tid()
    y = cloud[m]
    best = float(1.0e30)
    arg = int(0)
    for i in range(particle_count):
        d = q[i] - y
        dd = wp.dot(d, d)
        if dd < best:
            best = dd
            arg = i
    nearest[m] = arg


@wp.kernel
def chamfer_loss(q: wp.array(dtype=wp.vec3), cloud: wp.array(dtype=wp.vec3), nearest: wp.array(dtype=wp.int32),
                 weight: float, loss: wp.array(dtype=float)):
    """loss += weight·|q_nearest(m) − cloud_m|² [m²] (the pairing is held fixed for the gradient)."""
    m = wp.tid()
    d = q[nearest[m]] - cloud[m]
    wp.atomic_add(loss, 0, weight * wp.dot(d, d))
