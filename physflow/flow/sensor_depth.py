"""A stereo / structured-light depth camera's errors, applied to an exact depth image.

Such a sensor measures disparity ``d = f b / z`` (focal length f [px], baseline b [m]) by
matching patches, so:

* matching noise of ``disparity_sigma`` px gives a depth noise that grows with distance squared,
  ``sigma_z ~= z**2 * disparity_sigma / (f b)`` (0.5 mm at 0.5 m, 2 mm at 1 m with the defaults,
  a RealSense D4xx at 640 px);
* disparity is found to ``disparity_step`` px (sub-pixel interpolation), so depth is quantised
  in steps of ``z**2 * disparity_step / (f b)``;
* where depth jumps by more than ``edge_jump`` m between neighbouring pixels, the background
  side is seen by one eye (or the projector) only: no match, a hole ``edge_px`` px wide;
* a few scattered pixels fail to match anywhere (``dropout``), and beyond ``max_range`` or
  nearer than ``min_range`` there is no return.

Invalid pixels are 0, as in the renderer's depth.
"""

from __future__ import annotations

import numpy as np


class StereoDepthNoise:
    """Corrupts exact depth (H, W) [m] like a stereo depth camera.

    Args:
        baseline: stereo baseline [m]. disparity_sigma: matching noise [px].
        disparity_step: disparity quantisation [px]. edge_jump: depth step [m] that leaves a
        hole on its far side, ``edge_px`` px wide. dropout: share of pixels that fail anyway.
        min_range, max_range: [m] nearest and farthest depth measured. seed: noise seed.
    """

    def __init__(self, *, baseline: float = 0.05, disparity_sigma: float = 0.08, disparity_step: float = 1 / 16,
                 edge_jump: float = 0.03, edge_px: int = 2, dropout: float = 0.002, min_range: float = 0.1,
                 max_range: float = 4.0, seed: int = 0) -> None:
        for name, value in (("baseline", baseline), ("disparity_step", disparity_step), ("edge_jump", edge_jump)):
            if not value > 0:
                raise ValueError(f"StereoDepthNoise: {name} must be > 0, got {value}")
        if disparity_sigma < 0 or not 0 <= dropout < 1 or edge_px < 0 or not 0 <= min_range < max_range:
            raise ValueError(f"StereoDepthNoise: bad disparity_sigma {disparity_sigma}, dropout {dropout}, "
                             f"edge_px {edge_px} or range ({min_range}, {max_range})")
        self.baseline, self.disparity_sigma, self.disparity_step = float(baseline), float(disparity_sigma), float(disparity_step)
        self.edge_jump, self.edge_px, self.dropout = float(edge_jump), int(edge_px), float(dropout)
        self.min_range, self.max_range = float(min_range), float(max_range)
        self.rng = np.random.default_rng(seed)

    def depth_sigma(self, depth: np.ndarray, focal_px: float) -> np.ndarray:
        """Standard deviation [m] of the measured depth at ``depth`` [m] (first order)."""
        return np.asarray(depth, float) ** 2 * self.disparity_sigma / (focal_px * self.baseline)

    def edge_holes(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) bool: pixels more than ``edge_jump`` behind the nearest depth within
        ``edge_px`` px (the background side of a depth edge)."""
        import cv2

        z = np.where(depth > 0, depth, np.inf).astype(np.float32)
        size = 2 * self.edge_px + 1
        nearest = cv2.erode(np.where(np.isfinite(z), z, 1e6).astype(np.float32), np.ones((size, size), np.uint8))
        return np.isfinite(z) & (z > nearest + self.edge_jump)

    def apply(self, depth: np.ndarray, K: np.ndarray) -> np.ndarray:
        """(H, W) float32 measured depth [m] from exact ``depth`` (0 = no hit) and intrinsics K."""
        depth = np.asarray(depth, np.float32)
        if depth.ndim != 2:
            raise ValueError(f"StereoDepthNoise.apply: depth must be (H, W), got {depth.shape}")
        f = float(np.asarray(K)[0, 0])
        fb = f * self.baseline
        valid = (depth > self.min_range) & (depth < self.max_range)
        disparity = np.where(valid, fb / np.where(valid, depth, 1.0), 0.0)
        disparity = disparity + self.disparity_sigma * self.rng.standard_normal(depth.shape)
        disparity = np.round(disparity / self.disparity_step) * self.disparity_step
        valid &= disparity > 0
        out = np.where(valid, fb / np.where(valid, disparity, 1.0), 0.0)
        holes = self.edge_holes(depth) | (self.rng.random(depth.shape) < self.dropout)
        out[holes] = 0.0
        return out.astype(np.float32)


def spatial_filter(depth: np.ndarray, *, radius_px: int = 2, max_jump: float = 0.01) -> np.ndarray:
    """Edge-preserving smoothing of a depth image (H, W) [m], as a depth camera's own spatial
    filter does: each valid pixel becomes the mean of the valid pixels within ``radius_px``
    whose depth is within ``max_jump`` [m] of its own. Noise on a surface drops by about the
    square root of the neighbours averaged; a depth edge stays sharp; holes (0) stay holes."""
    depth = np.asarray(depth, np.float64)
    if depth.ndim != 2:
        raise ValueError(f"spatial_filter: depth must be (H, W), got {depth.shape}")
    valid = depth > 0
    total = np.zeros_like(depth)
    count = np.zeros_like(depth)
    r = int(radius_px)
    padded = np.pad(depth, r)
    h, w = depth.shape
    for dy in range(-r, r + 1):
        for dx in range(-r, r + 1):
            other = padded[r + dy:r + dy + h, r + dx:r + dx + w]
            near = (other > 0) & (np.abs(other - depth) <= max_jump)
            total += np.where(near, other, 0.0)
            count += near
    return np.where(valid, total / np.maximum(count, 1), 0.0).astype(np.float32)
