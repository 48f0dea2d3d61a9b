"""A hashed uniform grid of particles for the Taichi collision kernel (Warp's HashGrid role).

Cells of ``cell_size`` [m] (>= the collision distance), keyed by (cell, world) and hashed into
``cell_start.shape[0]`` slots; ``cell_particles[cell_start[h] : cell_start[h] + cell_count[h]]``
are the particles of slot h. Rebuilt once per frame, like the Warp backend's grid.
"""


import taichi as ti

from .spring_mass import I1, V3, cell_hash, cell_of


@ti.kernel
def build_grid(q: V3, cell_size: ti.f32, particle_count: ti.i32, cell_start: I1, cell_count: I1, cell_cursor: I1,
               cell_particles: I1):
    """Sort the particle indices of q (flat, world-major) into the hashed cells."""
    table = cell_start.shape[0]
    for h in range(table):
        cell_count[h] = 0
        cell_cursor[h] = 0
    for t in range(q.shape[0]):
        h = cell_hash_of(q[t], cell_size, t // particle_count, table)
        ti.atomic_add(cell_count[h], 1)
    running = 0
    ti.loop_config(serialize=True)
    for h in range(table):
        cell_start[h] = running
        running += cell_count[h]
    for t in range(q.shape[0]):
        h = cell_hash_of(q[t], cell_size, t // particle_count, table)
        slot = ti.atomic_add(cell_cursor[h], 1)
        cell_particles[cell_start[h] + slot] = t


@ti.func
def cell_hash_of(x, cell_size: ti.f32, world: ti.i32, table: ti.i32) -> ti.i32:
    c = cell_of(x, cell_size)
    return cell_hash(c[0], c[1], c[2], world, table)
