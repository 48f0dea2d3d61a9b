"""ObjectFlow validation and .npz round trip; TAPIP3D, video, depth and mask imports."""

import numpy as np
import pytest

from physflow.flow import FlowFormatError, ObjectFlow, Tracks3D
from physflow.flow.geometry import project, transform_points
from physflow.flow.io_import import (
    load_depth_npz, load_masks_npz, load_tapip3d, load_video, save_depth_npz, save_masks_npz,
    save_tapip3d,
)

K = np.array([[300.0, 0, 160], [0, 300.0, 120], [0, 0, 1]])


def _look_at_world_to_camera(eye, target):
    """OpenCV world-to-camera for a camera at ``eye`` looking at ``target`` (z up world)."""
    fwd = np.asarray(target, float) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, [0, 0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    r = np.stack([right, down, fwd])  # rows: camera axes in world
    e = np.eye(4)
    e[:3, :3] = r
    e[:3, 3] = -r @ eye
    return e


E = _look_at_world_to_camera(np.array([0.8, 0.0, 0.6]), np.array([0.0, 0.0, 0.05]))


def _flow(t=5, k=7, seed=0):
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(t, k, 3)).astype(np.float32) * 0.05
    vis = rng.random((t, k)) > 0.2
    return ObjectFlow(pts, vis, fps=16.0, object_name="mug", object_kind="rigid", source="test")


def _scene_tracks(t=6, n=20, seed=1):
    rng = np.random.default_rng(seed)
    start = rng.uniform([-0.1, -0.1, 0.0], [0.1, 0.1, 0.1], size=(n, 3))
    path = np.linspace(0, 0.1, t)[:, None, None] * np.array([0, 1.0, 0.5])
    pts = start[None] + path
    vis = np.ones((t, n), bool)
    vis[3, :4] = False
    pixels = np.stack([project(pts[i], K, E)[0] for i in range(t)])
    return Tracks3D(pts, vis, pixels, fps=16.0)


def test_flow_round_trip_keeps_everything(tmp_path):
    flow = _flow()
    path = flow.save(tmp_path / "f.npz")
    back = ObjectFlow.load(path)
    np.testing.assert_array_equal(back.points, flow.points)
    np.testing.assert_array_equal(back.visible, flow.visible)
    assert (back.fps, back.object_name, back.object_kind, back.source) == (16.0, "mug", "rigid", "test")
    assert back.points.dtype == np.float32 and back.frame_count == 5 and back.point_count == 7
    assert back.duration == pytest.approx(4 / 16.0)
    assert [p.name for p in tmp_path.iterdir()] == ["f.npz"]  # no temp file left


@pytest.mark.parametrize("kwargs, field", [
    ({"points": np.zeros((5, 7))}, "points"),
    ({"visible": np.ones((5, 6), bool)}, "visible"),
    ({"visible": np.ones((5, 7), np.int8)}, "visible"),
    ({"fps": 0.0}, "fps"),
    ({"object_kind": "liquid"}, "object_kind"),
    ({"object_name": ""}, "object_name"),
])
def test_flow_validation_names_the_field(kwargs, field):
    base = dict(points=np.zeros((5, 7, 3), np.float32), visible=np.ones((5, 7), bool), fps=16.0,
                object_name="mug", object_kind="rigid")
    base.update(kwargs)
    with pytest.raises(FlowFormatError, match=field):
        ObjectFlow(**base)


def test_nan_allowed_only_where_invisible():
    pts = np.zeros((3, 4, 3), np.float32)
    pts[1, 2] = np.nan
    vis = np.ones((3, 4), bool)
    with pytest.raises(FlowFormatError, match="frame 1, point 2"):
        ObjectFlow(pts, vis, 10.0, "rope", "deformable")
    vis[1, 2] = False
    assert ObjectFlow(pts, vis, 10.0, "rope", "deformable").point_count == 4


def test_load_rejects_wrong_version_and_missing_keys(tmp_path):
    path = _flow().save(tmp_path / "f.npz")
    data = dict(np.load(path))
    data["format_version"] = np.int64(99)
    np.savez(tmp_path / "v.npz", **data)
    with pytest.raises(FlowFormatError, match="format_version 99"):
        ObjectFlow.load(tmp_path / "v.npz")
    del data["visible"]
    np.savez(tmp_path / "m.npz", **data)
    with pytest.raises(FlowFormatError, match="visible"):
        ObjectFlow.load(tmp_path / "m.npz")


def test_failed_save_leaves_no_partial_file(tmp_path, monkeypatch):
    flow = _flow()

    def boom(*args, **kwargs):
        raise OSError("disk full")

    monkeypatch.setattr(np, "savez", boom)
    with pytest.raises(OSError):
        flow.save(tmp_path / "f.npz")
    assert list(tmp_path.iterdir()) == []


def test_tapip3d_round_trip_gives_same_tracks(tmp_path):
    tracks = _scene_tracks()
    path = save_tapip3d(tmp_path / "t.npz", tracks, K, E)
    back = load_tapip3d(path, fps=16.0, image_size=(240, 320))
    np.testing.assert_array_equal(back.visible, tracks.visible)
    np.testing.assert_allclose(back.points, tracks.points, atol=1e-6)
    np.testing.assert_allclose(back.pixels, tracks.pixels, atol=1e-3)


def test_tapip3d_point_major_is_reported_then_converted(tmp_path):
    tracks = _scene_tracks()
    path = save_tapip3d(tmp_path / "t.npz", tracks, K, E)
    data = dict(np.load(path))
    data["coords"] = np.swapaxes(data["coords"], 0, 1)
    data["visibs"] = np.swapaxes(data["visibs"], 0, 1)
    np.savez(tmp_path / "pm.npz", **data)
    with pytest.raises(FlowFormatError, match="point-major"):
        load_tapip3d(tmp_path / "pm.npz", fps=16.0)
    back = load_tapip3d(tmp_path / "pm.npz", fps=16.0, layout="point-major")
    np.testing.assert_allclose(back.points, tracks.points, atol=1e-6)
    with pytest.raises(FlowFormatError, match="time-major"):
        load_tapip3d(path, fps=16.0, layout="point-major")


def test_tapip3d_square_point_major_uses_query_points(tmp_path):
    tracks = _scene_tracks(t=6, n=6)
    path = save_tapip3d(tmp_path / "t.npz", tracks, K, E)
    data = dict(np.load(path))
    data["coords"] = np.swapaxes(data["coords"], 0, 1).copy()
    data["visibs"] = np.swapaxes(data["visibs"], 0, 1).copy()
    np.savez(tmp_path / "pm.npz", **data)
    with pytest.raises(FlowFormatError, match="point-major"):
        load_tapip3d(tmp_path / "pm.npz", fps=16.0)


def test_tapip3d_camera_frame_is_reported_then_converted(tmp_path):
    tracks = _scene_tracks()
    path = save_tapip3d(tmp_path / "t.npz", tracks, K, E)
    data = dict(np.load(path))
    data["coords"] = transform_points(E, data["coords"]).astype(np.float32)
    np.savez(tmp_path / "cam.npz", **data)
    with pytest.raises(FlowFormatError, match="frame='camera'"):
        load_tapip3d(tmp_path / "cam.npz", fps=16.0, image_size=(240, 320))
    back = load_tapip3d(tmp_path / "cam.npz", fps=16.0, frame="camera", image_size=(240, 320))
    np.testing.assert_allclose(back.points, tracks.points, atol=1e-5)


def test_tapip3d_bad_inputs(tmp_path):
    tracks = _scene_tracks()
    path = save_tapip3d(tmp_path / "t.npz", tracks, K, E)
    data = dict(np.load(path))
    nan = dict(data, coords=data["coords"].copy())
    nan["coords"][2, 5] = np.nan
    np.savez(tmp_path / "nan.npz", **nan)
    with pytest.raises(FlowFormatError, match="non-finite visible"):
        load_tapip3d(tmp_path / "nan.npz", fps=16.0)
    short = dict(data, extrinsics=data["extrinsics"][:-1])
    np.savez(tmp_path / "short.npz", **short)
    with pytest.raises(FlowFormatError, match="extrinsics"):
        load_tapip3d(tmp_path / "short.npz", fps=16.0)
    missing = {k: v for k, v in data.items() if k != "query_points"}
    np.savez(tmp_path / "miss.npz", **missing)
    with pytest.raises(FlowFormatError, match="query_points"):
        load_tapip3d(tmp_path / "miss.npz", fps=16.0)


def test_video_folder_and_file_import(tmp_path):
    import imageio.v3 as iio

    rng = np.random.default_rng(0)
    frames = rng.integers(0, 255, size=(4, 32, 48, 3), dtype=np.uint8)
    folder = tmp_path / "frames"
    folder.mkdir()
    for i, f in enumerate(frames):
        iio.imwrite(folder / f"{i:03d}.png", f)
    np.testing.assert_array_equal(load_video(folder), frames)
    iio.imwrite(folder / "zzz.png", frames[0][:16])
    with pytest.raises(FlowFormatError, match="zzz.png"):
        load_video(folder)
    (tmp_path / "empty").mkdir()
    with pytest.raises(FlowFormatError, match="no image files"):
        load_video(tmp_path / "empty")
    iio.imwrite(tmp_path / "v.mp4", frames, fps=8, codec="libx264", macro_block_size=16)
    assert load_video(tmp_path / "v.mp4").shape == (4, 32, 48, 3)


def test_depth_and_mask_imports(tmp_path):
    depth = np.full((3, 8, 10), 0.7, np.float32)
    depth[0, 0, 0] = np.nan
    back = load_depth_npz(save_depth_npz(tmp_path / "d.npz", depth), frame_count=3, image_size=(8, 10))
    assert back[0, 0, 0] == 0.0 and back[1, 1, 1] == pytest.approx(0.7)
    with pytest.raises(FlowFormatError, match="3 frames, the video has 4"):
        load_depth_npz(tmp_path / "d.npz", frame_count=4)
    with pytest.raises(FlowFormatError, match=r"\(8, 10\)"):
        load_depth_npz(tmp_path / "d.npz", image_size=(8, 11))
    save_depth_npz(tmp_path / "z.npz", np.zeros((3, 8, 10)))
    with pytest.raises(FlowFormatError, match="every depth value is invalid"):
        load_depth_npz(tmp_path / "z.npz")
    masks = np.zeros((3, 8, 10), bool)
    masks[:, 2:4, 3:6] = True
    np.testing.assert_array_equal(load_masks_npz(save_masks_npz(tmp_path / "m.npz", masks)), masks)
    np.savez(tmp_path / "wrong.npz", segm=masks)
    with pytest.raises(FlowFormatError, match="masks"):
        load_masks_npz(tmp_path / "wrong.npz")
