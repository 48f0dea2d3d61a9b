"""Rigid object motion from 3D point flow: weighted Kabsch/Umeyama with RANSAC.

Every frame t is fitted directly against frame 0 on the points visible in both (chaining
frame-to-frame deltas drifts). Poses are 4x4 homogeneous matrices in the world frame [m]:
``T[t] @ [p_0; 1] ≈ [p_t; 1]`` for a point p on the rigid object.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

_MIN_POINTS = 3


class DegenerateFlowError(ValueError):
    """A frame's visible points cannot determine a rigid motion (too few or collinear)."""


@dataclass(frozen=True)
class RigidFit:
    """One rigid fit of source onto target points.

    rotation (3,3), translation (3,) [m], scale: Umeyama similarity scale (1 for a rigid
    object; ≠ 1 flags depth-scale drift), inliers (K,) bool, rms: inlier residual [m].
    """

    rotation: np.ndarray
    translation: np.ndarray
    scale: float
    inliers: np.ndarray
    rms: float

    @property
    def matrix(self) -> np.ndarray:
        """The rigid transform as a (4,4) matrix (scale not applied)."""
        out = np.eye(4)
        out[:3, :3] = self.rotation
        out[:3, 3] = self.translation
        return out


@dataclass(frozen=True)
class FlowPoses:
    """Object poses recovered from a flow.

    poses (T,4,4): motion from frame 0 to frame t (poses[0] = identity), world frame [m].
    scales (T,): Umeyama scale per frame. inlier_counts (T,): points used per frame.
    rms (T,): inlier residual per frame [m]. bridged (T,) bool: frames filled by interpolation.
    """

    poses: np.ndarray
    scales: np.ndarray
    inlier_counts: np.ndarray
    rms: np.ndarray
    bridged: np.ndarray


def _check_pair(source: np.ndarray, target: np.ndarray, weights: np.ndarray | None):
    source = np.asarray(source, dtype=np.float64)
    target = np.asarray(target, dtype=np.float64)
    if source.ndim != 2 or source.shape[1] != 3 or source.shape != target.shape:
        raise ValueError(f"source and target must both be (K,3); got {source.shape} and {target.shape}")
    if weights is None:
        weights = np.ones(len(source))
    weights = np.asarray(weights, dtype=np.float64)
    if weights.shape != (len(source),) or np.any(weights < 0) or not np.all(np.isfinite(weights)):
        raise ValueError(f"weights must be (K,)={len(source)} finite and >= 0; got shape {weights.shape}")
    if not (np.all(np.isfinite(source)) and np.all(np.isfinite(target))):
        raise ValueError("source and target contain non-finite coordinates")
    return source, target, weights


def kabsch(
    source: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    collinear_tol: float = 1e-3,
    label: str = "",
) -> RigidFit:
    """Weighted least-squares rigid fit ``target ≈ R @ source + t`` with the reflection fix.

    source, target: (K,3) [m]; weights: (K,) ≥ 0. Also returns the Umeyama scale
    c = tr(ΣD) / Σ w|p − p̄|² as a diagnostic (the rigid R, t are fitted with c = 1).
    Raises DegenerateFlowError (prefixed with ``label``) for < 3 weighted points or points
    whose spread is near a line (σ₂/σ₁ < collinear_tol): rotation about the line is unobservable.
    """
    source, target, weights = _check_pair(source, target, weights)
    used = weights > 0
    if used.sum() < _MIN_POINTS:
        raise DegenerateFlowError(f"{label}only {int(used.sum())} weighted points; a rigid fit needs >= 3")
    w = weights / weights.sum()
    src_mean = w @ source
    tgt_mean = w @ target
    src_c = source - src_mean
    tgt_c = target - tgt_mean
    spread = np.linalg.svd(src_c * np.sqrt(w)[:, None], compute_uv=False)
    if spread[0] < 1e-9 or spread[1] / spread[0] < collinear_tol:
        raise DegenerateFlowError(
            f"{label}points are (near-)collinear (σ2/σ1 = {spread[1] / max(spread[0], 1e-300):.2e} "
            f"< {collinear_tol:g}); rotation about their line is unobservable"
        )
    cov = (src_c * w[:, None]).T @ tgt_c  # H = Σ w p q^T
    u, sig, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(vt.T @ u.T))
    d = 1.0 if d == 0 else d
    diag = np.array([1.0, 1.0, d])
    rot = vt.T @ np.diag(diag) @ u.T
    trans = tgt_mean - rot @ src_mean
    var_src = float(w @ np.sum(src_c**2, axis=1))
    scale = float((sig * diag).sum() / var_src)
    resid = np.linalg.norm(source @ rot.T + trans - target, axis=1)
    rms = float(np.sqrt(w @ resid**2))
    return RigidFit(rot, trans, scale, used.copy(), rms)


def ransac_kabsch(
    source: np.ndarray,
    target: np.ndarray,
    weights: np.ndarray | None = None,
    *,
    threshold: float = 0.015,
    iterations: int = 500,
    min_inliers: int = 6,
    noise_factor: float | None = None,
    min_threshold: float = 0.002,
    seed: int = 0,
    label: str = "",
) -> RigidFit:
    """Kabsch robust to outlier tracks: 3-point RANSAC, then a weighted refit on the inliers.

    threshold: inlier distance [m] for the consensus. The refit is repeated on its own inliers
    so the final inlier set is consistent with the returned motion; with ``noise_factor`` the
    refits' threshold shrinks to ``noise_factor`` x the median inlier residual (never below
    ``min_threshold``): the consensus threshold must be loose enough for any flow, but tracks
    that drifted a few times the noise level still tilt a least-squares pose.
    """
    source, target, weights = _check_pair(source, target, weights)
    valid = np.flatnonzero(weights > 0)
    if len(valid) < max(min_inliers, _MIN_POINTS):
        raise DegenerateFlowError(
            f"{label}only {len(valid)} visible points; robust fitting needs >= {max(min_inliers, _MIN_POINTS)}"
        )
    rng = np.random.default_rng(seed)
    src, tgt = source[valid], target[valid]
    best_count, best_score, best_mask = -1, np.inf, None
    done, batch = 0, 64
    needed = iterations
    while done < min(iterations, needed):
        picks = np.stack([rng.choice(len(valid), size=3, replace=False) for _ in range(batch)])
        rots, trans, ok = _batched_three_point_fits(src[picks], tgt[picks])
        err = np.linalg.norm(np.einsum("bij,kj->bki", rots, src) + trans[:, None] - tgt[None], axis=2)
        err[~ok] = np.inf
        counts = (err < threshold).sum(axis=1)
        scores = np.minimum(err, threshold).sum(axis=1)  # MSAC tie-break
        i = int(np.lexsort((scores, -counts))[0])
        if counts[i] > best_count or (counts[i] == best_count and scores[i] < best_score):
            best_count, best_score, best_mask = int(counts[i]), float(scores[i]), err[i] < threshold
            # Adaptive stop: enough samples to draw one all-inlier triple with 99.9 % probability.
            p_all = (best_count / len(valid)) ** 3
            needed = iterations if p_all < 1e-6 else int(np.ceil(np.log(1e-3) / np.log1p(-min(p_all, 1 - 1e-12))))
        done += batch
    if best_mask is None or best_count < min_inliers:
        raise DegenerateFlowError(
            f"{label}RANSAC found {max(best_count, 0)} inliers (< {min_inliers}) within {threshold} m"
        )
    inliers = np.zeros(len(source), dtype=bool)
    inliers[valid[best_mask]] = True
    limit = threshold
    for _ in range(4 if noise_factor else 2):
        fit = kabsch(source, target, np.where(inliers, weights, 0.0), label=label)
        err = np.linalg.norm(source @ fit.rotation.T + fit.translation - target, axis=1)
        if noise_factor:
            limit = float(np.clip(noise_factor * np.median(err[inliers]), min_threshold, limit))
        refined = (err < limit) & (weights > 0)
        if refined.sum() < min_inliers or np.array_equal(refined, inliers):
            break
        inliers = refined
    return RigidFit(fit.rotation, fit.translation, fit.scale, inliers, fit.rms)


def _batched_three_point_fits(src: np.ndarray, tgt: np.ndarray):
    """Kabsch on B point triples at once: src, tgt (B,3,3) -> R (B,3,3), t (B,3), ok (B,)."""
    src_mean, tgt_mean = src.mean(axis=1), tgt.mean(axis=1)
    a, b = src - src_mean[:, None], tgt - tgt_mean[:, None]
    cov = np.einsum("bki,bkj->bij", a, b)
    u, _, vt = np.linalg.svd(cov)
    d = np.sign(np.linalg.det(np.einsum("bji,bkj->bik", vt, u)))
    d[d == 0] = 1.0
    diag = np.ones((len(src), 3))
    diag[:, 2] = d
    rots = np.einsum("bji,bj,bkj->bik", vt, diag, u)
    area = np.linalg.norm(np.cross(a[:, 1] - a[:, 0], a[:, 2] - a[:, 0]), axis=1)
    trans = tgt_mean - np.einsum("bij,bj->bi", rots, src_mean)
    return rots, trans, area > 1e-8


def interpolate_pose(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """Geodesic interpolation between two (4,4) rigid poses, alpha in [0,1]."""
    from scipy.spatial.transform import Rotation, Slerp

    rots = Rotation.from_matrix(np.stack([a[:3, :3], b[:3, :3]]))
    out = np.eye(4)
    out[:3, :3] = Slerp([0.0, 1.0], rots)([alpha]).as_matrix()[0]
    out[:3, 3] = (1 - alpha) * a[:3, 3] + alpha * b[:3, 3]
    return out


def _anchor(visible: np.ndarray, good: np.ndarray, t: int, min_points: int) -> int:
    """The fitted frame before ``t`` to fit frame ``t`` to: frame 0 while they share
    ``min_points`` tracks, else the earliest fitted frame sharing at least half as many as the
    best one does (early: fewer poses composed, less drift; many: a well-posed fit)."""
    shared = (visible[:t] & visible[t]).sum(axis=1)
    shared[~good[:t]] = 0
    if shared[0] >= min_points:
        return 0
    best = int(shared.max())
    return int(np.flatnonzero(shared >= max(min_points, best / 2))[0]) if best >= min_points else 0


def poses_from_flow(
    points: np.ndarray,
    visible: np.ndarray,
    *,
    robust: bool = True,
    threshold: float = 0.015,
    iterations: int = 500,
    min_points: int = 6,
    bridge: bool = False,
    chain: bool = False,
    noise_factor: float | None = None,
    hold_rotation_below: float = 0.0,
    seed: int = 0,
) -> FlowPoses:
    """Object motion from frame 0 to every frame of a flow.

    points: (T,K,3) [m] world frame; visible: (T,K) bool. A frame whose points visible in
    both it and frame 0 are too few or degenerate raises DegenerateFlowError naming the frame,
    unless ``bridge`` is set: then it is filled by interpolating the neighbouring good frames
    (or holding the nearest good one at the ends) and flagged in ``bridged``. Too few points on
    frame 0, or no good frame after it, always raises: there is nothing to bridge from.
    With ``chain``, a frame sharing fewer than ``min_points`` tracks with frame 0 (the object
    turned its seen side away; a re-seeding tracker's later tracks) is fitted to an earlier
    fitted frame instead and composed with that frame's pose (see ``_anchor``).
    ``noise_factor``: see :func:`ransac_kabsch` (robust fits only).
    ``hold_rotation_below``: a frame that sees fewer than this share of frame 0's tracks (the
    object sinking behind an occluder: a block into its hole) keeps the rotation of the fitted
    frame before it and gets only a translation, the median displacement of their shared tracks:
    the few points left on one face pin the position, not the tilt.
    """
    points = np.asarray(points, dtype=np.float64)
    visible = np.asarray(visible, dtype=bool)
    if points.ndim != 3 or points.shape[2] != 3:
        raise ValueError(f"points must be (T,K,3); got {points.shape}")
    if visible.shape != points.shape[:2]:
        raise ValueError(f"visible must be (T,K)={points.shape[:2]}; got {visible.shape}")
    n_frames = points.shape[0]
    poses = np.tile(np.eye(4), (n_frames, 1, 1))
    scales = np.ones(n_frames)
    counts = np.zeros(n_frames, dtype=int)
    rms = np.zeros(n_frames)
    good = np.zeros(n_frames, dtype=bool)
    counts[0] = int(visible[0].sum())
    if counts[0] < min_points:
        # nothing to bridge from: the object's motion is unknown, not "at rest"
        raise DegenerateFlowError(f"frame 0: only {counts[0]} points visible (need {min_points})")
    good[0] = True
    failures: dict[int, str] = {}
    for t in range(1, n_frames):
        if visible[t].sum() < hold_rotation_below * counts[0]:
            prev = int(np.flatnonzero(good[:t])[-1])
            shared = visible[prev] & visible[t]
            if shared.sum() >= min_points:
                step = np.eye(4)
                step[:3, 3] = np.median(points[t, shared] - points[prev, shared], axis=0)
                poses[t], counts[t], good[t] = step @ poses[prev], int(shared.sum()), True
                continue
        anchor = _anchor(visible, good, t, min_points) if chain else 0
        both = (visible[anchor] & visible[t]).astype(np.float64)
        label = f"frame {t}: "
        try:
            if robust:
                fit = ransac_kabsch(points[anchor], points[t], both, threshold=threshold,
                                    iterations=iterations, min_inliers=min_points,
                                    noise_factor=noise_factor, seed=seed + t, label=label)
            else:
                if both.sum() < min_points:
                    raise DegenerateFlowError(f"{label}only {int(both.sum())} points visible in frames 0 and {t}")
                fit = kabsch(points[anchor], points[t], both, label=label)
        except DegenerateFlowError as err:
            if not bridge:
                raise
            failures[t] = str(err)
            continue
        poses[t] = fit.matrix @ poses[anchor]
        scales[t], counts[t], rms[t], good[t] = fit.scale, int(fit.inliers.sum()), fit.rms, True
    good_idx = np.flatnonzero(good)
    if n_frames > 1 and len(good_idx) == 1:
        raise DegenerateFlowError(f"no frame after frame 0 could be fitted (first failure: {failures[1]})")
    for t in failures:
        before = good_idx[good_idx < t]
        after = good_idx[good_idx > t]
        if len(after) == 0:
            poses[t] = poses[before[-1]]
        else:
            lo, hi = before[-1], after[0]
            poses[t] = interpolate_pose(poses[lo], poses[hi], (t - lo) / (hi - lo))
    return FlowPoses(poses, scales, counts, rms, ~good)


def resample_poses(poses: np.ndarray, count: int) -> np.ndarray:
    """(T,4,4) poses resampled to ``count`` poses evenly in time (slerp + linear)."""
    s = np.linspace(0, len(poses) - 1, count)
    out = np.empty((count, 4, 4))
    for i, x in enumerate(s):
        k = min(int(x), len(poses) - 2)
        out[i] = interpolate_pose(poses[k], poses[k + 1], x - k)
    return out


def translations_from_flow(points: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """(T, 4, 4) a sliding part's motion from frame 0 (a drawer on its prismatic joint): pure
    translations by the mean displacement of the points seen in both frame 0 and frame t;
    a frame that shares none with frame 0 keeps the frame before's. A Kabsch fit to a drawer
    front's few tracks turns by several degrees, and a gripper that turns with it fights the
    joint. ``points`` (T, N, 3) [m], ``visible`` (T, N) bool; NaN entries where not visible."""
    points, visible = np.asarray(points, float), np.asarray(visible, bool)
    motion = np.tile(np.eye(4), (len(points), 1, 1))
    for t in range(1, len(points)):
        both = visible[t] & visible[0]
        motion[t, :3, 3] = (points[t, both] - points[0, both]).mean(axis=0) if both.any() else motion[t - 1, :3, 3]
    return motion
