"""The simulator against closed-form physics."""

import numpy as np
import pytest
from scipy.optimize import brentq

from physflow.sim import SimParams, Solver, SpringMassBuilder

G = 9.8
NO_LOSS = dict(dashpot_damping=0.0, drag_damping=0.0)


def _trajectory(model, state, control, frames, substeps, mode="fused"):
    solver = Solver(model, mode=mode)
    out = [state.positions()[0].copy()]
    for _ in range(frames):
        solver.simulate(state, control, frames=1, substeps=substeps)
        out.append(state.positions()[0].copy())
    return np.array(out)


def test_two_particle_spring_period():
    Y, L, dt = 100.0, 0.1, 1e-4
    b = SpringMassBuilder()
    b.add_particles([[0, 0, 1.0], [L * 1.01, 0, 1.0]])
    b.add_spring(0, 1, stiffness=Y, rest_length=L)
    model = b.finalize(params=SimParams(dt=dt, substeps=5, gravity=(0, 0, 0), **NO_LOSS))
    traj = _trajectory(model, model.state(), model.control(), frames=1200, substeps=5)
    stretch = np.linalg.norm(traj[:, 1] - traj[:, 0], axis=1) - L
    t = np.arange(len(stretch)) * 5 * dt
    up = np.nonzero((stretch[:-1] < 0) & (stretch[1:] >= 0))[0]
    crossings = t[up] - stretch[up] * (t[up + 1] - t[up]) / (stretch[up + 1] - stretch[up])
    period = np.mean(np.diff(crossings))
    expected = 2 * np.pi / np.sqrt(2 * Y / L)  # reduced mass 1/2, k = Y/L
    assert len(crossings) >= 3
    assert abs(period - expected) / expected < 0.01


def _energy(model, state):
    h = model.host_arrays()
    q, v = state.positions()[0].astype(np.float64), state.velocities()[0].astype(np.float64)
    m = 1.0 / h["particle_inv_mass"]
    i, j = h["spring_indices"].T
    length = np.linalg.norm(q[j] - q[i], axis=1)
    rest, y = h["spring_rest_length"], np.exp(h["spring_log_stiffness"])
    return 0.5 * np.sum(m[:, None] * v**2) + np.sum(0.5 * (y / rest) * (length - rest) ** 2) + np.sum(m * G * q[:, 2])


def test_energy_is_conserved_without_damping():
    b = SpringMassBuilder()
    b.add_cloth_grid((0, 0, 1.0), (0.1, 0.1), (6, 6), stiffness=500.0)
    model = b.finalize(params=SimParams(dt=1e-4, substeps=500, ground_height=-10.0, **NO_LOSS))
    state, control = model.state(), model.control()
    rng = np.random.default_rng(0)
    state.set_velocities(rng.normal(0, 0.5, (model.particle_count, 3)))
    e0 = _energy(model, state)
    solver = Solver(model)
    energies = []
    for _ in range(20):  # 1 s
        solver.simulate(state, control, frames=1)
        energies.append(_energy(model, state))
    drift = np.max(np.abs(np.array(energies) - e0)) / abs(e0 - _energy_floor(model, state))
    assert drift < 0.01


def _energy_floor(model, state):
    """Potential of the centre of mass: energy is judged relative to the motion, not to z = 0."""
    q = state.positions()[0]
    return G * q[:, 2].sum()


def test_free_fall():
    b = SpringMassBuilder()
    b.add_particle([0, 0, 1.0])
    dt, n = 1e-4, 3000
    model = b.finalize(params=SimParams(dt=dt, substeps=n, ground_height=-100.0, **NO_LOSS))
    state = model.state()
    Solver(model).simulate(state, model.control(), frames=1)
    z = state.positions()[0, 0, 2]
    assert z == pytest.approx(1.0 - G * dt**2 * n * (n + 1) / 2, abs=2e-6)  # semi-implicit Euler exactly
    assert z == pytest.approx(1.0 - 0.5 * G * (n * dt) ** 2, rel=2e-3)      # and the continuous law


def test_bounce_height_is_e_squared_h():
    e, h = 0.5, 0.2
    b = SpringMassBuilder()
    b.add_particle([0, 0, h])
    model = b.finalize(params=SimParams(dt=5e-5, substeps=20, ground_elasticity=e, ground_friction=0.0, **NO_LOSS))
    traj = _trajectory(model, model.state(), model.control(), frames=600, substeps=20)
    z = traj[:, 0, 2]
    first_hit = np.argmax(z < 1e-3)
    apex = z[first_hit:first_hit + 300].max()
    assert apex == pytest.approx(e**2 * h, rel=0.03)


@pytest.mark.parametrize("mu", [0.2, 0.5])
def test_sliding_stopping_distance(mu):
    v0 = 1.0
    b = SpringMassBuilder()
    b.add_particle([0, 0, 0.0])
    model = b.finalize(params=SimParams(dt=5e-5, substeps=2000, ground_elasticity=0.0, ground_friction=mu,
                                        **NO_LOSS))
    state = model.state()
    state.set_velocities([[v0, 0, 0]])
    Solver(model).simulate(state, model.control(), frames=int(np.ceil(v0 / (mu * G) / 0.1)) + 1)
    distance = state.positions()[0, 0, 0]
    assert np.abs(state.velocities()[0, 0, :2]).max() < 1e-6  # stopped
    assert distance == pytest.approx(v0**2 / (2 * mu * G), rel=0.02)  # Coulomb: a = mu·g


def _catenary_sag(span, length):
    a = brentq(lambda a: 2 * a * np.sinh(span / (2 * a)) - length, 1e-3, 100.0)
    return a * (np.cosh(span / (2 * a)) - 1)


def test_rope_hanging_from_two_controllers_sags_symmetrically():
    span, length, n = 0.4, 0.5, 26
    b = SpringMassBuilder()
    # particles start on the straight span; springs are longer, so the chain hangs in a catenary
    ids = b.add_particles(np.linspace((0, 0, 1.0), (span, 0, 1.0), n))
    for k in range(n - 1):
        b.add_spring(ids[k], ids[k + 1], stiffness=2e4, rest_length=length / (n - 1))
    for end, x in ((ids[0], 0.0), (ids[-1], span)):
        c = b.add_controller((x, 0, 1.001))  # 1 mm above the end: a controller spring needs a length
        b.attach_controller(c, [end])
    model = b.finalize(params=SimParams(dt=2e-5, substeps=2500, dashpot_damping=2.0, drag_damping=6.0,
                                        controller_Y=2e4, ground_height=-10.0))
    state = model.state()
    Solver(model).simulate(state, model.control(), frames=80)  # 4 s, settles
    q = state.positions()[0]
    assert np.abs(state.velocities()).max() < 1e-2
    mirrored = q[::-1].copy()
    mirrored[:, 0] = span - mirrored[:, 0]
    assert np.abs(q - mirrored).max() < 1e-3                   # symmetric
    assert np.argmin(q[:, 2]) in (n // 2 - 1, n // 2)          # lowest at the middle
    sag = 1.0 - q[:, 2].min()
    assert sag == pytest.approx(_catenary_sag(span, length), rel=0.05)


def test_pinned_particle_holds_its_position():
    """A pin under gravity, pulled by a spring and a controller, pushed by a set velocity and below
    the ground, stays exactly where it is; the free particle beside it falls."""
    b = SpringMassBuilder()
    pin = b.add_particle([0, 0, -0.01], pinned=True)
    free = b.add_particle([0.05, 0, -0.01])
    b.add_spring(pin, free, stiffness=200.0, rest_length=0.03)
    b.attach_controller(b.add_controller([0, 0.02, 0.0]), [pin])
    model = b.finalize(params=SimParams(dt=1e-4, substeps=100, ground_height=0.0))
    state, control = model.state(), model.control()
    state.set_velocities([[0.5, -0.3, 1.0], [0, 0, 0]])
    control.set_controller_velocity([[0.0, 0.3, 0.0]])
    Solver(model).simulate(state, control, frames=10)  # 0.1 s
    q = state.positions()[0]
    np.testing.assert_array_equal(q[pin], model.rest_positions[pin].astype(np.float32))
    np.testing.assert_array_equal(state.velocities()[0, pin], 0.0)
    assert np.linalg.norm(q[free] - model.rest_positions[free]) > 0.01


def _pinned_chain(n, rest, mass, stiffness, **params):
    """``n`` particles of ``mass`` [kg] in a horizontal line at z = 1 m, springs of ``rest`` [m]; particle 0 pinned."""
    b = SpringMassBuilder()
    ids = b.add_particles(np.linspace((0, 0, 1.0), ((n - 1) * rest, 0, 1.0), n), mass=mass)
    for k in range(n - 1):
        b.add_spring(ids[k], ids[k + 1], stiffness=stiffness, rest_length=rest)
    b.pin([ids[0]])
    return b.finalize(params=SimParams(dt=1e-4, ground_height=-10.0, **params))


def test_chain_pinned_at_one_end_swings_down_and_hangs_with_closed_form_stretch():
    n, rest, mass, Y = 11, 0.02, 0.01, 50.0
    model = _pinned_chain(n, rest, mass, Y, substeps=500, dashpot_damping=0.2, drag_damping=10.0)
    state = model.state()
    Solver(model).simulate(state, model.control(), frames=36)  # 1.8 s: released horizontal, settles
    q = state.positions()[0]
    # spring j holds the n − 1 − j particles below it: its stretch is (n − 1 − j)·m·g / (Y/L)
    stretch = (n - 1 - np.arange(n - 1)) * mass * G * rest / Y
    z = 1.0 - np.concatenate([[0.0], np.cumsum(rest + stretch)])
    np.testing.assert_array_equal(q[0], [0.0, 0.0, 1.0])     # the pin did not move
    assert np.abs(q[:, 0]).max() < 1e-4 and np.abs(q[:, 1]).max() < 1e-6  # straight down
    np.testing.assert_allclose(q[:, 2], z, atol=2e-5)          # total stretch 2.2 mm


@pytest.mark.parametrize("convention", ["relative", "phystwin"])
def test_controller_damping_lag(convention):
    """A particle towed at v by a controller spring (no gravity, no drag) settles at f = 0:
    k·e + c·(s − 1)·v = 0, so it trails by e = (1 − s)·c·v·L/Y, s = 1 ("relative") or 0 ("phystwin")."""
    Y, L, c, v = 100.0, 0.1, 20.0, 0.1
    b = SpringMassBuilder()
    b.add_particle([-L, 0, 1.0])
    b.attach_controller(b.add_controller([0, 0, 1.0]), [0])
    model = b.finalize(params=SimParams(dt=2e-4, substeps=100, gravity=(0, 0, 0), controller_Y=Y, dashpot_damping=c,
                                        drag_damping=0.0, controller_damping=convention))
    state, control = model.state(), model.control()
    control.set_controller_velocity([[v, 0, 0]])
    Solver(model).simulate(state, control, frames=50)  # 1 s, ~8 decay times
    lag = state.controller_positions()[0, 0, 0] - state.positions()[0, 0, 0] - L
    # a substep pulls with the controller already moved to the substep's end: v·dt less trail
    expected = (c * v * L / Y if convention == "phystwin" else 0.0) - v * model.params.dt
    assert lag == pytest.approx(expected, abs=2e-6)  # phystwin: 2 mm
    assert state.velocities()[0, 0, 0] == pytest.approx(v, rel=1e-3)
