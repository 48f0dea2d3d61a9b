"""The flow stages on a rendered SAPIEN scene with known rigid motion (lavapipe on CPU)."""

import numpy as np
import pytest

from physflow.flow.calibrate import MedianScaleCalibrator
from physflow.flow.depth import NoisyRenderedDepth
from physflow.flow.geometry import project, unproject
from physflow.flow.ground import SegmentationGrounder, ground_tracks
from physflow.flow.motion import pose_matrix, rigid_pick_place_path
from physflow.flow.track import LucasKanadeTracker
from flow_truth import true_surface_motion

pytestmark = pytest.mark.render


def run_stages(width, height, frames, scale_error, seed=0):
    from physflow.flow.synthetic_scene import SyntheticBoxScene

    scene = SyntheticBoxScene(width=width, height=height, seed=seed)
    start = scene.rest_pose.copy()
    start[:2, 3] = [-0.08, 0.05]
    goal = pose_matrix([0.1, -0.05, scene.rest_pose[2, 3]], [np.cos(0.3), 0, 0, np.sin(0.3)])
    video = scene.render(rigid_pick_place_path(start, goal, frames, lift=0.08))
    est = NoisyRenderedDepth(scale_error=scale_error, noise=0.003, seed=seed).estimate(video)
    cal = MedianScaleCalibrator().calibrate(est[0], video.depth[0])
    depth = MedianScaleCalibrator.apply(est, cal)
    masks = SegmentationGrounder().masks(video, "box")
    tracks = LucasKanadeTracker().track(video, depth, masks[0], support_masks=masks)
    flow, report = ground_tracks(tracks, masks, object_name="box", object_kind="rigid")
    truth = true_surface_motion(video, tracks.pixels[0, report.kept_index], masks[0])
    err = np.linalg.norm(flow.points - truth, axis=2)[flow.visible]
    return video, cal, flow, report, err


def test_rendered_camera_matches_projection():
    from physflow.flow.synthetic_scene import SyntheticBoxScene

    scene = SyntheticBoxScene(width=160, height=120)
    poses = np.stack([scene.rest_pose] * 2)
    video = scene.render(poses)
    mask = video.object_mask("box")[0]
    hs = scene.half_size
    corners = np.array(np.meshgrid(*[[-1, 1]] * 3)).T.reshape(-1, 3) * hs + poses[0][:3, 3]
    px, _ = project(corners, video.intrinsics, video.world_to_camera)
    ys, xs = np.nonzero(mask)
    # The silhouette's pixel extent matches the projected corners (a corner is a wedge one
    # pixel row may miss by up to a pixel); half a pixel of principal-point error would show.
    for got, want in ((xs.min(), px[:, 0].min()), (ys.min(), px[:, 1].min())):
        assert -0.2 < got - want < 1.5
    for got, want in ((xs.max(), px[:, 0].max()), (ys.max(), px[:, 1].max())):
        assert -1.5 < got - want < 0.2
    # Depth at the mask equals the camera-frame z of the box surface (front faces within the box).
    pts = unproject(np.stack([xs, ys], 1), video.depth[0][ys, xs], video.intrinsics, video.camera_to_world())
    local = np.abs(pts - poses[0][:3, 3]) / hs
    assert np.median(np.abs(local.max(axis=1) - 1.0)) < 0.05


def test_small_render_flow_error_and_calibration():
    video, cal, flow, report, err = run_stages(320, 240, 21, scale_error=0.8)
    assert cal.scale * 0.8 == pytest.approx(1.0, rel=0.01)
    assert report.kept > 150
    assert np.median(err) < 0.006


@pytest.mark.slow
def test_flow_error_at_640x480_is_within_5mm():
    video, cal, flow, report, err = run_stages(640, 480, 41, scale_error=1.2)
    assert cal.scale * 1.2 == pytest.approx(1.0, rel=0.01)
    median = float(np.median(err))
    print(f"median flow error at 640x480, 41 frames: {median * 1e3:.2f} mm "
          f"(p90 {np.percentile(err, 90) * 1e3:.2f} mm, {flow.point_count} points)")
    assert median <= 0.005
