"""Deformable MPC on a simulated rope: straightening from curved shapes, determinism, inputs."""

import numpy as np
import pytest

from physflow.plan.deformable.correspondence import FlowInputError
from physflow.plan.deformable.executor import DeformableExecutor
from physflow.plan.deformable.settings import DeformableMPCConfig
from physflow.plan.deformable.gripper import builder_from_model
from physflow.plan.deformable.rope_rollout import GrippedRope, RopeObservation
from physflow.plan.deformable.rope_model import end_to_end_ratio, make_scenario
from physflow.sim import SpringMassBuilder

CI = dict(num_samples=24, iterations=2, horizon=4, frames_per_step=3, max_step=0.04, extra_steps=3)


@pytest.fixture(scope="module")
def scenarios():
    return {seed: make_scenario(seed) for seed in (0, 2)}


def run(scenario, **overrides):
    config = DeformableMPCConfig(**{**CI, **overrides})
    executor = DeformableExecutor(scenario.builder, scenario.flow, config=config, params=scenario.params)
    plant = GrippedRope(scenario.builder, worlds=1, params=scenario.params, frames_per_step=config.frames_per_step)
    return executor, executor.run(plant).as_arrays()


def final_error(log, scenario):
    goal = scenario.flow_points[-1]
    return [np.linalg.norm(log["positions"][i] - goal, axis=1).mean() for i in (0, -1)]


@pytest.mark.parametrize("seed,planner,cost", [(0, "mppi", "correspondence"), (2, "icem", "correspondence"),
                                               (2, "mppi", "chamfer")])
def test_straightening_reduces_error_by_70_percent(scenarios, seed, planner, cost):
    scenario = scenarios[seed]
    executor, log = run(scenario, planner=planner, cost=cost, association="nearest", seed=seed)
    before, after = final_error(log, scenario)
    assert before > 0.04  # the curved start is far from the straightened goal
    assert after < 0.3 * before
    assert end_to_end_ratio(log["positions"][-1], scenario.length) > 0.93
    assert end_to_end_ratio(log["positions"][0], scenario.length) < 0.8
    # the executor found the scripted grasp (the end that moves most) and stayed in bounds
    assert executor.targets.grasp_particle == scenario.grasp_particle
    assert np.all(np.abs(log["actions"]) <= CI["max_step"] + 1e-12)


def test_deterministic_with_seed(scenarios):
    scenario = scenarios[0]
    a = run(scenario, seed=5, extra_steps=0)[1]
    b = run(scenario, seed=5, extra_steps=0)[1]
    c = run(scenario, seed=6, extra_steps=0)[1]
    np.testing.assert_array_equal(a["actions"], b["actions"])
    np.testing.assert_array_equal(a["positions"], b["positions"])
    assert not np.array_equal(a["actions"], c["actions"])


def test_batched_worlds_match_serial_plant(scenarios):
    """World k of one batched rollout equals a single-world plant driven by sample k."""
    scenario = scenarios[0]
    rng = np.random.default_rng(0)
    actions = rng.uniform(-0.03, 0.03, size=(3, 2, 3))
    obs = RopeObservation(scenario.flow_points[0].astype(np.float64), scenario.flow_points[0, 0].astype(np.float64))
    batch = GrippedRope(scenario.builder, worlds=4, params=scenario.params, frames_per_step=2)
    batch.load(obs)
    batch.grasp()
    batch.rollout(obs, actions)
    for k in range(3):
        plant = GrippedRope(scenario.builder, worlds=1, params=scenario.params, frames_per_step=2)
        plant.load(obs)
        plant.grasp()
        for a in actions[k]:
            plant.apply(a)
        np.testing.assert_allclose(batch.sample_trajectory(k, 2)[-1], plant.observe().positions, atol=1e-5)
        assert not np.allclose(batch.sample_trajectory(k, 2)[-1], obs.positions, atol=1e-3)


def test_model_rebuilt_for_planning_keeps_its_pins():
    b = SpringMassBuilder()
    b.add_chain((0, 0, 0.1), (0.1, 0, 0.1), 5)
    b.pin([4])
    rebuilt = builder_from_model(b.finalize("cpu")).finalize("cpu")
    np.testing.assert_array_equal(rebuilt.particle_pinned, [False, False, False, False, True])
    np.testing.assert_array_equal(rebuilt.particle_mass, 1.0)


def test_identified_model_is_accepted(scenarios):
    """A SpringMassModel (as identification returns) gives the same rollouts as its builder."""
    scenario = scenarios[0]
    model = scenario.builder.finalize("cpu", params=scenario.params)
    rebuilt = builder_from_model(model)
    np.testing.assert_allclose(rebuilt.positions(), scenario.builder.positions())
    obs = RopeObservation(scenario.flow_points[0].astype(np.float64), scenario.flow_points[0, 0].astype(np.float64))
    actions = np.full((1, 2, 3), 0.02)
    out = []
    for source in (scenario.builder, model):
        rope = GrippedRope(source, worlds=1, params=scenario.params, frames_per_step=2)
        rope.load(obs)
        rope.grasp()
        rope.rollout(obs, actions)
        out.append(rope.sample_trajectory(0, 2))
    np.testing.assert_allclose(out[0], out[1], atol=1e-6)


def test_workspace_height_bound_yaw_and_release(scenarios):
    scenario = scenarios[0]
    config = DeformableMPCConfig(**{**CI, "workspace_high": (1.0, 1.0, 0.01), "iterations": 1, "yaw": True,
                                    "release_at_end": True})
    executor = DeformableExecutor(scenario.builder, scenario.flow, config=config, params=scenario.params)
    plant = GrippedRope(scenario.builder, worlds=1, params=scenario.params, frames_per_step=config.frames_per_step)
    log = executor.run(plant, steps=4).as_arrays()
    assert log["tcp"][:, 2].max() <= 0.01 + 1e-6
    assert log["actions"].shape == (4, 4) and np.all(np.abs(log["actions"][:, 3]) <= config.max_yaw_step)
    assert executor.rope.grasped() and not plant.grasped()


def test_bad_inputs(scenarios):
    scenario = scenarios[0]
    points, visible, fps = scenario.flow
    config = DeformableMPCConfig(**{**CI, "association": "identity"})
    obs = RopeObservation(points[0].astype(np.float64), points[0, 0].astype(np.float64))
    executor = DeformableExecutor(scenario.builder, (points[:, :30], visible[:, :30], fps), config=config,
                                  params=scenario.params)
    with pytest.raises(FlowInputError, match="30 keypoints, model has 40 particles"):
        executor.start(obs)
    with pytest.raises(FlowInputError, match="empty"):
        DeformableExecutor(scenario.builder, (points[:0], visible[:0], fps), config=config,
                           params=scenario.params).start(obs)
    executor = DeformableExecutor(scenario.builder, scenario.flow, config=config, params=scenario.params)
    with pytest.raises(RuntimeError, match="start"):
        executor.step(obs)
    executor.start(obs)
    with pytest.raises(RuntimeError, match="grasp"):
        executor.step(obs)
    bad = RopeObservation(np.where(np.arange(40)[:, None] == 3, np.nan, obs.positions), obs.tcp)
    with pytest.raises(ValueError, match="NaN"):
        executor.grasp(bad)
    with pytest.raises(ValueError, match="shape"):
        executor.grasp(RopeObservation(obs.positions[:10], obs.tcp))
    with pytest.raises(ValueError, match="attached no particle"):
        executor.grasp(RopeObservation(obs.positions, obs.tcp + 1.0))
    with pytest.raises(ValueError, match="planner"):
        DeformableMPCConfig(planner="sgd")
    with pytest.raises(ValueError, match="workspace_low"):
        DeformableMPCConfig(workspace_low=(0, 0, 1), workspace_high=(1, 1, 0.5))
    with pytest.raises(TypeError, match="SpringMassBuilder or SpringMassModel"):
        GrippedRope(points, worlds=1)


def test_gripper_yaw_geometry_and_velocities(scenarios):
    from physflow.plan.deformable.gripper import gripper_points

    tcp = np.array([0.1, -0.2, 0.05])
    quarter = gripper_points(tcp, np.pi / 2, 0.01) - tcp
    flat = gripper_points(tcp, 0.0, 0.01) - tcp
    np.testing.assert_allclose(quarter, np.stack([-flat[:, 1], flat[:, 0], flat[:, 2]], axis=1), atol=1e-12)
    rope = GrippedRope(scenarios[0].builder, worlds=2, params=scenarios[0].params, frames_per_step=3)
    rope.load(RopeObservation(scenarios[0].flow_points[0], tcp, yaw=0.3))
    actions = np.array([[[0.01, 0.0, 0.02, 0.2], [0.0, -0.03, 0.0, -0.1]]] * 2)
    velocity = rope.gripper_velocities(actions)  # (B, H*F, 8, 3)
    moved = gripper_points(tcp, 0.3, 0.01) + velocity.sum(axis=1)[0] * rope.frame_dt
    np.testing.assert_allclose(moved, gripper_points(tcp + [0.01, -0.03, 0.02], 0.4, 0.01), atol=1e-12)


def test_project_tcp_path_clips_positions():
    from physflow.plan.deformable.gripper import project_tcp_path

    deltas = np.array([[[0.0, 0.0, 0.03], [0.0, 0.0, 0.03], [0.01, 0.0, -0.05]]])
    out = project_tcp_path(deltas, np.zeros(3), np.array([-1, -1, 0.0]), np.array([1, 1, 0.04]))
    np.testing.assert_allclose(np.cumsum(out[0], axis=0)[:, 2], [0.03, 0.04, 0.0], atol=1e-12)
    np.testing.assert_allclose(out[0, :, 0], [0.0, 0.0, 0.01])
