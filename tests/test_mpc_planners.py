"""MPPI and iCEM on a seeded toy problem: a 2-D point mass driven to a target."""

import numpy as np
import pytest

from physflow.plan.deformable.cem import ICEM, coloured_noise
from physflow.plan.deformable.mppi import MPPI, mppi_weighted_mean, smooth_noise
from physflow.plan.deformable.planner import PlannerSettings, make_stepwise_rollout

DT = 0.1
TARGET = np.array([1.0, -0.5])


def point_mass(x, u):
    """Double integrator: x = [p (2), v (2)] [m, m/s], u = acceleration [m/s^2]."""
    p, v = x[:, :2], x[:, 2:]
    v = v + DT * u
    return np.concatenate([p + DT * v, v], axis=1)


def running(x, u, t):
    return np.sum((x[:, :2] - TARGET) ** 2, axis=1) + 1e-3 * np.sum(u**2, axis=1)


def terminal(x):
    return 10.0 * (np.sum((x[:, :2] - TARGET) ** 2, axis=1) + np.sum(x[:, 2:] ** 2, axis=1))


ROLLOUT = make_stepwise_rollout(point_mass, running, terminal)


def make(kind, seed=0):
    settings = PlannerSettings(horizon=15, action_dim=2, action_low=-1.0, action_high=1.0, iterations=4,
                               num_samples=64, seed=seed)
    if kind == "mppi":
        return MPPI(ROLLOUT, settings, noise_sigma=0.6, temperature=0.1)
    return ICEM(ROLLOUT, settings, num_elites=8, beta=2.0)


def closed_loop(planner, steps=50):
    x = np.zeros(4)
    actions = []
    for _ in range(steps):
        u = planner.command(x)
        assert np.all(np.abs(u) <= 1.0 + 1e-12)
        x = point_mass(x[None], u[None])[0]
        actions.append(u)
    return x, np.array(actions)


@pytest.mark.parametrize("kind", ["mppi", "icem"])
def test_point_mass_reaches_target(kind):
    x, _ = closed_loop(make(kind))
    assert np.linalg.norm(x[:2] - TARGET) < 0.05
    assert np.linalg.norm(x[2:]) < 0.1


@pytest.mark.parametrize("kind", ["mppi", "icem"])
def test_optimise_near_gradient_optimum_and_history_is_the_running_best(kind):
    from scipy.optimize import minimize

    settings = PlannerSettings(horizon=15, action_dim=2, action_low=-1.0, action_high=1.0, iterations=12,
                               num_samples=64, seed=0)
    iteration_best = []

    def recording(x0, actions):  # what each iteration's candidates really cost
        out = ROLLOUT(x0, actions)
        iteration_best.append(out.costs.min())
        return out

    if kind == "mppi":
        planner = MPPI(recording, settings, noise_sigma=0.6, noise_kind="filtered", noise_decay=0.5)
    else:
        planner = ICEM(recording, settings, num_elites=8, beta=2.0)
    result = planner.optimise(np.zeros(4))
    reference = minimize(lambda a: ROLLOUT(np.zeros(4), a.reshape(1, 15, 2)).costs[0], np.zeros(30),
                         bounds=[(-1, 1)] * 30, method="L-BFGS-B").fun
    assert result.cost < 1.3 * reference
    # the history is the best cost seen after each iteration, and later iterations found better plans
    assert len(iteration_best) == 12
    np.testing.assert_array_equal(result.cost_history, np.minimum.accumulate(iteration_best))
    assert result.cost_history[-1] < 0.9 * result.cost_history[0]
    assert result.cost == result.cost_history[-1]
    # the returned trajectory is the rollout of the returned actions
    again = ROLLOUT(np.zeros(4), result.actions[None])
    assert again.costs[0] == pytest.approx(result.cost)
    np.testing.assert_allclose(planner.best_trajectory(), again.trajectory(0))
    np.testing.assert_array_equal(planner.action(), result.actions[0])


@pytest.mark.parametrize("kind", ["mppi", "icem"])
def test_seeded_determinism(kind):
    _, a = closed_loop(make(kind, seed=3), steps=8)
    _, b = closed_loop(make(kind, seed=3), steps=8)
    _, c = closed_loop(make(kind, seed=4), steps=8)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    planner = make(kind, seed=3)
    planner.command(np.zeros(4))
    planner.reset(seed=3)
    np.testing.assert_array_equal(planner.command(np.zeros(4)), a[0])


def test_warm_start_shift():
    planner = make("mppi")
    result = planner.optimise(np.zeros(4))
    planner.shift()
    np.testing.assert_array_equal(planner.nominal[:-1], result.actions[1:])
    np.testing.assert_array_equal(planner.nominal[-1], np.zeros(2))


@pytest.mark.parametrize("kind", ["mppi", "icem"])
def test_next_step_starts_from_the_shifted_plan(kind):
    """After a step, one short iteration from the next state is at least as good as the shifted plan
    (its warm start, evaluated among the candidates), which a cold start does not reach."""
    def short(seed):
        settings = PlannerSettings(horizon=15, action_dim=2, action_low=-1.0, action_high=1.0, iterations=1,
                                   num_samples=8, seed=seed)
        return MPPI(ROLLOUT, settings, noise_sigma=0.6) if kind == "mppi" else ICEM(ROLLOUT, settings, num_elites=4)

    planner = make(kind)
    first = planner.optimise(np.zeros(4))
    x1 = point_mass(np.zeros((1, 4)), first.actions[:1])[0]
    planner.shift()
    shifted = planner.nominal.copy()
    shifted_cost = ROLLOUT(x1, shifted[None]).costs[0]
    warm = short(1)
    warm.reset(nominal=shifted)
    cold = short(1)
    assert warm.optimise(x1).cost <= shifted_cost
    assert cold.optimise(x1).cost > 1.2 * shifted_cost  # seed-fixed: 1.44x (MPPI), 1.29x (iCEM)


def test_project_keeps_samples_feasible():
    seen = []

    def rollout(x0, actions):
        seen.append(actions.copy())
        return ROLLOUT(x0, actions)

    planner = MPPI(rollout, PlannerSettings(horizon=5, action_dim=2, action_low=-1, action_high=1, num_samples=16,
                                            iterations=2), noise_sigma=2.0, project=lambda a: np.maximum(a, 0.0))
    planner.optimise(np.zeros(4))
    assert all(np.all(a >= 0.0) and np.all(a <= 1.0) for a in seen)


def test_noise_statistics():
    rng = np.random.default_rng(0)
    for kind in ("white", "piecewise", "filtered"):
        n = smooth_noise(rng, 20000, 12, 2, kind=kind, segments=4)
        assert n.shape == (20000, 12, 2)
        assert abs(n.mean()) < 0.02
        # piecewise: constant within a segment, unit variance in the last one
        if kind == "piecewise":
            np.testing.assert_array_equal(n[:, 0], n[:, 2])
            assert n[:, -1].std() == pytest.approx(1.0, abs=0.03)
        else:
            assert n.std(axis=(0, 2)) == pytest.approx(np.ones(12), abs=0.03)
    # coloured noise: unit variance and a log-log PSD slope near -beta
    x = coloured_noise(np.random.default_rng(1), 4000, 64, 1, beta=2.0)[..., 0]
    assert x.std(axis=0) == pytest.approx(np.ones(64), abs=0.06)
    psd = np.mean(np.abs(np.fft.rfft(x, axis=1)) ** 2, axis=0)
    f = np.fft.rfftfreq(64)
    slope = np.polyfit(np.log(f[1:-1]), np.log(psd[1:-1]), 1)[0]
    assert slope == pytest.approx(-2.0, abs=0.25)


def test_weighted_mean_limits():
    samples = np.arange(3 * 2 * 1, dtype=float).reshape(3, 2, 1)
    costs = np.array([2.0, 0.0, np.inf])
    np.testing.assert_allclose(mppi_weighted_mean(samples, costs, 1e-4), samples[1])
    np.testing.assert_allclose(mppi_weighted_mean(samples, costs, 1e6), samples[:2].mean(axis=0), rtol=1e-5)


def test_icem_population_shrinks_and_bad_args():
    planner = make("icem")
    assert [planner.population(i) for i in range(4)] == [64, 51, 40, 32]
    with pytest.raises(ValueError, match="num_samples"):
        ICEM(ROLLOUT, PlannerSettings(horizon=5, action_dim=2, action_low=-1, action_high=1, num_samples=10),
             num_elites=8)
    with pytest.raises(ValueError, match="temperature"):
        MPPI(ROLLOUT, PlannerSettings(horizon=5, action_dim=2, action_low=-1, action_high=1), temperature=0.0)
    with pytest.raises(ValueError, match="action_low"):
        MPPI(ROLLOUT, PlannerSettings(horizon=5, action_dim=2, action_low=1, action_high=-1))
    with pytest.raises(RuntimeError, match="before optimise"):
        make("mppi").action()
    with pytest.raises(FloatingPointError, match="non-finite"):
        MPPI(lambda s, a: type(ROLLOUT(s, a))(np.full(a.shape[0], np.nan)),
             PlannerSettings(horizon=3, action_dim=2, action_low=-1, action_high=1, iterations=1)).optimise(np.zeros(4))


def test_mppi_execute_mean():
    planner = MPPI(ROLLOUT, PlannerSettings(horizon=15, action_dim=2, action_low=-1, action_high=1, num_samples=32,
                                            iterations=3), noise_sigma=0.6, execute="mean")
    result = planner.optimise(np.zeros(4))
    assert np.isnan(result.cost) and result.trajectory is None
    np.testing.assert_array_equal(planner.action(), planner.nominal[0])
    assert ROLLOUT(np.zeros(4), result.actions[None]).costs[0] < ROLLOUT(np.zeros(4), np.zeros((1, 15, 2))).costs[0]
