"""Stage-1 stiffness regions, stage-2 gradient smoothing, the whole-observation gradient window and
stage 2 keeping its best epoch."""

import numpy as np
import pytest

from physflow.sim import SimParams
from physflow.sim.identify import IdentifyConfig, fit_springs, frame_targets, identify, simulate_path, spring_smoother
from physflow.sim.identify.loss import LossWeights, tracking_error, trajectory_loss
from physflow.sim.identify.params import ParamRange, ParamSpace, StiffnessRegions
from physflow.sim.identify.synthetic import rope_problem
from physflow.sim.identify.tape import FrameTape

PARAMS = SimParams(dt=2.5e-4, substeps=32, dashpot_damping=100.0, drag_damping=1.5, ground_friction=0.5,
                   ground_elasticity=0.3, controller_Y=1e4, ground_height=-1.0)


@pytest.fixture(scope="module")
def rope():
    problem = rope_problem(count=12, frames=10, params=PARAMS, halves_ratio=5.0)
    return problem, problem.guess_builder(3e3).finalize("cpu", params=PARAMS)


def test_regions_are_contiguous_and_offsets_keep_the_geometric_mean(rope):
    _, model = rope
    ij = model.spring_indices.numpy()
    regions = StiffnessRegions(model.rest_positions, ij, 3, seed=0, span=4.0)
    assert regions.count == 3 and regions.sizes.sum() == model.spring_count
    mid_x = model.rest_positions[ij].mean(axis=1)[:, 0]
    for k in range(3):  # k-means along a straight rope: each region is one interval of x
        inside = np.sort(mid_x[regions.label == k])
        outside = mid_x[regions.label != k]
        assert not ((outside > inside[0]) & (outside < inside[-1])).any()
    rho = regions.offsets([0.0, 1.0, 0.25])
    assert abs(rho.mean()) < 1e-12  # spring-count weighted centring: spring_Y stays the geometric mean
    assert np.ptp(rho) == pytest.approx(2 * np.log(4.0))  # unit 0 and 1 are the extremes ±ln(span)
    np.testing.assert_allclose(regions.offsets([0.5, 0.5, 0.5]), 0.0)
    with pytest.raises(ValueError, match="count"):
        StiffnessRegions(model.rest_positions, ij, 1)
    with pytest.raises(ValueError, match="span"):
        StiffnessRegions(model.rest_positions, ij, 2, span=1.0)
    with pytest.raises(ValueError, match="region coordinates"):
        regions.offsets([0.5])


def test_smoother_averages_and_keeps_constants(rope):
    _, model = rope
    G = spring_smoother(model, 0.05)
    np.testing.assert_allclose(np.asarray(G.sum(axis=1)).ravel(), 1.0)
    np.testing.assert_allclose(G @ np.full(model.spring_count, 3.0), 3.0)
    spike = np.zeros(model.spring_count)
    spike[5] = 1.0
    out = G @ spike
    assert 0 < out[5] < 1 and out.sum() > out[5]  # spread to the neighbours
    assert spring_smoother(model, 0.0) is None
    with pytest.raises(ValueError, match="smoothing_length"):
        IdentifyConfig(smoothing_length=-1.0)
    with pytest.raises(ValueError, match="stiffness_regions"):
        IdentifyConfig(stiffness_regions=1)
    with pytest.raises(ValueError, match="lr_decay"):
        IdentifyConfig(lr_decay=0.0)


def test_regions_need_a_searched_global_stiffness(rope):
    problem, _ = rope
    with pytest.raises(ValueError, match="stiffness_regions=3 needs 'spring_Y'"):
        identify(problem.builder, problem.train, params=PARAMS, space=ParamSpace(["drag_damping"]),
                 initial={"drag_damping": 2.0}, config=IdentifyConfig(cma_iterations=0, adam_epochs=0,
                                                                      stiffness_regions=3))


def test_stage1_with_regions_returns_a_region_pattern(rope):
    """With regions, the fitted model's stiffness is piecewise constant over the k-means regions."""
    problem, _ = rope
    space = ParamSpace([ParamRange("spring_Y", 1e2, 3e4, log=True)])
    config = IdentifyConfig(cma_iterations=3, cma_population=6, adam_epochs=0, stiffness_regions=3)
    # a guess 3x too soft (3e3 is already near the best uniform fit, which CMA-ES cannot beat here)
    result = identify(problem.guess_builder(1e3), problem.train, params=PARAMS, space=space,
                      initial={"spring_Y": 1e3}, config=config)
    model = problem.builder.finalize("cpu", params=PARAMS)
    label = StiffnessRegions(model.rest_positions, model.spring_indices.numpy(), 3, seed=0).label
    y = result.stiffness
    for k in range(3):
        np.testing.assert_allclose(y[label == k], y[label == k][0], rtol=1e-5)
    assert result.fitted["spring_Y"] == pytest.approx(np.exp(np.mean(np.log(y))), rel=1e-5)
    # the history's last entry is the objective of the model returned (recomputed here), and
    # CMA-ES improved on the guess
    history = result.info["stage1_history"]
    fitted = result.finalize(controllers=True)
    idx = problem.train.check_model(fitted.rest_positions, fitted.controller_count, fitted.params.frame_dt)
    loss = trajectory_loss(simulate_path(fitted, problem.train.controller_points), problem.train, idx)
    assert loss == pytest.approx(history[-1], rel=1e-5)
    assert len(history) == 4 and history[-1] < 0.5 * history[0]  # seed-fixed: 3.6e-4 -> 7.9e-5 m


def test_whole_window_gradient_matches_central_differences(rope):
    """window_frames=0 tapes every frame: d(summed loss)/d log Y along one direction matches FD."""
    problem, model = rope
    obs = problem.train
    idx = np.arange(model.particle_count)
    W = obs.frame_count - 1
    targets = [frame_targets(obs, idx, t, LossWeights(acceleration=0.0), model.device) for t in range(W)]
    log_y = np.full(model.spring_count, np.log(3e3))
    tape = FrameTape(model, model.control(), log_y, frames=W)
    q0, qd0 = model.rest_positions.copy(), np.zeros((model.particle_count, 3))

    def loss(values, record=False):
        tape.log_stiffness.assign(values.astype(np.float32))
        tape.set_history(q0)
        return tape.run(q0, qd0, obs.controller_points, targets, record=record)

    loss(log_y, record=True)
    grad, _ = tape.backward()
    direction = np.where(problem.true_stiffness > problem.true_stiffness.min(), 1.0, -0.5)
    eps = 0.02
    fd = (loss(log_y + eps * direction) - loss(log_y - eps * direction)) / (2 * eps)
    assert fd < 0  # towards the true pattern the loss falls
    assert grad @ direction == pytest.approx(fd, rel=0.05)
    cfg = IdentifyConfig(adam_epochs=2, adam_lr=5e-2, window_frames=0, smoothing_length=0.05)
    _, _, history = fit_springs(model, obs, config=cfg)
    assert len(history) == 2 and history[1] < history[0]


def test_stage2_keeps_its_best_epoch(rope):
    """Started 1.5x off the true stiffness, a far too large step (lr 3 in log Y) overshoots and ends
    worse than it started: keep_best returns the start, without it stage 2 returns the overshoot."""
    problem, _ = rope
    idx = np.arange(problem.builder.particle_count)

    def model_at(log_y):
        model = problem.builder.finalize("cpu", params=PARAMS)
        model.set_spring_stiffness(np.exp(log_y))
        return model

    def error(log_y):
        return tracking_error(simulate_path(model_at(log_y), problem.train.controller_points), problem.train, idx)

    start = np.log(problem.true_stiffness * 1.5)
    start_model = model_at(start)
    fits = {}
    for keep_best in (False, True):
        cfg = IdentifyConfig(adam_epochs=2, adam_lr=3.0, keep_best=keep_best)
        fits[keep_best] = fit_springs(start_model, problem.train, config=cfg)[0]
    assert error(fits[False]) > 2 * error(start)  # the walk away is real
    np.testing.assert_allclose(fits[True], start, atol=1e-6)
    np.testing.assert_allclose(start_model.spring_log_stiffness.numpy(), start, atol=1e-6)  # model restored
