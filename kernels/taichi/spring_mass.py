"""Taichi kernels of the PhysTwin spring-mass substep, one kernel per physical effect.

The twin of ``kernels/warp/spring_mass.py``: the same function names, the same argument order
and the same equations (see the docstrings there and in ``kernels/reference.py``). Arrays are
Taichi ndarrays, flat and world-major (particle index = world * particle_count + i), so one
compiled kernel serves every model size. Import this module only after ``ti.init`` (the
backend does it: ``physflow.sim.backends.taichi``).

Differences that the types force:
- ``eval_particle_collisions`` takes the hashed uniform grid of ``grid.py`` (cell_start,
  cell_count, cell_particles, cell size) where the Warp kernel takes a hash-grid id.
- ``eval_controller_springs`` runs one thread per world over its slots in order (no atomics),
  and ``eval_springs_gather`` is the CSR gather twin of ``kernels/warp/gather.py``.
- The divergence check stays Warp's (``Solver.check`` runs on the physflow State).
"""


import taichi as ti

vec3 = ti.types.vector(3, ti.f32)
vec6 = ti.types.vector(6, ti.f32)
ivec3 = ti.types.vector(3, ti.i32)
V3 = ti.types.ndarray(dtype=vec3, ndim=1)
F1 = ti.types.ndarray(dtype=ti.f32, ndim=1)
I1 = ti.types.ndarray(dtype=ti.i32, ndim=1)
I2 = ti.types.ndarray(dtype=ti.i32, ndim=2)

PRUNED = -1.0


@ti.func
def spring_force(xi: vec3, xj: vec3, vi: vec3, vj: vec3, k: ti.f32, stiffness: ti.f32, dashpot: ti.f32) -> vec3:
    """Force on i [N] of the spring (i, j): Y·(|x_j − x_i|/L − 1)·d + c·((v_j − v_i)·d)·d, k = Y/L."""
    dx = xj - xi
    inv_len = 1.0 / ti.sqrt(ti.max(dx.dot(dx), 1.0e-12))
    return dx * (k - stiffness * inv_len + dashpot * (vj - vi).dot(dx) * inv_len * inv_len)


@ti.func
def drag_velocity(v: vec3, f: vec3, inv_mass: ti.f32, gravity: vec3, dt: ti.f32, drag_factor: ti.f32) -> vec3:
    """v <- (v + (f/m + g)·dt)·drag_factor with drag_factor = exp(−dt·drag); v = 0 where inv_mass = 0 (pinned)."""
    out = (v + (f * inv_mass + gravity) * dt) * drag_factor
    if inv_mass == 0.0:
        out = vec3(0.0)
    return out


@ti.func
def ground_velocity(x: vec3, v: vec3, ground_height: ti.f32, elasticity: ti.f32, friction: ti.f32,
                    dt: ti.f32) -> vec3:
    """Velocity after the ground impulse [m/s] (restitution e, friction μ), as the Warp twin."""
    out = v
    z = x[2] - ground_height
    if z + v[2] * dt < 0.0 and v[2] < -1.0e-4:
        e = ti.math.clamp(elasticity, 0.0, 1.0)
        mu = ti.math.clamp(friction, 0.0, 2.0)
        vn = vec3(0.0, 0.0, v[2])
        vt = v - vn
        scale = ti.max(0.0, 1.0 - mu * (1.0 + e) * ti.abs(v[2]) / ti.max(vt.norm(), 1.0e-6))
        out = vt * scale - e * vn
    return out


@ti.func
def ground_position(x: vec3, v0: vec3, v1: vec3, ground_height: ti.f32, dt: ti.f32) -> vec3:
    """x <- x + v0·toi + v1·(dt − toi) with the time of impact toi = −(z − h)/v0_z (0 without a hit)."""
    z = x[2] - ground_height
    toi = 0.0
    if z + v0[2] * dt < 0.0 and v0[2] < -1.0e-4:
        toi = -z / v0[2]
    return x + v0 * toi + v1 * (dt - toi)


@ti.func
def box_contact(x: vec3, x1: vec3, v1: vec3, lower: vec3, upper: vec3, elasticity: ti.f32, friction: ti.f32,
                dt: ti.f32) -> vec6:
    """(x1 [m], v1 [m/s]) of the substep from x after one static box, packed as 6 floats (the Warp
    twin: the face the motion entered through last, else the nearest one it moves into)."""
    out = vec6(x1[0], x1[1], x1[2], v1[0], v1[1], v1[2])
    if (x1 >= lower).all() and (x1 <= upper).all():
        d = x1 - x
        axis = -1
        side = 0.0
        face = 0.0
        s = -1.0
        for k in ti.static(range(3)):  # faces in the order lo_x, hi_x, lo_y, ...: the first of equal times wins
            if x[k] <= lower[k] and d[k] > 0.0:
                t = (lower[k] - x[k]) / d[k]
                if t > s:
                    s, axis, side, face = t, k, -1.0, lower[k]
            if x[k] >= upper[k] and d[k] < 0.0:
                t = (upper[k] - x[k]) / d[k]
                if t > s:
                    s, axis, side, face = t, k, 1.0, upper[k]
        entered = axis >= 0
        if not entered:
            s = 0.0
            depth = 1.0e30
            for k in ti.static(range(3)):
                if x1[k] - lower[k] < depth:
                    depth, axis, side, face = x1[k] - lower[k], k, -1.0, lower[k]
                if upper[k] - x1[k] < depth:
                    depth, axis, side, face = upper[k] - x1[k], k, 1.0, upper[k]
        normal = vec3(0.0)
        for k in ti.static(range(3)):
            if axis == k:
                normal[k] = v1[k]
        vn = normal.sum()
        approach = vn * side < 0.0
        if entered or approach:  # else at rest inside (a pin) or leaving: left as it is
            v2 = v1
            if approach:
                e = ti.math.clamp(elasticity, 0.0, 1.0)
                mu = ti.math.clamp(friction, 0.0, 2.0)
                vt = v1 - normal
                scale = ti.max(0.0, 1.0 - mu * (1.0 + e) * ti.abs(vn) / ti.max(vt.norm(), 1.0e-6))
                v2 = vt * scale - e * normal
            x2 = x + d * s + v2 * ((1.0 - s) * dt)
            for k in ti.static(range(3)):
                if axis == k:
                    x2[k] = ti.select(side > 0.0, ti.max(x2[k], face), ti.min(x2[k], face))
            out = vec6(x2[0], x2[1], x2[2], v2[0], v2[1], v2[2])
    return out


@ti.func
def box_contacts(x: vec3, x1: vec3, v1: vec3, box_lower: ti.template(), box_upper: ti.template(), box_count: ti.i32,
                 elasticity: ti.f32, friction: ti.f32, dt: ti.f32) -> vec6:
    """``box_contact`` with each of the ``box_count`` boxes (corners [m]) in order: (x, v) packed."""
    out = vec6(x1[0], x1[1], x1[2], v1[0], v1[1], v1[2])
    for b in range(box_count):
        out = box_contact(x, vec3(out[0], out[1], out[2]), vec3(out[3], out[4], out[5]), box_lower[b], box_upper[b],
                          elasticity, friction, dt)
    return out


@ti.func
def ground_and_boxes(x: vec3, v0: vec3, ground_height: ti.f32, elasticity: ti.f32, friction: ti.f32, dt: ti.f32,
                     box_lower: ti.template(), box_upper: ti.template(), box_count: ti.i32) -> vec6:
    """The ground impulse and position update, then the boxes: (x [m], v [m/s]) packed."""
    v1 = ground_velocity(x, v0, ground_height, elasticity, friction, dt)
    return box_contacts(x, ground_position(x, v0, v1, ground_height, dt), v1, box_lower, box_upper, box_count,
                        elasticity, friction, dt)


@ti.func
def cell_of(x: vec3, cell_size: ti.f32) -> ivec3:
    """Integer cell coordinates of x [m] in a grid of ``cell_size`` [m]."""
    return ti.cast(ti.floor(x / cell_size), ti.i32)


@ti.func
def cell_hash(cx: ti.i32, cy: ti.i32, cz: ti.i32, world: ti.i32, table: ti.i32) -> ti.i32:
    """Slot of cell (cx, cy, cz) of ``world`` in a table of ``table`` slots (collisions only cost time)."""
    h = (cx * 73856093) ^ (cy * 19349663) ^ (cz * 83492791) ^ (world * 1013904223)
    return ti.cast(ti.cast(h, ti.u32) % ti.cast(table, ti.u32), ti.i32)


@ti.kernel
def compute_spring_stiffness(log_stiffness: F1, rest: F1, y_min: ti.f32, y_max: ti.f32, stiffness: F1, spring_k: F1):
    """Effective Y [N] = clamp(exp(log Y), Y_min, Y_max) and k = Y/L [N/m]; Y = PRUNED where exp(log Y) <= Y_min."""
    for s in range(log_stiffness.shape[0]):
        y = ti.exp(log_stiffness[s])
        if y > y_min:
            yc = ti.math.clamp(y, y_min, y_max)
            stiffness[s] = yc
            spring_k[s] = yc / rest[s]
        else:
            stiffness[s] = PRUNED
            spring_k[s] = 0.0


@ti.kernel
def move_controllers(controller_q: V3, controller_qd: V3, dt: ti.f32, controller_q_out: V3):
    """Kinematic controller points [m]: x_c <- x_c + v_c·dt."""
    for c in range(controller_q.shape[0]):
        controller_q_out[c] = controller_q[c] + controller_qd[c] * dt


@ti.kernel
def eval_springs(q: V3, qd: V3, springs: I2, spring_k: F1, stiffness: F1, dashpot: ti.f32, particle_count: ti.i32,
                 f: V3):
    """Scatter spring forces [N] into f (atomic adds) over (world_count, spring_count)."""
    for w, s in ti.ndrange(q.shape[0] // particle_count, springs.shape[0]):
        y = stiffness[s]
        if y > PRUNED:
            i = springs[s, 0] + w * particle_count
            j = springs[s, 1] + w * particle_count
            force = spring_force(q[i], q[j], qd[i], qd[j], spring_k[s], y, dashpot)
            f[i] += force
            f[j] -= force


@ti.kernel
def eval_springs_gather(q: V3, qd: V3, offsets: I1, partner: I1, entry_spring: I1, spring_k: F1, stiffness: F1,
                        dashpot: ti.f32, particle_count: ti.i32, f: V3):
    """Gather: each particle adds the forces [N] of its own springs (CSR ``offsets``/``partner``), no atomics.

    Entries offsets[i]..offsets[i+1] list the partners j and spring ids of particle i, in a fixed
    order, so the sum is deterministic. The force on i is spring_force(x_i, x_j, ...) exactly.
    """
    for t in range(q.shape[0]):
        base = (t // particle_count) * particle_count
        i = t - base
        xi, vi = q[t], qd[t]
        acc = vec3(0.0)
        for e in range(offsets[i], offsets[i + 1]):
            s = entry_spring[e]
            y = stiffness[s]
            if y > PRUNED:
                j = partner[e] + base
                acc += spring_force(xi, q[j], vi, qd[j], spring_k[s], y, dashpot)
        f[t] += acc


@ti.kernel
def eval_controller_springs(q: V3, qd: V3, controller_q: V3, controller_qd: V3, attach_particle: I1,
                            attach_rest: F1, controller_stiffness: ti.f32, dashpot: ti.f32,
                            controller_velocity_scale: ti.f32, particle_count: ti.i32, controller_count: ti.i32, f: V3):
    """Forces [N] on particles attached to controller points; one thread per world, slots in order (no atomics).

    The dashpot damps ((s·v_c − v_i)·d)·d, s = ``controller_velocity_scale`` (Warp twin).
    """
    capacity = attach_particle.shape[0] // ti.max(controller_q.shape[0], 1)
    world_count = q.shape[0] // particle_count
    for w in range(world_count):
        if controller_stiffness > PRUNED:
            for k in range(w * controller_count * capacity, (w + 1) * controller_count * capacity):
                p = attach_particle[k]
                if p >= 0:
                    c = k // capacity
                    i = p + w * particle_count
                    f[i] += spring_force(q[i], controller_q[c], qd[i], controller_qd[c] * controller_velocity_scale,
                                         controller_stiffness / attach_rest[k], controller_stiffness, dashpot)


@ti.kernel
def integrate_velocity(qd: V3, f: V3, inv_mass: F1, particle_count: ti.i32, gravity: vec3, dt: ti.f32,
                       drag_factor: ti.f32, v_out: V3):
    """v <- (v + (f/m + g)·dt)·exp(−dt·drag) [m/s]."""
    for t in range(qd.shape[0]):
        v_out[t] = drag_velocity(qd[t], f[t], inv_mass[t % particle_count], gravity, dt, drag_factor)


@ti.func
def colliding_pair(i: ti.i32, j: ti.i32, particle_object: I1, rest_q: V3, self_collision: ti.i32,
                   self_rest_dist: ti.f32) -> ti.i32:
    """Particles i, j (ids within a world) may collide: different objects, or with self_collision
    one object at least self_rest_dist [m] apart in the rest shape rest_q [m] (Warp twin)."""
    ok = particle_object[i] != particle_object[j]
    if not ok and self_collision != 0:
        ok = (rest_q[j] - rest_q[i]).norm() >= self_rest_dist
    return ok


@ti.kernel
def eval_particle_collisions(cell_start: I1, cell_count: I1, cell_particles: I1, cell_size: ti.f32, q: V3, v: V3,
                             particle_object: I1, inv_mass: F1, particle_count: ti.i32, collision_dist: ti.f32,
                             elasticity: ti.f32, friction: ti.f32, rest_q: V3, self_collision: ti.i32,
                             self_rest_dist: ti.f32, v_out: V3):
    """Impulses between approaching particles of different objects in one world, averaged (Warp twin);
    with self_collision != 0 also of one object at least self_rest_dist [m] apart at rest (rest_q [m]).

    Candidates come from the 27 grid cells around x_i (grid of ``grid.py``, cell size >= collision_dist).
    A pinned i (inv_mass 0) keeps its velocity; a pinned j leaves i the whole impulse.
    """
    table = cell_start.shape[0]
    for t in range(q.shape[0]):
        xi, vi = q[t], v[t]
        wi = t // particle_count
        li = t % particle_count
        dv = vec3(0.0)
        count = 0
        c = cell_of(xi, cell_size)
        free = inv_mass[li] > 0.0
        for ox, oy, oz in ti.static(ti.ndrange((-1, 2), (-1, 2), (-1, 2))):
            h = cell_hash(c[0] + ox, c[1] + oy, c[2] + oz, wi, table)
            for m in range(cell_start[h], cell_start[h] + cell_count[h]):
                j = cell_particles[m]
                if free and j != t and j // particle_count == wi and colliding_pair(
                        li, j % particle_count, particle_object, rest_q, self_collision, self_rest_dist):
                    dx = q[j] - xi
                    dist = dx.norm()
                    u = v[j] - vi
                    if dist < collision_dist and dist > 1.0e-9 and dx.dot(u) < -1.0e-4:
                        n = dx / dist
                        un = u.dot(n) * n
                        ut = u - un
                        a = ti.max(0.0, 1.0 - friction * (1.0 + elasticity) * un.norm() / ti.max(ut.norm(), 1.0e-6))
                        share = ti.select(inv_mass[j % particle_count] > 0.0, 0.5, 1.0)
                        dv += share * ((1.0 + elasticity) * un - (a - 1.0) * ut)
                        count += 1
        if count > 0:
            vi += dv / ti.cast(count, ti.f32)
        v_out[t] = vi


@ti.kernel
def integrate_ground(q: V3, v: V3, ground_height: ti.f32, elasticity: ti.f32, friction: ti.f32, dt: ti.f32,
                     box_lower: V3, box_upper: V3, box_count: ti.i32, q_out: V3, qd_out: V3):
    """Ground impulse (restitution, friction, time of impact), the position update [m], then the boxes."""
    for t in range(q.shape[0]):
        xv = ground_and_boxes(q[t], v[t], ground_height, elasticity, friction, dt, box_lower, box_upper, box_count)
        q_out[t] = vec3(xv[0], xv[1], xv[2])
        qd_out[t] = vec3(xv[3], xv[4], xv[5])
