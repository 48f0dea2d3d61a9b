"""RopeToShape: the target letters, the success check on laid-out ropes, the config key, the
imagined laying, and one short run."""

import json

import gymnasium as gym
import numpy as np
import pytest

from physflow.tasks.rope_coupling import REACH_REGION
from physflow.tasks.rope_shapes import (SHAPES, SWING_OUT, PlacedShape, curve_distances, draw_placement, layout,
                                        shape_curve)

LENGTH = 0.40


def _arc_steps(points: np.ndarray) -> np.ndarray:
    return np.linalg.norm(np.diff(points, axis=0), axis=1)


@pytest.mark.parametrize("name", sorted(SHAPES))
def test_shape_curve_is_the_rope_length_evenly_spaced(name):
    curve = shape_curve(layout(name), LENGTH, 401)
    np.testing.assert_allclose(_arc_steps(curve), 1e-3, rtol=1e-4)  # chords of a 35-50 mm turn: < 0.1 um short
    np.testing.assert_allclose(_arc_steps(curve).sum(), LENGTH, rtol=3e-5)
    legs, r = layout(name).legs, layout(name).bend_radius
    np.testing.assert_allclose(curve[0], (0.0, 0.0), atol=1e-12)  # leg 0's start
    end_x = layout(name).leg_x(LENGTH, legs - 1)[1]
    np.testing.assert_allclose(curve[-1], (end_x, 2 * r * (legs - 1)), atol=1e-12)  # the last leg's end


def test_a_u_is_two_legs_and_a_half_circle():
    r, leg = SHAPES["U"].bend_radius, SHAPES["U"].leg_length(LENGTH)
    np.testing.assert_allclose(2 * leg + np.pi * r, LENGTH)
    curve = shape_curve(SHAPES["U"], LENGTH, 2001)
    turn = curve[(curve[:, 0] > leg + 1e-9)]
    np.testing.assert_allclose(np.linalg.norm(turn - (leg, r), axis=1), r, atol=1e-12)
    with pytest.raises(ValueError, match="do not fit"):
        SHAPES["S"].leg_length(0.2)
    with pytest.raises(ValueError, match="shape must be one of"):
        layout("W")


def test_curve_distances_known_answers():
    curve = np.array([[0.0, 0, 0], [0.1, 0, 0], [0.1, 0.1, 0]])
    points = np.array([[0.05, 0, 0], [0.05, -0.03, 0], [0.05, 0, 0.04], [-0.03, 0.04, 0], [0.13, 0.05, 0]])
    np.testing.assert_allclose(curve_distances(points, curve), [0.0, 0.03, 0.04, 0.05, 0.03], atol=1e-12)


def test_placement_varies_with_the_seed_and_stays_in_reach():
    low, high = np.asarray(REACH_REGION)
    yaws = set()
    for name in SHAPES:
        for seed in range(20):
            shape = draw_placement(np.random.default_rng(seed), name, LENGTH, 0.006, region=REACH_REGION,
                                   swing_out=SWING_OUT, centre=(low + high) / 2, spread=(0.04, 0.06))
            xy = np.vstack([shape.start(50), shape.leader(SWING_OUT), shape.curve(200)])[:, :2]
            assert (xy >= low - 1e-9).all() and (xy <= high + 1e-9).all(), (seed, name)
            yaws.add((name, round(shape.yaw, 6)))
    assert len(yaws) == 40


# ---- the env ---------------------------------------------------------------------------------
def _make(shape: str, plant: str = "chain"):
    import physflow.tasks.envs  # noqa: F401

    env = gym.make("PhysflowRopeToShape-v1", robot_uids="panda", obs_mode="none", control_mode="pd_ee_delta_pose",
                   shape=shape, rope_plant=plant)
    env.reset(seed=4)
    return env


@pytest.fixture(scope="module", params=sorted(SHAPES))
def env(request):
    e = _make(request.param)
    yield e
    e.close()


def test_target_curve_is_on_the_table_the_rope_length_evenly_spaced(env):
    u = env.unwrapped
    curve = u.target_curve()
    np.testing.assert_allclose(_arc_steps(curve), 1e-3, rtol=1e-4)
    np.testing.assert_allclose(_arc_steps(curve).sum(), u.rope_config.length, rtol=3e-5)
    # lying on the table top (z = 0): the rope's axis one bead radius up, inside the reach box
    np.testing.assert_allclose(curve[:, 2], u.task_spec().table_height + u.rope_config.ground_height)
    low, high = np.asarray(REACH_REGION)
    assert (curve[:, :2] >= low).all() and (curve[:, :2] <= high).all()
    goal = u.task_spec().goal.goal_particles  # the particles' arc lengths on it, particle 0 at its start
    # a chord of the turn is 2 r sin(ds / 2r): 2.2 um short of the 4 mm arc on the S's 35 mm turns
    r, ds = u.placed_shape.layout.bend_radius, u.rope_config.spacing
    steps = _arc_steps(goal)
    assert steps.max() == pytest.approx(ds, rel=1e-9) and steps.min() == pytest.approx(2 * r * np.sin(ds / (2 * r)))
    np.testing.assert_allclose(goal[[0, -1]], curve[[0, -1]], atol=1e-12)


def test_start_is_straight_along_the_first_leg_and_fails(env):
    u = env.unwrapped
    env.reset(seed=4)
    pts = u.rope_positions()
    np.testing.assert_allclose(np.linalg.norm(pts[-1] - pts[0]), u.rope_config.length, rtol=1e-6)
    assert not bool(u.evaluate()["success"])
    assert float(u.evaluate()["mean_curve_distance"]) > 0.05


def test_rope_laid_on_the_curve_passes_and_shifted_3cm_fails(env):
    u = env.unwrapped
    env.reset(seed=4)
    goal = np.array(u.task_spec().goal.goal_particles)
    u.set_rope_particles(goal)
    info = u.evaluate()
    assert bool(info["success"]) and float(info["mean_curve_distance"]) < 1e-5
    # 3 cm across the legs (the shape frame's y): every leg's points 3 cm off theirs, the turns' less
    yaw = u.placed_shape.yaw
    u.set_rope_particles(goal + 0.03 * np.array([-np.sin(yaw), np.cos(yaw), 0.0]))
    info = u.evaluate()
    assert not bool(info["success"]) and 0.02 < float(info["mean_curve_distance"]) <= 0.03


def test_other_seeds_place_the_shape_elsewhere(env):
    u = env.unwrapped
    curves = []
    for seed in (0, 1, 4):
        env.reset(seed=seed)
        curves.append(u.target_curve())
    env.reset(seed=4)
    np.testing.assert_allclose(u.target_curve(), curves[2])  # the seed's, again
    assert np.abs(curves[0] - curves[1]).max() > 0.01 and np.abs(curves[1] - curves[2]).max() > 0.01


@pytest.mark.parametrize("plant", ["volumetric", "physx_chain"])
def test_success_check_on_the_other_plants_centrelines(plant):
    env = _make("U", plant)
    try:
        u = env.unwrapped
        assert not bool(u.evaluate()["success"])
        u.set_rope_particles(u.task_spec().goal.goal_particles)
        np.testing.assert_allclose(u.target_curve()[:, 2], u._rest_height())
        info = u.evaluate()
        assert bool(info["success"]) and float(info["mean_curve_distance"]) < 2e-3, info
    finally:
        env.close()


def test_an_unknown_shape_is_refused_by_the_env():
    import physflow.tasks.envs  # noqa: F401

    with pytest.raises(ValueError, match=r"shape must be one of \('U', 'S'\), got 'W'"):
        gym.make("PhysflowRopeToShape-v1", robot_uids="panda", obs_mode="none", shape="W")


# ---- the config key ------------------------------------------------------------------------
def test_goal_shape_is_validated_naming_key_and_value(tmp_path, capsys):
    from physflow.cli import main
    from physflow.run.config import ConfigError, load_config

    path = tmp_path / "cfg.yaml"
    path.write_text("task: PhysflowRopeToShape-v1\ngoal: {shape: W}\n")
    with pytest.raises(ConfigError) as err:
        load_config(path)
    assert str(err.value) == f"{path}: goal.shape: Input should be 'U' or 'S' (got 'W')"
    assert main(["run", str(path), "--out", str(tmp_path / "out")]) == 2
    lines = capsys.readouterr().err.strip().splitlines()
    assert lines[-1] == str(err.value) and "Traceback" not in "".join(lines)
    assert not (tmp_path / "out").exists()
    path.write_text("task: PhysflowStraightenRope-v1\ngoal: {shape: U}\n")
    with pytest.raises(ConfigError, match="goal.shape: read only by PhysflowRopeToShape-v1"):
        load_config(path)
    path.write_text("task: PhysflowRopeToShape-v1\ngoal: {shape: S}\n")
    assert load_config(path).goal.shape == "S"


def test_the_config_key_admits_exactly_the_task_shapes():
    from typing import get_args

    from physflow.run.config import GoalConfig

    assert set(get_args(GoalConfig.model_fields["shape"].annotation)) == set(SHAPES)


def test_make_env_passes_the_shape(tmp_path):
    from physflow.run.config import validate_config
    from physflow.run.runner import make_env

    cfg = validate_config({"task": "PhysflowRopeToShape-v1", "goal": {"shape": "S"}, "camera": {"width": 64, "height": 48}})
    env = make_env(cfg)
    try:
        env.reset(seed=0)
        assert env.unwrapped.shape == "S" and env.unwrapped.placed_shape.name == "S"
        assert env.unwrapped.task_spec().instruction == "lay the rope into the letter S"
    finally:
        env.close()


# ---- the imagined laying -------------------------------------------------------------------
def test_imagined_laying_ends_in_the_u():
    """The planning chain laid by its far end ends within the success distance of the U (a
    chain of no bending stiffness: its folds are tighter than the letter's, so not at 0)."""
    from physflow.run.config import DeformableConfig, FlowConfig
    from physflow.run.rope_shape_video import shape_motions

    flow, deform = FlowConfig(candidates=2, implausible=("wrong_way",)), DeformableConfig(model_stiffness=3000.0)
    shape = PlacedShape("U", LENGTH, yaw=0.7, origin=(-0.1, -0.15), z=0.006)
    start = shape.start(100)
    motions = shape_motions(shape, flow, deform, seed=0, start=start[::-1])  # either end order
    assert [m.label for m in motions] == ["natural-0", "natural-1", "wrong_way"]
    curve = shape.curve(401)
    for m in motions[:2]:
        assert m.particles.shape == (flow.frame_count, 100, 3)
        np.testing.assert_allclose(m.particles[0], start[::-1], atol=1e-6)
        assert curve_distances(start, curve).mean() > 0.05
        assert curve_distances(m.particles[-1], curve).mean() < 0.02
    np.testing.assert_allclose(motions[2].particles, motions[0].particles[::-1])


TINY_SHAPE = """
task: PhysflowRopeToShape-v1
robot: panda
seed: 1
goal: {shape: U}
camera: {width: 160, height: 120}
flow: {candidates: 1, frame_count: 13, fps: 6.0, track_grid: 12}
deformable: {num_samples: 6, iterations: 1, horizon: 2, max_steps: 5, extra_steps: 0PLANT}
execution: {video: false}
"""
# the volumetric plant seen by three depth sensors: the laying starts from the estimated centreline
# (the renderer's labels ground this tiny video: a 160x120, 13-frame rope keeps no perceived track)
PERCEIVED = (", plant: volumetric}\noracle: {rope_particles: false, grounding: true",
             "from its centreline estimated from three depth")


@pytest.mark.slow
@pytest.mark.parametrize("plant, start", [("", "from its true particles"), PERCEIVED], ids=["chain", "perceived"])
def test_a_short_run_records_the_curve_distance(tmp_path, plant, start):
    from physflow.cli import main

    cfg = tmp_path / "cfg.yaml"
    cfg.write_text(TINY_SHAPE.replace("PLANT", plant))
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["task"] == "PhysflowRopeToShape-v1"
    m = results["metrics"]
    assert 0 <= m["mean_curve_distance"] <= m["max_curve_distance"]
    assert results["success"] == (m["mean_curve_distance"] <= 0.02)
    assert results["conditioning"]["goal"].startswith(f"one end laid along the stated letter U, {start}")
    assert "video_goal" not in results["privileged"]
    assert ("rope_particles" in results["privileged"]) == (plant == "")
    assert results["execution"]["mpc_steps"] >= 1
