"""Video depth like a monocular model's, and the calibration that survives it: a depth map with
a known affine error (and outliers) recovered, a scale gradient recovered, flicker removed."""

import numpy as np
import pytest

from physflow.flow.calibrate import AffineDepthCalibrator, MedianScaleCalibrator
from physflow.flow.depth import MonocularDepthModel
from physflow.flow.types import RGBDVideo


def _scene_depth(h=120, w=160):
    """A table seen at an angle (depth 0.5-1.1 m from bottom to top) with two boxes on it."""
    v, u = np.mgrid[0:h, 0:w]
    depth = 0.5 + 0.6 * (1 - v / h) + 0.05 * u / w
    depth[40:70, 30:60] -= 0.15
    depth[60:90, 100:130] -= 0.08
    return depth.astype(np.float32)


def test_affine_error_with_outliers_is_recovered():
    real = _scene_depth()
    est = (real - 0.08) / 1.3  # real = 1.3 est + 0.08
    rng = np.random.default_rng(0)
    bad = rng.random(real.shape) < 0.2  # a fifth of the pixels are wrong
    est = np.where(bad, est * rng.uniform(0.5, 1.5, real.shape), est)
    fit = AffineDepthCalibrator(spatial=False, seed=1).calibrate(est, real)
    assert abs(fit.scale - 1.3) < 0.005 and abs(fit.shift - 0.08) < 0.002
    assert 0.75 < fit.inlier_share < 0.85 and fit.residual < 1e-3
    calibrated = AffineDepthCalibrator(spatial=False).apply(est[None], fit)[0]
    assert np.median(np.abs(calibrated[~bad] - real[~bad])) < 5e-4
    # one global scale cannot take a shift out: metres of error remain at the near and far ends
    median = MedianScaleCalibrator()
    scaled = median.apply(est[None], median.calibrate(est, real))[0]
    assert np.percentile(np.abs(scaled[~bad] - real[~bad]), 90) > 0.01


def test_scale_gradient_across_the_image_is_recovered():
    real = _scene_depth()
    h, w = real.shape
    v, u = np.mgrid[0:h, 0:w]
    x, y = (u + 0.5) / w - 0.5, (v + 0.5) / h - 0.5
    est = (real - 0.05) / (1.1 + 0.06 * x - 0.04 * y)
    valid = np.ones(real.shape, bool)
    valid[:10] = False
    fit = AffineDepthCalibrator(spatial=True).calibrate(est, real, valid)
    assert np.allclose([fit.scale, fit.shift, *fit.gradient], [1.1, 0.05, 0.06, -0.04], atol=2e-3)
    with pytest.raises(Exception, match="only 0 pixels"):
        AffineDepthCalibrator().calibrate(est, real, np.zeros(real.shape, bool))


def _moving_box_video(t_count=12):
    base = _scene_depth()
    depth = np.repeat(base[None], t_count, 0)
    for t in range(t_count):  # a box lifted toward the camera
        depth[t, 20 + 2 * t:40 + 2 * t, 70:90] = 0.45 - 0.005 * t
    rng = np.random.default_rng(2)
    rgb = rng.integers(0, 255, size=depth.shape + (3,), dtype=np.uint8)
    return RGBDVideo(rgb=rgb, depth=depth, intrinsics=np.array([[100.0, 0, 80], [0, 100.0, 60], [0, 0, 1]]),
                     world_to_camera=np.eye(4), fps=10.0)


def test_monocular_errors_then_calibration_per_frame():
    video = _moving_box_video()
    model = MonocularDepthModel(scale_range=(0.7, 1.4), shift_range=0.1, warp=0.01, flicker=0.02,
                                flicker_shift=0.01, noise=0.001, seed=3)
    est = model.estimate(video)
    assert np.array_equal(est, model.estimate(video))  # the same video gets the same errors
    rel = np.abs(est / video.depth - 1)
    assert np.median(rel) > 0.02  # far from the truth before calibration
    first_scales = [np.median(est[t, 100:] / video.depth[t, 100:]) for t in range(video.frame_count)]
    assert np.std(first_scales) > 0.005  # the flicker is there
    calibrator = AffineDepthCalibrator(seed=4)
    fit = calibrator.calibrate(est[0], video.depth[0])
    out = calibrator.apply(est, fit)
    err = [np.median(np.abs(out[t] / video.depth[t] - 1)) for t in range(video.frame_count)]
    assert max(err) < 0.006, np.round(err, 4)
    still = AffineDepthCalibrator(align_frames=False).apply(est, fit)
    err_still = [np.median(np.abs(still[t] / video.depth[t] - 1)) for t in range(video.frame_count)]
    assert max(err_still) > 2 * max(err)


def test_smeared_borders_fly_between_object_and_background():
    depth = np.full((40, 40), 1.0, np.float32)
    depth[10:30, 10:30] = 0.6
    smeared = MonocularDepthModel(smear_px=2).smear(depth)
    border = smeared[20, 8:13]
    assert ((border > 0.61) & (border < 0.99)).sum() >= 3  # flying pixels across the edge
    assert smeared[20, 20] == pytest.approx(0.6) and smeared[20, 0] == pytest.approx(1.0)
