"""Re-seeded tracking: new tracks where the old ones die (a turning object), kept by grounding."""

import numpy as np

from physflow.flow.ground import ground_tracks
from physflow.flow.track import LucasKanadeTracker, grid_queries
from physflow.flow.types import Tracks3D


def _texture(seed, h=240, w=320):
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 6, w // 6, 3), dtype=np.uint8), (w, h),
                     interpolation=cv2.INTER_LINEAR)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


def _turning_patch_video(frames=12, swap=5, shift=(1.5, 0.5)):
    """A textured patch translating ``shift`` px a frame; at frame ``swap`` its texture changes
    (its other side turned towards the camera), so the tracks from frame 0 die there."""
    import cv2

    faces = [_texture(1), _texture(2)]
    background = np.full((240, 320, 3), 40, np.uint8)
    rgb = np.zeros((frames, 240, 320, 3), np.uint8)
    masks = np.zeros((frames, 240, 320), bool)
    for t in range(frames):
        m = np.zeros((240, 320), bool)
        m[80:160, 100:200] = True
        move = np.float32([[1, 0, shift[0] * t], [0, 1, shift[1] * t]])
        face = cv2.warpAffine(faces[t >= swap], move, (320, 240), flags=cv2.INTER_CUBIC)
        masks[t] = cv2.warpAffine(m.astype(np.uint8), move, (320, 240), flags=cv2.INTER_NEAREST).astype(bool)
        rgb[t] = np.where(masks[t][..., None], face, background)
    return rgb, masks


def test_reseeding_starts_new_tracks_where_the_old_ones_died_and_they_follow_the_motion():
    rgb, masks = _turning_patch_video()
    queries = grid_queries(masks[0], grid=10)
    _, plain = LucasKanadeTracker().track_2d(rgb, queries, masks)
    assert plain[-1].mean() < 0.3  # without re-seeding most tracks die at the turn
    pixels, visible = LucasKanadeTracker(reseed=0.5).track_2d(rgb, queries, masks)
    late = ~visible[0] & visible[-1]
    assert late.sum() >= 0.5 * len(queries)
    starts = np.argmax(visible[:, late], axis=0)
    assert np.all(starts == 5)  # seeded on the first frame the old tracks were lost on
    moved = pixels[-1, late] - pixels[5, late]
    np.testing.assert_allclose(np.median(moved, axis=0), [1.5 * 6, 0.5 * 6], atol=0.1)


def test_grounding_keeps_late_tracks_with_min_frames_and_checks_them_on_their_own_mask():
    t_count, n = 12, 40
    rng = np.random.default_rng(0)
    local = rng.uniform(-0.02, 0.02, (n, 3))
    shift = np.linspace(0, 0.06, t_count)[:, None, None] * np.array([1.0, 0.0, 0.0])
    pts = (local[None] + [0.0, 0.0, 0.05] + shift).astype(np.float32)
    px = np.tile(rng.uniform(100, 200, (1, n, 2)), (t_count, 1, 1)).astype(np.float32)
    masks = np.ones((t_count, 240, 320), bool)
    vis = np.zeros((t_count, n), bool)
    vis[:6, :20] = True   # the first generation dies half-way
    vis[4:, 20:] = True   # the second starts on frame 4
    x, y = np.rint(px[0, 39]).astype(int)
    masks[4, y - 1:y + 2, x - 1:x + 2] = False  # track 39 starts off its frame's mask
    tracks = Tracks3D(pts, vis, px, fps=10)
    _, strict = ground_tracks(tracks, masks, object_name="box", object_kind="rigid", min_visible=0.6)
    assert strict.kept == 19  # 8 of 12 frames: only second-generation tracks pass 60 %
    flow, report = ground_tracks(tracks, masks, object_name="box", object_kind="rigid", min_frames=5)
    assert report.off_mask == 1 and report.kept == 39 and 39 not in report.kept_index
    assert (flow.visible[:4, 20:] == 0).all() and flow.visible[4:, 20:].all()
