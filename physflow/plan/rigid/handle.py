"""The grasp cloud of an articulated part's handle, from the camera's one-sided view of it."""

from __future__ import annotations

import numpy as np


def handle_cloud(points, normals, direction, depth=0.025):
    """The part standing out along ``direction`` (a handle), completed by mirroring it through
    its axis (a bar's unseen back). Returns (points, normals, the bar's axis (3,) unit)."""
    along = points @ direction
    sel = along >= along.max() - depth
    part, nrm = points[sel], normals[sel]
    centre = part.mean(axis=0)
    _, _, vt = np.linalg.svd(part - centre, full_matrices=False)
    axis = vt[0]
    centre = bar_axis_point(part, centre, axis)
    rel = part - centre
    foot = centre + np.outer(rel @ axis, axis)
    mirrored = 2 * foot - part
    m_nrm = 2 * np.outer(nrm @ axis, axis) - nrm
    return np.vstack([part, mirrored]), np.vstack([nrm, m_nrm]), axis


def bar_grasps(grasps, axis, pull, approach_axis, max_cos=0.5):
    """The ``grasps`` that come at the bar from the side it is pulled to and across it: their
    approach (the TCP frame's ``approach_axis``) within 60 deg of against ``pull`` (3,) and at
    least 60 deg (``max_cos``) off the bar's ``axis`` (3,), in their order; all of them where
    none does. A hand that comes along the bar holds it between its fingertips, and one that
    comes from above or behind it pulls on its fingertips' grip: both slip off as they pull."""
    approach = [g.pose[:3, :3] @ np.asarray(approach_axis, float) for g in grasps]
    kept = [g for g, a in zip(grasps, approach) if abs(a @ axis) <= max_cos and -(a @ pull) >= max_cos]
    return kept or list(grasps)


def bar_axis_point(part, centre, axis, half_span=0.03):
    """A point on a bar's axis: a circle fitted (Kasa least squares) to the cross-section of its
    middle ``half_span`` m. The seen half of a bar has its centroid ~2r/π off the axis toward the
    camera, which would put a grasp's centre on the bar's near surface. Falls back to ``centre``."""
    rel = part - centre
    t = rel @ axis
    mid = np.abs(t - np.median(t)) < half_span
    if mid.sum() < 20:
        return centre
    e1 = np.cross(axis, [0.0, 0.0, 1.0]) if abs(axis[2]) < 0.9 else np.cross(axis, [1.0, 0.0, 0.0])
    e1 /= np.linalg.norm(e1)
    e2 = np.cross(axis, e1)
    x, y = rel[mid] @ e1, rel[mid] @ e2
    sol = np.linalg.lstsq(np.stack([2 * x, 2 * y, np.ones_like(x)], axis=1), x * x + y * y, rcond=None)[0]
    radius = np.sqrt(max(sol[2] + sol[0] ** 2 + sol[1] ** 2, 0.0))
    if not 0.002 < radius < 0.04:
        return centre
    return centre + sol[0] * e1 + sol[1] * e2
