"""The observed scene as a table plane and object clusters, from a point cloud (no labels).

``table_plane`` fits the supporting plane with RANSAC (open3d ``segment_plane``): the largest
near-horizontal plane of the cloud. ``object_clusters`` keeps the points above it and splits
them with DBSCAN (open3d ``cluster_dbscan``); each :class:`Cluster` carries its points, the
indices of those points in the input (to lift it back to pixels), its mean colour and its
footprint (the minimum-area rectangle of its points seen from above). World frame, metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Plane:
    """Plane n . x = offset with unit normal ``normal`` (3,) pointing up; ``inliers`` (M,) int
    indices of the points within the RANSAC distance."""

    normal: np.ndarray
    offset: float
    inliers: np.ndarray

    def height(self, points: np.ndarray) -> np.ndarray:
        """Signed distance [m] of points (N, 3) above the plane."""
        return np.asarray(points, float) @ self.normal - self.offset

    @property
    def z(self) -> float:
        """The plane's height at x = y = 0 [m] (the table height for a level table)."""
        return float(self.offset / self.normal[2])


@dataclass(frozen=True)
class Cluster:
    """One object-like cluster above the table.

    index (M,) int into the clustered cloud; points (M, 3) [m]; colour (3,) mean RGB in [0, 1];
    footprint_centre (2,) xy [m], footprint_size (2,) [m] (long side first), footprint_yaw [rad]
    of the long side; top (z [m] of the 98th height percentile); bottom (2nd percentile).
    """

    index: np.ndarray
    points: np.ndarray
    colour: np.ndarray
    footprint_centre: np.ndarray
    footprint_size: np.ndarray
    footprint_yaw: float
    top: float
    bottom: float

    @property
    def size(self) -> np.ndarray:
        """(3,) [m]: footprint long side, short side, height above the table."""
        return np.r_[self.footprint_size, self.top - self.bottom]

    def box(self, margin: float = 0.0) -> tuple[np.ndarray, np.ndarray]:
        """World AABB (centre (3,), half size (3,)) of the points down to the table under them
        (``bottom``: the points a few mm above it are not clustered), grown by ``margin`` [m]."""
        lo, hi = self.points.min(axis=0) - margin, self.points.max(axis=0) + margin
        lo[2] = min(lo[2], self.bottom - margin)
        return (lo + hi) / 2, (hi - lo) / 2


def _cloud(points: np.ndarray):
    import open3d as o3d

    pcd = o3d.geometry.PointCloud()
    pcd.points = o3d.utility.Vector3dVector(np.asarray(points, np.float64))
    return pcd


def table_plane(points: np.ndarray, *, distance: float = 0.004, max_tilt_deg: float = 10.0, tries: int = 3,
                seed: int = 0) -> Plane:
    """The largest plane of ``points`` (N, 3) whose normal is within ``max_tilt_deg`` of +z.

    Planes are found one after another (up to ``tries``, each on the points the earlier ones
    left); a steep one (a wall, a board's side) is skipped. Raises ValueError if none is level.
    """
    import open3d as o3d

    pts = np.asarray(points, np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 50:
        raise ValueError(f"table_plane: expected (N >= 50, 3) points, got {pts.shape}")
    o3d.utility.random.seed(int(seed))
    left = np.arange(len(pts))
    best = None
    for _ in range(tries):
        if len(left) < 50:
            break
        model, inl = _cloud(pts[left]).segment_plane(distance, 3, 200)
        normal = np.asarray(model[:3], float)
        scale = np.linalg.norm(normal)
        normal, offset = normal / scale, -float(model[3]) / scale
        if normal[2] < 0:
            normal, offset = -normal, -offset
        idx = left[np.asarray(inl, int)]
        if normal[2] >= np.cos(np.deg2rad(max_tilt_deg)) and (best is None or len(idx) > len(best.inliers)):
            best = Plane(normal, offset, idx)
        left = np.setdiff1d(left, idx, assume_unique=True)
    if best is None:
        raise ValueError(f"table_plane: no plane within {max_tilt_deg} deg of level among {len(pts)} points")
    return best


def footprint(points: np.ndarray) -> tuple[np.ndarray, np.ndarray, float]:
    """(centre (2,), size (2,) long side first, yaw [rad] of the long side) of the minimum-area
    rectangle around the xy of ``points`` (N, 3)."""
    import cv2

    xy = np.ascontiguousarray(np.asarray(points, np.float32)[:, :2])
    (cx, cy), (w, h), angle = cv2.minAreaRect(xy)
    yaw = np.deg2rad(angle)
    if h > w:
        w, h, yaw = h, w, yaw + np.pi / 2
    yaw = (yaw + np.pi / 2) % np.pi - np.pi / 2
    return np.array([cx, cy], float), np.array([w, h], float), float(yaw)


def _merge_columns(groups: list[np.ndarray], pts: np.ndarray, gap: float) -> list[np.ndarray]:
    """Groups of point indices joined where two come within ``gap`` [m] of each other seen from
    above and overlap in height: the two sides of one object that a depth jump split (a cup's
    outer front wall and its inner back wall, seen over the rim). Objects side by side stay
    apart, and so does one held above another."""
    from scipy.spatial import cKDTree

    n = len(groups)
    parent = list(range(n))

    def root(i):
        while parent[i] != i:
            parent[i] = parent[parent[i]]
            i = parent[i]
        return i

    trees = [cKDTree(pts[g, :2]) for g in groups]
    spans = [(pts[g, 2].min(), pts[g, 2].max()) for g in groups]
    for i in range(n):
        for j in range(i + 1, n):
            if spans[i][0] > spans[j][1] or spans[j][0] > spans[i][1]:
                continue
            dist, _ = trees[j].query(pts[groups[i], :2], distance_upper_bound=gap)
            if np.isfinite(dist).any():
                parent[root(j)] = root(i)
    merged: dict[int, list] = {}
    for i in range(n):
        merged.setdefault(root(i), []).append(groups[i])
    return [np.sort(np.concatenate(parts)) for parts in merged.values()]


def object_clusters(points: np.ndarray, colours: np.ndarray, plane: Plane, *, min_height: float = 0.008,
                    max_height: float = 0.6, eps: float = 0.012, core_points: int = 8, min_points: int = 30,
                    merge_gap: float = 0.025) -> list[Cluster]:
    """DBSCAN clusters of the points (N, 3) between ``min_height`` and ``max_height`` [m] above
    ``plane``, largest first; ``colours`` (N, 3) RGB in [0, 1] or uint8. ``eps`` [m], ``core_points``:
    DBSCAN's neighbourhood radius and core count (a far object's sparse, noisy points still
    connect); parts within ``merge_gap`` [m] of each other from above are joined; clusters of
    fewer than ``min_points`` points are dropped."""
    pts = np.asarray(points, np.float64)
    col = np.asarray(colours, np.float64)
    if col.shape != pts.shape:
        raise ValueError(f"object_clusters: colours {col.shape} do not match points {pts.shape}")
    if col.max(initial=0) > 1.0:
        col = col / 255.0
    height = plane.height(pts)
    above = np.flatnonzero((height > min_height) & (height < max_height))
    if len(above) < min_points:
        return []
    labels = np.asarray(_cloud(pts[above]).cluster_dbscan(eps, core_points), int)
    groups = _merge_columns([above[labels == k] for k in range(labels.max(initial=-1) + 1)], pts, merge_gap)
    out = []
    for idx in groups:
        if len(idx) < min_points:
            continue
        c, size, yaw = footprint(pts[idx])
        z = pts[idx, 2]
        # the bottom is the table under it: a cluster seen from above shows no underside
        bottom = float(np.median(plane.offset - pts[idx, :2] @ plane.normal[:2]) / plane.normal[2])
        out.append(Cluster(idx, pts[idx], col[idx].mean(axis=0), c, size, yaw, float(np.percentile(z, 98)),
                           min(bottom, float(np.percentile(z, 2)))))
    return sorted(out, key=lambda cl: -len(cl.index))
