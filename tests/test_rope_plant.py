"""The rope task's volumetric plant: the hidden rope of the episode seed, laid at rest on the
episode's curve, coupled to the gripper like the chain, judged on its centreline; and the
config key that picks it."""

import numpy as np
import pytest
from sim_helpers import volumetric_rope_env

from physflow.run.config import ConfigError, validate_config
from physflow.tasks.rope_coupling import straightness


@pytest.fixture(scope="module")
def env():
    yield from volumetric_rope_env()


def _slice_centreline(hidden, particles: np.ndarray, count: int) -> np.ndarray:
    """The centreline recomputed another way: mean of each lattice slice (rest arc length
    rounded to the pitch), then linear interpolation in arc length to ``count`` points."""
    g = hidden.geometry
    fill = g.radius - g.particle_radius
    slice_of = np.round((hidden.axial + fill) / g.spacing).astype(int)
    keys = np.unique(slice_of)
    s = np.array([np.clip(hidden.axial[slice_of == k], 0, g.length).mean() for k in keys])
    means = np.array([particles[slice_of == k].mean(0) for k in keys])
    inside = (s > 0) & (s < g.length)  # caps average onto the ends
    s = np.r_[0.0, s[inside], g.length]
    ends = [particles[np.clip(hidden.axial, 0, g.length) <= g.spacing / 2].mean(0),
            particles[np.clip(hidden.axial, 0, g.length) >= g.length - g.spacing / 2].mean(0)]
    means = np.vstack([ends[0], means[inside], ends[1]])
    target = np.linspace(0, g.length, count)
    return np.stack([np.interp(target, s, means[:, a]) for a in range(3)], 1)


def test_volumetric_plant_resets_on_the_curve_per_seed_and_steps(env):
    u = env.unwrapped
    env.reset(seed=3)
    first, values3 = u.plant_particles(), u.hidden_plant()
    assert first.shape == (u.hidden.particle_count, 3) and len(first) > 300
    assert u.rope_positions().shape == (u.rope_config.count, 3)
    e2e, dev = straightness(u.rope_positions())
    assert e2e <= 0.76 * u.rope_config.length and dev > 0.03  # bent like the chain's curves
    for _ in range(4):  # at rest: it settles onto the table by < 1.5 mm, never below a sphere radius
        env.step(np.r_[np.zeros(6), 1.0].astype(np.float32))
    moved = np.linalg.norm(u.plant_particles() - first, axis=1)
    assert moved.max() < 1.5e-3 and u.plant_particles()[:, 2].min() >= u.geometry.particle_radius - 1e-5
    env.reset(seed=4)
    values4 = u.hidden_plant()
    differ = [k for k in ("spring_Y", "particle_mass", "ground_friction", "dashpot_damping", "drag_damping")
              if values3[k] != values4[k]]
    assert differ == ["spring_Y", "particle_mass", "ground_friction", "dashpot_damping", "drag_damping"]
    env.reset(seed=3)
    assert u.hidden_plant() == values3
    np.testing.assert_allclose(u.plant_particles(), first, atol=1e-7)


def test_success_is_judged_on_the_plant_centreline(env):
    u = env.unwrapped
    env.reset(seed=5)
    count = u.rope_config.count
    info = u.evaluate()
    mine = _slice_centreline(u.hidden, u.plant_particles(), count)
    e2e, dev = straightness(mine)
    print(f"curve: env {float(info['end_to_end'][0]):.4f} / {float(info['max_deviation'][0]):.4f}, "
          f"slice means {e2e:.4f} / {dev:.4f} m")
    assert abs(float(info["end_to_end"][0]) - e2e) < 1e-3 and abs(float(info["max_deviation"][0]) - dev) < 1e-3
    assert not bool(info["success"][0])
    np.testing.assert_allclose(u.rope_positions(), mine, atol=1e-3)
    # laid straight (the task's goal line), the plant succeeds: its slice-mean centreline is the line
    u.set_rope_particles(u.task_spec().goal.goal_particles)
    info = u.evaluate()
    e2e, dev = straightness(_slice_centreline(u.hidden, u.plant_particles(), count))
    assert bool(info["success"][0]) and dev < 1e-3 and abs(float(info["max_deviation"][0]) - dev) < 1e-3
    assert abs(e2e - u.rope_config.length) < 2e-3


def test_the_gripper_holds_and_drags_the_volumetric_rope(env):
    from physflow.run.plants import ManiSkillRopePlant

    u = env.unwrapped
    env.reset(seed=6)
    plant = ManiSkillRopePlant(env)
    end = u.rope_positions()[0]
    held = plant.grasp_at(end)
    assert held > 10 and u.rope.grasped
    far = u.rope_positions()[-1].copy()
    for _ in range(5):
        plant.apply(np.array([0.0, 0.0, 0.01]))
    points = u.rope_positions()
    assert points[0, 2] > 0.03 and abs(points[0, 2] - plant.grip_point()[2]) < 0.01  # the held end rose with it
    assert np.linalg.norm(points[-1] - far) < 0.01  # the far end still lies where it was


def test_plant_key_is_validated_and_refused_where_it_does_not_apply():
    rope = {"task": "PhysflowStraightenRope-v1"}
    assert validate_config(rope).deformable.plant == "chain"
    assert validate_config({**rope, "deformable": {"plant": "volumetric"}}).deformable.plant == "volumetric"
    with pytest.raises(ConfigError, match="deformable.plant"):
        validate_config({**rope, "deformable": {"plant": "cloth"}})
    with pytest.raises(ConfigError, match="deformable.plant: the PhysflowPlaceCup-v1 task runs the rigid executor"):
        validate_config({"task": "PhysflowPlaceCup-v1", "deformable": {"plant": "volumetric"}})


def test_held_end_angle_is_the_turn_that_points_the_held_segment_at_the_far_end():
    from physflow.run.plants import held_end_angle

    # a hook: the first 3 cm run along +y, then the rope runs along +x to x = 0.3 m
    hook = np.c_[np.zeros(4), np.linspace(0.03, 0.0, 4), np.zeros(4)]
    body = np.c_[np.linspace(0.01, 0.3, 30), np.zeros(30), np.zeros(30)]
    points = np.vstack([hook, body])
    far = points[-1, :2] - points[0, :2]
    expected = np.arctan2(far[1], far[0]) - (-np.pi / 2)  # the held segment points along -y
    assert held_end_angle(points, 0.03) == pytest.approx(expected, abs=1e-9)
    assert held_end_angle(points[:, [1, 0, 2]], 0.03) == pytest.approx(-expected, abs=1e-9)  # mirrored: turns back
    straight = np.c_[np.linspace(0, 0.3, 31), np.zeros(31), np.zeros(31)]
    assert held_end_angle(straight, 0.03) == pytest.approx(0.0, abs=1e-12)


def test_far_end_pull_needs_the_release():
    rope = {"task": "PhysflowStraightenRope-v1"}
    assert validate_config({**rope, "deformable": {"taut_pull_ends": 2}}).deformable.taut_pull_ends == 2
    with pytest.raises(ConfigError, match="deformable.taut_pull_ends: 2 .* deformable.release_at_end: true"):
        validate_config({**rope, "deformable": {"taut_pull_ends": 2, "release_at_end": False}})
    with pytest.raises(ConfigError, match="deformable.taut_pull_ends"):
        validate_config({**rope, "deformable": {"taut_pull_ends": 3}})


@pytest.mark.slow
def test_the_taut_pull_turns_the_held_end_toward_the_far_end(env):
    """The held particles keep the shape they were grasped in: a pull alone leaves the held end
    pointing off the line to the far end, the gripper's turn (``align``) points it along."""
    from physflow.run.plants import ManiSkillRopePlant, held_end_angle

    u = env.unwrapped
    after = {}
    for align in (0.0, 1.2):
        env.reset(seed=6)  # a curled end: 106 deg between the held end and the line to the far end
        plant = ManiSkillRopePlant(env)
        plant.grasp_at(u.rope_positions()[0])
        for _ in range(6):
            plant.apply(np.array([0.0, 0.0, 0.006]))
        plant.pull_taut(0.05, align=align)
        after[align] = abs(np.degrees(held_end_angle(u.rope_positions(), 0.03)))
    assert after[0.0] > 75 and after[1.2] < after[0.0] - 20  # measured: 87 and 59 deg
