"""Warp kernels of the PhysTwin spring-mass substep, one kernel per physical effect.

Arrays are flat and world-major: particle index = world * particle_count + i, controller index
= world * controller_count + c. Topology (springs, rest lengths, stiffness, masses) is shared by
all worlds. The physics lives in ``wp.func``s so the fused frame kernel (``fused.py``) runs the
very same equations. NumPy twin: ``kernels/reference.py`` (same names, same argument order).
"""

from __future__ import annotations

import warp as wp

PRUNED = wp.constant(-1.0)


@wp.func
def spring_force(xi: wp.vec3, xj: wp.vec3, vi: wp.vec3, vj: wp.vec3, k: float, stiffness: float,
                 dashpot: float):
    """Force on i [N] of the spring (i, j): Y·(|x_j − x_i|/L − 1)·d + c·((v_j − v_i)·d)·d, d = unit(x_j − x_i).

    k = Y/L [N/m] is precomputed per spring; evaluated as dx·(k − Y/|dx| + c·(dv·dx)/|dx|²):
    one square root and one reciprocal per spring.
    """
    dx = xj - xi
    inv_len = 1.0 / wp.sqrt(wp.max(wp.dot(dx, dx), 1.0e-12))
    return dx * (k - stiffness * inv_len + dashpot * wp.dot(vj - vi, dx) * inv_len * inv_len)


@wp.func
def drag_velocity(v: wp.vec3, f: wp.vec3, inv_mass: float, gravity: wp.vec3, dt: float, drag_factor: float):
    """Semi-implicit Euler with exponential drag: v <- (v + (f/m + g)·dt)·exp(−dt·drag); drag_factor = exp(−dt·drag).

    A pinned particle (inv_mass 0) gets v = 0, so the position update leaves it where it is.
    """
    if inv_mass == 0.0:
        return wp.vec3(0.0)
    return (v + (f * inv_mass + gravity) * dt) * drag_factor


@wp.func
def ground_velocity(x: wp.vec3, v: wp.vec3, ground_height: float, elasticity: float, friction: float, dt: float):
    """Velocity after the ground impulse [m/s].

    A particle whose next height falls below the ground while moving down (v_z < −1e-4) keeps
    −e·v_n of its normal velocity and max(0, 1 − μ(1+e)|v_n|/|v_t|)·v_t of its tangential one.
    """
    z = x[2] - ground_height
    if z + v[2] * dt < 0.0 and v[2] < -1.0e-4:
        e = wp.clamp(elasticity, 0.0, 1.0)
        mu = wp.clamp(friction, 0.0, 2.0)
        vn = wp.vec3(0.0, 0.0, v[2])
        vt = v - vn
        scale = wp.max(0.0, 1.0 - mu * (1.0 + e) * wp.abs(v[2]) / wp.max(wp.length(vt), 1.0e-6))
        return vt * scale - e * vn
    return v


@wp.func
def ground_position(x: wp.vec3, v0: wp.vec3, v1: wp.vec3, ground_height: float, dt: float):
    """Position update with the time of impact: toi = −(z − h)/v0_z, x <- x + v0·toi + v1·(dt − toi)."""
    z = x[2] - ground_height
    toi = float(0.0)
    if z + v0[2] * dt < 0.0 and v0[2] < -1.0e-4:
        toi = -z / v0[2]
    return x + v0 * toi + v1 * (dt - toi)


@wp.func
def with_component(x: wp.vec3, axis: int, value: float):
    """x with its component ``axis`` replaced by ``value`` (exactly, no arithmetic on the others)."""
    return wp.vec3(wp.where(axis == 0, value, x[0]), wp.where(axis == 1, value, x[1]), wp.where(axis == 2, value, x[2]))


@wp.func
def box_contact(x: wp.vec3, x1: wp.vec3, v1: wp.vec3, lower: wp.vec3, upper: wp.vec3, elasticity: float,
                friction: float, dt: float):
    """(x1 [m], v1 [m/s]) of the substep from x after the contact with one static box (NumPy twin:
    ``reference.integrate_boxes``: the face the motion entered through last, else the nearest).
    """
    inside = True
    for k in range(3):
        if x1[k] < lower[k] or x1[k] > upper[k]:
            inside = False
    if not inside:
        return x1, v1
    d = x1 - x
    axis = int(-1)
    side = float(0.0)
    face = float(0.0)
    s = float(-1.0)
    for k in range(3):  # faces in the order lo_x, hi_x, lo_y, ...: the first of equal entry times wins
        if x[k] <= lower[k] and d[k] > 0.0:
            t = (lower[k] - x[k]) / d[k]
            if t > s:
                s = t
                axis = k
                side = -1.0
                face = lower[k]
        if x[k] >= upper[k] and d[k] < 0.0:
            t = (upper[k] - x[k]) / d[k]
            if t > s:
                s = t
                axis = k
                side = 1.0
                face = upper[k]
    entered = axis >= 0
    if not entered:
        s = 0.0
        depth = float(1.0e30)
        for k in range(3):
            if x1[k] - lower[k] < depth:
                depth = x1[k] - lower[k]
                axis = k
                side = -1.0
                face = lower[k]
            if upper[k] - x1[k] < depth:
                depth = upper[k] - x1[k]
                axis = k
                side = 1.0
                face = upper[k]
    vn = v1[axis]
    approach = vn * side < 0.0
    if not entered and not approach:  # at rest inside (a pin) or leaving: left as it is
        return x1, v1
    v2 = v1
    if approach:
        e = wp.clamp(elasticity, 0.0, 1.0)
        mu = wp.clamp(friction, 0.0, 2.0)
        normal = with_component(wp.vec3(0.0), axis, vn)
        vt = v1 - normal
        scale = wp.max(0.0, 1.0 - mu * (1.0 + e) * wp.abs(vn) / wp.max(wp.length(vt), 1.0e-6))
        v2 = vt * scale - e * normal
    x2 = x + d * s + v2 * ((1.0 - s) * dt)
    held = wp.where(side > 0.0, wp.max(x2[axis], face), wp.min(x2[axis], face))
    return with_component(x2, axis, held), v2


@wp.func
def box_contacts(x: wp.vec3, x1: wp.vec3, v1: wp.vec3, box_lower: wp.array(dtype=wp.vec3),
                 box_upper: wp.array(dtype=wp.vec3), box_count: int, elasticity: float, friction: float, dt: float):
    """``box_contact`` with each of the ``box_count`` boxes in order; returns the final (x [m], v [m/s])."""
    xb = x1
    vb = v1
    for b in range(box_count):
        xb, vb = box_contact(x, xb, vb, box_lower[b], box_upper[b], elasticity, friction, dt)
    return xb, vb


@wp.kernel
def compute_spring_stiffness(log_stiffness: wp.array(dtype=float), rest: wp.array(dtype=float), y_min: float,
                             y_max: float, stiffness: wp.array(dtype=float), spring_k: wp.array(dtype=float)):
    """Effective Y [N] = clamp(exp(log Y), Y_min, Y_max) and k = Y/L [N/m]; Y = PRUNED (−1) where exp(log Y) <= Y_min."""
    s = wp.tid()
    y = wp.exp(log_stiffness[s])
    if y > y_min:
        yc = wp.clamp(y, y_min, y_max)
        stiffness[s] = yc
        spring_k[s] = yc / rest[s]
    else:
        stiffness[s] = PRUNED
        spring_k[s] = 0.0


@wp.kernel
def move_controllers(controller_q: wp.array(dtype=wp.vec3), controller_qd: wp.array(dtype=wp.vec3), dt: float,
                     controller_q_out: wp.array(dtype=wp.vec3)):
    """Kinematic controller points [m]: x_c <- x_c + v_c·dt."""
    c = wp.tid()
    controller_q_out[c] = controller_q[c] + controller_qd[c] * dt


@wp.kernel
def eval_springs(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), springs: wp.array2d(dtype=wp.int32),
                 spring_k: wp.array(dtype=float), stiffness: wp.array(dtype=float), dashpot: float,
                 particle_count: int, f: wp.array(dtype=wp.vec3)):
    """Scatter spring forces [N] into f; launched over (world_count, spring_count)."""
    w, s = wp.tid()
    y = stiffness[s]
    if y > PRUNED:
        i = springs[s, 0] + w * particle_count
        j = springs[s, 1] + w * particle_count
        force = spring_force(q[i], q[j], qd[i], qd[j], spring_k[s], y, dashpot)
        wp.atomic_add(f, i, force)
        wp.atomic_sub(f, j, force)


@wp.kernel
def eval_controller_springs(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3),
                            controller_q: wp.array(dtype=wp.vec3), controller_qd: wp.array(dtype=wp.vec3),
                            attach_particle: wp.array(dtype=wp.int32), attach_rest: wp.array(dtype=float),
                            controller_stiffness: float, dashpot: float, controller_velocity_scale: float,
                            particle_count: int, controller_count: int, f: wp.array(dtype=wp.vec3)):
    """Forces [N] on particles attached to kinematic controller points; launched over attachment slots.

    Slot k belongs to controller k // capacity (world-major); an empty slot holds particle −1.
    The dashpot damps ((s·v_c − v_i)·d)·d with s = ``controller_velocity_scale`` (1: relative
    velocity, 0: PhysTwin's controller taken at rest; ``SimParams.controller_damping``).
    """
    k = wp.tid()
    p = attach_particle[k]
    if p >= 0 and controller_stiffness > PRUNED:
        capacity = attach_particle.shape[0] // controller_q.shape[0]
        c = k // capacity
        i = p + (c // controller_count) * particle_count
        force = spring_force(q[i], controller_q[c], qd[i], controller_qd[c] * controller_velocity_scale,
                             controller_stiffness / attach_rest[k], controller_stiffness, dashpot)
        wp.atomic_add(f, i, force)


@wp.kernel
def integrate_velocity(qd: wp.array(dtype=wp.vec3), f: wp.array(dtype=wp.vec3), inv_mass: wp.array(dtype=float),
                       particle_count: int, gravity: wp.vec3, dt: float, drag_factor: float,
                       v_out: wp.array(dtype=wp.vec3)):
    """v <- (v + (f/m + g)·dt)·exp(−dt·drag) [m/s]; drag_factor = exp(−dt·drag)."""
    i = wp.tid()
    v_out[i] = drag_velocity(qd[i], f[i], inv_mass[i % particle_count], gravity, dt, drag_factor)


@wp.func
def colliding_pair(i: int, j: int, particle_object: wp.array(dtype=wp.int32), rest_q: wp.array(dtype=wp.vec3),
                   self_collision: int, self_rest_dist: float):
    """Particles i, j (ids within a world) may collide: different objects, or with self_collision
    one object at least self_rest_dist [m] apart in the rest shape rest_q [m]."""
    ok = particle_object[i] != particle_object[j]
    if not ok and self_collision != 0:
        ok = wp.length(rest_q[j] - rest_q[i]) >= self_rest_dist
    return ok


@wp.kernel
def eval_particle_collisions(grid: wp.uint64, q: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3),
                             particle_object: wp.array(dtype=wp.int32), inv_mass: wp.array(dtype=float),
                             particle_count: int, collision_dist: float, elasticity: float, friction: float,
                             rest_q: wp.array(dtype=wp.vec3), self_collision: int, self_rest_dist: float,
                             v_out: wp.array(dtype=wp.vec3)):
    """Impulses between approaching particles of different objects in one world, averaged.

    u = v_j − v_i, n = unit(x_j − x_i), u·n < 0: Δv_i = s·((1+e)·u_n − (a − 1)·u_t) with
    a = max(0, 1 − μ(1+e)|u_n|/|u_t|) and s = 1/2 (equal masses share the impulse), or s = 1
    when j is pinned (inv_mass 0); a pinned i keeps its velocity. With self_collision != 0 a
    pair of one object collides too when |X_j − X_i| >= self_rest_dist [m] (rest_q: the rest shape).
    """
    i = wp.tid()
    xi = q[i]
    vi = v[i]
    wi = i // particle_count
    li = i % particle_count
    dv = wp.vec3(0.0)
    count = int(0)
    query = wp.hash_grid_query(grid, xi, collision_dist)
    j = int(0)
    free = inv_mass[li] > 0.0
    while wp.hash_grid_query_next(query, j):
        if free and j != i and j // particle_count == wi and colliding_pair(li, j % particle_count, particle_object,
                                                                             rest_q, self_collision, self_rest_dist):
            dx = q[j] - xi
            dist = wp.length(dx)
            u = v[j] - vi
            if dist < collision_dist and dist > 1.0e-9 and wp.dot(dx, u) < -1.0e-4:
                n = dx / dist
                un = wp.dot(u, n) * n
                ut = u - un
                a = wp.max(0.0, 1.0 - friction * (1.0 + elasticity) * wp.length(un) / wp.max(wp.length(ut), 1.0e-6))
                share = wp.where(inv_mass[j % particle_count] > 0.0, 0.5, 1.0)
                dv = dv + share * ((1.0 + elasticity) * un - (a - 1.0) * ut)
                count += 1
    if count > 0:
        v_out[i] = vi + dv / float(count)
    else:
        v_out[i] = vi


@wp.kernel
def integrate_ground(q: wp.array(dtype=wp.vec3), v: wp.array(dtype=wp.vec3), ground_height: float,
                     elasticity: float, friction: float, dt: float, box_lower: wp.array(dtype=wp.vec3),
                     box_upper: wp.array(dtype=wp.vec3), box_count: int,
                     q_out: wp.array(dtype=wp.vec3), qd_out: wp.array(dtype=wp.vec3)):
    """Ground impulse (restitution, friction, time of impact), the position update [m], then the
    ``box_count`` static boxes (corners [m]) with the same e and μ."""
    i = wp.tid()
    x = q[i]
    v0 = v[i]
    v1 = ground_velocity(x, v0, ground_height, elasticity, friction, dt)
    x1, v2 = box_contacts(x, ground_position(x, v0, v1, ground_height, dt), v1, box_lower, box_upper, box_count,
                          elasticity, friction, dt)
    q_out[i] = x1
    qd_out[i] = v2


@wp.kernel
def check_state(q: wp.array(dtype=wp.vec3), qd: wp.array(dtype=wp.vec3), max_speed: float,
                bad_count: wp.array(dtype=wp.int32), first_bad: wp.array(dtype=wp.int32)):
    """Count particles with a non-finite position/velocity or a speed above max_speed [m/s]."""
    i = wp.tid()
    x = q[i]
    v = qd[i]
    finite = wp.isfinite(x) and wp.isfinite(v)
    if not finite or wp.length(v) > max_speed:
        wp.atomic_add(bad_count, 0, 1)
        wp.atomic_min(first_bad, 0, i)
