"""Newton's XPBD and VBD as planning solvers: stable at large dt and close to the explicit solver."""

import numpy as np
import pytest

from physflow.sim import SimParams, Solver, SpringMassBuilder

FRAME = 0.02  # [s]
FRAMES = 10


def _swinging_chain(substeps: int):
    """A 0.2 m chain held at one end by a controller moving up at 0.2 m/s, swinging down under gravity."""
    b = SpringMassBuilder()
    b.add_chain((0.0, 0.0, 0.5), (0.2, 0.0, 0.5), 11, stiffness=3e3)
    c = b.add_controller((0.0, 0.0, 0.501))  # 1 mm above the end: a controller spring needs a length
    b.attach_controller(c, [0])
    params = SimParams(dt=FRAME / substeps, substeps=substeps, controller_Y=3e3, dashpot_damping=5.0)
    return b.finalize(params=params)


def _run(substeps: int, **options):
    model = _swinging_chain(substeps)
    state, control = model.state(), model.control()
    control.set_controller_velocity([[0.0, 0.0, 0.2]])
    Solver(model, **options).simulate(state, control, frames=FRAMES)
    return state.positions()[0], state.controller_positions()[0, 0]


@pytest.fixture(scope="module")
def explicit():
    return _run(400)  # dt 5e-5


# slow only on a cold Warp kernel cache: Newton's XPBD and VBD modules take ~1 min each to compile
@pytest.mark.slow
@pytest.mark.parametrize("solver, substeps, iterations, tolerance", [("xpbd", 100, 8, 0.002), ("vbd", 20, 10, 0.002)],
                         ids=["xpbd-dt2e-4", "vbd-dt1e-3"])
def test_planning_solver_tracks_explicit_at_large_dt(explicit, solver, substeps, iterations, tolerance):
    q_ref, c_ref = explicit
    q, c = _run(substeps, backend="newton", solver=solver, iterations=iterations)
    assert np.isfinite(q).all()
    np.testing.assert_allclose(c, c_ref, atol=1e-4)                    # the controller moved kinematically
    assert 0.5 - q_ref[-1, 2] > 0.02                                    # the free end really swung down
    assert np.linalg.norm(q[0] - c) < 0.01                              # the held end follows the controller
    assert np.linalg.norm(q - q_ref, axis=1).mean() < tolerance         # [m]


@pytest.mark.slow
def test_explicit_step_diverges_where_planning_solvers_do_not():
    from physflow.sim import SimulationDivergedError

    b = SpringMassBuilder()
    b.add_chain((0.0, 0.0, 0.5), (0.2, 0.0, 0.5), 41, stiffness=3e4)
    model = b.finalize(params=SimParams(dt=1e-3, substeps=20))
    state = model.state()
    state.set_velocities(np.random.default_rng(0).normal(0, 0.05, (41, 3)))
    with pytest.raises(SimulationDivergedError):
        Solver(model, backend="newton").simulate(state, model.control(), frames=5)
    state = model.state()
    state.set_velocities(np.random.default_rng(0).normal(0, 0.05, (41, 3)))
    Solver(model, backend="newton", solver="vbd", iterations=10).simulate(state, model.control(), frames=5)
    assert np.isfinite(state.positions()).all()
