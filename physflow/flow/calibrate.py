"""Depth calibration: one global scale that anchors estimated depth to the real first frame.

NovaFlow: scale = median(real depth D) / median(estimated depth of frame 1) over valid pixels,
applied to every frame. Optional IRLS refinement reweights pixels by 1/|relative residual|.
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
