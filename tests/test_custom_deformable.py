"""A user's own spring-mass object in a ManiSkill scene (``PhysflowCustomDeformable-v1``): its
placement and success check against constructed states, its physics on the table, what the
sensors and the user's statement give the run, and the inputs it refuses."""

import numpy as np
import pytest

from physflow.tasks.custom_deformable import (REST_SPEED, goal_metrics, goal_success, lattice_pitch,
                                              placed_points)


def _block(size=(0.09, 0.06, 0.03)):
    """A 10 x 7 x 4 lattice of 1 cm (a sponge's particles), PhysTwin's radius springs."""
    from physflow.sim.objects import deformable_from_points

    return deformable_from_points(_grid_block(size, 0.01), name="sponge", spacing=0.01, spring_radius=0.018,
                                  stiffness=5e3)


def _grid_block(size, pitch):
    axes = [np.arange(0.0, s + 1e-9, pitch) for s in size]
    x, y, z = np.meshgrid(*axes, indexing="ij")
    return np.c_[x.ravel(), y.ravel(), z.ravel()]


def test_placed_points_turn_centre_and_rest_on_the_ground():
    local = np.array([[0.0, 0.0, 0.0], [0.1, 0.0, 0.0], [0.1, 0.02, 0.03], [0.0, 0.02, 0.03]])
    placed = placed_points(local, (0.2, -0.1), np.pi / 2, 0.005)
    np.testing.assert_allclose(placed[:, :2].mean(0), (0.2, -0.1), atol=1e-12)
    assert np.isclose(placed[:, 2].min(), 0.005)
    # a quarter turn about z: the 10 cm side now lies along y
    assert np.isclose(np.ptp(placed[:, 1]), 0.1) and np.isclose(np.ptp(placed[:, 0]), 0.02)
    np.testing.assert_allclose(np.linalg.norm(placed[1] - placed[0]), 0.1)


def test_lattice_pitch_of_a_regular_grid_is_its_spacing():
    assert np.isclose(lattice_pitch(_grid_block((0.05, 0.04, 0.03), 0.01)), 0.01)


@pytest.mark.parametrize("shift, speed, success", [((0.0, 0.0), 0.0, True), ((0.02, 0.02), 0.01, True),
                                                   ((0.03, 0.01), 0.0, False), ((0.0, 0.0), 0.06, False)])
def test_goal_success_on_constructed_states(shift, speed, success):
    pts = _grid_block((0.05, 0.04, 0.03), 0.01)
    goal = np.array([-0.05, 0.12])
    at = pts + np.r_[goal + np.asarray(shift) - pts[:, :2].mean(0), 0.0]
    vel = np.zeros_like(pts)
    vel[3] = (0.0, speed, 0.0)
    m = goal_metrics(at, vel, goal)
    assert np.isclose(m["centroid_distance"], np.linalg.norm(shift)) and np.isclose(m["max_speed"], speed)
    assert goal_success(m, tolerance=0.03) is success
    assert REST_SPEED == 0.05


@pytest.fixture(scope="module")
def env():
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401

    e = gym.make("PhysflowCustomDeformable-v1", custom_object=_block(), start=(-0.10, -0.15, 0.3),
                 goal=(-0.02, 0.10), robot_uids="panda", obs_mode="rgb+depth+segmentation", reward_mode="none",
                 control_mode="pd_ee_delta_pose", render_mode="rgb_array")
    e.reset(seed=0)
    yield e
    e.close()


def test_object_rests_on_the_table_without_gaining_energy(env):
    u = env.unwrapped
    start = u.object_positions()
    assert np.isclose(start[:, 2].min(), u.geometry.particle_radius)
    np.testing.assert_allclose(start[:, :2].mean(0), (-0.10, -0.15), atol=u.jitter * np.sqrt(2) + 1e-9)
    speeds = []
    for _ in range(10):
        env.step(np.zeros(7))
        speeds.append(np.linalg.norm(u.object_velocities(), axis=1).max())
    now = u.object_positions()
    # at rest on its own springs: it neither sinks through the table nor creeps or bounces
    assert np.abs(now - start).max() < 2e-3 and max(speeds) < 0.02
    m = u.evaluate()
    assert not bool(m["success"]) and np.isclose(float(m["centroid_distance"]),
                                                 np.linalg.norm(start[:, :2].mean(0) - (-0.02, 0.10)), atol=1e-3)


def test_goal_is_the_rest_shape_over_the_goal_position(env):
    goal = env.unwrapped.task_spec().goal
    np.testing.assert_allclose(goal.goal_particles[:, :2].mean(0), (-0.02, 0.10), atol=1e-9)
    d = lambda p: np.linalg.norm(p[:, None] - p[None], axis=2)  # noqa: E731  (the shape: every pairwise distance)
    np.testing.assert_allclose(d(goal.goal_particles), d(env.unwrapped.rest_points), atol=1e-9)


def test_stated_size_and_the_sensors_twin_match_the_object(env):
    from physflow.run.object_sensing import PerceivedObject
    from physflow.run.targets import custom_objects

    u = env.unwrapped
    obj, target = custom_objects(u)
    assert target is None and obj.name == "sponge"
    # the user's statement: footprint sides and height, each a particle's diameter beyond the particles' span
    np.testing.assert_allclose(obj.size, np.array([0.09, 0.06, 0.03]) + 2 * u.geometry.particle_radius, atol=1e-6)
    twin = PerceivedObject(u, table_height=0.0, seed=0)
    plant = u.object_positions()
    assert np.linalg.norm(twin.positions.mean(0)[:2] - plant.mean(0)[:2]) < 0.01
    assert abs(np.ptp(twin.positions[:, 2]) - np.ptp(plant[:, 2])) < 0.015


def test_bad_inputs_name_the_problem():
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401

    with pytest.raises(ValueError, match="needs custom_object=<physflow.sim.objects.DeformableObject>"):
        gym.make("PhysflowCustomDeformable-v1", custom_object="sponge.obj")
    with pytest.raises(ValueError, match=r"goal \(0.5, 0.1\) puts the object .* outside the reach region"):
        gym.make("PhysflowCustomDeformable-v1", custom_object=_block(), goal=(0.5, 0.1))
    with pytest.raises(ValueError, match=r"physics: unknown keys \['stiffness'\]"):
        gym.make("PhysflowCustomDeformable-v1", custom_object=_block(), physics={"stiffness": 1.0})


def test_a_yaml_config_naming_it_is_refused(tmp_path):
    from physflow.run.config import ConfigError, load_config

    path = tmp_path / "custom.yaml"
    path.write_text("task: PhysflowCustomDeformable-v1\nrobot: panda\n")
    with pytest.raises(ConfigError, match="needs a Python object; run it with "
                                          r"physflow\.run\.custom\.run_custom_deformable"):
        load_config(path)


def test_by_default_its_switches_are_those_of_plush_to_bin_whose_path_it_runs():
    from physflow.run.config import validate_config
    from physflow.run.oracle import resolved_switches, unreplaced

    for robot in ("panda", "spot_arm"):
        cfg = validate_config({"task": "PhysflowCustomDeformable-v1", "robot": robot})
        plush = validate_config({"task": "PhysflowPlushToBin-v1", "robot": robot})
        assert resolved_switches(cfg) == resolved_switches(plush)
        assert not resolved_switches(cfg)["object_particles"] and not resolved_switches(cfg)["grounding"]
        assert unreplaced(cfg) == []


@pytest.mark.slow
def test_custom_deformable_example_moves_the_sponge_onto_its_goal(tmp_path):
    """The README's example end to end with the Panda on seed 0, reading no simulator truth: the
    sponge's centroid ends within 3 cm of a goal 26 cm from where it rests, at rest."""
    import json
    import sys
    from pathlib import Path

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    try:
        import custom_deformable as example
    finally:
        sys.path.pop(0)
    results = example.main(["--out", str(tmp_path / "sponge")])
    saved = json.loads((tmp_path / "sponge" / "results.json").read_text())
    assert saved["task"] == "PhysflowCustomDeformable-v1" and saved["privileged"] == []
    assert results["success"], (results["failure_class"], results["metrics"])
    assert results["metrics"]["centroid_distance"] <= 0.03 and results["execution"]["particles_held"] > 0
