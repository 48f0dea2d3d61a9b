"""Self-collision (``SimParams.self_collision``): two layers of one object dropped onto each other,
a head-on pair of one object against the closed-form impulse, rest neighbours excluded (a sheet
at rest stays at rest), resting contact sinking as PhysTwin's rule lets it, every collision path
against the NumPy reference, validation and refusals."""

import numpy as np
import pytest

from physflow.kernels import reference
from physflow.sim import SimParams, Solver, SpringMassBuilder
from physflow.sim import params as sim_params

from sim_helpers import every_effect_params, random_spring_system, reference_run
from test_sim_physics import _energy

# every backend path that runs particle collision
COLLISION_CASES = [("warp", {"mode": "eager"}), ("warp", {"mode": "graph"}), ("warp-gather", {"mode": "eager"}),
                   ("warp-gather", {"mode": "graph"}), ("taichi", {"mode": "eager"})]
CASE_IDS = [f"{b}-{o['mode']}" for b, o in COLLISION_CASES]
FREE = dict(gravity=(0.0, 0.0, 0.0), drag_damping=0.0, ground_height=-1.0)  # no force but the contact


def _layers(self_collision, *, n=5, pitch=0.01, gap=0.1, collision_dist=0.008, world_count=1, **params):
    """One object: two n x n sheets of unit masses at ``pitch`` [m] (springs within each sheet only),
    the lower lying on the ground, the upper ``gap`` [m] above it, particle for particle."""
    b = SpringMassBuilder()
    grid = np.stack(np.meshgrid(np.arange(n) * pitch, np.arange(n) * pitch, indexing="ij"), -1).reshape(-1, 2)
    low = np.c_[grid, np.zeros(len(grid))]
    b.add_particles(np.r_[low, low + [0.0, 0.0, gap]])
    b.add_springs_from_points(radius=1.5 * pitch, stiffness=3e3)
    p = SimParams(particle_collision=True, self_collision=self_collision, collision_dist=collision_dist, **params)
    return b.finalize("cpu", world_count=world_count, params=p)


def _gap(model, state):
    """Least height [m] of the upper sheet's particles over the lower sheet's ones below them."""
    q = state.positions()[0]
    half = model.particle_count // 2
    return float((q[half:, 2] - q[:half, 2]).min())


def test_layers_dropped_onto_each_other_stay_apart_only_with_self_collision():
    """The upper sheet falls 9.2 cm (1.3 m/s at the impact, after 0.14 s) onto the lower one. With
    self-collision it stops a contact distance above it, bounces and settles there (measured:
    9.0 mm at the impact, 7.7 mm at 0.3 s; the contact distance is 8 mm); without, it falls
    through to the ground (0.7 mm at the impact, 0 at the end)."""
    gaps = {}
    for on in (True, False):
        model = _layers(on, substeps=100)
        state, solver = model.state(), Solver(model)
        gaps[on] = []
        for _ in range(60):  # 0.3 s in frames of 5 ms
            solver.simulate(state, model.control(), frames=1)
            gaps[on].append(_gap(model, state))
    d = 0.008
    assert min(gaps[True]) >= 0.9 * d and gaps[True][-1] <= 1.05 * d
    assert min(gaps[False]) < 1e-3


def _pair(self_collision, *, rest_apart=0.1, friction=0.3, pinned=False):
    """Two particles of one object, ``rest_apart`` [m] apart in the rest shape, set 1.5 cm apart
    and moving head-on with a sideways part; gravity and drag off."""
    b = SpringMassBuilder()
    b.add_particles([[0.0, 0.0, 0.5], [rest_apart, 0.0, 0.5]], pinned=np.array([False, pinned]))
    model = b.finalize("cpu", params=SimParams(particle_collision=True, self_collision=self_collision,
                                               collision_dist=0.02, object_elasticity=0.7, object_friction=friction,
                                               **FREE))
    x = np.array([[0.0, 0.0, 0.5], [0.012, 0.009, 0.5]])  # 1.5 cm apart along n = (0.8, 0.6, 0)
    v = np.array([[1.0, 0.3, 0.2], [0.0, 0.0, 0.0] if pinned else [-1.0, 0.0, 0.0]])
    return model, x, v


def _closed_form(x, v, e, mu, share=0.5):
    """Δv_i = s·((1+e)·u_n − (a − 1)·u_t), a = max(0, 1 − μ(1+e)|u_n|/|u_t|), u = v_j − v_i."""
    n = (x[1] - x[0]) / np.linalg.norm(x[1] - x[0])
    u = v[1] - v[0]
    un = np.dot(u, n) * n
    ut = u - un
    a = max(0.0, 1.0 - mu * (1.0 + e) * np.linalg.norm(un) / np.linalg.norm(ut))
    return share * ((1.0 + e) * un - (a - 1.0) * ut), a


def _one_substep(model, x, v, case):
    """Velocities (2,3) after one substep from (x, v): the reference (case None) or a backend."""
    if case is None:
        empty = np.zeros((0, 3))
        return reference.step(x, v, empty, empty, np.zeros(0, np.int32), np.zeros(0), model.host_arrays(),
                              model.params)[1]
    state = model.state()
    state.set_positions(x)
    state.set_velocities(v)
    Solver(model, backend=case[0], **case[1]).simulate(state, model.control(), frames=1, substeps=1)
    return state.velocities()[0].astype(np.float64)


@pytest.mark.parametrize("case", [None] + COLLISION_CASES, ids=["reference"] + CASE_IDS)
def test_head_on_pair_of_one_object_gets_the_closed_form_impulse(case):
    """Both a sliding (μ = 0.15: a = 0.54) and a sticking (μ = 0.5: a = 0) contact, and a pinned
    partner (a = 0.39; the free particle takes the whole impulse); excluded pairs and
    self_collision off leave the velocities as they were."""
    for mu, pinned in ((0.15, False), (0.5, False), (0.15, True)):
        model, x, v = _pair(True, friction=mu, pinned=pinned)
        dv, a = _closed_form(x, v, 0.7, mu, share=1.0 if pinned else 0.5)
        assert (0.3 < a < 0.6) if mu == 0.15 else a == 0.0
        expected = np.array([v[0] + dv, [0.0, 0.0, 0.0] if pinned else v[1] - dv])
        np.testing.assert_allclose(_one_substep(model, x, v, case), expected, atol=1e-6)
    for model, x, v in (_pair(False), _pair(True, rest_apart=0.039)):  # off; rest distance < 2 x 2 cm
        np.testing.assert_allclose(_one_substep(model, x, v, case), v, atol=1e-7)


def _sheet(self_collision, **params):
    """A 6 x 6 cloth grid at a 1 cm pitch (structural, shear, bending springs) lying on the ground:
    every neighbour within the contact distance (PhysTwin's 2 cm)."""
    b = SpringMassBuilder()
    b.add_cloth_grid((0.0, 0.0, 0.0), (0.05, 0.05), (6, 6), stiffness=3e3)
    p = SimParams(particle_collision=True, self_collision=self_collision, collision_dist=0.02, substeps=100,
                  **params)
    return b.finalize("cpu", params=p)


def _run_sheet(model, velocities, frames=20):
    state, solver = model.state(), Solver(model)
    state.set_velocities(velocities)
    energies = [_energy(model, state)]
    for _ in range(frames):  # 0.1 s in frames of 5 ms
        solver.simulate(state, model.control(), frames=1)
        energies.append(_energy(model, state))
    return state, np.array(energies)


def test_rest_neighbours_are_excluded_so_a_sheet_at_rest_stays_at_rest(monkeypatch):
    """At rest on the ground it stays put; shaken (0.2 m/s per particle) it never gains energy and
    moves bit for bit as without self-collision: every pair within 2 cm is closer than 4 cm at
    rest. Guard: with the exclusion off (factor 0) the same shaken sheet collides with itself."""
    still, _ = _run_sheet(_sheet(True), np.zeros((36, 3)))
    np.testing.assert_allclose(still.positions()[0], _sheet(True).rest_positions, atol=1e-6)
    assert np.abs(still.velocities()).max() < 1e-3
    shake = np.random.default_rng(0).normal(0.0, 0.2, (36, 3))
    on, energies = _run_sheet(_sheet(True), shake)
    off, _ = _run_sheet(_sheet(False), shake)
    np.testing.assert_array_equal(on.positions(), off.positions())
    assert np.diff(energies).max() <= 1e-6 * energies[0]
    monkeypatch.setattr(sim_params, "SELF_COLLISION_REST_FACTOR", 0.0)
    unexcluded, _ = _run_sheet(_sheet(True), shake)
    assert np.abs(unexcluded.positions() - off.positions()).max() > 1e-4


def test_resting_layers_sink_as_phystwins_approach_threshold_lets_them():
    """A known limit of PhysTwin's rule (kept here): a pair collides only while (x_j − x_i)·u <
    −1e-4 m²/s, so a layer resting on another under gravity may approach at up to 1e-4/|x_j − x_i|
    m/s (1.3 cm/s at 8 mm) unchecked and sinks into it: from 7.9 mm apart the upper sheet is
    measured 7.6 mm above the lower one after 0.05 s, 4.6 mm after 0.4 s and through it after
    0.6 s (without self-collision: through after 0.1 s). A folded cloth's layers at rest merge
    the same way."""
    model = _layers(True, substeps=1000)  # built 10 cm apart, then laid 7.9 mm apart
    state, solver = model.state(), Solver(model)
    state.set_positions(model.rest_positions - [0.0, 0.0, 0.1 - 0.0079] * (np.arange(50) >= 25)[:, None])
    gaps = []
    for _ in range(12):  # 0.6 s
        solver.simulate(state, model.control(), frames=1)
        gaps.append(_gap(model, state))
    assert 0.007 < gaps[0] < 0.0079 and 0.004 < gaps[7] < 0.005 and gaps[-1] < 1e-3
    assert all(np.diff(gaps) < 0)


@pytest.fixture(scope="module")
def parity_systems():
    """(model, velocities, controller velocities, reference q, qd): the every-effect system of the
    cross-backend tests (two objects, pins, a controller, the ground), each object squeezed by
    velocities towards its centre (150/s, up to 5 m/s) so that particles far apart at rest meet,
    and two worlds of the two layers meeting at 1.2 m/s, both with self-collision; 200 substeps."""
    b, qd0 = random_spring_system(0, pinned=3)
    mixed = b.finalize("cpu", params=every_effect_params(self_collision=True))
    x, obj = mixed.rest_positions, mixed.host_arrays()["particle_object"]
    centre = np.array([x[obj == o].mean(0) for o in obj])
    qd0 = qd0 + 150.0 * (centre - x)
    cqd = np.random.default_rng(10).normal(0.0, 0.3, (1, mixed.controller_count, 3))
    layers = _layers(True, n=4, gap=0.018, world_count=2)  # 1 cm from contact, rest distance >= 2 x 8 mm
    down = np.zeros((2, layers.particle_count, 3))
    down[:, 16:] = [[[0.1, 0.0, -1.3]], [[0.0, -0.2, -1.2]]]
    out = {}
    for name, model, qd, c in (("mixed", mixed, qd0[None], cqd), ("layers", layers, down, np.zeros((2, 0, 3)))):
        q, v = reference_run(model, model.particle_q.numpy(), qd, c, model.control(), 200)
        out[name] = (model, qd, c, q, v)
    return out


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def test_parity_systems_exercise_self_collision(parity_systems):
    """Guard: self-collision changes the reference result of both by far more than the tolerance."""
    for name, (model, qd, cqd, q_ref, _) in parity_systems.items():
        model.params = model.params.replace(self_collision=False)
        try:
            q_off = reference_run(model, model.particle_q.numpy(), qd, cqd, model.control(), 200)[0]
        finally:
            model.params = model.params.replace(self_collision=True)
        assert _rel(q_off, q_ref) > 10 * 1e-4, name


@pytest.mark.parametrize("system", ["mixed", "layers"])
@pytest.mark.parametrize("case", COLLISION_CASES, ids=CASE_IDS)
def test_backend_matches_reference_with_self_collision(parity_systems, system, case):
    model, qd, cqd, q_ref, qd_ref = parity_systems[system]
    state, control = model.state(), model.control()
    state.set_velocities(qd)
    if model.controller_count:
        control.set_controller_velocity(cqd)
    # the backends' candidate grid is rebuilt once per frame (PhysTwin's rule): frames of 1 ms
    # keep it complete at these speeds (frames of 5 ms miss pairs the reference finds: 4 %)
    Solver(model, backend=case[0], **case[1]).simulate(state, control, frames=10, substeps=20)
    assert _rel(state.particle_q.numpy(), q_ref) <= 1e-4  # the cross-backend parity tolerance
    assert _rel(state.particle_qd.numpy(), qd_ref) <= 1e-3


def test_self_collision_is_validated_and_refused_where_collision_is_not_run():
    with pytest.raises(ValueError, match=r"SimParams.self_collision = True needs particle_collision=True"):
        SimParams(self_collision=True)
    with pytest.raises(ValueError, match=r"SimParams.self_collision = 'yes' must be a bool"):
        SimParams(particle_collision=True, self_collision="yes")
    model = _layers(True)
    names = r"SimParams.particle_collision=True and SimParams.self_collision=True"
    for backend, options in (("warp", {"mode": "fused"}), ("warp", {"mode": "tiled"}), ("taichi", {"mode": "gather"}),
                             ("taichi", {"mode": "lanes"}), ("taichi", {"mode": "ranges"}), ("newton", {})):
        with pytest.raises(ValueError, match=rf"^(the )?{backend} .*\({names}\)"):
            Solver(model, backend=backend, **options)
    assert model.params.self_collision_rest_dist == pytest.approx(2 * 0.008)
