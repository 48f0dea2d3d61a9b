"""Recovery of hidden rope parameters from simulated observations (stage 1 + stage 2, small budget)."""

import pytest

from physflow.sim.identify import identify
from physflow.sim.identify.synthetic import (initial_guess, recovery_config, recovery_report, recovery_space,
                                             rope_problem)

FRAMES = 36  # 1.15 s: drag along the ground, a jerked lift, a hold


def _recover(halves_ratio: float):
    problem = rope_problem(frames=FRAMES, halves_ratio=halves_ratio)
    initial = initial_guess(problem, 3.0)
    result = identify(problem.guess_builder(initial["spring_Y"]), problem.train, params=problem.params,
                      space=recovery_space(), initial=initial, config=recovery_config(halves_ratio != 1.0))
    report = recovery_report(problem, initial, result)
    print(report)
    return report


def _assert_heldout(report):
    err = report["tracking_error_m"]
    assert err["heldout_fitted"] <= 2e-3
    assert err["heldout_initial"] >= 5 * err["heldout_fitted"]


@pytest.mark.slow
def test_uniform_rope_globals_are_recovered_from_a_3x_guess():
    report = _recover(1.0)
    for row in report["params"] + report["half_median_Y"]:
        assert row["rel_error"] <= 0.10, row
    _assert_heldout(report)


@pytest.mark.slow
def test_two_stiffness_halves_are_recovered_from_a_3x_guess():
    """A rope whose far half is 5x stiffer: each half's median Y, the dashpot, drag and ground
    friction within 10 % (stage 1 with two stiffness regions, then per-spring stage 2)."""
    report = _recover(5.0)
    rows = [r for r in report["params"] if r["param"] != "spring_Y"] + report["half_median_Y"]
    assert [r["param"] for r in report["half_median_Y"]] == ["Y_near_half_median", "Y_far_half_median"]
    assert report["half_median_Y"][1]["true"] == pytest.approx(5 * report["half_median_Y"][0]["true"])
    for row in rows:
        assert row["rel_error"] <= 0.10, row
    _assert_heldout(report)
