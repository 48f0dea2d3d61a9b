"""NumPy reference of the PhysTwin spring-mass substep: the ground truth for every backend.

Function names and argument order match the Warp kernels in ``kernels/warp/spring_mass.py``.
Arrays are flat and world-major (index = world * particle_count + i), float64.
"""

from __future__ import annotations

import numpy as np

PRUNED = -1.0  # effective stiffness of a spring switched off (exp(log Y) <= Y_min)


def spring_stiffness(log_stiffness, y_min, y_max):
    """Effective Y = clamp(exp(log Y), Y_min, Y_max), or PRUNED where exp(log Y) <= Y_min."""
    y = np.exp(np.asarray(log_stiffness, dtype=np.float64))
    return np.where(y > y_min, np.clip(y, y_min, y_max), PRUNED)


def controller_stiffness(y, y_min, y_max):
    """Effective Y of the controller springs: the same clamp and pruning as object springs."""
    return float(min(max(y, y_min), y_max)) if y > y_min else PRUNED


def move_controllers(controller_q, controller_qd, dt):
    """Kinematic controller points: x_c <- x_c + v_c·dt."""
    return controller_q + controller_qd * dt


def _pair_force(xi, xj, vi, vj, rest, stiffness, dashpot):
    """Force on i from the spring (i, j): Y·(|x_j − x_i|/L − 1)·d + c·((v_j − v_i)·d)·d."""
    dx = xj - xi
    length = np.linalg.norm(dx, axis=-1, keepdims=True)
    d = dx / np.maximum(length, 1e-6)
    strain = length / rest[:, None] - 1.0
    vrel = np.sum((vj - vi) * d, axis=-1, keepdims=True)
    return stiffness[:, None] * strain * d + dashpot * vrel * d


def eval_springs(q, qd, springs, rest, stiffness, dashpot, particle_count, f):
    """Accumulate spring forces of every world into f (B*N, 3)."""
    world_count = q.shape[0] // particle_count
    on = stiffness > PRUNED
    sp, r, y = springs[on], rest[on], stiffness[on]
    for w in range(world_count):
        i = sp[:, 0] + w * particle_count
        j = sp[:, 1] + w * particle_count
        force = _pair_force(q[i], q[j], qd[i], qd[j], r, y, dashpot)
        np.add.at(f, i, force)
        np.add.at(f, j, -force)


def eval_controller_springs(q, qd, controller_q, controller_qd, attach_particle, attach_rest,
                            controller_stiffness, dashpot, controller_velocity_scale, particle_count,
                            controller_count, f):
    """Forces on particles attached to kinematic controller points (slots with index -1 are empty).

    The dashpot damps ((s·v_c − v_i)·d)·d: s = 1 is the relative velocity, s = 0 PhysTwin's
    convention (the controller's velocity taken as zero), ``SimParams.controller_damping``.
    """
    if controller_stiffness <= PRUNED or controller_count == 0:
        return
    capacity = attach_particle.shape[0] // max(controller_q.shape[0], 1)
    slot = np.nonzero(attach_particle >= 0)[0]
    if slot.size == 0:
        return
    ctrl = slot // capacity                      # world * C + c
    world = ctrl // controller_count
    p = attach_particle[slot] + world * particle_count
    y = np.full(slot.shape, controller_stiffness)
    force = _pair_force(q[p], controller_q[ctrl], qd[p], controller_velocity_scale * controller_qd[ctrl],
                        attach_rest[slot], y, dashpot)
    np.add.at(f, p, force)


def integrate_velocity(qd, f, inv_mass, particle_count, gravity, dt, drag_damping):
    """Semi-implicit Euler with exponential drag: v <- (v + (f/m + g)·dt)·exp(−dt·drag).

    A pinned particle (inverse mass 0) gets v = 0: it holds its position.
    """
    inv_m = np.tile(inv_mass, qd.shape[0] // particle_count)[:, None]
    v = (qd + (f * inv_m + np.asarray(gravity)) * dt) * np.exp(-dt * drag_damping)
    return np.where(inv_m == 0.0, 0.0, v)


def eval_particle_collisions(q, v, particle_object, inv_mass, particle_count, collision_dist, elasticity, friction,
                             rest_q=None, self_collision=False, self_rest_dist=0.0):
    """Impulses between approaching particles of different objects, averaged over contacts.

    For u = v_j − v_i and n = unit(x_j − x_i) with u·n < 0: the relative normal velocity is
    reversed and scaled by e, the tangential one scaled by a = max(0, 1 − μ(1+e)|u_n|/|u_t|);
    with equal masses each side takes half: Δv_i = ((1+e)·u_n − (a − 1)·u_t)/2. A pinned j
    (inverse mass 0) takes no share, so i takes the whole; a pinned i keeps its velocity.
    With ``self_collision`` a pair of one object collides too when its rest distance
    |X_j − X_i| (``rest_q`` (N,3) [m], the rest shape) is at least ``self_rest_dist`` [m].
    """
    out = v.copy()
    total = q.shape[0]
    for i in range(total):
        w = i // particle_count
        lo, hi = w * particle_count, (w + 1) * particle_count
        dv = np.zeros(3)
        count = 0
        if inv_mass[i % particle_count] == 0.0:
            continue
        for j in range(lo, hi):
            if j == i or not _colliding_pair(i % particle_count, j % particle_count, particle_object, rest_q,
                                             self_collision, self_rest_dist):
                continue
            dx = q[j] - q[i]
            dist = np.linalg.norm(dx)
            u = v[j] - v[i]
            if dist < collision_dist and dist > 1e-9 and np.dot(dx, u) < -1e-4:
                n = dx / dist
                un = np.dot(u, n) * n
                ut = u - un
                a = max(0.0, 1.0 - friction * (1.0 + elasticity) * np.linalg.norm(un) / max(np.linalg.norm(ut), 1e-6))
                share = 0.5 if inv_mass[j % particle_count] > 0.0 else 1.0
                dv += share * ((1.0 + elasticity) * un - (a - 1.0) * ut)
                count += 1
        if count:
            out[i] = v[i] + dv / count
    return out


def _colliding_pair(i, j, particle_object, rest_q, self_collision, self_rest_dist):
    """Whether particles i and j (ids within a world) may collide: different objects, or with
    ``self_collision`` one object and at least ``self_rest_dist`` [m] apart in the rest shape."""
    if particle_object[i] != particle_object[j]:
        return True
    return bool(self_collision) and np.linalg.norm(rest_q[j] - rest_q[i]) >= self_rest_dist


def integrate_ground(q, v, ground_height, elasticity, friction, dt):
    """Ground impulse with time of impact, then the position update.

    A particle whose next height falls below the ground while moving down (v_z < −1e-4) has its
    normal velocity reversed and scaled by e and its tangential velocity scaled by
    max(0, 1 − μ(1+e)|v_n|/|v_t|); toi = −(z − h)/v_z and x <- x + v0·toi + v1·(dt − toi).
    """
    e = np.clip(elasticity, 0.0, 1.0)
    mu = np.clip(friction, 0.0, 2.0)
    z = q[:, 2] - ground_height
    vz = v[:, 2]
    hit = (z + vz * dt < 0.0) & (vz < -1e-4)
    vn = np.zeros_like(v)
    vn[:, 2] = vz
    vt = v - vn
    vn_len = np.abs(vz)
    vt_len = np.maximum(np.linalg.norm(vt, axis=1), 1e-6)
    scale = np.maximum(0.0, 1.0 - mu * (1.0 + e) * vn_len / vt_len)
    v1 = np.where(hit[:, None], vt * scale[:, None] - e * vn, v)
    toi = np.where(hit, -z / np.where(hit, vz, 1.0), 0.0)
    q1 = q + v * toi[:, None] + v1 * (dt - toi)[:, None]
    return q1, v1


def integrate_boxes(q, q1, v1, box_lower, box_upper, elasticity, friction, dt):
    """Contacts with static boxes after the ground: (q1, v1) of the substep from q -> (q2, v2).

    A particle whose end position q1 lies in box b (closed, corners ``box_lower[b]``,
    ``box_upper[b]`` [m], no particle radius, as the ground) takes as contact plane the face its
    motion d = q1 − q entered through: of the faces d crosses inwards, the one crossed last (entry
    time s = (face − q_k)/d_k in [0, 1]). The nearest face would push a particle that went deep
    into a thin wall out of its far side; the entry face sends it back where it came from. A
    particle that started inside takes the face nearest q1 (s = 0) if it moves into it, and is
    left alone otherwise (a pin inside a box stays). Moving into the face (v1·n < 0), it gets the
    ground's rule: v_n -> −e·v_n, v_t -> max(0, 1 − μ(1+e)|v_n|/|v_t|)·v_t. Then
    q2 = q + s·d + v2·(1 − s)·dt (time of impact), its coordinate along n held on the face's outer
    side. Boxes go in order, each once per substep.
    """
    e = np.clip(elasticity, 0.0, 1.0)
    mu = np.clip(friction, 0.0, 2.0)
    rows = np.arange(q.shape[0])
    for lo, hi in zip(np.asarray(box_lower, np.float64), np.asarray(box_upper, np.float64)):
        inside = np.all((q1 >= lo) & (q1 <= hi), axis=1)
        if not inside.any():
            continue
        d = q1 - q
        faces = np.stack([lo, hi], axis=1).ravel()                     # (6,): lo_x, hi_x, lo_y, ...
        sides = np.tile([-1.0, 1.0], 3)
        axes = np.repeat(np.arange(3), 2)
        start, delta = q[:, axes], d[:, axes]
        crosses = np.where(sides < 0, (start <= faces) & (delta > 0.0), (start >= faces) & (delta < 0.0))
        entry = np.where(crosses, (faces - start) / np.where(crosses, delta, 1.0), -1.0)
        depth = np.where(sides < 0, q1[:, axes] - faces, faces - q1[:, axes])
        entered = crosses.any(axis=1)
        face = np.where(entered, np.argmax(entry, axis=1), np.argmin(depth, axis=1))
        s = np.where(entered, entry[rows, face], 0.0)
        axis, side = axes[face], sides[face]
        vn = v1[rows, axis]
        approach = vn * side < 0.0
        touch = inside & (entered | approach)  # a particle at rest inside (a pin) is left where it is
        normal = np.zeros_like(v1)
        normal[rows, axis] = vn
        vt = v1 - normal
        scale = np.maximum(0.0, 1.0 - mu * (1.0 + e) * np.abs(vn) / np.maximum(np.linalg.norm(vt, axis=1), 1e-6))
        v2 = np.where(approach[:, None], vt * scale[:, None] - e * normal, v1)
        q2 = q + d * s[:, None] + v2 * ((1.0 - s) * dt)[:, None]
        held = np.where(side > 0, np.maximum(q2[rows, axis], faces[face]), np.minimum(q2[rows, axis], faces[face]))
        q2[rows, axis] = held
        q1 = np.where(touch[:, None], q2, q1)
        v1 = np.where(touch[:, None], v2, v1)
    return q1, v1


def step(q, qd, controller_q, controller_qd, attach_particle, attach_rest, host, params):
    """One substep of the whole model; ``host`` is ``SpringMassModel.host_arrays()``.

    Returns (q, qd, controller_q) after the substep.
    """
    n = host["particle_count"]
    dt = params.dt
    cq = move_controllers(controller_q, controller_qd, dt)
    f = np.zeros_like(q)
    stiff = spring_stiffness(host["spring_log_stiffness"], params.spring_Y_min, params.spring_Y_max)
    eval_springs(q, qd, host["spring_indices"], host["spring_rest_length"], stiff, params.dashpot_damping, n, f)
    cy = controller_stiffness(params.controller_Y, params.spring_Y_min, params.spring_Y_max)
    eval_controller_springs(q, qd, cq, controller_qd, attach_particle, attach_rest, cy, params.dashpot_damping,
                            params.controller_velocity_scale, n, host["controller_count"], f)
    v = integrate_velocity(qd, f, host["particle_inv_mass"], n, params.gravity, dt, params.drag_damping)
    if params.particle_collision:
        v = eval_particle_collisions(q, v, host["particle_object"], host["particle_inv_mass"], n,
                                     params.collision_dist, params.object_elasticity, params.object_friction,
                                     host["particle_rest_q"], params.self_collision, params.self_collision_rest_dist)
    q1, v1 = integrate_ground(q, v, params.ground_height, params.ground_elasticity, params.ground_friction, dt)
    if params.boxes:
        lower, upper = params.box_bounds()
        q1, v1 = integrate_boxes(q, q1, v1, lower, upper, params.ground_elasticity, params.ground_friction, dt)
    return q1, v1, cq
