"""PlushToBin: the success rule on constructed states (each way of failing alone), the env's
per-seed placement in reach, the state round trip, Spot's reset (the config refusal is
tests/test_config_errors.py's), and a
scripted pick-and-place with the Panda."""

import numpy as np
import pytest

from physflow.tasks.plush import REST_SPEED, Bin, bin_metrics, bin_success, draw_hidden_plush
from physflow.tasks.rope_coupling import REACH_REGION
from sim_helpers import coupled_state_round_trips, deformable_resets_in_reach, panda_env, spot_held_still

BIN = Bin((-0.05, 0.02))


def test_success_rule_on_constructed_states():
    plush = draw_hidden_plush(0, BIN, centre=(0.2, 0.1), yaw=0.5)
    goal = plush.in_bin_points()
    still = np.zeros_like(goal)
    m = bin_metrics(goal, still, BIN)
    assert m["inside_fraction"] == 1.0 and m["max_speed"] == 0.0 and m["centroid_distance"] < 1e-12
    assert bin_success(m)
    # the same place, one particle moving at twice the rest speed
    fast = still.copy()
    fast[7] = [0.0, 2 * REST_SPEED, 0.0]
    assert not bin_success(bin_metrics(goal, fast, BIN))
    slow = still + [0.0, 0.5 * REST_SPEED, 0.0]
    assert bin_success(bin_metrics(goal, slow, BIN))
    # one particle past a wall's inner face (xy), one above the walls' top: each fails alone
    for k, move in ((0, [BIN.inner_half + 0.005 - (goal[0, 0] - BIN.centre[0]), 0, 0]),
                    (3, [0, 0, BIN.height + 0.01 - goal[3, 2]])):
        out = goal.copy()
        out[k] += move
        m = bin_metrics(out, still, BIN)
        assert abs(m["inside_fraction"] - (1 - 1 / len(goal))) < 1e-12 and not bin_success(m), (k, m)
    # where it started (0.22 m away): nothing inside
    start = bin_metrics(plush.points, still, BIN)
    assert start["inside_fraction"] == 0.0 and not bin_success(start)
    assert abs(start["centroid_distance"] - np.hypot(0.25, 0.08)) < 1e-9


@pytest.fixture(scope="module")
def env():
    yield from panda_env("PhysflowPlushToBin-v1")


def test_resets_place_toy_and_bin_per_seed_in_reach_and_state_round_trips(env):
    from physflow.tasks.plush_to_bin import PLUSH_DISTANCE

    u = env.unwrapped
    starts, values = [], []
    for _, spec in deformable_resets_in_reach(env, "PhysflowPlushToBin-v1", (0, 1, 2, 0), 259):
        info = u.evaluate()
        assert float(info["inside_fraction"][0]) == 0.0
        assert abs(float(info["centroid_distance"][0]) - PLUSH_DISTANCE) < 1e-4
        # the SAPIEN bin stands where the sim's walls are, and the spec lists them as obstacles
        np.testing.assert_allclose(u.actor_pose(u.bin_actor).position[:2], u.bin_box.centre, atol=1e-6)
        walls = [o for o in spec.obstacles if o.name.startswith("bin_wall")]
        assert len(walls) == 4
        lo, hi = u.hidden.params.box_bounds()
        assert ((lo[:, :2] >= REACH_REGION[0]) & (hi[:, :2] <= REACH_REGION[1])).all()  # the bin too is in reach
        for w, a, b in zip(walls, lo, hi):
            np.testing.assert_allclose(w.centre - w.half_size, a + u.geometry.particle_radius, atol=1e-9)
            np.testing.assert_allclose(w.centre + w.half_size, b - u.geometry.particle_radius, atol=1e-9)
        starts.append(spec.goal.start_particles.copy())
        values.append(u.hidden_plant())
    np.testing.assert_array_equal(starts[0], starts[3])
    assert values[0] == values[3] and values[0] != values[1]
    assert np.linalg.norm(starts[0].mean(0) - starts[1].mean(0)) > 5e-3

    coupled_state_round_trips(env, "plush", u.plush_positions, u.set_plush_particles, steps=10)
    u.set_plush_particles(u.task_spec().goal.goal_particles)
    info = u.evaluate()
    assert bool(info["success"][0]) and float(info["centroid_distance"][0]) < 1e-4


def test_spot_env_resets_and_holds_the_toy_at_rest():
    def check(u):
        # the robot does not touch it: it only settles under its own weight (measured 0.15 mm on seed 3)
        assert np.abs(u.plush_positions() - u.hidden.points).max() < 1e-3
        assert np.linalg.norm(u.plush_velocities(), axis=1).max() < REST_SPEED
        assert u.task_spec().robot_uid == "spot_arm" and not bool(u.evaluate()["success"][0])

    spot_held_still("PhysflowPlushToBin-v1", 3, check)


def _scripted_pick_and_place(env, *, grasp_depth: float = 0.02, lift: float = 0.2):
    """The Panda grasps the toy from above (``grasp_depth`` m below its top), lifts it to
    ``lift`` m, carries it over the bin's centre, lowers it to just above the floor, opens, rises
    and waits 1 s."""
    from physflow.plan.rigid.ee import top_down_rotation
    from physflow.run.plants import TcpDriver

    u = env.unwrapped
    x = u.plush_positions()
    top = x[:, 2].max()
    centroid = x.mean(0)
    d = TcpDriver(env, max_step=0.01)
    rot = top_down_rotation(np.array([1.0, 0.0]), u.robot_uids)
    d.move(np.r_[centroid[:2], top + 0.06], rot, steps=120, tol=0.005)
    d.move(np.r_[centroid[:2], top - grasp_depth], rot, steps=60, tol=0.003)
    d.set_gripper(True, steps=6)
    assert u.plush_held() > 0
    bin_xy = np.asarray(u.bin_box.centre)
    # the TCP height that puts the toy's lowest particles 3 particle radii up (its lower surface 1 cm above the floor)
    drop = (top - grasp_depth - x[:, 2].min()) + 3 * u.geometry.particle_radius
    for p in (np.r_[centroid[:2], lift], np.r_[bin_xy, lift], np.r_[bin_xy, drop]):
        d.move(p, rot, steps=120, tol=0.006)
    d.hold(10)
    d.set_gripper(False, steps=8)
    d.move(d.tcp()[:3, 3] + [0, 0, 0.1], rot, steps=40, tol=0.01)
    d.hold(20)
    return d


@pytest.mark.slow
def test_scripted_pick_lift_over_the_wall_and_release_into_the_bin(env):
    """Seed 0 with the Panda. Measured (this script, nothing tuned per seed): centroid to the
    bin's centre and fastest particle at the end, seed 0 1.1 cm, 3.3 mm/s; seed 1 0.7 cm; seed 2
    0.8 cm; seed 3 0.9 cm; seed 4 0.9 cm: all inside and at rest."""
    u = env.unwrapped
    env.reset(seed=0)
    start = u.evaluate()
    assert float(start["inside_fraction"][0]) == 0.0
    _scripted_pick_and_place(env)
    info = u.evaluate()
    assert not bool(info["grasped"][0])
    assert float(info["inside_fraction"][0]) == 1.0 and bool(info["success"][0]), info
    assert float(info["centroid_distance"][0]) < 0.05, info


@pytest.mark.render
@pytest.mark.slow
def test_camera_sees_the_toy_and_the_bin_walls_where_they_are():
    """The beads and the bin's walls render where the sim has them (back-projected depth).
    Measured on seed 0 at 160 x 120: 105 toy pixels, each 5.4 mm (median; at most 6.0 mm) from
    the nearest particle centre (the beads' radius is 5 mm); 1481 wall pixels, all on a wall box."""
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401
    from physflow.tasks.camera import read_camera

    env = gym.make("PhysflowPlushToBin-v1", robot_uids="panda", obs_mode="rgb+depth+segmentation",
                   sensor_configs=dict(width=160, height=120))
    u = env.unwrapped
    try:
        obs, _ = env.reset(seed=0)
        spec = u.task_spec()
        frame = read_camera(obs, "base_camera")
        toy = np.isin(frame.segmentation, np.asarray(spec.segmentation_ids))
        walls = np.isin(frame.segmentation, u.actor_seg_ids(u.bin_actor))
        assert toy.sum() > 50 and walls.sum() > 50, (toy.sum(), walls.sum())
        from scipy.spatial import cKDTree

        near, _ = cKDTree(spec.goal.start_particles).query(frame.backproject(toy))
        assert near.max() < u.geometry.particle_radius + 0.003, near.max()  # on a bead's surface
        seen = frame.backproject(walls)  # every wall pixel lies on a wall box
        lo, hi = u.hidden.params.box_bounds()
        on_wall = ((seen[:, None] >= lo[None] - 0.005) & (seen[:, None] <= hi[None] + 0.005)).all(2).any(1)
        assert on_wall.mean() > 0.98, on_wall.mean()
    finally:
        env.close()
