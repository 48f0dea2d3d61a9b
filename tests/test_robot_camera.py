"""The robot's camera: stereo depth errors against their closed forms, and the robot's own pixels
from its kinematics (a box robot seen face-on; the real robots against the renderer's labels)."""

import numpy as np
import pytest

from physflow.flow.sensor_depth import StereoDepthNoise

K = np.array([[400.0, 0, 160], [0, 400.0, 120], [0, 0, 1]])


def _clean(noise: StereoDepthNoise, depth) -> np.ndarray:
    """Measured depth without holes or dropout (for the noise statistics)."""
    noise.dropout = 0.0
    return noise.apply(depth, K)


@pytest.mark.parametrize("z", [0.5, 1.0, 2.0])
def test_depth_noise_grows_with_distance_squared(z):
    noise = StereoDepthNoise(baseline=0.05, disparity_sigma=0.1, disparity_step=1 / 64, seed=1)
    measured = _clean(noise, np.full((240, 320), z, np.float32))
    expected = z**2 * 0.1 / (400.0 * 0.05)  # sigma_z = z^2 sigma_d / (f b)
    assert np.isclose(measured.std(), expected, rtol=0.05)
    assert np.isclose(measured.mean(), z, atol=3 * expected / np.sqrt(measured.size) + expected**2 / z * 2)


def test_depth_is_quantised_in_disparity_steps():
    noise = StereoDepthNoise(baseline=0.05, disparity_sigma=0.3, disparity_step=0.25, seed=2)
    measured = _clean(noise, np.full((60, 80), 0.8, np.float32))
    disparity = 400.0 * 0.05 / measured[measured > 0].astype(np.float64)
    steps = disparity / 0.25
    assert np.allclose(steps, np.round(steps), atol=1e-3)
    assert 3 <= len(np.unique(np.round(steps))) <= 20  # several levels, each one step apart


def test_holes_open_on_the_far_side_of_a_depth_edge_only():
    depth = np.full((60, 80), 1.0, np.float32)
    depth[20:40, 30:50] = 0.6  # a box 40 cm in front of the wall
    noise = StereoDepthNoise(edge_jump=0.03, edge_px=2, dropout=0.0, disparity_sigma=0.0, seed=3)
    measured = noise.apply(depth, K)
    hole = measured == 0
    ring = np.zeros_like(hole)
    ring[18:42, 28:52] = True
    ring[20:40, 30:50] = False  # the wall pixels within 2 px of the box (square neighbourhood)
    assert np.array_equal(hole, ring)
    assert (measured[20:40, 30:50] > 0).all()


def test_dropout_and_range():
    depth = np.full((200, 200), 1.0, np.float32)
    depth[:, :20] = 5.0  # beyond max_range
    depth[:, 20:30] = 0.0  # no hit
    measured = StereoDepthNoise(dropout=0.05, max_range=4.0, edge_jump=10.0, seed=4).apply(depth, K)
    assert (measured[:, :30] == 0).all()
    assert np.isclose((measured[:, 30:] == 0).mean(), 0.05, atol=0.01)


BOX_URDF = """<robot name="box">
  <link name="base"/>
  <link name="slider"><collision><geometry><box size="0.2 0.2 0.2"/></geometry></collision></link>
  <joint name="slide" type="prismatic"><parent link="base"/><child link="slider"/>
    <axis xyz="1 0 0"/><limit lower="-1" upper="1" effort="1" velocity="1"/></joint>
</robot>
"""


def test_self_mask_of_a_box_robot_seen_face_on(tmp_path):
    from physflow.run.self_mask import RobotSelfMask

    path = tmp_path / "box.urdf"
    path.write_text(BOX_URDF)
    mask_of = RobotSelfMask(str(path), dilate_px=0)
    world_to_cam = np.eye(4)  # camera at the origin looking along +z; the box 1 m ahead
    base = np.eye(4)
    base[:3, 3] = [0, 0, 1.0]
    mask = mask_of.mask({"slide": 0.0}, base, K, world_to_cam, (240, 320))
    side = 400.0 * 0.2 / 0.9  # the near face (z = 0.9 m) is the silhouette: 88.9 px
    ys, xs = np.nonzero(mask)
    assert abs((xs.max() - xs.min() + 1) - side) <= 2 and abs((ys.max() - ys.min() + 1) - side) <= 2
    assert abs(mask.sum() - side**2) < 4 * side
    # the joint slides the box 10 cm along x: 44 px to the right at the near face
    moved = mask_of.mask({"slide": 0.1}, base, K, world_to_cam, (240, 320))
    assert abs(np.nonzero(moved)[1].mean() - xs.mean() - 400.0 * 0.1 / 0.9) < 1.5
    wider = RobotSelfMask(str(path), dilate_px=3).mask({"slide": 0.0}, base, K, world_to_cam, (240, 320))
    assert wider.sum() > mask.sum() and (wider | mask).sum() == wider.sum()
    # seen through: the camera sees the box's face (0.9 m) there; something at 0.5 m hides it
    seen = np.full((240, 320), 2.0)
    seen[mask] = 0.9
    seen[:, :160] = np.where(mask[:, :160], 0.5, 2.0)
    visible = mask_of.mask({"slide": 0.0}, base, K, world_to_cam, (240, 320), depth=seen)
    assert np.array_equal(visible, mask & (np.arange(320) >= 160)[None])


def test_self_mask_margin_grows_the_body_only(tmp_path):
    from physflow.run.self_mask import RobotSelfMask

    path = tmp_path / "box.urdf"
    path.write_text(BOX_URDF)
    base = np.eye(4)
    base[:3, 3] = [0, 0, 1.0]
    tight = RobotSelfMask(str(path), dilate_px=0).mask({"slide": 0.0}, base, K, np.eye(4), (240, 320))
    grown = RobotSelfMask(str(path), dilate_px=3).mask({"slide": 0.0}, base, K, np.eye(4), (240, 320))
    assert (grown >= tight).all() and grown.sum() > tight.sum()
    ys, xs = np.nonzero(grown)  # by the margin on each side, and nothing at the image's edge
    assert xs.max() - xs.min() <= np.ptp(np.nonzero(tight)[1]) + 6 and not grown[[0, -1]].any() and not grown[:, [0, -1]].any()


@pytest.mark.render
@pytest.mark.slow
@pytest.mark.parametrize("task_id,robot", [("PhysflowPlaceCup-v1", "panda"), ("PhysflowHangMug-v1", "spot_arm")])
def test_self_mask_covers_the_rendered_robot(task_id, robot):
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401
    from physflow.run.oracle import TRUTHS, Truths
    from physflow.run.robot_camera import RobotCamera

    env = gym.make(task_id, robot_uids=robot, obs_mode="rgb+depth+segmentation",
                   sensor_configs=dict(width=320, height=240))
    try:
        env.reset(seed=3)
        u = env.unwrapped
        switches = dict.fromkeys(TRUTHS, True) | {"robot_hidden": False, "sensor_depth": False}
        view = RobotCamera(u, Truths(switches), seed=0).observe()
        ids = [i for link in u.agent.robot.links for i in u.link_seg_ids(link)]
        rendered = np.isin(view.segmentation, ids)  # the renderer's labels: the test's truth only
        assert rendered.sum() > 1000
        assert (rendered & view.robot).sum() >= 0.995 * rendered.sum()
        assert (view.robot & ~rendered).sum() <= 0.5 * rendered.sum()  # the margin, not the scene
        assert (view.depth[view.robot] == 0).all() and (view.depth[~view.robot] > 0).mean() > 0.7
    finally:
        env.close()


def test_spatial_filter_smooths_surfaces_and_keeps_edges_and_holes():
    from physflow.flow.sensor_depth import spatial_filter

    depth = np.full((60, 80), 0.8, np.float32)
    depth[:, 40:] = 0.7  # a 10 cm step
    depth[30, 10] = 0.0  # a hole
    noisy = StereoDepthNoise(dropout=0.0, edge_jump=1.0, disparity_sigma=0.08, seed=5).apply(depth, K)
    noisy[30, 10] = 0.0
    smooth = spatial_filter(noisy, radius_px=2, max_jump=0.01)
    left, right = (slice(5, 55), slice(15, 35)), (slice(5, 55), slice(45, 75))  # away from the hole
    assert smooth[left].std() < noisy[left].std() / 3 and smooth[right].std() < noisy[right].std() / 3
    assert np.abs(smooth[:, 38:40] - 0.8).max() < 0.004 and np.abs(smooth[:, 40:42] - 0.7).max() < 0.004
    assert smooth[30, 10] == 0.0
