"""Flow stages without a renderer: calibration, tracking, lifting, grounding, selection, images."""

import numpy as np
import pytest

from physflow.flow import FlowFormatError, ObjectFlow, RGBDVideo, Tracks3D
from physflow.flow.calibrate import MedianScaleCalibrator
from physflow.flow.depth import NoisyRenderedDepth
from physflow.flow.geometry import project, unproject
from physflow.flow.ground import ground_tracks
from physflow.flow.images import draw_flow_image, write_flow_images
from physflow.flow.motion import rigid_pick_place_path
from physflow.flow.render import look_at
from physflow.flow.select import GeometricSelector, TargetRegion
from physflow.flow.track import LucasKanadeTracker, grid_queries, lift_tracks, sample_depth

K = np.array([[400.0, 0, 159.5], [0, 400.0, 119.5], [0, 0, 1]])
E = look_at([0.6, -0.2, 0.5], [0.0, 0.0, 0.05])


def _table_depth(h=240, w=320):
    """Depth [m] of the plane z = 0 seen by the camera (K, E)."""
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    cam_to_world = np.linalg.inv(E)
    rays = unproject(np.stack([xs, ys], -1), np.ones((h, w)), K, cam_to_world) - cam_to_world[:3, 3]
    return (-cam_to_world[2, 3] / rays[..., 2]).astype(np.float32)


@pytest.mark.parametrize("scale_error", [0.8, 1.2])
def test_calibration_recovers_scale_within_one_percent(scale_error):
    real = _table_depth()
    real[:40] = 0.0  # sky: invalid pixels
    video = RGBDVideo(rgb=np.zeros((2,) + real.shape + (3,), np.uint8), depth=np.stack([real, real]),
                      intrinsics=K, world_to_camera=E, fps=16)
    est = NoisyRenderedDepth(scale_error=scale_error, noise=0.01, seed=3).estimate(video)
    est[0, 100:140, 100:200] *= 1.6  # a region the depth model got badly wrong
    for steps in (0, 3):
        result = MedianScaleCalibrator(irls_steps=steps).calibrate(est[0], real)
        assert result.scale * scale_error == pytest.approx(1.0, rel=0.01)
        assert result.pixel_count == int((real > 0).sum())
    assert result.residual < 0.02


def test_calibration_bad_inputs():
    cal = MedianScaleCalibrator()
    real = _table_depth()
    with pytest.raises(FlowFormatError, match="real first-frame depth has no valid pixel"):
        cal.calibrate(real, np.zeros_like(real))
    with pytest.raises(FlowFormatError, match="estimated first-frame depth has no valid pixel"):
        cal.calibrate(np.full_like(real, np.nan), real)
    with pytest.raises(FlowFormatError, match="differ in shape"):
        cal.calibrate(real[:-1], real)


def _texture(seed, h=240, w=320):
    import cv2

    rng = np.random.default_rng(seed)
    img = cv2.resize(rng.integers(0, 255, (h // 6, w // 6, 3), dtype=np.uint8), (w, h),
                     interpolation=cv2.INTER_LINEAR)
    return cv2.GaussianBlur(img, (3, 3), 0.8)


def test_lucas_kanade_follows_a_known_subpixel_shift():
    import cv2

    base = _texture(0)
    shifts = np.cumsum(np.tile([[0.7, -0.4]], (6, 1)), axis=0) - [[0.7, -0.4]]
    frames = np.stack([cv2.warpAffine(base, np.float32([[1, 0, dx], [0, 1, dy]]), (320, 240),
                                      flags=cv2.INTER_CUBIC, borderMode=cv2.BORDER_REFLECT)
                       for dx, dy in shifts])
    mask = np.zeros((240, 320), bool)
    mask[80:160, 100:220] = True
    queries = grid_queries(mask, grid=8)
    assert len(queries) == 64 and mask[queries[:, 1].astype(int), queries[:, 0].astype(int)].all()
    pixels, visible = LucasKanadeTracker().track_2d(frames, queries)
    assert visible.all()
    err = np.linalg.norm(pixels - (queries[None] + shifts[:, None]), axis=2)
    assert np.median(err) < 0.05


def test_forward_backward_check_hides_points_that_vanish():
    base = _texture(1)
    other = _texture(2)
    frames = np.stack([base, base, other])  # the scene is replaced: nothing can be followed
    mask = np.ones((240, 320), bool)
    _, visible = LucasKanadeTracker().track_2d(frames, grid_queries(mask, grid=10, erode_px=20))
    assert visible[1].mean() > 0.95 and visible[2].mean() < 0.3


def test_lift_recovers_points_on_a_plane():
    depth = _table_depth()
    rng = np.random.default_rng(0)
    world = np.c_[rng.uniform(-0.1, 0.1, (30, 2)), np.zeros(30)]
    px, _ = project(world, K, E)
    tracks = lift_tracks(px[None].astype(np.float32), np.ones((1, 30), bool), depth[None], K,
                         np.linalg.inv(E), fps=10, half=1)
    # The patch median takes the depth at the nearest pixel: sub-millimetre on this plane.
    assert np.abs(tracks.points[0] - world).max() < 1.5e-3
    assert np.isnan(sample_depth(np.zeros((4, 4)), np.array([[1.0, 1.0]]))).all()


def _rigid_tracks(t=12, n=60, seed=0):
    """Tracks of points on a box moving along a pick-and-place path, plus their masks."""
    rng = np.random.default_rng(seed)
    local = rng.uniform(-0.03, 0.03, (n, 3))
    start, goal = np.eye(4), np.eye(4)
    start[:3, 3], goal[:3, 3] = [0, 0, 0.04], [0.1, 0.05, 0.04]
    poses = rigid_pick_place_path(start, goal, t)
    pts = np.stack([local @ p[:3, :3].T + p[:3, 3] for p in poses])
    px = np.stack([project(p, K, E)[0] for p in pts])
    masks = np.zeros((t, 240, 320), bool)
    for i in range(t):
        lo, hi = np.floor(px[i].min(0)).astype(int) - 3, np.ceil(px[i].max(0)).astype(int) + 3
        masks[i, lo[1]:hi[1], lo[0]:hi[0]] = True
    return Tracks3D(pts, np.ones((t, n), bool), px, fps=10), masks


def test_grounding_drops_off_mask_short_jumping_and_non_rigid_tracks():
    tracks, masks = _rigid_tracks()
    pts, vis, px = tracks.points.copy(), tracks.visible.copy(), tracks.pixels.copy()
    px[0, 0] = [5, 5]                       # starts off the object
    vis[3:, 1] = False                      # lost early
    pts[6, 2] += [0.05, 0, 0]               # jumps for one frame
    pts[5:, 3, 2] += 0.01 * np.arange(1, 8)  # slides off the rigid body, 1 cm per frame
    flow, report = ground_tracks(Tracks3D(pts, vis, px, 10), masks, object_name="box", object_kind="rigid")
    assert (report.off_mask, report.too_short, report.jumping, report.non_rigid) == (1, 1, 1, 1)
    assert report.kept == flow.point_count == 56 and list(report.kept_index) == list(range(4, 60))
    np.testing.assert_allclose(flow.points, tracks.points[:, 4:], atol=1e-6)


def test_grounding_bad_inputs():
    tracks, masks = _rigid_tracks()
    with pytest.raises(FlowFormatError, match="first frame is empty"):
        ground_tracks(tracks, np.zeros_like(masks), object_name="box", object_kind="rigid")
    with pytest.raises(FlowFormatError, match="masks have shape"):
        ground_tracks(tracks, masks[:-1], object_name="box", object_kind="rigid")
    far = np.zeros_like(masks)
    far[:, :5, :5] = True
    with pytest.raises(FlowFormatError, match="survived"):
        ground_tracks(tracks, far, object_name="box", object_kind="rigid")


def _flow_from(poses, local, name="box"):
    pts = np.stack([local @ p[:3, :3].T + p[:3, 3] for p in poses]).astype(np.float32)
    return ObjectFlow(pts, np.ones(pts.shape[:2], bool), 16.0, name, "rigid")


def test_geometric_selector_scores_each_failure():
    rng = np.random.default_rng(0)
    local = rng.uniform(-0.03, 0.03, (50, 3)) + [0, 0, 0.035]
    start, goal = np.eye(4), np.eye(4)
    goal[:2, 3] = [0.15, 0.05]
    good = rigid_pick_place_path(start, goal, 41)
    target = TargetRegion(local + goal[:3, 3], radius=0.01)
    sel = GeometricSelector(table_height=0.0, target=target)
    sunk = good.copy()
    sunk[10:30, 2, 3] -= 0.1
    jump = good.copy()
    jump[20:, 0, 3] += 0.08
    wrong = rigid_pick_place_path(start, np.linalg.inv(goal), 41)
    flows = [_flow_from(p, local) for p in (sunk, jump, good, wrong)]
    index, scores = sel.select(flows)
    assert index == 2 and scores[2].plausible
    assert any("penetration" in r for r in scores[0].reasons)
    assert any("acceleration" in r for r in scores[1].reasons)
    assert any("target" in r for r in scores[3].reasons)
    squash = _flow_from(good, local)
    pts = squash.points.copy()
    pts[20:, :, 0] = pts[20:, :, 0].mean(axis=1, keepdims=True)  # flattened to a sheet
    bent = ObjectFlow(pts, squash.visible, 16.0, "box", "rigid")
    assert any("rigidity" in r for r in sel.score(bent).reasons)


def test_flow_images(tmp_path):
    tracks, _ = _rigid_tracks()
    flow = ObjectFlow(tracks.points, tracks.visible, 10, "box", "rigid")
    frame = _texture(3)
    img = draw_flow_image(frame, flow, K, E, label="#0")
    assert img.shape == frame.shape and (img != frame).any(axis=2).mean() > 0.005
    paths = write_flow_images(tmp_path, frame, [flow, flow], K, E)
    assert [p.name for p in paths] == ["flow_0.png", "flow_1.png"]
