"""The closed-form physics tests of ``test_sim_physics.py`` on every other backend.

Each test there builds its model and calls ``Solver(model, ...)``; here ``Solver`` in that
module is replaced by one bound to the backend under test (its warp ``mode`` is dropped), so
the very same assertions run on warp-gather, taichi and newton.
"""

import functools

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
