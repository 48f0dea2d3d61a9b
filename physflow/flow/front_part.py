"""The moving front of a cabinet-like object in its observed cluster: a drawer and its handle.

A closed drawer is not a cluster of its own: its front and the cabinet around it touch, and
DBSCAN joins them. What tells it apart is geometry a camera sees. The cabinet's top plate (the
cluster's highest points) is a rectangle; a handle stands out of one of its four sides, and
that side is the front. :func:`front_part` finds that side, its outward normal (the way a
drawer slides out) and the drawer's points: what stands out of the front (the handle and its
brackets, or the drawer's part already out) and, on the front's face, the points nearer the
drawer's stated colour than the cabinet's (the cabinet's rail and side edges stay out).
World frame, metres, z up.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class FrontPart:
    """index (K,) int into the cluster's points: the drawer (face and handle); handle (M,) int:
    the points standing out of the front; normal (3,): the front's outward horizontal normal;
    centre (3,): the front face's centre (its middle, at the top rectangle's side, half the
    top's height); body_size (2,) [m] (along the normal, across it) and body_top (z [m]) of the
    top plate's rectangle."""

    index: np.ndarray
    handle: np.ndarray
    normal: np.ndarray
    centre: np.ndarray
    body_size: np.ndarray
    body_top: float


def _sides(centre: np.ndarray, size: np.ndarray, yaw: float):
    """The rectangle's four sides as (outward normal (2,), half extent along it, half extent across)."""
    u = np.array([np.cos(yaw), np.sin(yaw)])
    v = np.array([-u[1], u[0]])
    return [(s * u, size[0] / 2, size[1] / 2) for s in (1, -1)] + [(s * v, size[1] / 2, size[0] / 2) for s in (1, -1)]


def front_part(points: np.ndarray, colours: np.ndarray, table_z: float, *, part_colour=None, body_colour=None,
               top_depth: float = 0.012, face_depth: float = 0.015, stand_out: float = 0.01,
               min_handle: int = 10) -> FrontPart:
    """The front of the cabinet seen as ``points`` (N, 3) [m] with ``colours`` (N, 3) RGB in
    [0, 1], on a table at ``table_z`` [m].

    The top plate: the points within ``top_depth`` of the cluster's top (its 98th height
    percentile). The front: the side of the plate's minimum-area rectangle with the most points
    more than ``stand_out`` beyond it, across the side's span and below the plate (a handle).
    The drawer: those points, and the points on the front's face (within ``face_depth`` behind
    the side) whose chromaticity is nearer ``part_colour`` than ``body_colour`` (both RGB;
    without them, the whole face). Raises ValueError when no side has ``min_handle`` such points.
    """
    from physflow.flow.object_choice import chromaticity
    from physflow.flow.scene_clusters import footprint

    pts = np.asarray(points, float)
    col = np.asarray(colours, float)
    if pts.ndim != 2 or pts.shape[1] != 3 or col.shape != pts.shape:
        raise ValueError(f"front_part: expected points (N, 3) and colours of the same shape, got {pts.shape} "
                         f"and {col.shape}")
    top_z = float(np.percentile(pts[:, 2], 98))
    plate = pts[pts[:, 2] > top_z - top_depth]
    if len(plate) < 20:
        raise ValueError(f"front_part: {len(plate)} points on the cabinet's top, too few for its rectangle")
    centre, size, yaw = footprint(plate)
    rel = pts[:, :2] - centre
    below = pts[:, 2] < top_z - top_depth
    best = None
    for n, along, across in _sides(centre, size, yaw):
        t = np.array([-n[1], n[0]])
        d, lateral = rel @ n - along, np.abs(rel @ t)
        out = np.flatnonzero((d > stand_out) & (lateral < across) & below)
        if best is None or len(out) > len(best[1]):
            best = (n, out, d, lateral, along, across)
    n, handle, d, lateral, along, across = best
    if len(handle) < min_handle:
        raise ValueError(f"front_part: no side of the cabinet's top has a handle standing out of it "
                         f"({len(handle)} points beyond the best side, {min_handle} wanted)")
    face = (d > -face_depth) & (d <= stand_out) & (lateral < across) & below
    if part_colour is not None and body_colour is not None:
        ch = chromaticity(col)
        face &= (np.linalg.norm(ch - chromaticity(part_colour), axis=1)
                 < np.linalg.norm(ch - chromaticity(body_colour), axis=1))
    index = np.union1d(handle, np.flatnonzero(face))
    normal = np.r_[n, 0.0]
    front_centre = np.r_[centre + along * n, (table_z + top_z) / 2]
    return FrontPart(index, handle, normal, front_centre, np.array([2 * along, 2 * across]), top_z)


def slide_along(first: np.ndarray, now: np.ndarray, normal: np.ndarray, *, lo: float = -0.05, hi: float = 0.3,
                step: float = 0.005) -> float:
    """[m] how far out along ``normal`` (3,) the drawer seen as ``first`` (N, 3) has slid to
    lie on the points seen ``now`` (M, 3): the shift in [``lo``, ``hi``] whose moved points have
    the smallest median distance to ``now`` (a grid of ``step``, then refined to a tenth of it).
    The median keeps the points the hand hides now out of it. NaN where either cloud is empty."""
    from scipy.spatial import cKDTree

    first, now = np.asarray(first, float), np.asarray(now, float)
    if len(first) == 0 or len(now) == 0:
        return float("nan")
    tree, n = cKDTree(now), np.asarray(normal, float)

    def cost(s):
        return float(np.median(tree.query(first + s * n)[0]))

    best = min(np.arange(lo, hi + step / 2, step), key=cost)
    return float(min(np.linspace(best - step, best + step, 21), key=cost))
