"""Mask-guided LK: a small object moving 10-20 px a frame over a textured background."""

from pathlib import Path

import numpy as np
import pytest

from physflow.flow.track import LucasKanadeTracker, grid_queries


def _texture(seed, h, w, cell):
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // cell, w // cell, 3), dtype=np.uint8), (w, h),
                     interpolation=cv2.INTER_LINEAR)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


def _fast_patch_video(steps=((16, 6), (18, 8), (12, 5), (3, 1))):
    """A 48x40 px textured patch over a striped, textured table, shifted by ``steps`` [px]
    (x, y) a frame: the hang mug's last frames. Returns rgb, masks, true patch offsets (T, 2)."""
    h, w = 240, 320
    ys, xs = np.mgrid[0:h, 0:w]
    stripes = (60 + 50 * np.sin(0.9 * (xs + 0.5 * ys)))[..., None]
    background = np.clip(stripes + 0.5 * _texture(3, h, w, 4), 0, 255).astype(np.uint8)
    face = _texture(4, 40, 48, 3)
    offsets = np.r_[[[0.0, 0.0]], np.cumsum(steps, axis=0)]
    rgb = np.repeat(background[None], len(offsets), axis=0)
    masks = np.zeros((len(offsets), h, w), bool)
    for t, (dx, dy) in enumerate(offsets.astype(int)):
        y0, x0 = 60 + dy, 80 + dx
        rgb[t, y0:y0 + 40, x0:x0 + 48] = face
        masks[t, y0:y0 + 40, x0:x0 + 48] = True
    return rgb, masks, offsets


def test_mask_motion_keeps_tracks_a_plain_pyramid_search_loses():
    rgb, masks, offsets = _fast_patch_video()
    queries = grid_queries(masks[0], grid=10, erode_px=8)
    truth = queries[None] + offsets[:, None].astype(np.float32)
    _, plain = LucasKanadeTracker().track_2d(rgb, queries, masks)
    pixels, visible = LucasKanadeTracker(mask_motion=True).track_2d(rgb, queries, masks)
    assert plain[-1].mean() < 0.5
    assert visible[-1].mean() > 0.9
    err = np.linalg.norm(pixels[-1, visible[-1]] - truth[-1, visible[-1]], axis=1)
    assert np.median(err) < 0.1 and err.max() < 0.5


def test_mask_motion_without_masks_is_the_plain_search_and_bad_levels_are_refused():
    rgb, masks, _ = _fast_patch_video()
    queries = grid_queries(masks[0], grid=10, erode_px=8)
    a = LucasKanadeTracker().track_2d(rgb, queries)
    b = LucasKanadeTracker(mask_motion=True).track_2d(rgb, queries)
    np.testing.assert_array_equal(a[0], b[0])
    with pytest.raises(ValueError, match="guided_levels"):
        LucasKanadeTracker(levels=2, guided_levels=3)


def test_the_config_key_reaches_the_runners_tracker():
    from physflow.run.config import TaskConfig, load_config
    from physflow.run.runner import flow_generator

    mask = np.ones((8, 8), bool)  # the observed object's mask: HangMug's default grounding is perceived
    cfg = TaskConfig.model_validate({"task": "PhysflowHangMug-v1", "flow": {"track_mask_motion": True, "reseed": 0.5}})
    tracker = flow_generator(cfg, source=None, object_mask=mask).tracker
    assert tracker.mask_motion and tracker.reseed == 0.5
    plain = TaskConfig.model_validate({"task": "PhysflowHangMug-v1"})
    assert not flow_generator(plain, None, object_mask=mask).tracker.mask_motion
    configs = Path(__file__).resolve().parents[1] / "tasks" / "configs"
    assert all(load_config(configs / f"hang_mug_{r}.yaml").flow.track_mask_motion for r in ("panda", "spot"))
