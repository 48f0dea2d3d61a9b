"""Where the object is now against where it was seen: a rigid registration of two clouds.

The rigid executor assumes the object stays put while the jaws close and then moves rigidly
with the hand. A fixed-jaw gripper (Spot's) pushes it a few millimetres, and an arm trailing
its targets carries it off the flow; registering the first-seen cloud (moved by the flow's pose)
onto the one the camera sees now gives the offset to re-plan with (``physflow.run.rigid``).
"""

from __future__ import annotations

import numpy as np


def _normals(points: np.ndarray, tree, k: int = 12) -> np.ndarray:
    """(N,3) unit normals: the least-spread direction of each point's k nearest neighbours."""
    _, idx = tree.query(points, k=min(k, len(points)))
    nb = points[idx] - points[idx].mean(axis=1, keepdims=True)
    _, _, vt = np.linalg.svd(np.einsum("nki,nkj->nij", nb, nb))
    return vt[:, 2]


def register_clouds(source: np.ndarray, target: np.ndarray, *, iterations: int = 50, keep: float = 0.8,
                    max_points: int = 4000, tol: float = 1e-6, seed: int = 0) -> tuple[np.ndarray, float]:
    """Trimmed point-to-plane ICP: the (4,4) rigid transform T with T @ source ≈ target.

    source (N,3), target (M,3) [m], world frame, starting from the identity (small motions).
    Every target point is matched to its nearest transformed source point and the residual is
    measured along the source's local normal (point-to-point stalls when a box slides along its
    own faces: resampled faces pair up anywhere on them); the ``keep`` share with the smallest
    distances is fitted (a partly hidden target has no partner for the rest). Returns T and
    the trimmed RMS point-to-plane residual [m]. Raises ValueError on clouds under 10 points.
    """
    from scipy.spatial import cKDTree
    from scipy.spatial.transform import Rotation

    source = np.asarray(source, float)
    target = np.asarray(target, float)
    for name, pts in (("source", source), ("target", target)):
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 10:
            raise ValueError(f"register_clouds: {name} must be (N>=10, 3); got {pts.shape}")
    rng = np.random.default_rng(seed)
    if len(target) > max_points:
        target = target[rng.choice(len(target), max_points, replace=False)]
    src_tree = cKDTree(source)
    src_normals = _normals(source, src_tree)
    inv = np.eye(4)  # source-frame view of the target: inv = T^-1
    n_keep = max(6, int(keep * len(target)))
    rms = np.inf
    for _ in range(iterations):
        moved = target @ inv[:3, :3].T + inv[:3, 3]
        dist, idx = src_tree.query(moved)
        order = np.argsort(dist)[:n_keep]
        p, q, n = moved[order], source[idx[order]], src_normals[idx[order]]
        # linearised: (p + w x p + t - q) . n = 0  ->  [p x n, n] [w; t] = (q - p) . n
        a = np.hstack([np.cross(p, n), n])
        b = np.einsum("ij,ij->i", q - p, n)
        x = np.linalg.lstsq(a, b, rcond=None)[0]
        step = np.eye(4)
        step[:3, :3] = Rotation.from_rotvec(x[:3]).as_matrix()
        step[:3, 3] = x[3:]
        inv = step @ inv
        rms = float(np.sqrt(np.mean((a @ x - b) ** 2)))
        if np.linalg.norm(x) < tol:
            break
    return np.linalg.inv(inv), rms
