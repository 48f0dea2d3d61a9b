"""A generated video's flaws in the imagined candidates: the end pose off by the stated spread,
the start untouched, a wobble that vanishes at both ends, and a hand painted in front."""

import numpy as np

from physflow.flow.motion import rigid_pick_place_path
from physflow.flow.types import RGBDVideo
from physflow.flow.video_flaws import flawed_poses, paint_hand


def _path():
    start, goal = np.eye(4), np.eye(4)
    goal[:3, 3] = [0.2, 0.1, 0.0]
    return rigid_pick_place_path(start, goal, 31)


def test_end_pose_spread_and_untouched_start():
    path = _path()
    ends, yaws = [], []
    for k in range(400):
        out = flawed_poses(path, np.random.default_rng(k), end_position=0.01, end_yaw=np.deg2rad(2.0), wobble=0.0)
        assert np.allclose(out[0], path[0])
        ends.append(out[-1, :3, 3] - path[-1, :3, 3])
        yaws.append(np.arctan2(out[-1, 1, 0], out[-1, 0, 0]))
    ends = np.array(ends)
    assert np.allclose(ends[:, :2].std(axis=0), 0.01, rtol=0.15) and np.abs(ends[:, 2]).max() < 1e-12
    assert np.isclose(np.std(yaws), np.deg2rad(2.0), rtol=0.15)


def test_wobble_shakes_the_middle_only():
    path = _path()
    out = flawed_poses(path, np.random.default_rng(1), end_position=0.0, end_yaw=0.0, wobble=0.004)
    shift = np.linalg.norm(out[:, :3, 3] - path[:, :3, 3], axis=1)
    assert shift[0] < 1e-12 and shift[-1] < 1e-9 and 0.001 < shift.max() <= 0.004 + 1e-12


def test_hand_is_painted_in_front_of_the_carried_object():
    t_count, h, w = 6, 120, 160
    k = np.array([[150.0, 0, 80], [0, 150.0, 60], [0, 0, 1]])
    e = np.eye(4)  # camera at the origin looking along +z
    poses = np.repeat(np.eye(4)[None], t_count, 0)
    poses[:, :3, 3] = [0.0, 0.0, 0.6]
    poses[2:, 0, 3] = np.linspace(0.02, 0.1, t_count - 2)  # still for two frames, then carried
    depth = np.full((t_count, h, w), 0.62, np.float32)
    rgb = np.zeros((t_count, h, w, 3), np.uint8)
    video = RGBDVideo(rgb=rgb, depth=depth, intrinsics=k, world_to_camera=e, fps=10.0)
    out = paint_hand(video, poses, np.random.default_rng(0), grip_height=0.0, in_front=0.03)
    painted = (out.rgb != 0).any(axis=3)
    assert not painted[:2].any() and painted[2:].all(axis=(1, 2)).sum() == 0 and painted[2:].any(axis=(1, 2)).all()
    assert np.allclose(out.depth[painted], 0.57, atol=1e-6)  # 3 cm nearer than the grip point (0.6 m)
    assert np.array_equal(out.depth[~painted], depth[~painted])
    # the hand moves with the object: its centroid follows the grip point's projection
    cols = [np.nonzero(painted[t])[1].mean() for t in range(2, t_count)]
    assert np.all(np.diff(cols) > 0)
