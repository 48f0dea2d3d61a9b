"""Recovery of hidden rope parameters from simulated observations (stage 1 + stage 2, small budget)."""

import numpy as np
import pytest

from physflow.sim.identify import IdentifyConfig, identify
from physflow.sim.identify_synthetic import initial_guess, recovery_report, recovery_space, rope_problem

FRAMES = 36  # 1.15 s: drag along the ground, a jerked lift, a hold


@pytest.mark.slow
def test_uniform_rope_globals_are_recovered_from_a_3x_guess():
    problem = rope_problem(frames=FRAMES)
    initial = initial_guess(problem, 3.0)
    config = IdentifyConfig(cma_iterations=35, cma_population=12, cma_sigma=0.2, adam_epochs=1, adam_lr=2e-3)
    result = identify(problem.guess_builder(initial["spring_Y"]), problem.train, params=problem.params,
                      space=recovery_space(), initial=initial, config=config)
    report = recovery_report(problem, initial, result)
    for row in report["params"]:
        assert row["rel_error"] <= 0.10, row
    err = report["tracking_error_m"]
    print(report)
    assert err["heldout_fitted"] <= 2e-3
    assert err["heldout_initial"] >= 5 * err["heldout_fitted"]


@pytest.mark.slow
def test_two_stiffness_halves_are_told_apart():
    """A rope whose far half is 5x stiffer: stage 2's per-spring fit separates the halves.

    One global Y cannot represent the halves, so stage 1 trades stiffness against the dashpot;
    two rounds (stage 1 again with stage 2's pattern) make the held-out fit robust across seeds.
    The far half lies on the ground most of the time and stays underestimated (~5e3 of 1e4).
    """
    problem = rope_problem(frames=FRAMES, halves_ratio=5.0)
    initial = initial_guess(problem, 3.0)
    config = IdentifyConfig(cma_iterations=15, cma_population=12, cma_sigma=0.2, adam_epochs=4, adam_lr=1e-2,
                            rounds=2)
    result = identify(problem.guess_builder(initial["spring_Y"]), problem.train, params=problem.params,
                      space=recovery_space(), initial=initial, config=config)
    report = recovery_report(problem, initial, result)
    print(report)
    err = report["tracking_error_m"]
    assert err["heldout_fitted"] <= 2e-3
    assert err["heldout_initial"] >= 5 * err["heldout_fitted"]
    soft = problem.true_stiffness < problem.true_stiffness.max()
    y = result.stiffness
    assert np.median(y[soft]) == pytest.approx(problem.true_stiffness[soft][0], rel=0.10)
    assert np.median(y[~soft]) > 1.5 * np.median(y[soft])
    friction = next(r for r in report["params"] if r["param"] == "ground_friction")
    assert friction["rel_error"] <= 0.10
