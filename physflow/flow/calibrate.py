"""Depth calibration: anchor estimated video depth to the real first frame.

:class:`MedianScaleCalibrator` (NovaFlow): scale = median(real depth D) / median(estimated depth
of frame 1) over valid pixels, applied to every frame; optional IRLS refinement reweights pixels
by 1/|relative residual|. It removes a global scale only. :class:`AffineDepthCalibrator` also
finds a shift and a scale gradient across the image (RANSAC, then IRLS) and aligns each frame to
the first one first, which is what a monocular model's errors need.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.flow.types import FlowFormatError


@dataclass(frozen=True)
class CalibrationResult:
    """scale: multiply estimated depth by this. residual: median |scale*est/real - 1| over the
    pixels used (dimensionless). pixel_count: pixels used. irls_steps: refinement steps run."""

    scale: float
    residual: float
    pixel_count: int
    irls_steps: int


class MedianScaleCalibrator:
    """Median-ratio scale with ``irls_steps`` optional robust refinement steps.

    Args:
        irls_steps: IRLS iterations after the median ratio (0 = NovaFlow's plain median).
        min_pixels: fewest valid pixels accepted.
    """

    def __init__(self, irls_steps: int = 3, min_pixels: int = 100) -> None:
        self.irls_steps, self.min_pixels = int(irls_steps), int(min_pixels)

    def calibrate(self, estimated_first: np.ndarray, real_first: np.ndarray,
                  valid: np.ndarray | None = None) -> CalibrationResult:
        """Scale between ``estimated_first`` (H, W) and ``real_first`` (H, W) depth [m].

        ``valid`` (H, W) bool optionally restricts the pixels (e.g. excludes the robot).
        """
        est = np.asarray(estimated_first, dtype=np.float64)
        real = np.asarray(real_first, dtype=np.float64)
        if est.shape != real.shape:
            raise FlowFormatError(f"calibrate: estimated depth {est.shape} and real depth {real.shape} differ in shape")
        ok_real = np.isfinite(real) & (real > 0)
        ok_est = np.isfinite(est) & (est > 0)
        if not ok_real.any():
            raise FlowFormatError("calibrate: the real first-frame depth has no valid pixel")
        if not ok_est.any():
            raise FlowFormatError("calibrate: the estimated first-frame depth has no valid pixel")
        ok = ok_real & ok_est
        if valid is not None:
            if np.shape(valid) != est.shape:
                raise FlowFormatError(f"calibrate: valid mask {np.shape(valid)} differs from depth {est.shape}")
            ok &= np.asarray(valid, dtype=bool)
        if ok.sum() < self.min_pixels:
            raise FlowFormatError(
                f"calibrate: only {int(ok.sum())} pixels are valid in both depths (need {self.min_pixels})"
            )
        e, d = est[ok], real[ok]
        scale = float(np.median(d) / np.median(e))
        for _ in range(self.irls_steps):
            rel = np.abs(scale * e / d - 1.0)
            w = 1.0 / np.maximum(rel, 1e-4)
            # Minimise sum w * ((s e - d) / d)^2 in s: closed form.
            scale = float(np.sum(w * e / d) / np.sum(w * (e / d) ** 2))
        residual = float(np.median(np.abs(scale * e / d - 1.0)))
        return CalibrationResult(scale=scale, residual=residual, pixel_count=int(ok.sum()),
                                 irls_steps=self.irls_steps)

    @staticmethod
    def apply(depth: np.ndarray, result: CalibrationResult) -> np.ndarray:
        """(T, H, W) depth scaled by the calibration (invalid pixels stay 0)."""
        return (np.asarray(depth, dtype=np.float32) * np.float32(result.scale)).astype(np.float32)


@dataclass(frozen=True)
class AffineCalibration:
    """real ~= (scale + gradient . (x, y)) * estimated + shift, with (x, y) the pixel position
    over the image size in [-0.5, 0.5]. scale (dimensionless), shift [m], gradient (2,) the
    scale's change across the image (a monocular model's low-frequency warp, to first order);
    residual: median |calibrated / real - 1| over the inliers; pixel_count: pixels sampled;
    inlier_share: share of them within the RANSAC tolerance."""

    scale: float
    shift: float
    gradient: tuple[float, float]
    residual: float
    pixel_count: int
    inlier_share: float


def _positions(shape: tuple[int, int]) -> tuple[np.ndarray, np.ndarray]:
    h, w = shape
    v, u = np.mgrid[0:h, 0:w]
    return (u + 0.5) / w - 0.5, (v + 0.5) / h - 0.5


def _ransac_affine(x: np.ndarray, y: np.ndarray, tolerance: float, iterations: int,
                   rng: np.random.Generator) -> np.ndarray:
    """(N,) bool inliers of the best robust line y ~= a x + b (|residual| <= tolerance * y)."""
    best, n = np.zeros(len(x), bool), len(x)
    for _ in range(iterations):
        i, j = rng.choice(n, 2, replace=False)
        if abs(x[i] - x[j]) < 1e-9:
            continue
        a = (y[i] - y[j]) / (x[i] - x[j])
        inl = np.abs(a * x + (y[i] - a * x[i]) - y) <= tolerance * np.abs(y)
        if inl.sum() > best.sum():
            best = inl
    return best


class AffineDepthCalibrator:
    """Scale, shift (and, with ``spatial``, a scale gradient across the image) that map a
    monocular model's depth onto the real first frame, robust to outliers; each later frame is
    first aligned to the first one (flicker) on the pixels that agree (the static background).

    The fit: RANSAC on the affine part (``iterations`` tries, inliers within ``tolerance``
    relative), then ``irls_steps`` reweighted least-squares steps (weights 1 / |relative
    residual|) of the full model on the inliers. NovaPlan calibrates this way.

    Args:
        spatial: also fit the scale gradient. align_frames: remove per-frame flicker.
        sample: pixels drawn for each fit. min_pixels: fewest valid pixels accepted.
    """

    def __init__(self, *, spatial: bool = True, align_frames: bool = True, tolerance: float = 0.02,
                 iterations: int = 200, irls_steps: int = 5, sample: int = 20000, min_pixels: int = 100,
                 seed: int = 0) -> None:
        self.spatial, self.align_frames, self.tolerance = bool(spatial), bool(align_frames), float(tolerance)
        self.iterations, self.irls_steps, self.sample = int(iterations), int(irls_steps), int(sample)
        self.min_pixels, self.seed = int(min_pixels), int(seed)

    def _pixels(self, ok: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        idx = np.flatnonzero(ok)
        return idx if len(idx) <= self.sample else rng.choice(idx, self.sample, replace=False)

    def calibrate(self, estimated_first: np.ndarray, real_first: np.ndarray,
                  valid: np.ndarray | None = None) -> AffineCalibration:
        """The map of ``estimated_first`` (H, W) onto ``real_first`` (H, W) [m] (0 = invalid) over
        the pixels ``valid`` (H, W) bool allows (e.g. not the robot)."""
        est = np.asarray(estimated_first, np.float64)
        real = np.asarray(real_first, np.float64)
        if est.shape != real.shape or (valid is not None and np.shape(valid) != est.shape):
            raise FlowFormatError(f"calibrate: estimated depth {est.shape}, real depth {real.shape} and valid "
                                  f"{None if valid is None else np.shape(valid)} differ in shape")
        ok = np.isfinite(est) & (est > 0) & np.isfinite(real) & (real > 0)
        if valid is not None:
            ok &= np.asarray(valid, bool)
        if ok.sum() < self.min_pixels:
            raise FlowFormatError(f"calibrate: only {int(ok.sum())} pixels are valid in both depths "
                                  f"(need {self.min_pixels})")
        rng = np.random.default_rng(self.seed)
        idx = self._pixels(ok, rng)
        x, y = (p.ravel()[idx] for p in _positions(est.shape))
        e, d = est.ravel()[idx], real.ravel()[idx]
        inl = _ransac_affine(e, d, self.tolerance, self.iterations, rng)
        if inl.sum() < 3:
            raise FlowFormatError("calibrate: no affine depth map fits the first frame")
        features = np.stack([e, x * e, y * e, np.ones_like(e)], 1) if self.spatial else np.stack([e, np.ones_like(e)], 1)
        weights = np.ones(inl.sum())
        for _ in range(max(1, self.irls_steps)):
            sw = np.sqrt(weights) / d[inl]  # relative residuals
            coef = np.linalg.lstsq(features[inl] * sw[:, None], d[inl] * sw, rcond=None)[0]
            rel = (features[inl] @ coef - d[inl]) / d[inl]
            weights = 1.0 / np.maximum(np.abs(rel), 1e-4)
        scale, shift = float(coef[0]), float(coef[-1])
        gradient = (float(coef[1]), float(coef[2])) if self.spatial else (0.0, 0.0)
        return AffineCalibration(scale, shift, gradient, float(np.median(np.abs(rel))), len(idx),
                                 float(inl.mean()))

    def _align(self, frame: np.ndarray, first: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """``frame`` mapped onto ``first``'s depth by the affine fit on the pixels they agree on."""
        ok = (frame > 0) & (first > 0)
        if ok.sum() < self.min_pixels:
            return frame
        idx = self._pixels(ok, rng)
        e, d = frame.ravel()[idx].astype(np.float64), first.ravel()[idx].astype(np.float64)
        inl = _ransac_affine(e, d, self.tolerance / 2, self.iterations // 2, rng)
        if inl.sum() < 0.3 * len(idx):  # no static majority to align on
            return frame
        a, b = np.polyfit(e[inl], d[inl], 1)
        return np.where(frame > 0, a * frame + b, 0.0)

    def apply(self, depth: np.ndarray, result: AffineCalibration) -> np.ndarray:
        """(T, H, W) calibrated depth [m] (invalid pixels stay 0)."""
        depth = np.asarray(depth, np.float64)
        x, y = _positions(depth.shape[1:])
        scale = result.scale + result.gradient[0] * x + result.gradient[1] * y
        rng = np.random.default_rng(self.seed + 1)
        out = np.zeros(depth.shape, np.float32)
        for t in range(depth.shape[0]):
            frame = self._align(depth[t], depth[0], rng) if self.align_frames and t > 0 else depth[t]
            out[t] = np.where(frame > 0, np.maximum(scale * frame + result.shift, 0.0), 0.0)
        return out
