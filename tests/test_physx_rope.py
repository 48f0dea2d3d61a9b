"""The rope task's PhysX plant (``rope_plant="physx_chain"``): an articulated capsule chain in
SAPIEN/PhysX. Physics checked against closed-form answers (free fall at g, a pinned chain
hanging vertical, a length the joints keep), its reads against the link poses, and the robot's
real fingers holding it."""

import gymnasium as gym
import numpy as np
import pytest

from physflow.tasks.physx_rope import PhysxChainConfig, chain_qpos, link_rotations, resample_nodes
from physflow.tasks.rope_sensors import sensors_around

G = 9.81
OPEN = np.r_[np.zeros(6), 1.0].astype(np.float32)  # the robot holds still, gripper open


@pytest.fixture(scope="module")
def env():
    import physflow.tasks.envs  # noqa: F401  (registers the envs)

    e = gym.make("PhysflowStraightenRope-v1", robot_uids="panda", obs_mode="state", control_mode="pd_ee_delta_pose",
                 rope_plant="physx_chain")
    yield e
    e.close()


def _arc(points: np.ndarray) -> float:
    return float(np.linalg.norm(np.diff(points, axis=0), axis=1).sum())


def _semicircle(centre, height: float, length: float = 0.40, count: int = 100) -> np.ndarray:
    """(count,3) a half circle of arc ``length`` [m] about ``centre`` (2,), at ``height`` [m]."""
    th = np.linspace(0.0, np.pi, count)
    r = length / np.pi
    return np.c_[centre[0] + r * np.cos(th), centre[1] + r * np.sin(th), np.full(count, height)]


def _distance_to_axis(points: np.ndarray, nodes: np.ndarray) -> np.ndarray:
    """(M,) distance [m] of each point to the polyline ``nodes`` (the chain's axis)."""
    a, b = nodes[:-1], nodes[1:]
    ab = b - a
    t = np.clip(((points[:, None] - a[None]) * ab[None]).sum(-1) / (ab**2).sum(-1)[None], 0.0, 1.0)
    closest = a[None] + t[..., None] * ab[None]
    return np.linalg.norm(points[:, None] - closest, axis=-1).min(1)


def test_joint_angles_rebuild_the_link_rotations():
    rng = np.random.default_rng(0)
    steps = rng.normal(size=(12, 3))
    nodes = np.vstack([np.zeros(3), np.cumsum(steps / np.linalg.norm(steps, axis=1, keepdims=True), axis=0)])
    rot = link_rotations(nodes)
    np.testing.assert_allclose(rot[:, :, 0], np.diff(nodes, axis=0), atol=1e-12)  # x along each segment
    np.testing.assert_allclose(rot.transpose(0, 2, 1) @ rot, np.broadcast_to(np.eye(3), rot.shape), atol=1e-12)
    q = chain_qpos(rot)
    assert q.shape == (2 * (len(rot) - 1),)
    from scipy.spatial.transform import Rotation

    again = [rot[0]]  # each joint pair: a bend about the link's z, then about the knuckle's y
    for a, b in q.reshape(-1, 2):
        again.append(again[-1] @ Rotation.from_euler("ZY", [a, b]).as_matrix())
    np.testing.assert_allclose(np.stack(again), rot, atol=1e-9)
    cfg = PhysxChainConfig()
    np.testing.assert_allclose(cfg.link_mass, cfg.density * np.pi * cfg.radius**2 * (cfg.link_length + 4 * cfg.radius / 3))


def test_chain_is_laid_on_the_curve_and_rests_on_the_table(env):
    u = env.unwrapped
    env.reset(seed=3)
    cfg, chain = u.chain_config, u.chain
    assert u.hidden_plant()["link_count"] == cfg.link_count and u.hidden_plant()["engine"] == "physx"
    np.testing.assert_allclose(chain.links[0].mass, cfg.link_mass, rtol=1e-5)
    nodes = chain.nodes()
    assert abs(_arc(nodes) - cfg.length) < 1e-5
    np.testing.assert_allclose(nodes[:, 2], cfg.radius + cfg.placement_margin, atol=1e-6)
    for _ in range(40):  # 2 s: it settles onto the table top (z = 0), no sinking
        env.step(OPEN)
    after = chain.nodes()
    print(f"settled: moved {np.abs(after - nodes).max() * 1e3:.3f} mm, lowest surface "
          f"{(after[:, 2].min() - cfg.radius) * 1e3:+.4f} mm")
    assert np.abs(after - nodes).max() < 1e-3
    assert np.abs(after[:, 2] - cfg.radius).max() < 2e-4
    # laid along a known curve (the joint angles' signs and order): the nodes on it
    curve = _semicircle((0.2, 0.2), cfg.radius + cfg.placement_margin)
    u.set_rope_particles(curve)
    np.testing.assert_allclose(chain.nodes(), resample_nodes(curve, cfg.link_count + 1), atol=5e-4)
    with pytest.raises(ValueError, match="set_rope_particles"):
        u.set_rope_particles(curve[:10])


def test_released_chain_falls_at_g_and_keeps_its_length(env):
    u = env.unwrapped
    env.reset(seed=1)
    cfg, chain = u.chain_config, u.chain
    u.set_rope_particles(_semicircle((0.2, 0.2), 0.3))  # in the air, clear of the arm
    com, length = [], []
    for _ in range(40):
        com.append(chain.centre_of_mass())
        length.append(_arc(u.rope_positions()))
        env.step(OPEN)
    com = np.array(com)
    t = np.arange(5) / u.control_freq  # 0.2 s: the chain falls 0.2 m of its 0.29 m
    accel = -2 * np.polyfit(t, com[:5, 2], 2)[0]
    print(f"free fall: a = {accel:.4f} m/s^2, xy drift {np.abs(com[:5, :2] - com[0, :2]).max():.2e} m; "
          f"polyline length {min(length):.5f}-{max(length):.5f} m; node arc {_arc(chain.nodes()):.6f} m")
    assert abs(accel - G) < 0.05 * G and np.abs(com[:5, :2] - com[0, :2]).max() < 1e-4
    assert all(abs(s - cfg.length) < 0.01 * cfg.length for s in length)  # falling, landing, settled
    assert abs(_arc(chain.nodes()) - cfg.length) < 1e-4
    assert np.abs(chain.nodes()[:, 2] - cfg.radius).max() < 2e-4  # came to rest on the table
    assert np.abs(u.rope_velocities()).max() < 0.01


def test_reads_follow_the_link_poses(env):
    u = env.unwrapped
    env.reset(seed=4)
    cfg, chain = u.chain_config, u.chain
    nodes = chain.nodes()
    pts = u.rope_positions()
    assert pts.shape == (u.rope_config.count, 3)
    np.testing.assert_allclose(pts[[0, -1]], nodes[[0, -1]], atol=1e-9)
    assert _distance_to_axis(pts, nodes).max() < 1e-6
    particles = u.plant_particles()
    assert particles.shape == (4 * cfg.link_count + 1, 3)
    centres = np.array([link.entity_pose.p for link in chain.links])
    np.testing.assert_allclose(particles[2::4], centres, atol=1e-6)  # every link's centre among them
    assert u.rope_velocities().shape == pts.shape
    assert sorted(u.task_spec().segmentation_ids) == sorted(chain.seg_ids()) and len(chain.seg_ids()) == cfg.link_count
    # the depth sensors see the capsules' surface: noiseless, every point a radius from the axis
    quiet = sensors_around((0.0, 0.0, 0.0), noise_floor=0.0, noise_quadratic=0.0)
    clouds = u.rope_clouds(quiet, rng=np.random.default_rng(0))
    for cloud in clouds:
        d = _distance_to_axis(cloud, nodes)
        along = np.linalg.norm(cloud[:, None] - nodes[None], axis=-1).argmin(1)
        print(f"sensor cloud: {len(cloud)} points, |d - r| median {np.median(np.abs(d - cfg.radius)) * 1e3:.3f}, "
              f"90th pct {np.percentile(np.abs(d - cfg.radius), 90) * 1e3:.3f} mm, nodes seen {len(np.unique(along))}/{len(nodes)}")
        # a sphere sample inside the capsule survives where no surface sample shares its pixel
        assert len(cloud) > 500 and (d <= cfg.radius + 1e-6).mean() > 0.97  # 1 % flying pixels pushed out
        assert np.median(np.abs(d - cfg.radius)) < 1e-4 and np.percentile(np.abs(d - cfg.radius), 90) < 5e-4
        assert len(np.unique(along)) >= 0.9 * len(nodes)  # from end to end
    noisy = u.rope_clouds(sensors_around((0.0, 0.0, 0.0)), rng=np.random.default_rng(1))
    assert abs(np.median(_distance_to_axis(np.concatenate(noisy), nodes)) - cfg.radius) < 1e-3


def test_state_round_trip(env):
    u = env.unwrapped
    env.reset(seed=5)
    u.set_rope_particles(_semicircle((0.2, 0.2), 0.1))
    env.step(OPEN)
    saved = u.get_state()
    for _ in range(3):
        env.step(OPEN)
    after = u.chain.nodes()
    u.set_state(saved)
    for _ in range(3):
        env.step(OPEN)
    np.testing.assert_allclose(u.chain.nodes(), after, atol=1e-5)


def test_the_fingers_hold_lift_and_drag_the_chain(env):
    from physflow.run.plants import ManiSkillRopePlant

    u = env.unwrapped
    env.reset(seed=6)
    plant = ManiSkillRopePlant(env)
    held = plant.grasp_at(u.rope_positions()[0])
    far = u.rope_positions()[-1].copy()
    assert held >= 1 and bool(u.evaluate()["grasped"][0])
    for _ in range(5):
        plant.apply(np.array([0.0, 0.0, 0.01]))
    for _ in range(5):
        plant.apply(np.array([0.01, 0.0, 0.0]))
    points = u.rope_positions()
    print(f"held {u.rope_held()} links; end {points[0]}, pinch {plant.grip_point()}, far end moved "
          f"{np.linalg.norm(points[-1] - far) * 1e3:.1f} mm")
    assert u.rope_held() >= 1 and points[0, 2] > 0.03
    assert np.linalg.norm(points[0] - plant.grip_point()) < 0.02  # the held end went with the fingers
    assert points[-1, 2] < 0.01  # the far end still on the table
    plant.release()
    for _ in range(10):
        env.step(OPEN)
    assert u.rope_held() == 0 and u.rope_positions()[:, 2].max() < 0.01


def test_config_accepts_the_physx_plant():
    from physflow.run.config import ConfigError, validate_config

    rope = {"task": "PhysflowStraightenRope-v1"}
    assert validate_config({**rope, "deformable": {"plant": "physx_chain"}}).deformable.plant == "physx_chain"
    with pytest.raises(ConfigError, match="deformable.plant"):
        validate_config({**rope, "deformable": {"plant": "physx"}})
