"""TaskSpec, pose and camera geometry: validation and closed-form checks (no simulator)."""

import numpy as np
import pytest
from scipy.spatial.transform import Rotation

from physflow.tasks.camera import CameraFrame
from physflow.tasks.spec import ArticulatedGoal, Box, DeformableGoal, Pose, RigidGoal, TaskSpec


def _spec(**over):
    kw = dict(task_id="t", instruction="do", object_name="cup", object_kind="rigid", segmentation_ids=(5,),
              goal=RigidGoal(Pose([0, 0, 0], [1, 0, 0, 0]), Pose([0.1, 0, 0], [1, 0, 0, 0])),
              obstacles=(Box("table", [0, 0, -0.02], [0.5, 0.5, 0.02]),), table_height=0.0)
    kw.update(over)
    return TaskSpec(**kw)


def test_pose_matrix_matches_scipy():
    q = Rotation.from_euler("xyz", [0.3, -0.7, 1.9]).as_quat()  # xyzw
    pose = Pose([0.1, -0.2, 0.3], [q[3], q[0], q[1], q[2]])
    m = pose.matrix()
    np.testing.assert_allclose(m[:3, :3], Rotation.from_quat(q).as_matrix(), atol=1e-12)
    np.testing.assert_allclose(m[:3, 3], [0.1, -0.2, 0.3])
    assert not pose.position.flags.writeable


@pytest.mark.parametrize("bad, match", [
    (dict(object_kind="liquid"), "object_kind"),
    (dict(object_kind="deformable"), "needs DeformableGoal"),
    (dict(segmentation_ids=()), "segmentation_ids"),
])
def test_taskspec_rejects_bad_fields(bad, match):
    with pytest.raises(ValueError, match=match):
        _spec(**bad)


def test_goal_and_box_validation():
    with pytest.raises(ValueError, match="norm"):
        Pose([0, 0, 0], [2, 0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        Pose([0, 0], [1, 0, 0, 0])
    with pytest.raises(ValueError, match="half_size"):
        Box("b", [0, 0, 0], [0.1, 0, 0.1])
    with pytest.raises(ValueError, match="differ"):
        DeformableGoal(np.zeros((4, 3)), np.zeros((5, 3)))
    g = ArticulatedGoal("cab", "j", "drawer", 0.0, 0.15, [-1, 0, 0], [0.1, 0.2, 0.3])
    assert g.open_direction.shape == (3,)
    box = Box("b", [0, 0, 0], [0.1, 0.2, 0.3])
    np.testing.assert_array_equal(box.contains([[0.05, 0.1, 0.2], [0.11, 0, 0]]), [True, False])
    assert _spec().segmentation_ids == (5,)


def _looking_camera(h=48, w=64):
    """A camera at C looking along ``forward`` with an asymmetric K; its axes in world coordinates
    (x right, y down, z forward, OpenCV) are built here, not read from the frame."""
    C = np.array([0.3, -0.2, 0.8])
    forward = np.array([-0.3, 0.5, -0.8]) / np.linalg.norm([-0.3, 0.5, -0.8])
    right = np.cross(forward, [0.0, 0.0, 1.0])
    right /= np.linalg.norm(right)
    down = np.cross(forward, right)
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = np.stack([right, down, forward], axis=1)
    cam_to_world[:3, 3] = C
    K = np.array([[60.0, 0, 30.0], [0, 45.0, 26.0], [0, 0, 1]])  # fx != fy, cx != cy, off-centre
    depth = np.zeros((h, w), np.float32)
    frame = CameraFrame("c", np.zeros((h, w, 3), np.uint8), depth, np.zeros((h, w), np.int32), K,
                        np.linalg.inv(cam_to_world), cam_to_world)
    return frame, C, right, down, forward


def test_camera_frame_projects_known_points_to_known_pixels():
    """A point d ahead of the camera and a to the right, b down lands at (cx + fx·a/d, cy + fy·b/d)."""
    frame, C, right, down, forward = _looking_camera()
    d, a, b = 0.9, 0.12, -0.05
    points = np.array([C + d * forward, C + d * forward + a * right, C + d * forward + b * down,
                       C + 2 * d * forward + a * right + b * down])
    uv, z = frame.project(points)
    expected = [[30.0, 26.0], [30.0 + 60.0 * a / d, 26.0], [30.0, 26.0 + 45.0 * b / d],
                [30.0 + 60.0 * a / (2 * d), 26.0 + 45.0 * b / (2 * d)]]
    np.testing.assert_allclose(uv, expected, atol=1e-9)
    np.testing.assert_allclose(z, [d, d, d, 2 * d], atol=1e-12)


def test_camera_frame_backprojects_known_pixels_to_known_points():
    """Pixel (row v, column u) at depth z is the point z·((u + 0.5 − cx)/fx, (v + 0.5 − cy)/fy, 1) in the
    camera's axes: pixel centres at +0.5, depth along the optical axis."""
    frame, C, right, down, forward = _looking_camera()
    pixels = [(26, 30, 0.7), (0, 0, 1.1), (47, 63, 0.4), (10, 50, 2.0)]  # (v, u, depth)
    for v, u, z in pixels:
        frame.depth[v, u] = z
    got = frame.backproject()
    expected = [C + z * (forward + (u + 0.5 - 30.0) / 60.0 * right + (v + 0.5 - 26.0) / 45.0 * down)
                for v, u, z in sorted(pixels)]  # backproject walks the image row by row
    np.testing.assert_allclose(got, expected, atol=1e-6)
    mask = np.zeros_like(frame.depth, bool)
    mask[47, 63] = True
    np.testing.assert_allclose(frame.backproject(mask), expected[-1:], atol=1e-6)


def test_camera_frame_projection_roundtrip():
    """Back-projected depth pixels project back to the same pixel centres (OpenCV pinhole)."""
    h, w = 48, 64
    K = np.array([[50.0, 0, 32.0], [0, 50.0, 24.0], [0, 0, 1]])
    cam_to_world = np.eye(4)
    cam_to_world[:3, :3] = Rotation.from_euler("xyz", [2.5, 0.1, -0.4]).as_matrix()
    cam_to_world[:3, 3] = [0.3, -0.2, 0.8]
    depth = np.full((h, w), 0.7, np.float32)
    depth[:10] = 0.0  # no hit
    frame = CameraFrame("c", np.zeros((h, w, 3), np.uint8), depth, np.zeros((h, w), np.int32), K,
                        np.linalg.inv(cam_to_world), cam_to_world)
    pts = frame.backproject()
    assert pts.shape == ((h - 10) * w, 3)
    uv, z = frame.project(pts)
    v, u = np.nonzero(depth > 0)
    np.testing.assert_allclose(uv, np.stack([u + 0.5, v + 0.5], 1), atol=1e-6)
    np.testing.assert_allclose(z, 0.7, atol=1e-6)
    with pytest.raises(ValueError, match="mask shape"):
        frame.backproject(np.ones((2, 2), bool))
