"""The Warp kernels compute exactly the physics of the NumPy reference."""

import numpy as np
import pytest

from physflow.sim import Solver

from sim_helpers import every_effect_params, random_spring_system, reference_run

MODES_WITH_COLLISION = ["eager", "graph"]


def _run_warp(model, qd0, cqd, mode, substeps):
    state, control = model.state(), model.control()
    state.set_velocities(qd0)
    control.set_controller_velocity(cqd)
    Solver(model, mode=mode).simulate(state, control, frames=1, substeps=substeps)
    return state, control


def _rel_error(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("seed", [0, 1])
@pytest.mark.parametrize("mode", MODES_WITH_COLLISION)
def test_warp_matches_reference_every_effect(seed, mode):
    b, qd0 = random_spring_system(seed)
    model = b.finalize("cpu", params=every_effect_params())
    cqd = np.array([[0.2, -0.1, 0.3]])
    state, control = _run_warp(model, qd0, cqd, mode, 100)
    q_ref, qd_ref = reference_run(model, model.particle_q.numpy(), qd0, cqd, control, 100)
    assert _rel_error(state.particle_q.numpy(), q_ref) <= 1e-5
    assert _rel_error(state.particle_qd.numpy(), qd_ref) <= 1e-4
    # the system really exercised its effects: some springs pruned, ground and particle contacts
    assert (np.exp(model.host_arrays()["spring_log_stiffness"]) <= model.params.spring_Y_min).any()
    assert np.linalg.norm(q_ref - model.particle_q.numpy()) > 1e-3


@pytest.mark.parametrize("seed", [2, 3])
def test_fused_frame_matches_reference(seed):
    b, qd0 = random_spring_system(seed)
    model = b.finalize("cpu", params=every_effect_params(particle_collision=False))
    cqd = np.array([[-0.3, 0.1, 0.2]])
    state, control = _run_warp(model, qd0, cqd, "fused", 100)
    q_ref, _ = reference_run(model, model.particle_q.numpy(), qd0, cqd, control, 100)
    assert _rel_error(state.particle_q.numpy(), q_ref) <= 1e-5


def test_ground_contacts_happen_in_reference_system():
    """Guard: the parity systems reach the ground, so the ground branch is compared too."""
    b, qd0 = random_spring_system(0)
    model = b.finalize("cpu", params=every_effect_params())
    state, _ = _run_warp(model, qd0, np.zeros((1, 3)), "eager", 100)
    assert (state.positions()[0, :, 2] < 2e-3).sum() >= 3
    assert (state.velocities()[0, :, 2] > 0).sum() >= 3  # bounced


def test_particle_collisions_happen_in_reference_system():
    """Guard: particles of the two objects do collide in the parity systems."""
    b, qd0 = random_spring_system(0)
    on = _run_warp(b.finalize("cpu", params=every_effect_params()), qd0, np.zeros((1, 3)), "eager", 100)[0]
    off = _run_warp(b.finalize("cpu", params=every_effect_params(particle_collision=False)), qd0,
                    np.zeros((1, 3)), "eager", 100)[0]
    assert np.abs(on.positions() - off.positions()).max() > 1e-4


def test_phystwin_controller_damping_drops_exactly_the_controller_velocity_term():
    """f(relative) − f(phystwin) = Σ over a particle's controller springs of c·((v_c·d)·d), d = unit(x_c − x_i)."""
    from physflow.kernels import reference

    b, qd = random_spring_system(4)
    model = b.finalize("cpu", params=every_effect_params(particle_collision=False))
    control = model.control()
    q = model.particle_q.numpy().astype(np.float64)
    cq = model.controller_q.numpy().astype(np.float64)
    cqd = np.array([[0.4, -0.2, 0.7]])
    ap, ar = control.attach_particle.numpy(), control.attach_rest.numpy().astype(np.float64)
    c, N = model.params.dashpot_damping, model.particle_count
    forces = {}
    for scale in (1.0, 0.0):
        f = np.zeros_like(q)
        reference.eval_controller_springs(q, qd, cq, cqd, ap, ar, 2e3, c, scale, N, 1, f)
        forces[scale] = f
    expected = np.zeros_like(q)
    for p in ap[ap >= 0]:
        d = (cq[0] - q[p]) / np.linalg.norm(cq[0] - q[p])
        expected[p] += c * np.dot(cqd[0], d) * d
    assert (ap >= 0).sum() >= 3 and np.abs(expected).max() > 0.1
    np.testing.assert_allclose(forces[1.0] - forces[0.0], expected, rtol=1e-12, atol=1e-12)
    assert model.params.controller_velocity_scale == 1.0
    assert model.params.replace(controller_damping="phystwin").controller_velocity_scale == 0.0
    with pytest.raises(ValueError, match=r"SimParams.controller_damping = 'zero' must be one of \('relative', 'phystwin'\)"):
        model.params.replace(controller_damping="zero")
