"""Object masks through a video from the first frame's mask: tracks and depth consistency.

No segmenter runs on the imagined frames. The object's mask on the first frame (grounded on the
observed point cloud, ``physflow.flow.object_choice``) is carried from each frame to the next:
a grid of points inside it is tracked with pyramidal Lucas-Kanade (forward-backward checked),
the points that move with the rest span the next mask together with the object's whole shape
carried along by their motion, and of that only the pixels whose depth lies within the tracked
points' depth range stay: the background the span covers, and a nearer occluder (a hand)
passing over the object, fail that test. A deforming object (a rope) is carried by its own
tracked points instead (:func:`propagate_deformable_mask`).
"""

from __future__ import annotations

import numpy as np

from physflow.flow.track import grid_queries
from physflow.flow.types import FlowFormatError, RGBDVideo


def _track_pairs(prev: np.ndarray, cur: np.ndarray, queries: np.ndarray, window: int, levels: int,
                 fb_threshold: float) -> tuple[np.ndarray, np.ndarray]:
    import cv2

    params = dict(winSize=(window, window), maxLevel=levels,
                  criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 0.003))
    p0 = queries.reshape(-1, 1, 2).astype(np.float32)
    p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, **params)
    back, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, **params)
    ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (np.linalg.norm((back - p0).reshape(-1, 2), axis=1) < fb_threshold)
    return p0.reshape(-1, 2)[ok], p1.reshape(-1, 2)[ok]


def _sample(depth: np.ndarray, pts: np.ndarray) -> np.ndarray:
    h, w = depth.shape
    x = np.clip(np.rint(pts[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.rint(pts[:, 1]).astype(int), 0, h - 1)
    return depth[y, x].astype(np.float64)


def _checked_inputs(name: str, rgb, first_mask, depth):
    """(rgb array, first mask as bool, (T, H, W)); a ``FlowFormatError`` naming ``name`` and the
    mismatch when the mask or depth does not fit the frames or the mask is empty."""
    rgb = np.asarray(rgb)
    first = np.asarray(first_mask, bool)
    t_count, h, w = rgb.shape[:3]
    if first.shape != (h, w):
        raise FlowFormatError(f"{name}: first mask {first.shape} does not match frames {(h, w)}")
    if not first.any():
        raise FlowFormatError(f"{name}: the first-frame mask is empty")
    if depth is not None and np.shape(depth) != (t_count, h, w):
        raise FlowFormatError(f"{name}: depth {np.shape(depth)} does not match frames {(t_count, h, w)}")
    return rgb, first, (t_count, h, w)


def propagate_mask(rgb: np.ndarray, first_mask: np.ndarray, depth: np.ndarray | None = None, *, grid: int = 20,
                   window: int = 15, levels: int = 3, fb_threshold: float = 1.0, outlier_px: float = 3.0,
                   depth_tolerance: float = 0.03, min_points: int = 6) -> np.ndarray:
    """(T, H, W) bool masks of the object's visible pixels through ``rgb`` (T, H, W, 3) uint8
    from ``first_mask`` (H, W) bool.

    Each frame, a ``grid`` x ``grid`` lattice of points inside the last mask is tracked into the
    next frame; points whose depth changes unlike the rest's (by more than ``depth_tolerance``,
    relative: they slipped onto the background or an occluder) or that move unlike the rest
    (off the tracks' best similarity by more than ``outlier_px``) are dropped. The new mask is the tracked points' convex hull (grown by the
    lattice's spacing) joined with the object's whole shape carried along by the tracks'
    similarity (a part hidden for a while comes back with it). depth: (T, H, W) depth of the
    video (0 = invalid; an uncalibrated estimate will do), or None; with it only pixels whose
    depth lies within ``depth_tolerance`` (relative) of the range the tracked points span are
    kept: the background the hull spans (a mug's handle loop) and a nearer occluder (a hand)
    are cut away. A frame where fewer than ``min_points`` tracks survive keeps the previous mask.
    """
    import cv2

    rgb, first, (t_count, h, w) = _checked_inputs("propagate_mask", rgb, first_mask, depth)
    gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb]
    masks = np.zeros((t_count, h, w), bool)
    masks[0] = first
    shape = first.astype(np.float32)  # kept soft: re-thresholding each frame would lose small turns
    for t in range(1, t_count):
        prev = masks[t - 1]
        if not prev.any():
            masks[t] = prev
            continue
        ys, xs = np.nonzero(prev)
        spacing = max(np.ptp(xs), np.ptp(ys), 1) / (grid - 1)
        src, dst = _track_pairs(gray[t - 1], gray[t], grid_queries(prev, grid, erode_px=1), window, levels,
                                fb_threshold)
        if len(src) < min_points:
            masks[t] = prev
            continue
        keep = np.ones(len(src), bool)
        if depth is not None:  # a point that slipped onto something nearer or farther changes depth
            d0, d1 = _sample(depth[t - 1], src), _sample(depth[t], dst)
            ok = (d0 > 0) & (d1 > 0)
            ratio = np.where(ok, d1 / np.where(ok, d0, 1.0), np.nan)
            keep = ok & (np.abs(ratio - np.nanmedian(ratio)) <= depth_tolerance) if ok.any() else keep
        if keep.sum() < min_points:
            masks[t] = prev
            continue
        src, dst = src[keep], dst[keep]
        warp, inliers = _fit_warp(src, dst, outlier_px)
        if inliers.sum() < min_points:
            masks[t] = prev
            continue
        shape = cv2.warpPerspective(shape, warp, (w, h), flags=cv2.INTER_LINEAR)
        hull = np.zeros((h, w), np.uint8)
        cv2.fillConvexPoly(hull, cv2.convexHull(np.round(dst[inliers]).astype(np.int32)), 1)
        grow = int(np.ceil(spacing)) + 1
        mask = cv2.dilate(hull, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * grow + 1,) * 2)).astype(bool)
        mask |= shape >= 0.5
        if depth is not None:
            mask &= _depth_band(depth[t], dst[inliers], depth_tolerance, min_points)
        masks[t] = mask
        shape = np.maximum(shape, mask.astype(np.float32))
    return masks


def _depth_band(depth: np.ndarray, points: np.ndarray, tolerance: float, min_points: int) -> np.ndarray:
    """(H, W) bool: pixels of no depth or whose depth lies within ``tolerance`` (relative) of the
    5-95 % range at the tracked ``points``; everywhere when fewer than ``min_points`` have depth."""
    at = _sample(depth, points)
    at = at[at > 0]
    if len(at) < min_points:
        return np.ones(depth.shape, bool)
    lo, hi = np.percentile(at, [5, 95])
    return (depth <= 0) | ((depth >= lo * (1 - tolerance)) & (depth <= hi * (1 + tolerance)))


def _fit_warp(src: np.ndarray, dst: np.ndarray, outlier_px: float, max_turn_deg: float = 5.0,
              max_scale: float = 0.06) -> tuple[np.ndarray, np.ndarray]:
    """((3, 3) image motion src -> dst, (N,) bool inliers): the similarity RANSAC fits to the
    points (N, 2) within ``outlier_px``, where it turns less than ``max_turn_deg`` and scales by
    less than ``max_scale`` (as a carried object does between two frames), else the inliers'
    median shift: a small object's few noisy tracks otherwise give it a turn and a zoom."""
    import cv2

    affine, inliers = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC, ransacReprojThreshold=outlier_px)
    inliers = np.ones(len(src), bool) if inliers is None else inliers.ravel().astype(bool)
    if affine is not None:
        scale = float(np.hypot(affine[0, 0], affine[1, 0]))
        turn = float(np.degrees(abs(np.arctan2(affine[1, 0], affine[0, 0]))))
        if turn <= max_turn_deg and abs(scale - 1.0) <= max_scale:
            return np.vstack([affine, [0.0, 0.0, 1.0]]), inliers
    shift = np.median(dst[inliers] - src[inliers], axis=0)
    return np.array([[1.0, 0.0, shift[0]], [0.0, 1.0, shift[1]], [0.0, 0.0, 1.0]]), inliers


def propagate_deformable_mask(rgb: np.ndarray, first_mask: np.ndarray, depth: np.ndarray | None = None, *,
                              spacing: int = 3, window: int = 15, levels: int = 3, fb_threshold: float = 1.0,
                              depth_tolerance: float = 0.03, min_points: int = 6) -> np.ndarray:
    """(T, H, W) bool masks of a deforming object's visible pixels (a rope) through ``rgb``
    (T, H, W, 3) uint8 from ``first_mask`` (H, W) bool.

    No one motion carries a rope's shape (:func:`propagate_mask` fits one), so the mask is
    carried by its own points: a lattice of pixels ``spacing`` px apart inside the first mask
    (off its silhouette by a pixel) is tracked from frame to frame with pyramidal Lucas-Kanade
    (forward-backward checked); a point lost once stays lost (no re-seeding: a point seeded on
    the background would hold the mask there), and one whose depth changes unlike the rest's
    (by more than ``depth_tolerance``, relative: it slipped onto the background or an occluder)
    is dropped. Each frame's mask is the surviving points grown by ``spacing`` px, with the
    depth test of :func:`propagate_mask`. A frame where fewer than ``min_points`` survive keeps
    the previous mask.
    """
    import cv2

    rgb, first, (t_count, h, w) = _checked_inputs("propagate_deformable_mask", rgb, first_mask, depth)
    inner = cv2.erode(first.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    inner = inner if inner.any() else first
    ys, xs = np.nonzero(inner[::spacing, ::spacing])
    points = np.stack([xs, ys], axis=1).astype(np.float32) * spacing
    gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb]
    disc = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * spacing + 1,) * 2)
    masks = np.zeros((t_count, h, w), bool)
    masks[0] = first
    for t in range(1, t_count):
        if len(points) == 0:  # a first mask too thin for the lattice: nothing to carry it by
            masks[t] = masks[t - 1]
            continue
        src, dst = _track_pairs(gray[t - 1], gray[t], points, window, levels, fb_threshold)
        inside = (dst[:, 0] >= 0) & (dst[:, 0] <= w - 1) & (dst[:, 1] >= 0) & (dst[:, 1] <= h - 1)
        src, dst = src[inside], dst[inside]
        if depth is not None and len(dst):
            d0, d1 = _sample(depth[t - 1], src), _sample(depth[t], dst)
            ok = (d0 > 0) & (d1 > 0)
            if ok.any():
                ratio = np.where(ok, d1 / np.where(ok, d0, 1.0), np.nan)
                dst = dst[ok & (np.abs(ratio - np.nanmedian(ratio)) <= depth_tolerance)]
        if len(dst) < min_points:
            masks[t] = masks[t - 1]
            continue
        points = dst.astype(np.float32)
        seeds = np.zeros((h, w), np.uint8)
        px = np.rint(points).astype(int)
        seeds[px[:, 1], px[:, 0]] = 1
        mask = cv2.dilate(seeds, disc).astype(bool)
        if depth is not None:
            mask &= _depth_band(depth[t], points, depth_tolerance, min_points)
        masks[t] = mask
    return masks


class PropagatedMaskGrounder:
    """``ObjectGrounder`` (``physflow.flow.ground``): the observed first-frame mask carried through
    each video by :func:`propagate_mask`.

    Args:
        first_mask: (H, W) bool the object on the observed frame (the video's first frame shows
            the same scene from the same camera).
        depth: a ``DepthEstimator`` whose estimate of the video gives the depth test (None: none).
        deformable: carry the mask by its own tracked points (:func:`propagate_deformable_mask`,
            a rope) instead of one motion of the object's shape.
    """

    def __init__(self, first_mask: np.ndarray, depth=None, *, deformable: bool = False, **options) -> None:
        self.first_mask = np.asarray(first_mask, bool)
        self.depth, self.deformable, self.options = depth, bool(deformable), options

    def masks(self, video: RGBDVideo, object_name: str) -> np.ndarray:
        if self.first_mask.shape != video.image_size:
            raise FlowFormatError(f"PropagatedMaskGrounder: the {object_name!r} mask is {self.first_mask.shape}, "
                                  f"the video's frames {video.image_size}")
        depth = None if self.depth is None else self.depth.estimate(video)
        propagate = propagate_deformable_mask if self.deformable else propagate_mask
        return propagate(video.rgb, self.first_mask, depth, **self.options)
