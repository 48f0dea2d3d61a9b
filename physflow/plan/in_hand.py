"""Where the object went while the gripper closed: a rigid registration of two observed clouds.

The rigid executor assumes the object stays put while the jaws close. A fixed-jaw gripper
(Spot's) pushes it a few millimetres; the flow's motion then carries that error to the goal.
Registering the object's cloud before the grasp onto the one seen after closing (the fingers
hide part of it) gives the shift to re-plan with.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.kabsch import kabsch


def register_clouds(source: np.ndarray, target: np.ndarray, *, iterations: int = 40, keep: float = 0.8,
                    max_points: int = 4000, tol: float = 1e-5, seed: int = 0) -> tuple[np.ndarray, float]:
    """Trimmed point-to-point ICP: the (4,4) rigid transform T with T @ source ≈ target.

    source (N,3), target (M,3) [m], world frame, starting from the identity (small motions).
    Every target point is matched to its nearest transformed source point; the ``keep`` share
    with the smallest distances is fitted (a partly hidden target has no partner for the rest).
    Returns T and the trimmed RMS residual [m]. Raises ValueError on clouds under 10 points.
    """
    from scipy.spatial import cKDTree

    source = np.asarray(source, float)
    target = np.asarray(target, float)
    for name, pts in (("source", source), ("target", target)):
        if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 10:
            raise ValueError(f"register_clouds: {name} must be (N>=10, 3); got {pts.shape}")
    rng = np.random.default_rng(seed)
    if len(target) > max_points:
        target = target[rng.choice(len(target), max_points, replace=False)]
    pose = np.eye(4)
    rms = np.inf
    n_keep = max(3, int(keep * len(target)))
    for _ in range(iterations):
        moved = source @ pose[:3, :3].T + pose[:3, 3]
        dist, idx = cKDTree(moved).query(target)
        order = np.argsort(dist)[:n_keep]
        fit = kabsch(moved[idx[order]], target[order])
        step = fit.matrix
        pose = step @ pose
        new_rms = float(np.sqrt(np.mean(dist[order] ** 2)))
        if abs(rms - new_rms) < tol and np.linalg.norm(step[:3, 3]) < tol:
            rms = new_rms
            break
        rms = new_rms
    return pose, rms
