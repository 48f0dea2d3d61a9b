"""Point sets for the builder's shape helpers, and the PhysTwin-sized reference rope."""

from __future__ import annotations

import numpy as np

__all__ = ["rope_points", "grid_points", "reference_rope"]


def rope_points(start, end, *, tube_radius: float, ring_size: int, ring_count: int) -> np.ndarray:
    """Particles of a tube from ``start`` to ``end`` [m]: ``ring_count`` rings of ``ring_size`` points.

    Successive rings are rotated by half a step so the surface samples are staggered. (R·K, 3).
    """
    a, b = np.asarray(start, dtype=np.float64), np.asarray(end, dtype=np.float64)
    axis = b - a
    length = np.linalg.norm(axis)
    if length <= 0 or ring_count < 2 or ring_size < 1 or tube_radius < 0:
        raise ValueError(f"rope needs start != end, ring_count >= 2, ring_size >= 1, tube_radius >= 0; "
                         f"got length {length}, {ring_count}, {ring_size}, {tube_radius}")
    u = axis / length
    helper = np.array([0.0, 0.0, 1.0]) if abs(u[2]) < 0.9 else np.array([1.0, 0.0, 0.0])
    e1 = np.cross(u, helper)
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(u, e1)
    t = np.linspace(0.0, 1.0, ring_count)
    k = np.arange(ring_size)
    ang = 2 * np.pi * (k[None, :] + 0.5 * (np.arange(ring_count)[:, None] % 2)) / ring_size
    ring = tube_radius * (np.cos(ang)[..., None] * e1 + np.sin(ang)[..., None] * e2)
    return (a + t[:, None, None] * axis + ring).reshape(-1, 3)


def grid_points(origin, size, resolution) -> np.ndarray:
    """Row-major (ny, nx) grid in the xy plane at ``origin`` spanning ``size`` [m]; (ny·nx, 3)."""
    nx, ny = resolution
    xs = np.linspace(0.0, size[0], nx)
    ys = np.linspace(0.0, size[1], ny)
    gx, gy = np.meshgrid(xs, ys)
    pts = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    return pts + np.asarray(origin, dtype=np.float64)


def reference_rope(*, height: float = 0.01, length: float = 0.5):
    """The PhysTwin-sized benchmark rope: 432 particles (72 rings × 6), ~6,100 springs.

    Lies along x, centred at the origin, ``height`` [m] above the ground. Returns the builder.
    """
    from .builder import SpringMassBuilder

    b = SpringMassBuilder()
    half = 0.5 * length
    b.add_rope((-half, 0.0, height), (half, 0.0, height), tube_radius=0.004, ring_size=6, ring_count=72,
               spring_radius=0.02, max_neighbours=30)
    return b
