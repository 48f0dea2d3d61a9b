"""Imagined motions: paths, keyframes, candidates, and the simulated pulled rope."""

import numpy as np
import pytest

from physflow.flow.candidates import IMPLAUSIBLE_KINDS, joint_candidates, rigid_candidates
from physflow.flow.motion import (ROTATION_LENGTH, keyframe_path, pose_matrix, rigid_pick_place_path,
                                  segment_lengths, speed_profile)


@pytest.mark.parametrize("kind", ["min-jerk", "smoothstep", "sine", "linear"])
def test_speed_profiles_are_monotone_from_0_to_1(kind):
    s = np.linspace(0, 1, 101)
    p = speed_profile(s, kind)
    assert p[0] == pytest.approx(0) and p[-1] == pytest.approx(1) and (np.diff(p) >= -1e-12).all()


def test_pick_place_path_lifts_carries_and_places():
    start = pose_matrix([0, 0, 0.05], [1, 0, 0, 0])
    goal = pose_matrix([0.2, 0.1, 0.07], [np.cos(0.5), 0, 0, np.sin(0.5)])
    poses = rigid_pick_place_path(start, goal, 41, lift=0.08, carry_height=0.2)
    np.testing.assert_allclose(poses[0], start, atol=1e-9)
    np.testing.assert_allclose(poses[-1], goal, atol=1e-9)
    assert poses[:, 2, 3].max() == pytest.approx(0.2)  # the obstacle clearance wins over the lift
    # Horizontal motion happens only at the carry height: lift and lower are vertical.
    moving = np.linalg.norm(np.diff(poses[:, :2, 3], axis=0), axis=1) > 1e-9
    assert (poses[1:, 2, 3][moving] > 0.19).all()
    assert np.allclose([np.linalg.det(p[:3, :3]) for p in poses], 1.0)


def test_keyframes_are_passed_in_order_with_even_speed():
    keys = np.stack([pose_matrix(p, [1, 0, 0, 0]) for p in ([0, 0, 0], [0, 0, 0.1], [0.3, 0, 0.1])])
    poses = keyframe_path(keys, 41, profile="linear")
    np.testing.assert_allclose(poses[[0, -1]], keys[[0, -1]], atol=1e-9)
    # 0.1 m then 0.3 m: a quarter of the time on the first segment.
    assert np.linalg.norm(poses[10, :3, 3] - keys[1, :3, 3]) < 1e-3
    with pytest.raises(ValueError, match="keyframes"):
        keyframe_path(keys[:1], 10)


def test_turning_segments_get_time_in_proportion_to_their_angle():
    # 0.1 m straight, then a 180 deg turn in place: lengths 0.1 and pi * ROTATION_LENGTH (+1 mm each).
    keys = np.stack([pose_matrix([0, 0, 0], [1, 0, 0, 0]), pose_matrix([0.1, 0, 0], [1, 0, 0, 0]),
                     pose_matrix([0.1, 0, 0], [0, 0, 0, 1])])
    lengths = segment_lengths(keys)
    np.testing.assert_allclose(lengths, [0.101, np.pi * ROTATION_LENGTH + 0.001], atol=1e-9)
    poses = keyframe_path(keys, 201, profile="linear")
    share = lengths[0] / lengths.sum()
    k = int(round(share * 200))
    assert np.linalg.norm(poses[k, :3, 3] - keys[1, :3, 3]) < 2e-3  # the turn starts at its share of the time
    # During the turn, no frame-to-frame step exceeds the even angular speed by more than rounding.
    angles = [np.arccos(np.clip((np.trace(a[:3, :3].T @ b[:3, :3]) - 1) / 2, -1, 1)) for a, b in zip(poses[k:-1], poses[k + 1:])]
    assert max(angles) < 1.05 * np.pi / (200 - k)


def test_rigid_candidates_natural_reach_goal_and_implausible_do_not():
    start = pose_matrix([0, 0, 0.04], [1, 0, 0, 0])
    goal = pose_matrix([0.15, 0.1, 0.04], [1, 0, 0, 0])
    via = [pose_matrix([0, 0, 0.15], [1, 0, 0, 0]), pose_matrix([0.15, 0.1, 0.15], [1, 0, 0, 0])]
    cands = rigid_candidates(start, goal, via, 41, count=3, implausible=IMPLAUSIBLE_KINDS, seed=4)
    assert [c.label for c in cands] == ["natural-0", "natural-1", "natural-2", *IMPLAUSIBLE_KINDS]
    for c in cands[:3]:
        np.testing.assert_allclose(c.object_poses[-1][:3, 3], goal[:3, 3], atol=1e-9)
        assert c.object_poses[:, 2, 3].min() >= 0.04 - 1e-9
    sunk, jump, wrong = cands[3:]
    assert sunk.object_poses[:, 2, 3].min() < -0.04
    assert np.linalg.norm(np.diff(jump.object_poses[:, :3, 3], axis=0), axis=1).max() > 0.05
    assert np.linalg.norm(wrong.object_poses[-1][:2, 3] - goal[:2, 3]) > 0.3
    keys = np.stack([start, pose_matrix([0.05, 0, 0.3], [1, 0, 0, 0]), goal])
    keyed = rigid_candidates(start, goal, via, 41, count=1, keyframes=keys)[0]
    assert keyed.object_poses[:, 2, 3].max() == pytest.approx(0.3, abs=1e-6)  # keyframes override
    with pytest.raises(ValueError, match="unknown kinds"):
        rigid_candidates(start, goal, via, 41, count=1, implausible=("melt",))


def test_rigid_candidates_keep_an_insertions_last_via_and_end_at_the_goal():
    """The hang mug's geometry: carried over the peg's tip, lowered in front of it, then slid back
    onto it (against the carry's direction, where the sideways bulge once reached the goal)."""
    start = pose_matrix([0.0, -0.1, 0.0], [1, 0, 0, 0])
    goal = pose_matrix([0.08, 0.06, 0.20], [1, 0, 0, 0])
    pre = pose_matrix([0.08, 0.14, 0.23], [1, 0, 0, 0])
    via = [pose_matrix([0.0, -0.1, 0.36], [1, 0, 0, 0]), pose_matrix([0.08, 0.14, 0.36], [1, 0, 0, 0]), pre]
    for insertion in (False, True):
        cands = rigid_candidates(start, goal, via, 81, count=4, insertion=insertion, seed=2)
        misses = []
        for c in cands:
            np.testing.assert_allclose(c.object_poses[-1][:3, 3], goal[:3, 3], atol=1e-9)
            misses.append(np.linalg.norm(c.object_poses[:, :3, 3] - pre[:3, 3], axis=1).min())
        if insertion:  # every candidate passes the pre-insertion pose (to a frame's step)
            assert max(misses) < 0.01
        else:  # raised by up to 3 cm
            assert max(misses) > 0.01


def test_drawer_candidates():
    cands = joint_candidates(0.0, 0.15, 41, count=2, implausible=IMPLAUSIBLE_KINDS, seed=1)
    assert [c.label for c in cands] == ["natural-0", "natural-1", "jump", "wrong_way"]
    assert cands[0].joint_values[-1] == pytest.approx(0.15)
    assert abs(cands[1].joint_values[-1] - 0.15) <= 0.01
    assert cands[3].joint_values.max() <= 0.016 and cands[3].joint_values[-1] == pytest.approx(0.0)


def test_pulled_rope_straightens_and_the_squeezed_one_does_not():
    from physflow.flow.rope_motion import rope_candidates

    n, length = 40, 0.3
    s = np.linspace(0, 1, n)
    start = np.c_[0.08 * np.sin(np.pi * s), (s - 0.5) * 0.2, np.full(n, 0.006)]  # a C shape
    # rest length of this C is ~0.3 m; its straight goal of the same length:
    arc = np.r_[0, np.cumsum(np.linalg.norm(np.diff(start, axis=0), axis=1))]
    goal = np.c_[np.full(n, 0.03), arc - arc[-1] / 2, np.full(n, 0.006)]
    natural, _, wrong = rope_candidates(start, goal, 25, count=1, implausible=("jump", "wrong_way"), seed=0)
    final = natural.particles[-1]
    end_to_end = np.linalg.norm(final[-1, :2] - final[0, :2])
    assert end_to_end > 0.9 * arc[-1]
    assert np.abs(final[:, 0] - 0.03).max() < 0.02  # every particle within 2 cm of the line
    assert final[:, 2].min() > 0.006 - 1e-3        # nothing sinks below the table
    assert np.linalg.norm(wrong.particles[-1][-1] - wrong.particles[-1][0]) < 0.5 * arc[-1]
