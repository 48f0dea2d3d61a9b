"""The rope task's glue around the MPC: imagined pulls, the pulled end, the vertical step bound."""

import numpy as np
import pytest

from physflow.plan.deformable.correspondence import CorrespondenceTargets
from physflow.plan.deformable.executor import DeformableExecutor
from physflow.plan.deformable.settings import DeformableMPCConfig
from physflow.plan.deformable.rope_rollout import GrippedRope
from physflow.plan.deformable.rope_model import chain_on_curve, make_scenario, straightening_flow
from physflow.run.rope import pulled_end
from physflow.run.rope_video import PULL_REGION, pull_direction
from physflow.tasks.rope_coupling import RopeConfig, curve_points, straightness


def _line(start, end, count=100):
    t = np.linspace(0.0, 1.0, count)[:, None]
    return np.c_[np.asarray(start) + t * (np.asarray(end) - np.asarray(start)), np.full(count, 0.006)]


def _outside(goal):
    low, high = np.asarray(PULL_REGION, float)
    return float(np.linalg.norm(np.maximum(low - goal, 0) + np.maximum(goal - high, 0)))


def test_pull_direction_straight_when_it_fits_else_smallest_turn():
    rope = _line((0.0, 0.0), (-0.1, 0.0))  # end 99 at x = -0.1, far end 0 at the origin
    d, miss = pull_direction(rope, 99, 0.5)  # goal (-0.05, 0): inside, no turn
    np.testing.assert_allclose(d, [-1.0, 0.0], atol=1e-12)
    assert miss == 0.0
    length = 0.1
    d, miss = pull_direction(rope, 0, 4.0)  # straight on: (0.4, 0), beyond x = 0.15
    goal = rope[-1, :2] + 4.0 * length * d
    assert miss == 0.0 and _outside(goal) == 0.0 and abs(np.linalg.norm(d) - 1) < 1e-12
    turn = np.degrees(np.arccos(np.clip(d @ [1.0, 0.0], -1, 1)))
    for smaller in np.arange(0, turn - 1, 15):  # every smaller turn (either side) ends outside
        for sign in (1, -1):
            a = np.radians(sign * smaller)
            assert _outside(rope[-1, :2] + 0.4 * np.array([np.cos(a), np.sin(a)])) > 0
    _, miss = pull_direction(rope, 0, 20.0)  # 2 m: nothing fits, the miss is reported
    assert miss > 1.0


def _targets(index, moves, steps=5):
    """Pairs on particles ``index``, each moving by ``moves`` (M,2) [m] linearly over ``steps``."""
    index = np.asarray(index)
    s = np.linspace(0, 1, steps)[:, None, None]
    start = np.c_[index * 0.004, np.zeros(len(index)), np.zeros(len(index))]
    targets = start[None] + s * np.c_[np.asarray(moves, float), np.zeros(len(index))][None]
    return CorrespondenceTargets(index.astype(np.int32), np.arange(len(index)), targets.astype(np.float32),
                                 np.ones((steps, len(index)), np.float32), 0.1, int(index[0]))


def test_pulled_end_from_the_moves_or_the_leading_end():
    rope = _line((0.0, 0.0), (0.396, 0.0))
    # pairs near both ends: the end whose pairs move more (the mid-rope ones move most and do not count)
    t = _targets([0, 3, 50, 96, 99], [[0.05, 0], [0.05, 0], [0.0, 0.4], [0.2, 0], [0.2, 0]])
    assert pulled_end(t, rope) == 99
    t = _targets([0, 3, 50, 96, 99], [[0.3, 0], [0.3, 0], [0.0, 0.4], [0.1, 0], [0.1, 0]])
    assert pulled_end(t, rope) == 0
    # tracks on the part near end 0 only, dragged toward +x: the rope trails behind end 99
    t = _targets([0, 4, 8, 12], [[0.2, 0.0]] * 4)
    assert pulled_end(t, rope) == 99
    t = _targets([0, 4, 8, 12], [[-0.2, 0.0]] * 4)
    assert pulled_end(t, rope) == 0
    # a fold seen without end 99 (the arm hides it): the pairs near end 0 barely move, those on the
    # far half swing back along the rope toward end 0; the leading end along their mean would be 0
    index = [0, 4, 8, 30, 55, 65, 75, 84]
    moves = [[0.01, 0.0]] * 3 + [[-0.02, 0.03], [-0.15, 0.08], [-0.2, 0.08], [-0.25, 0.06], [-0.28, 0.04]]
    assert pulled_end(_targets(index, moves), rope) == 99
    # the same pairs under a drag (every pair moving alike): still the leading end
    assert pulled_end(_targets(index, [[-0.2, 0.0]] * 8), rope) == 0
    assert pulled_end(_targets(index, [[0.2, 0.0]] * 8), rope) == 99


def test_overhang_grasp_leaves_no_hook():
    from physflow.run.rope import planning_model

    class Cfg:
        model_dt, model_stiffness = 0.001, 3000.0

    devs = {0.0: [], 0.02: []}
    for seed in (0, 3, 5):
        pts = curve_points(np.random.default_rng(seed), RopeConfig(), (0.0, 0.0))
        builder, params = planning_model(pts, Cfg, float(pts[:, 2].min()))
        for overhang in devs:
            pos, tcp = straightening_flow(builder, params, grasp_particle=0, duration=2.5, lift=0.03, reach=1.4,
                                          overhang=overhang)
            out = (pts[0, :2] - pts[1, :2]) / np.linalg.norm(pts[0, :2] - pts[1, :2])
            np.testing.assert_allclose(tcp[0, :2], pts[0, :2] + overhang * out, atol=1e-9)
            devs[overhang].append(straightness(pos[-1])[1])
    # measured: centred on the end the held particles keep a ~2 cm hook, beyond it < 1 cm
    assert max(devs[0.02]) < 0.012 and np.mean(devs[0.0]) > 0.015


def test_vertical_step_bound():
    scenario = make_scenario(0, count=20)
    config = DeformableMPCConfig(num_samples=8, iterations=1, horizon=3, max_step=0.04, max_step_z=0.01)
    executor = DeformableExecutor(scenario.builder, scenario.flow, config=config, params=scenario.params)
    plant = GrippedRope(scenario.builder, worlds=1, params=scenario.params, frames_per_step=config.frames_per_step)
    log = executor.run(plant, steps=5).as_arrays()
    assert np.abs(log["actions"][:, 2]).max() <= 0.01 + 1e-9
    assert np.abs(log["actions"][:, :2]).max() > 0.01  # the horizontal bound is still max_step
    with pytest.raises(ValueError, match="max_step_z"):
        DeformableMPCConfig(max_step_z=0.0)


def test_chain_pull_direction_argument():
    rope = _line((0.0, 0.0), (0.1, 0.0), count=26)
    builder = chain_on_curve(rope)
    scenario = make_scenario(0, count=20)
    _, tcp = straightening_flow(builder, scenario.params, grasp_particle=25, duration=0.3, lift=0.0, reach=1.0,
                                direction=(0.0, 1.0))
    # the TCP ends one rope length from the far end along +y
    np.testing.assert_allclose(tcp[-1, :2], rope[0, :2] + [0.0, 0.1], atol=1e-6)
