"""The spring-mass rope coupled to a gripper, alone and inside the ManiSkill rope task."""

import gymnasium as gym
import numpy as np
import pytest

from physflow.tasks.gripper_coupling import cube_offsets
from physflow.tasks.rope_coupling import RopeConfig, RopeCoupling, curve_points, straightness


@pytest.fixture(scope="module")
def rope():
    return RopeCoupling(RopeConfig())


def _tcp(p):
    T = np.eye(4)
    T[:3, 3] = p
    return T


def test_straightness_known_answers():
    line = np.c_[np.linspace(0, 0.4, 50), np.zeros(50), np.zeros(50)]
    np.testing.assert_allclose(straightness(line), (0.4, 0.0), atol=1e-12)
    th = np.linspace(0, np.pi, 181)
    arc = np.c_[0.1 * np.cos(th), 0.1 * np.sin(th), np.zeros_like(th)]  # semicircle of radius 0.1
    np.testing.assert_allclose(straightness(arc), (0.2, 0.1), atol=1e-6)


def test_curve_has_rest_spacing_and_is_bent():
    cfg = RopeConfig()
    for seed in range(5):
        pts = curve_points(np.random.default_rng(seed), cfg, (0.02, -0.03))
        np.testing.assert_allclose(np.linalg.norm(np.diff(pts, axis=0), axis=1), cfg.spacing, rtol=1e-9)
        np.testing.assert_allclose(pts.mean(0)[:2], (0.02, -0.03), atol=1e-12)
        assert straightness(pts)[0] <= 0.75 * cfg.length
    assert cube_offsets().shape == (8, 3) and np.allclose(np.abs(cube_offsets()), 0.01)


def test_rope_at_rest_stays(rope):
    pts = curve_points(np.random.default_rng(1), rope.cfg, (0, 0))
    rope.reset(pts, _tcp([0, 0, 0.3]))
    for _ in range(5):
        rope.advance(_tcp([0, 0, 0.3]), 0.05)
    assert np.abs(rope.positions() - pts).max() < 1e-4  # no shape memory, no ground sinking


def test_lift_grasped_end_and_never_below_table(rope):
    cfg = rope.cfg
    pts = curve_points(np.random.default_rng(2), cfg, (0, 0))
    tcp = pts[0] + [0, 0, 0.006]
    rope.reset(pts, _tcp(tcp))
    assert rope.grasp() > 0 and rope.grasped
    held = rope.control.attached_particles(0)
    lowest = np.inf
    for k in range(30):  # lift 15 cm in 1.5 s
        tcp = tcp + [0, 0, 0.005]
        rope.advance(_tcp(tcp), 0.05)
        lowest = min(lowest, rope.positions()[:, 2].min())
    p = rope.positions()
    assert abs(p[0, 2] - tcp[2]) < 0.02, "the grasped end does not follow the gripper"
    assert p[-1, 2] < cfg.ground_height + 1e-3, "the far end should still lie on the table"
    assert lowest >= cfg.ground_height - 1e-6
    rope.release()
    assert not rope.grasped and rope.control.attached_particles(0).size == 0 and held.size > 0
    for _ in range(20):
        rope.advance(_tcp(tcp), 0.05)
    assert rope.positions()[:, 2].max() < cfg.ground_height + 0.01  # fell back onto the table


def test_state_roundtrip(rope):
    pts = curve_points(np.random.default_rng(3), rope.cfg, (0, 0))
    rope.reset(pts, _tcp(pts[10] + [0, 0, 0.006]))
    rope.grasp()
    saved = rope.get_state()
    rope.advance(_tcp(pts[10] + [0.05, 0, 0.1]), 0.1)
    after = rope.positions().copy()
    rope.set_state(saved)
    rope.advance(_tcp(pts[10] + [0.05, 0, 0.1]), 0.1)
    np.testing.assert_allclose(rope.positions(), after, atol=1e-6)
    with pytest.raises(KeyError, match="attach_rest"):
        rope.set_state({k: v for k, v in saved.items() if k != "attach_rest"})
    with pytest.raises(ValueError, match="points must be"):
        rope.reset(pts[:10], _tcp([0, 0, 0.3]))


@pytest.mark.slow
def test_rope_env_500_steps_state_and_success():
    import physflow.tasks.envs  # noqa: F401  (registers the envs)

    env = gym.make("PhysflowStraightenRope-v1", robot_uids="panda", obs_mode="state", control_mode="pd_ee_delta_pose")
    u = env.unwrapped
    try:
        env.reset(seed=0)
        rng = np.random.default_rng(0)
        for step in range(500):  # random TCP motion with grasps and releases
            a = np.r_[rng.uniform(-0.5, 0.5, 6) * [1, 1, 1, 0.2, 0.2, 0.2], 1.0 if (step // 40) % 2 else -1.0]
            obs, _, _, _, info = env.step(a.astype(np.float32))
            p = u.rope_positions()
            assert np.isfinite(p).all() and p[:, 2].min() >= u.rope_config.ground_height - 1e-5
        assert np.abs(u.rope.state.velocities()).max() < 20.0
        flat, nested = u.get_state(), u.get_state_dict()
        assert "rope" in nested
        before = u.rope_positions()
        u.set_rope_particles(before + [0, 0, 0.05])
        u.set_state(flat)
        np.testing.assert_allclose(u.rope_positions(), before, atol=1e-6)
        u.set_rope_particles(u.task_spec().goal.goal_particles)  # the goal itself satisfies success
        info = u.evaluate()
        assert bool(info["success"][0]) and float(info["max_deviation"][0]) < 1e-6
    finally:
        env.close()
