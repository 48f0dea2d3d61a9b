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
