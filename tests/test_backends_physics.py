"""The closed-form physics tests of ``test_sim_physics.py`` on every other backend.

Each test there builds its model and calls ``Solver(model, ...)``; here ``Solver`` in that
module is replaced by one bound to the backend under test (its warp ``mode`` is dropped), so
the very same assertions run on warp-gather, taichi and newton.
"""

import functools

import numpy as np

import pytest

import test_sim_physics as physics
from physflow.sim import Solver

BACKENDS = [("warp-gather", {}), ("taichi", {}), ("newton", {})]


def _solver_for(backend, options, model, mode=None, **kwargs):
    return Solver(model, backend=backend, **options, **kwargs)


@pytest.fixture(params=BACKENDS, ids=[b for b, _ in BACKENDS])
def backend(request, monkeypatch):
    name, options = request.param
    monkeypatch.setattr(physics, "Solver", functools.partial(_solver_for, name, options))
    return name


def test_two_particle_spring_period(backend):
    physics.test_two_particle_spring_period()


def test_energy_is_conserved_without_damping(backend):
    physics.test_energy_is_conserved_without_damping()


def test_free_fall(backend):
    physics.test_free_fall()


def test_bounce_height_is_e_squared_h(backend):
    physics.test_bounce_height_is_e_squared_h()


@pytest.mark.parametrize("mu", [0.2, 0.5])
def test_sliding_stopping_distance(backend, mu):
    physics.test_sliding_stopping_distance(mu)


def test_rope_hanging_from_two_controllers_sags_symmetrically(backend):
    physics.test_rope_hanging_from_two_controllers_sags_symmetrically()


def test_pinned_particle_holds_its_position(backend):
    physics.test_pinned_particle_holds_its_position()


def test_chain_pinned_at_one_end_swings_down_and_hangs_with_closed_form_stretch(backend):
    physics.test_chain_pinned_at_one_end_swings_down_and_hangs_with_closed_form_stretch()


@pytest.mark.parametrize("convention", ["relative", "phystwin"])
def test_controller_damping_lag(backend, convention):
    physics.test_controller_damping_lag(convention)


def test_pinned_chain_swings_as_in_newtons_own_solver():
    """Newton pins with mass 0; its SolverSemiImplicit (no drag, no ground within reach) on the
    converted model follows physflow's trajectory of the same pinned chain."""
    import newton

    from physflow.sim.backends.newton_convert import to_newton_model

    model = physics._pinned_chain(11, 0.02, 0.01, 50.0, substeps=100, dashpot_damping=0.2, drag_damping=0.0)
    state = model.state()
    Solver(model).simulate(state, model.control(), frames=20)  # 0.2 s of the swing
    newton_model = to_newton_model(model)
    solver = newton.solvers.SolverSemiImplicit(newton_model)
    a, b, control = newton_model.state(), newton_model.state(), newton_model.control()
    for _ in range(20 * 100):
        a.clear_forces()
        solver.step(a, b, control, None, model.params.dt)
        a, b = b, a
    q, q_newton = state.positions()[0], a.particle_q.numpy()
    assert np.linalg.norm(q - model.rest_positions, axis=1).max() > 0.1  # it swung
    np.testing.assert_array_equal(q_newton[0], q[0])
    np.testing.assert_allclose(q_newton, q, atol=1e-5)
