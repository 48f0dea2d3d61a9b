"""PlushToBin's run path: the twin from the sensors' hull, the imagined carry, the bin's walls as occluders."""

import numpy as np
import pytest

from physflow.run.object_sensing import hull_lattice, object_twin
from physflow.run.plush_video import ABOVE_FLOOR, GRASP_DEPTH, SETTLE, carry_path, grasp_particle, skinned
from physflow.tasks.rope_sensors import BoxOccluder, DepthSensor, sensor_clouds


def _sphere_cloud(radius: float, centre, count: int = 4000, seed: int = 0) -> np.ndarray:
    d = np.random.default_rng(seed).normal(size=(count, 3))
    return np.asarray(centre) + radius * d / np.linalg.norm(d, axis=1, keepdims=True)


def test_hull_lattice_fills_a_sphere_and_its_shadow_to_the_floor():
    """The upper half of a 4 cm sphere resting on z = 0 (what sensors above see of it): the hull
    grown down to the floor is the hemisphere plus the cylinder under it, 2/3 pi r^3 + pi r^2 r."""
    r, pitch = 0.04, 0.01
    cloud = _sphere_cloud(r, (0.1, -0.2, r))
    cloud = cloud[cloud[:, 2] >= r]
    pts = hull_lattice(cloud, pitch, floor=0.0)
    volume = 2 / 3 * np.pi * r**3 + np.pi * r**3
    assert abs(len(pts) * pitch**3 / volume - 1.0) < 0.2
    assert pts[:, 2].min() == pytest.approx(0.0, abs=1e-12)
    centre_xy = np.linalg.norm(pts[:, :2] - [0.1, -0.2], axis=1)
    assert centre_xy.max() <= r + 1e-9
    upper = pts[pts[:, 2] > r]
    assert (np.linalg.norm(upper - [0.1, -0.2, r], axis=1) <= r + 1e-9).all()
    with pytest.raises(ValueError, match="too few"):
        hull_lattice(cloud[:5], pitch, 0.0)


def test_object_twin_springs_join_lattice_neighbours_within_the_reach():
    axes = np.arange(4) * 0.015
    pts = np.stack(np.meshgrid(axes, axes, axes, indexing="ij"), -1).reshape(-1, 3)
    builder, springs = object_twin(pts, 0.015)
    lengths = np.linalg.norm(pts[springs[:, 1]] - pts[springs[:, 0]], axis=1)
    assert lengths.max() <= 1.8 * 0.015 + 1e-12
    assert set(np.round(lengths / 0.015, 3)) == {1.0, 1.414, 1.732}  # edges, face and body diagonals
    assert builder.particle_count == len(pts)


def test_grasp_particle_is_the_body_top_not_an_ear_off_to_the_side():
    body = np.array([[0.0, 0.0, 0.0], [0.0, 0.0, 0.03], [0.01, 0.0, 0.05]])
    ear = np.array([[0.05, 0.04, 0.08]])  # higher, but 6 cm off the centroid's axis
    pts = np.concatenate([body, ear])
    assert grasp_particle(pts) == 2


def test_carry_path_clears_the_wall_and_sets_the_toy_down_over_the_goal():
    toy = np.array([[0.2, 0.1, 0.005], [0.2, 0.1, 0.065], [0.22, 0.1, 0.03]])
    frames, wall, floor, clear = 81, 0.09, 0.0, 0.03
    path = carry_path(toy, (-0.05, 0.02), wall_top=wall, floor=floor, clearance=clear, frames=frames)
    assert path.shape == (frames, 3)
    top = toy[grasp_particle(toy)]
    np.testing.assert_allclose(path[0], top - [0, 0, GRASP_DEPTH], atol=1e-12)
    hang = path[0, 2] - toy[:, 2].min()
    assert path[:, 2].max() == pytest.approx(wall + clear + hang, abs=1e-9)  # the lowest point clear of the wall
    np.testing.assert_allclose(path[-1], [-0.05, 0.02, floor + ABOVE_FLOOR + hang], atol=1e-9)
    still = int(round(frames * SETTLE))
    assert np.ptp(path[-still:], axis=0).max() == 0.0  # at rest after the let-go
    steps = np.linalg.norm(np.diff(path, axis=0), axis=1)
    assert steps[0] < steps.max() / 10 and steps[-still - 1] < steps.max() / 10  # cosine: slow at both ends


def test_skinned_beads_follow_the_twin_exactly_under_a_translation():
    rng = np.random.default_rng(1)
    twin0 = rng.uniform(-0.05, 0.05, (30, 3))
    shift = np.linspace(0, 1, 5)[:, None, None] * np.array([0.1, -0.2, 0.3])
    twin = twin0[None] + shift
    anchor = rng.uniform(-0.04, 0.04, (50, 3))
    beads = skinned(anchor, twin)
    np.testing.assert_allclose(beads, anchor[None] + shift, atol=1e-12)


def test_a_wall_between_sensor_and_object_hides_it():
    sensor = DepthSensor((0.5, 0.0, 0.1), (0.0, 0.0, 0.02), width=160, height=120)
    particles = np.array([[0.0, 0.0, 0.02], [0.0, 0.02, 0.02]])
    rng = np.random.default_rng(0)
    seen = sensor_clouds(particles, [sensor], particle_radius=0.005, rng=rng)[0]
    assert len(seen) > 10
    wall = BoxOccluder((0.1, 0.0, 0.045), (0.005, 0.1, 0.045))  # 9 cm tall, between them
    hidden = sensor_clouds(particles, [sensor], particle_radius=0.005, rng=rng, occluders=[wall])[0]
    assert len(hidden) == 0
    beside = BoxOccluder((0.1, 0.5, 0.045), (0.005, 0.1, 0.045))  # off the line of sight
    assert len(sensor_clouds(particles, [sensor], particle_radius=0.005, rng=rng, occluders=[beside])[0]) > 10


@pytest.mark.slow
def test_perceived_toy_follows_the_plant_through_a_grasp_and_lift():
    """Seed 0, Panda: the twin of the sensors' first look, grasped where the MPC grasps and lifted
    by five 2 cm steps, stays with the plant. Measured: 68 twin particles held, the centroid 3-4
    mm off in xy and 2 mm in z along the lift (the toy's rises 4.9 cm: its springs stretch first)."""
    import gymnasium as gym

    import physflow.tasks.envs  # noqa: F401
    from physflow.run.object_sensing import PerceivedObject
    from physflow.run.plush import ManiSkillObjectPlant

    env = gym.make("PhysflowPlushToBin-v1", robot_uids="panda", obs_mode="state", control_mode="pd_ee_delta_pose")
    try:
        env.reset(seed=0)
        u = env.unwrapped
        sensed = PerceivedObject(u, table_height=0.0, seed=0)
        truth = u.plush_positions()
        assert np.linalg.norm(sensed.positions.mean(0) - truth.mean(0)) < 0.01
        plant = ManiSkillObjectPlant(env, perceived=sensed, table_height=0.0)
        assert plant.grasp_at(sensed.positions[grasp_particle(sensed.positions)]) > 20
        assert u.plush_held() > 20
        for _ in range(5):
            plant.apply(np.array([0.0, 0.0, 0.02]))
            obs = plant.observe()
            assert np.linalg.norm(obs.positions.mean(0) - u.plush_positions().mean(0)) < 0.01
        assert u.plush_positions().mean(0)[2] - truth.mean(0)[2] > 0.04  # off the table (measured 4.9 cm)
    finally:
        env.close()


# seed 0 with the Panda, every switch perceived (the default); smaller budgets than the shipped config
SMALL_PLUSH = """
task: PhysflowPlushToBin-v1
robot: panda
seed: 0
camera: {width: 320, height: 240}
flow: {candidates: 1, frame_count: 49, fps: 12.0, track_grid: 32}
deformable: {num_samples: 16, iterations: 2, horizon: 3, max_step: 0.05, env_steps_per_mpc_step: 2,
             extra_steps: 4, max_steps: 44, model_stiffness: 3000.0, model_dt: 0.00025}
execution: {video: false}
"""


@pytest.mark.slow
def test_run_plush_task_end_to_end_perceived(tmp_path):
    """`physflow run` puts the toy in the bin reading no simulator truth: the toy started 22 cm
    from the bin's centre, outside it, and ends inside it at rest."""
    import json

    from physflow.cli import main

    cfg = tmp_path / "plush.yaml"
    cfg.write_text(SMALL_PLUSH)
    out = tmp_path / "run"
    assert main(["run", str(cfg), "--out", str(out), "--no-progress"]) == 0
    results = json.loads((out / "results.json").read_text())
    assert results["privileged"] == []
    assert results["look_pose"]["kind"] == "gripper position"
    assert results["conditioning"]["goal"] == "in the perceived bin"
    assert results["execution"]["particles_held"] > 20
    assert results["success"], results["message"]
    assert results["metrics"]["inside_fraction"] == 1.0 and results["metrics"]["max_speed"] < 0.05
