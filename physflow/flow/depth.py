"""Depth stage: per-frame metric depth for a video.

The embedded models stand in for a monocular video-depth model (MegaSaM and kin):
:class:`MonocularDepthModel` gives the rendered depth the errors such a model makes (unknown
scale and shift, a low-frequency warp, flicker, smeared borders), which calibration must remove;
:class:`NoisyRenderedDepth` (the ``video_depth`` oracle of ``physflow.run``) only a global
scale error and per-pixel noise. The import variant reads a real model's estimates from ``.npz``.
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


class MonocularDepthModel:
    """Rendered depth with the errors of a monocular video-depth model (MegaSaM and kin).

    Per video (drawn from ``seed`` and the video itself, so the same video gets the same
    errors): depth ``z`` becomes ``s (1 + f_s(t)) z (1 + w(x, y)) + b + f_b(t)`` with

    * an unknown scale ``s`` (log-uniform within ``scale_range``) and shift ``b`` [m]
      (uniform within +-``shift_range``): what calibration must find;
    * a smooth low-frequency warp ``w`` (a few image-wide cosines, peak ``warp`` relative);
    * flicker: a per-frame scale ``f_s`` (std ``flicker``) and shift ``f_b`` (std
      ``flicker_shift`` [m]);
    * smeared borders: within ``smear_px`` of a depth edge (a jump of over ``edge_jump`` m) the
      depth is a blur of both sides, so pixels fly between the object and what is behind it;
    * per-pixel noise (relative std ``noise``).

    Invalid rendered pixels (0) stay 0.
    """

    def __init__(self, *, scale_range=(0.7, 1.4), shift_range: float = 0.1, warp: float = 0.015,
                 flicker: float = 0.01, flicker_shift: float = 0.004, smear_px: int = 2, edge_jump: float = 0.03,
                 noise: float = 0.002, seed: int = 0) -> None:
        lo, hi = scale_range
        if not 0 < lo <= hi:
            raise ValueError(f"MonocularDepthModel: scale_range must be 0 < low <= high, got {scale_range}")
        for name, value in (("shift_range", shift_range), ("warp", warp), ("flicker", flicker),
                            ("flicker_shift", flicker_shift), ("noise", noise), ("smear_px", smear_px)):
            if value < 0:
                raise ValueError(f"MonocularDepthModel: {name} must be >= 0, got {value}")
        self.scale_range, self.shift_range, self.warp = (float(lo), float(hi)), float(shift_range), float(warp)
        self.flicker, self.flicker_shift, self.noise = float(flicker), float(flicker_shift), float(noise)
        self.smear_px, self.edge_jump, self.seed = int(smear_px), float(edge_jump), int(seed)

    def _rng(self, video: RGBDVideo) -> np.random.Generator:
        import zlib

        key = zlib.crc32(np.ascontiguousarray(video.rgb[-1, ::7, ::7]).tobytes())  # this video's errors
        return np.random.default_rng([self.seed, key])

    def warp_field(self, rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
        """(H, W) relative warp: three cosines of 0.3-1.2 cycles across the image, peak ``warp``."""
        h, w = shape
        v, u = np.mgrid[0:h, 0:w] / max(h, w)
        field = np.zeros(shape)
        for _ in range(3):
            k = rng.uniform(0.3, 1.2) * 2 * np.pi
            a = rng.uniform(0, 2 * np.pi)
            field += np.cos(k * (np.cos(a) * u + np.sin(a) * v) + rng.uniform(0, 2 * np.pi))
        return self.warp * field / 3.0

    def smear(self, depth: np.ndarray) -> np.ndarray:
        """(H, W) depth with the pixels near depth edges replaced by a blur across the edge."""
        import cv2

        if self.smear_px == 0:
            return depth
        size = 2 * self.smear_px + 1
        kernel = np.ones((size, size), np.uint8)
        near = cv2.erode(depth, kernel)
        far = cv2.dilate(depth, kernel)
        edge = (far - near > self.edge_jump) & (depth > 0)
        blurred = cv2.blur(depth, (size, size))
        return np.where(edge, blurred, depth)

    def estimate(self, video: RGBDVideo) -> np.ndarray:
        if video.depth is None:
            raise FlowFormatError("MonocularDepthModel: the video has no rendered depth to corrupt")
        rng = self._rng(video)
        t_count = video.frame_count
        scale = float(np.exp(rng.uniform(*np.log(self.scale_range))))
        shift = float(rng.uniform(-self.shift_range, self.shift_range))
        field = 1.0 + self.warp_field(rng, video.image_size)
        frame_scale = 1.0 + self.flicker * rng.standard_normal(t_count)
        frame_shift = self.flicker_shift * rng.standard_normal(t_count)
        out = np.zeros(video.depth.shape, np.float32)
        for t in range(t_count):
            z = video.depth[t].astype(np.float32)
            valid = z > 0
            d = scale * frame_scale[t] * self.smear(z) * field + shift + frame_shift[t]
            d = d * (1.0 + self.noise * rng.standard_normal(d.shape))
            out[t] = np.where(valid, np.maximum(d, 1e-3), 0.0)
        return out
