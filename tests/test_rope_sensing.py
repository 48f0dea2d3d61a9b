"""The volumetric plant's rope as the planner perceives it: three depth sensors, PhysTwin's
default twin, the cloud state estimator. Measured against the plant's true centreline; a guard
that the perceived path reads none of the plant's particles; the oracle's perceived-path table."""

import numpy as np
import pytest
from sim_helpers import volumetric_rope_env
from scipy.spatial import cKDTree

from physflow.run import rope_sensing
from physflow.run.config import validate_config
from physflow.run.oracle import unreplaced
from physflow.run.plants import ManiSkillRopePlant
from physflow.run.rope_sensing import PerceivedRope, even_weights


@pytest.fixture(scope="module")
def env():
    yield from volumetric_rope_env()


def _errors(estimate: np.ndarray, true: np.ndarray):
    """(point-wise, perpendicular) errors [m] of an estimated centreline against the true one
    (the estimate's end 0 may be either end: the sensors cannot tell the ends apart)."""
    if np.linalg.norm(estimate[0] - true[0]) > np.linalg.norm(estimate[0] - true[-1]):
        estimate = estimate[::-1]
    dense = np.stack([np.interp(np.linspace(0, len(true) - 1, 30 * len(true)), np.arange(len(true)), true[:, a])
                      for a in range(3)], 1)
    return np.linalg.norm(estimate - true, axis=1), cKDTree(dense).query(estimate)[0]


def _blind(monkeypatch, u):
    """Every accessor of the plant's state the planner side could call now raises."""
    def refuse(*_, **__):
        raise AssertionError("the planner read the plant's particles")

    monkeypatch.setattr(u, "rope_positions", refuse)
    monkeypatch.setattr(u, "plant_particles", refuse)
    monkeypatch.setattr(u.rope.state, "velocities", refuse)


def test_first_look_finds_the_resting_rope(env):
    """Measured (seeds 0-2): point-wise mean 2.7-4.5 mm, max 5.7-9.6 mm; off the true curve 1.4-1.7 mm."""
    u = env.unwrapped
    for seed in (0, 1, 2):
        env.reset(seed=seed)
        rope = PerceivedRope(u, table_height=0.0, seed=seed)
        point, perp = _errors(rope.centreline(), u.rope_positions())
        print(f"seed {seed}: mean {point.mean():.4f} max {point.max():.4f}; off the curve {perp.mean():.4f} m")
        assert point.mean() < 6e-3 and point.max() < 12e-3 and perp.mean() < 2.5e-3
        np.testing.assert_array_equal(rope.centreline_velocities(), 0.0)
        assert rope.twin.values["spring_Y"] != u.hidden_plant()["spring_Y"]  # PhysTwin's default, not the draw


def test_estimate_follows_a_grasp_and_lift_without_reading_the_plant(env, monkeypatch):
    """Grasp an end, three MPC steps lifting it 1 cm and dragging it 2.2 cm each, every step
    estimated from the clouds through a twin with PhysTwin's defaults. Measured (seed 1):
    point-wise mean 2.9-3.6 mm, max <= 6.9 mm; off the true curve <= 2.1 mm mean."""
    u = env.unwrapped
    env.reset(seed=1)
    rope = PerceivedRope(u, table_height=0.0, seed=1)
    plant = ManiSkillRopePlant(env, perceived=rope, table_height=0.0)
    truth = u.rope_positions  # the test's own reference, taken before the planner side goes blind
    _blind(monkeypatch, u)
    obs = plant.observe()
    assert plant.grasp_at(obs.positions[0]) > 10 and rope.sim.grasped
    for _ in range(3):
        plant.apply(np.array([0.02, 0.01, 0.01]))
        obs = plant.observe()
        monkeypatch.undo()
        point, perp = _errors(obs.positions, truth())
        _blind(monkeypatch, u)
        print(f"mean {point.mean():.4f} max {point.max():.4f}; off the curve {perp.mean():.4f} m; "
              f"residual {rope.residual:.4f}")
        assert point.mean() < 8e-3 and point.max() < 15e-3 and perp.mean() < 5e-3
        assert np.isfinite(obs.velocities).all()
    assert np.linalg.norm(obs.velocities, axis=1).mean() > 0.02  # the lifted rope moves


def test_a_diverged_twin_step_keeps_the_registered_estimate(env, monkeypatch):
    """A twin step that diverges (prediction and relaxation of one estimate) is counted, the
    registration from the last estimate stands, and the next step runs the twin again."""
    from physflow.sim.errors import SimulationDivergedError

    u = env.unwrapped
    env.reset(seed=1)
    rope = PerceivedRope(u, table_height=0.0, seed=1)
    plant = ManiSkillRopePlant(env, perceived=rope, table_height=0.0)
    assert plant.grasp_at(plant.observe().positions[0]) > 10

    def diverging(grip, duration):
        raise SimulationDivergedError("test: diverged", frame=0, particles=[0])

    with monkeypatch.context() as m:
        m.setattr(rope.sim, "advance", diverging)
        plant.apply(np.array([0.02, 0.01, 0.01]))
        obs = plant.observe()
    assert rope.diverged == 2  # the prediction and the relaxation
    assert np.isfinite(obs.positions).all() and np.isfinite(obs.velocities).all()
    point, _ = _errors(obs.positions, u.rope_positions())
    assert point.mean() < 10e-3  # the clouds registered with the last estimate as the prior
    plant.apply(np.array([0.02, 0.01, 0.01]))
    obs = plant.observe()
    assert rope.diverged == 2 and np.isfinite(obs.positions).all()
    assert _errors(obs.positions, u.rope_positions())[0].mean() < 8e-3


def test_guard_catches_a_planner_reading_the_true_particles(env, monkeypatch):
    u = env.unwrapped
    env.reset(seed=2)
    _blind(monkeypatch, u)
    with pytest.raises(AssertionError, match="read the plant's particles"):
        ManiSkillRopePlant(env, table_height=0.0).observe()  # the oracle path reads them: the guard sees it


def test_oracle_rope_particles_is_replaced_only_for_the_volumetric_plant():
    off = {"task": "PhysflowStraightenRope-v1", "oracle": {"rope_particles": False}}
    volumetric = validate_config({**off, "deformable": {"plant": "volumetric"}})
    assert unreplaced(volumetric) == []
    chain = volumetric.model_copy(update={"deformable": volumetric.deformable.model_copy(update={"plant": "chain"})})
    assert unreplaced(chain) == ["rope_particles"]


@pytest.mark.slow
def test_estimate_follows_a_pull_with_an_adopted_high_friction_twin(env, monkeypatch):
    """A twin told the table grips three times harder (friction 0.9, ``adopt``) tracks the end
    drawn 6 cm out along the rope and lifted 3 cm: registration strain relaxed every step
    (without it: 100+ mm off within 0.4 s). Measured (seed 2, the plant yielding in bending, the
    twin elastic): mean 2.2-15.3 mm a frame, max 34 mm."""
    from physflow.run.rope_probe import run_probe

    u = env.unwrapped
    env.reset(seed=2)
    rope = PerceivedRope(u, table_height=0.0, seed=2)
    rope.adopt({"spring_Y": 3e4, "ground_friction": 0.9})
    assert rope.sim.model.params.ground_friction == pytest.approx(0.9)
    plant = ManiSkillRopePlant(env, perceived=rope, table_height=0.0)
    pull = ((0.0, (0.0, 0.0, 0.0)), (0.8, (0.06, 0.0, 0.03)), (1.2, (0.06, 0.0, 0.03)))
    truth = u.rope_positions  # the test's own reference, taken before the planner side goes blind
    _blind(monkeypatch, u)
    record = run_probe(plant, rope, pull, end=0, witness=truth)
    errors = [_errors(even_weights(rope.weights, est) @ est, true)[0] for est, true in zip(record.estimates, record.truth)]
    for point in errors:
        assert point.mean() < 20e-3 and point.max() < 40e-3, (point.mean(), point.max())


def _lay_hook(env, seed: int) -> list:
    """Grasp end 0, lift it 1 cm, swing it round a half-circle of 5 cm radius back along the rope
    and lower it: a fold like RopeToShape's. Returns each step's off-the-curve error [m] (mean)."""
    u = env.unwrapped
    env.reset(seed=seed)
    rope = PerceivedRope(u, table_height=0.0, seed=seed)
    plant = ManiSkillRopePlant(env, perceived=rope, table_height=0.0)
    truth = u.rope_positions
    obs = plant.observe()
    assert plant.grasp_at(obs.positions[0]) > 5
    out = obs.positions[0] - obs.positions[5]
    out = np.r_[out[:2] / np.linalg.norm(out[:2]), 0.0]
    side = np.r_[-out[1], out[0], 0.0]
    angles = np.linspace(0.0, np.pi, 13)
    arc = 0.05 * (np.sin(angles)[:, None] * out + (1.0 - np.cos(angles))[:, None] * side)
    moves = [np.array([0.0, 0.0, 0.01])] + list(np.diff(arc, axis=0)) + [np.array([0.0, 0.0, -0.008])]
    errors = []
    for move in moves:
        plant.apply(move)
        obs = plant.observe()
        errors.append(_errors(obs.positions, truth())[1].mean())
    return errors


@pytest.mark.slow
def test_estimate_keeps_the_fold_the_gripper_lays(env, monkeypatch):
    """The plant's rope stays in the hook the gripper swings it into; so does the twin that yields
    in bending (``ROPE_YIELD``), while an elastic one (PhysTwin's springs) unrolls it between
    looks faster than the clouds pull it back. Measured (seed 4): off the true curve at most 4.1 mm
    a step with the yield, 13.4 mm without."""
    plastic = _lay_hook(env, seed=4)
    monkeypatch.setattr(rope_sensing, "ROPE_TWIN_VALUES", rope_sensing.TWIN_VALUES)
    elastic = _lay_hook(env, seed=4)
    print("plastic", np.round(np.array(plastic) * 1e3, 1), "elastic", np.round(np.array(elastic) * 1e3, 1))
    assert max(plastic) < 6e-3
    assert max(elastic) > 2 * max(plastic)
