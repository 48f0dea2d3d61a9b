"""FlowGenerator end to end on a rendered scene, selection over seeded trials, TAPIP3D parity."""

import numpy as np
import pytest

from physflow.flow import FlowFormatError, ObjectFlow, RGBDVideo
from physflow.flow.candidates import IMPLAUSIBLE_KINDS, rigid_candidates
from physflow.flow.depth import DepthFromFile
from physflow.flow.generator import STAGES, FlowGenerator, FlowRequest
from physflow.flow.ground import ground_tracks
from physflow.flow.io_import import load_tapip3d, save_depth_npz, save_tapip3d
from physflow.flow.motion import pose_matrix
from physflow.flow.select import GeometricSelector, TargetRegion
from physflow.flow.video import VideoCandidate


def _box_surface(rng, half, n=200):
    """Points on the faces of a box of half extents ``half`` [m] (its own frame)."""
    pts = rng.uniform(-1, 1, (n, 3))
    axis = rng.integers(0, 3, n)
    pts[np.arange(n), axis] = np.sign(pts[np.arange(n), axis])
    return pts * half


def test_selection_picks_a_plausible_candidate_in_90_percent_of_seeded_trials():
    trials, hits = 30, 0
    half = np.array([0.03, 0.025, 0.04])
    for seed in range(trials):
        rng = np.random.default_rng(seed)
        local = _box_surface(rng, half)
        start = pose_matrix([*rng.uniform(-0.15, 0.0, 2), half[2]], [1, 0, 0, 0])
        yaw = rng.uniform(-0.8, 0.8)
        goal = pose_matrix([*rng.uniform(0.05, 0.2, 2), half[2]], [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
        motions = rigid_candidates(start, goal, [], 41, count=2, implausible=IMPLAUSIBLE_KINDS, seed=seed)
        flows = []
        for m in motions:
            pts = np.stack([local @ p[:3, :3].T + p[:3, 3] for p in m.object_poses])
            pts += rng.normal(0, 0.002, pts.shape)          # tracking noise
            visible = pts[..., 2] > 0.0                      # the table hides what sinks into it
            visible &= rng.random(visible.shape) > 0.05      # and the tracker drops a few
            flows.append(ObjectFlow(pts.astype(np.float32), visible, 16.0, "box", "rigid"))
        first_cloud = local @ start[:3, :3].T + start[:3, 3]
        move = goal @ np.linalg.inv(start)
        selector = GeometricSelector(0.0, TargetRegion(first_cloud @ move[:3, :3].T + move[:3, 3]),
                                     object_points=first_cloud)
        index, scores = selector.select(flows)
        hits += motions[index].plausible
        assert sum(not s.plausible for s, m in zip(scores, motions) if not m.plausible) >= 2
    assert hits / trials >= 0.9


class _SyntheticSource:
    """Candidate videos of the synthetic box scene: imagined motions rendered in SAPIEN."""

    def __init__(self, scene, motions):
        self.scene, self.motions = scene, motions

    def candidates(self):
        for m in self.motions:
            yield VideoCandidate(m.label, self.scene.render(m.object_poses), m.plausible)


@pytest.fixture(scope="module")
def rendered():
    from physflow.flow.synthetic_scene import SyntheticBoxScene

    scene = SyntheticBoxScene(width=256, height=192)
    start = scene.rest_pose.copy()
    start[:2, 3] = [-0.06, 0.04]
    goal = pose_matrix([0.08, -0.04, scene.rest_pose[2, 3]], [np.cos(0.2), 0, 0, np.sin(0.2)])
    motions = rigid_candidates(start, goal, [], 17, count=1, implausible=("through_table", "wrong_way"))
    first = scene.render(motions[0].object_poses[:2])
    mask = first.object_mask("box")[0]
    points = first.depth[0]
    from physflow.flow.geometry import depth_to_points

    cloud = depth_to_points(points, first.intrinsics, first.camera_to_world())[mask]
    move = goal @ np.linalg.inv(start)
    request = FlowRequest(object_name="box", object_kind="rigid", instruction="move the box",
                          reference_depth=first.depth[0], table_height=0.0,
                          target=TargetRegion(cloud @ move[:3, :3].T + move[:3, 3]), object_points=cloud)
    return scene, motions, request


@pytest.mark.render
def test_generator_selects_plausible_flow_and_times_every_stage(rendered, tmp_path):
    scene, motions, request = rendered
    gen = FlowGenerator(_SyntheticSource(scene, motions), image_dir=tmp_path / "img")
    result = gen.generate(request)
    assert result.candidates[result.selected].plausible
    assert result.flow.object_name == "box" and result.flow.frame_count == 17
    assert set(result.seconds) == set(STAGES) and all(v >= 0 for v in result.seconds.values())
    usable = [i for i, c in enumerate(result.candidates) if c.flow is not None]
    assert [p.name for p in result.images] == [f"candidate_{i}.png" for i in usable]
    rejected = [c for c in result.candidates if c.flow is None or not c.score.plausible]
    assert {c.label for c in rejected} == {"through_table", "wrong_way"}
    back = ObjectFlow.load(result.flow.save(tmp_path / "flow.npz"))
    np.testing.assert_array_equal(back.points, result.flow.points)


@pytest.mark.render
def test_tapip3d_layout_import_gives_the_same_flow(rendered, tmp_path):
    scene, motions, request = rendered
    video = scene.render(motions[0].object_poses)
    gen = FlowGenerator(_SyntheticSource(scene, motions[:1]))
    result = gen.extract(VideoCandidate("c", video, True), request)
    masks = video.object_mask("box")
    path = save_tapip3d(tmp_path / "tracks.npz", result.tracks, video.intrinsics, video.world_to_camera)
    imported = load_tapip3d(path, fps=video.fps, image_size=video.image_size)
    flow, _ = ground_tracks(imported, masks, object_name="box", object_kind="rigid", min_visible=gen.min_visible)
    np.testing.assert_array_equal(flow.visible, result.flow.visible)
    np.testing.assert_allclose(flow.points, result.flow.points, atol=1e-6)


@pytest.mark.render
def test_generator_reports_every_failed_candidate_and_writes_nothing(rendered, tmp_path):
    scene, motions, request = rendered
    bad = tmp_path / "depth.npz"
    save_depth_npz(bad, np.full((17,) + request.reference_depth.shape, np.nan))
    gen = FlowGenerator(_SyntheticSource(scene, motions[:2]), depth=DepthFromFile(bad), image_dir=tmp_path / "img")
    with pytest.raises(FlowFormatError, match="no candidate yielded a flow.*every depth value is invalid"):
        gen.generate(request)
    assert not (tmp_path / "img").exists()


def test_generator_rejects_mismatched_depth_frames(tmp_path):
    rgb = np.zeros((3, 8, 10, 3), np.uint8)
    video = RGBDVideo(rgb=rgb, depth=None, intrinsics=np.eye(3) * [1, 1, 1], world_to_camera=np.eye(4), fps=5)
    save_depth_npz(tmp_path / "d.npz", np.ones((4, 8, 10)))
    with pytest.raises(FlowFormatError, match="4 frames, the video has 3"):
        DepthFromFile(tmp_path / "d.npz").estimate(video)
