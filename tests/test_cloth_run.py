"""FoldCloth's run path: the sheet twin from the sensors' cloud, the perceived fold, the fold's path, the configs."""

import numpy as np
import pytest

from physflow.run.cloth import LAY, UNDERSHOOT, Fold, fold_ends, fold_path, perceived_fold
from physflow.run.object_sensing import SHEET_BEND, bounding_rectangle, sheet_lattice, sheet_twin
from physflow.run.plush_video import SETTLE


def _square_cloud(side: float, centre, yaw: float, count: int = 6000, seed: int = 0) -> np.ndarray:
    local = np.random.default_rng(seed).uniform(-side / 2, side / 2, (count, 2))
    c, s = np.cos(yaw), np.sin(yaw)
    xy = local @ np.array([[c, s], [-s, c]]) + centre
    return np.c_[xy, np.full(count, 0.006)]


def test_bounding_rectangle_of_a_turned_square():
    cloud = _square_cloud(0.24, (0.1, -0.05), 0.4)
    centre, axes, half = bounding_rectangle(cloud[:, :2])
    np.testing.assert_allclose(centre, (0.1, -0.05), atol=2e-3)
    np.testing.assert_allclose(half, 0.12, atol=2e-3)
    angle = np.arctan2(axes[0, 1], axes[0, 0]) % (np.pi / 2)
    assert abs(angle - 0.4) < 0.01


def test_sheet_lattice_of_a_flat_square_cloud_is_its_grid():
    """A 24.6 cm square cloud (the plant's 13 x 13 particles of 2 cm, seen out to a 3 mm radius
    past the edge ones), turned 0.4 rad: the lattice of 2 cm inside its hull grown by 3 mm is the
    13 x 13 grid, one layer at the given height, 2 cm between neighbours along the square's sides."""
    cloud = _square_cloud(0.246, (0.1, -0.05), 0.4)
    pts = sheet_lattice(cloud, 0.02, 0.003, grow=0.003)
    assert len(pts) == 169
    np.testing.assert_allclose(pts[:, 2], 0.003)
    np.testing.assert_allclose(pts[:, :2].mean(axis=0), (0.1, -0.05), atol=2e-3)
    d = np.linalg.norm(pts[:, None, :2] - pts[None, :, :2], axis=2)
    np.fill_diagonal(d, np.inf)
    np.testing.assert_allclose(d.min(axis=1), 0.02, atol=1e-9)
    assert (np.sum(np.abs(d - 0.02) < 1e-9, axis=1) >= 2).all()  # every particle has grid neighbours
    stray = np.r_[cloud, [[0.1 + 0.14 * np.cos(0.4), -0.05 + 0.14 * np.sin(0.4), 0.006]]]  # 1.7 cm past an edge
    assert len(sheet_lattice(stray, 0.02, 0.003, grow=0.003)) == 169
    with pytest.raises(ValueError, match="too few"):
        sheet_lattice(cloud[:5], 0.02, 0.0)


def test_sheet_twin_has_structural_shear_and_soft_bending_springs():
    axes = np.arange(5) * 0.02
    pts = np.c_[np.stack(np.meshgrid(axes, axes, indexing="ij"), -1).reshape(-1, 2), np.zeros(25)]
    builder, springs, stiffness = sheet_twin(pts, 0.02)
    lengths = np.round(np.linalg.norm(pts[springs[:, 1]] - pts[springs[:, 0]], axis=1) / 0.02, 3)
    assert set(lengths) == {1.0, 1.414, 2.0}  # structural, shear, bending (next but one)
    assert (lengths == 1.0).sum() == 2 * 5 * 4 and (lengths == 2.0).sum() == 2 * 5 * 3
    np.testing.assert_allclose(stiffness[lengths == 2.0], 3e4 * SHEET_BEND)
    np.testing.assert_allclose(stiffness[lengths < 1.5], 3e4)
    assert builder.particle_count == 25


def test_perceived_fold_picks_the_axis_toward_the_moving_half():
    cloud = _square_cloud(0.24, (0.0, 0.0), 0.3)
    axis = np.array([np.cos(0.3), np.sin(0.3)])
    for towards, sign in ((axis + [0.1, -0.2], 1), (-axis, -1)):
        fold = perceived_fold(cloud, towards)
        np.testing.assert_allclose(fold.axis, sign * axis, atol=0.01)
        assert fold.half_length == pytest.approx(0.12, abs=2e-3)
    across = np.array([-np.sin(0.3), np.cos(0.3)])
    np.testing.assert_allclose(perceived_fold(cloud, across).axis, across, atol=0.01)


def test_fold_mirrors_the_moving_half_and_names_its_corners():
    fold = Fold(np.array([0.1, 0.0]), np.array([0.0, 1.0]), 0.12, 0.12)
    pts = np.array([[0.1, 0.1, 0.003], [0.15, -0.05, 0.003]])
    np.testing.assert_allclose(fold.folded(pts, 0.006), [[0.1, -0.1, 0.009], [0.15, -0.05, 0.003]], atol=1e-12)
    np.testing.assert_allclose(fold.corners()[0], [[0.22, 0.12], [0.22, -0.12]], atol=1e-12)


def test_fold_path_grasps_the_moving_edge_and_lays_it_short_of_the_other():
    grid = np.arange(-0.12, 0.1201, 0.02)
    points = np.c_[np.stack(np.meshgrid(grid, grid, indexing="ij"), -1).reshape(-1, 2), np.full(169, 0.003)]
    fold = Fold(np.zeros(2), np.array([1.0, 0.0]), 0.12, 0.12)
    grip, goal = fold_ends(points, fold, 0.012)
    np.testing.assert_allclose(grip, [0.12, 0.0, 0.012], atol=1e-9)
    np.testing.assert_allclose(goal, [-0.12 + UNDERSHOOT, 0.0, 0.012 + LAY], atol=1e-9)
    frames = 81
    path = fold_path(grip, goal, lift=0.14, frames=frames)
    assert path.shape == (frames, 3)
    np.testing.assert_allclose(path[0], grip, atol=1e-12)
    np.testing.assert_allclose(path[-1], goal, atol=1e-12)
    top = np.argmax(path[:, 2])
    assert path[top, 2] == pytest.approx(0.012 + LAY / 2 + 0.14, abs=2e-3)  # the arc's top over the fold line
    assert abs(path[top, 0] - (grip[0] + goal[0]) / 2) < 0.01
    still = int(round(frames * SETTLE))
    assert np.ptp(path[-still:], axis=0).max() == 0.0
    assert np.abs(path[:, 1]).max() < 1e-12  # in the plane across the fold line


@pytest.mark.parametrize("robot", ["panda", "spot"])
def test_fold_cloth_configs_load_and_perceive_every_truth_they_switch_off(robot):
    from physflow.run.config import load_config
    from physflow.run.oracle import resolved_switches, unreplaced

    cfg = load_config(f"tasks/configs/fold_cloth_{robot}.yaml")
    assert cfg.task == "PhysflowFoldCloth-v1"
    assert unreplaced(cfg) == []
    switches = resolved_switches(cfg)
    assert not switches["object_particles"] and not switches["video_goal"] and not switches["grounding"]


@pytest.mark.slow
def test_perceived_towel_lies_within_a_centimetre_of_the_plant_at_rest():
    """Seed 0, Panda, at the look position: the sheet twin of the sensors' first look has the
    plant's 169 particles, each within 1 cm of the plant's nearest; the perceived fold is the
    task's (its axis within 2 degrees, its edge middle within 1 cm). Measured on seeds 0 / 1 / 2:
    169 particles each, at most 1.3 / 1.2 / 1.5 mm off (mean 0.6-0.7 mm), the axis 0.04 / 0.03 /
    0.12 degrees off, the edge middle 0.3 / 0.9 / 0.1 mm (without the outlier filter seed 2 grew
    a 14th row; with the hull grown by a particle radius alone seed 0 lost a corner)."""
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401
    from physflow.run.object_sensing import PerceivedObject
    from physflow.run.plush import take_look_position

    env = gym.make("PhysflowFoldCloth-v1", robot_uids="panda", obs_mode="state", control_mode="pd_ee_delta_pose")
    try:
        env.reset(seed=0)
        take_look_position(env)
        u = env.unwrapped
        sensed = PerceivedObject(u, table_height=0.0, seed=0, sheet=True)
        truth = u.object_positions()
        assert len(sensed.positions) == len(truth) == 169
        d = np.linalg.norm(sensed.positions[:, None] - truth[None], axis=2).min(axis=1)
        assert d.max() < 0.01, d.max()
        pose = u.hidden.pose
        fold = perceived_fold(sensed.positions, pose[:2, 0])
        assert abs(np.arccos(np.clip(fold.axis @ pose[:2, 0], -1, 1))) < np.radians(2)
        assert np.linalg.norm(fold.edge_middle(1) - (pose[:2, 3] + 0.12 * pose[:2, 0])) < 0.01
    finally:
        env.close()
