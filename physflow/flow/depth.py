"""Depth stage: per-frame metric depth for a video.

The embedded default stands in for a monocular video-depth model (MegaSaM and kin): it returns
the rendered depth with a global scale error and per-pixel noise, the typical failure that
calibration must remove. The import variant reads a real model's estimates from ``.npz``.
"""

from __future__ import annotations

from typing import Protocol

import numpy as np

from physflow.flow.io_import import load_depth_npz
from physflow.flow.types import FlowFormatError, RGBDVideo


class DepthEstimator(Protocol):
    """Returns (T, H, W) float32 depth [m] for ``video``, 0 where invalid."""

    def estimate(self, video: RGBDVideo) -> np.ndarray: ...


class NoisyRenderedDepth:
    """Rendered depth x ``scale_error`` x (1 + N(0, ``noise``)) per pixel.

    Args:
        scale_error: the global scale factor the estimate is off by (1.2 = 20 % too far).
        noise: relative standard deviation of the per-pixel noise.
        seed: noise seed.
    """

    def __init__(self, scale_error: float = 1.15, noise: float = 0.003, seed: int = 0) -> None:
        if not scale_error > 0:
            raise ValueError(f"scale_error: expected > 0, got {scale_error}")
        if noise < 0:
            raise ValueError(f"noise: expected >= 0, got {noise}")
        self.scale_error, self.noise, self.seed = float(scale_error), float(noise), int(seed)

    def estimate(self, video: RGBDVideo) -> np.ndarray:
        if video.depth is None:
            raise FlowFormatError("NoisyRenderedDepth: the video has no rendered depth")
        rng = np.random.default_rng(self.seed)
        depth = video.depth * self.scale_error
        depth = depth * (1.0 + np.float32(self.noise) * rng.standard_normal(depth.shape, dtype=np.float32))
        return np.where(video.depth > 0, depth, 0.0).astype(np.float32)


class DepthFromFile:
    """Reads a depth model's output from a ``.npz`` (key ``depth``, (T, H, W) metres)."""

    def __init__(self, path) -> None:
        self.path = path

    def estimate(self, video: RGBDVideo) -> np.ndarray:
        return load_depth_npz(self.path, frame_count=video.frame_count, image_size=video.image_size)
