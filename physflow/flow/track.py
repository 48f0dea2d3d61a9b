"""Tracking stage: dense 2D point tracks from the video, lifted to 3D with calibrated depth.

The embedded default stands in for TAPIP3D: a grid of query points on the first frame (inside
the object mask, as TAPIP3D's 32x32 grid), tracked frame to frame with OpenCV's pyramidal
Lucas-Kanade, a forward-backward consistency check deciding visibility, then lifted to camera
space with the depth and K and to the world with the camera pose.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from physflow.flow.geometry import unproject
from physflow.flow.types import FlowFormatError, RGBDVideo, Tracks3D


class PointTracker(Protocol):
    """Tracks queries from the first frame through ``video``; returns world-frame tracks.

    ``depth`` (T, H, W) [m] is the calibrated depth; ``query_mask`` (H, W) bool says where on
    the first frame to place queries; ``support_masks`` (T, H, W) bool, when given, restricts
    the depth pixels used to lift a track (the object's own pixels, not its background).
    """

    def track(self, video: RGBDVideo, depth: np.ndarray, query_mask: np.ndarray,
              support_masks: np.ndarray | None = None) -> Tracks3D: ...


def grid_queries(mask: np.ndarray, grid: int = 32, erode_px: int = 2) -> np.ndarray:
    """(N, 2) float32 pixel queries (x, y): a ``grid`` x ``grid`` lattice over the mask's
    bounding box, kept where the mask (eroded by ``erode_px`` to stay off the silhouette) holds."""
    import cv2

    mask = np.asarray(mask, dtype=bool)
    if not mask.any():
        raise FlowFormatError("grid_queries: the first-frame object mask is empty")
    inner = mask
    if erode_px > 0:
        kernel = np.ones((2 * erode_px + 1, 2 * erode_px + 1), np.uint8)
        eroded = cv2.erode(mask.astype(np.uint8), kernel).astype(bool)
        inner = eroded if eroded.any() else mask
    ys, xs = np.nonzero(inner)
    gx = np.linspace(xs.min(), xs.max(), grid)
    gy = np.linspace(ys.min(), ys.max(), grid)
    px = np.stack(np.meshgrid(gx, gy), axis=-1).reshape(-1, 2)
    keep = inner[px[:, 1].round().astype(int), px[:, 0].round().astype(int)]
    queries = np.unique(px[keep].round(2), axis=0)
    return queries.astype(np.float32)


def sample_depth(depth: np.ndarray, pixels: np.ndarray, half: int = 2,
                 support: np.ndarray | None = None) -> np.ndarray:
    """Median of the valid depths [m] in a (2*half+1)^2 patch around each pixel (M, 2) (x, y).

    ``support`` (H, W) bool limits the pixels used. Returns (M,) float64, NaN where none is valid.
    """
    h, w = depth.shape
    ix = np.rint(pixels[:, 0]).astype(int)
    iy = np.rint(pixels[:, 1]).astype(int)
    off = np.arange(-half, half + 1)
    xx = np.clip(ix[:, None, None] + off[None, None, :], 0, w - 1)
    yy = np.clip(iy[:, None, None] + off[None, :, None], 0, h - 1)
    patch = depth[yy, xx].astype(np.float64).reshape(len(pixels), -1)
    ok = patch > 0
    if support is not None:
        ok &= support[yy, xx].reshape(len(pixels), -1)
    patch[~ok] = np.nan
    out = np.full(len(pixels), np.nan)
    has = ok.any(axis=1)
    out[has] = np.nanmedian(patch[has], axis=1)
    return out


class LucasKanadeTracker:
    """Pyramidal Lucas-Kanade tracks with a forward-backward check, lifted to 3D.

    Args:
        grid: queries per side of the first-frame grid (TAPIP3D: 32).
        window: LK window size [px]. levels: pyramid levels above the base image.
        fb_threshold: largest forward-backward error [px] for a point to stay visible; once
            lost, a track stays lost.
        depth_half: half-size [px] of the depth patch a track's depth is the median of.
        reseed: 0 (off) or a fraction in (0, 1): when fewer than this share of the tracks alive
            after the last seeding survive (a turning object shows its other side), a new grid
            is seeded on that frame's object mask. Re-seeded tracks start late (not visible
            before); ``physflow.plan.rigid.kabsch.poses_from_flow`` chains them to frame 0.
        mask_motion: with masks, each frame's search starts where the object's mask centroid
            moved, over ``guided_levels`` pyramid levels instead of ``levels``. A small object
            moving 10-20 px a frame over a textured background: the coarse levels of an unguided
            search lock onto the background (the hang mug's last frames lost 95 % of its tracks).
    """

    def __init__(self, grid: int = 32, window: int = 15, levels: int = 3,
                 fb_threshold: float = 1.0, depth_half: int = 2, reseed: float = 0.0,
                 mask_motion: bool = False, guided_levels: int = 1) -> None:
        if not 0.0 <= reseed < 1.0:
            raise ValueError(f"LucasKanadeTracker: reseed must be in [0, 1), got {reseed}")
        if not 0 <= guided_levels <= levels:
            raise ValueError(f"LucasKanadeTracker: guided_levels must be in [0, levels={levels}], got {guided_levels}")
        self.grid, self.window, self.levels = int(grid), int(window), int(levels)
        self.fb_threshold, self.depth_half, self.reseed = float(fb_threshold), int(depth_half), float(reseed)
        self.mask_motion, self.guided_levels = bool(mask_motion), int(guided_levels)

    def track_2d(self, rgb: np.ndarray, queries: np.ndarray,
                 masks: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Track pixel queries (N, 2) through frames (T, H, W, 3) uint8; with ``reseed`` and
        ``masks`` (T, H, W) bool, new grids are seeded on the masks as the tracks die out.

        Returns pixels (T, N', 2) float32 (x, y) and visible (T, N') bool (N' >= N).
        """
        import cv2

        t_count, h, w = rgb.shape[:3]
        params = dict(winSize=(self.window, self.window), maxLevel=self.levels,
                      criteria=(cv2.TERM_CRITERIA_COUNT | cv2.TERM_CRITERIA_EPS, 40, 0.003))
        gray = [cv2.cvtColor(f, cv2.COLOR_RGB2GRAY) for f in rgb]
        n = len(queries)
        pixels = np.zeros((t_count, n, 2), np.float32)
        visible = np.zeros((t_count, n), bool)
        pixels[0], visible[0] = queries, True
        seeded = n
        for t in range(1, t_count):
            if self.reseed > 0 and masks is not None:
                n_alive = int(visible[t - 1].sum())
                if n_alive < self.reseed * seeded and masks[t - 1].any():
                    new = grid_queries(masks[t - 1], self.grid)
                    pixels = np.concatenate([pixels, np.broadcast_to(new, (t_count,) + new.shape)], axis=1)
                    visible = np.concatenate([visible, np.zeros((t_count, len(new)), bool)], axis=1)
                    visible[t - 1, -len(new):] = True
                    seeded = n_alive + len(new)
            alive = np.nonzero(visible[t - 1])[0]
            pixels[t] = pixels[t - 1]
            if len(alive) == 0:
                continue
            prev = pixels[t - 1, alive].reshape(-1, 1, 2)
            shift = _mask_shift(masks[t - 1], masks[t]) if self.mask_motion and masks is not None else None
            if shift is None:
                nxt, st_f, _ = cv2.calcOpticalFlowPyrLK(gray[t - 1], gray[t], prev, None, **params)
                back, st_b, _ = cv2.calcOpticalFlowPyrLK(gray[t], gray[t - 1], nxt, None, **params)
            else:
                guided = dict(params, maxLevel=self.guided_levels, flags=cv2.OPTFLOW_USE_INITIAL_FLOW)
                nxt, st_f, _ = cv2.calcOpticalFlowPyrLK(gray[t - 1], gray[t], prev, prev + shift, **guided)
                back, st_b, _ = cv2.calcOpticalFlowPyrLK(gray[t], gray[t - 1], nxt, nxt - shift, **guided)
            fb = np.linalg.norm(back.reshape(-1, 2) - prev.reshape(-1, 2), axis=1)
            nxt = nxt.reshape(-1, 2)
            ok = (st_f.ravel() == 1) & (st_b.ravel() == 1) & (fb < self.fb_threshold)
            inside = (nxt[:, 0] >= 0) & (nxt[:, 0] <= w - 1) & (nxt[:, 1] >= 0) & (nxt[:, 1] <= h - 1)
            pixels[t, alive] = nxt
            visible[t, alive] = ok & inside
        return pixels, visible

    def track(self, video: RGBDVideo, depth: np.ndarray, query_mask: np.ndarray,
              support_masks: np.ndarray | None = None) -> Tracks3D:
        depth = np.asarray(depth, dtype=np.float32)
        if depth.shape != video.rgb.shape[:3]:
            raise FlowFormatError(f"track: depth has shape {depth.shape}, the video {video.rgb.shape[:3]}")
        if np.shape(query_mask) != video.image_size:
            raise FlowFormatError(f"track: query_mask has shape {np.shape(query_mask)}, frames are {video.image_size}")
        if support_masks is not None and np.shape(support_masks) != depth.shape:
            raise FlowFormatError(f"track: support_masks has shape {np.shape(support_masks)}, depth {depth.shape}")
        queries = grid_queries(query_mask, self.grid)
        pixels, visible = self.track_2d(video.rgb, queries, support_masks)
        return lift_tracks(pixels, visible, depth, video.intrinsics, video.camera_to_world(),
                           support_masks=support_masks, half=self.depth_half, fps=video.fps)


def _mask_shift(a: np.ndarray, b: np.ndarray) -> np.ndarray | None:
    """(2,) float32 shift [px] (x, y) of the mask centroid from ``a`` to ``b``; None if either is empty."""
    ya, xa = np.nonzero(a)
    yb, xb = np.nonzero(b)
    if len(xa) == 0 or len(xb) == 0:
        return None
    return np.array([xb.mean() - xa.mean(), yb.mean() - ya.mean()], np.float32)


def lift_tracks(pixels: np.ndarray, visible: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray,
                camera_to_world: np.ndarray, *, support_masks: np.ndarray | None = None,
                half: int = 2, fps: float) -> Tracks3D:
    """Lift 2D tracks (T, N, 2) with depth (T, H, W) [m] to world-frame :class:`Tracks3D`.

    A track becomes invisible in frames where no valid depth lies under it.
    """
    t_count, n = visible.shape
    points = np.full((t_count, n, 3), np.nan, np.float32)
    visible = visible.copy()
    for t in range(t_count):
        idx = np.nonzero(visible[t])[0]
        if len(idx) == 0:
            continue
        support = None if support_masks is None else support_masks[t]
        z = sample_depth(depth[t], pixels[t, idx], half, support)
        good = np.isfinite(z)
        visible[t, idx[~good]] = False
        points[t, idx[good]] = unproject(pixels[t, idx[good]], z[good], intrinsics, camera_to_world)
    if not visible[0].any():
        raise FlowFormatError("lift_tracks: no query point has valid depth on the first frame")
    return Tracks3D(points=points, visible=visible, pixels=pixels, fps=fps)
