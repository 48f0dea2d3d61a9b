"""The tiled frame kernel (the GPU fast path) computes the physics of the NumPy reference.

Runs on CPU: with one lane per block (Warp's default) and with cooperative fibers
(``wp.config.enable_cpu_blocks``), which run the block barriers and shared-memory atomics of the
CUDA path, with block sizes that leave some threads idle and give threads several particles.
"""

import numpy as np
import pytest
import warp as wp

from physflow.kernels.warp.tiled import build_spring_slots, default_block_dim
from physflow.sim import SimParams, Solver, SpringMassBuilder

from sim_helpers import every_effect_params, random_spring_system, reference_run

WORLDS = 3


def _rel_error(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


def _system(seed, controllers=2, pinned=0, damping="relative"):
    """With ``pinned`` pins (see ``random_spring_system``); PhysTwin's damping gets a strong
    dashpot and fast controllers, so that leaving out c·v_c shows far above the tolerance."""
    b, qd0 = random_spring_system(seed, controllers=controllers, pinned=pinned)
    phystwin = damping == "phystwin"
    params = every_effect_params(particle_collision=False, controller_damping=damping,
                                 dashpot_damping=60.0 if phystwin else 5.0)
    model = b.finalize("cpu", world_count=WORLDS, params=params)
    cqd = np.random.default_rng(seed).normal(0.0, 1.0 if phystwin else 0.3, size=(WORLDS, controllers, 3))
    return model, qd0, cqd


def _run_tiled(model, qd0, cqd, substeps, frames=1, **options):
    state, control = model.state(), model.control()
    state.set_velocities(qd0)
    control.set_controller_velocity(cqd)
    Solver(model, mode="tiled", **options).simulate(state, control, frames=frames, substeps=substeps)
    return state, control


def _reference(model, qd0, cqd, control, substeps):
    q0 = np.tile(model.rest_positions, (WORLDS, 1))
    return reference_run(model, q0, np.tile(qd0, (WORLDS, 1)), cqd, control, substeps)


@pytest.mark.parametrize("multiple", [2, 4])
def test_spring_slots_list_every_spring_from_both_ends(multiple):
    rng = np.random.default_rng(0)
    n = 30
    pairs = {tuple(sorted(rng.choice(n, 2, replace=False))) for _ in range(80)}
    springs = np.array(sorted(pairs), dtype=np.int32)
    slot_spring, slot_other, degree = build_spring_slots(springs, n, multiple)
    assert slot_spring.shape == slot_other.shape == (slot_spring.shape[0], n)
    assert (degree % multiple == 0).all()
    for i in range(n):
        ids = slot_spring[:degree[i], i]
        real = ids[ids >= 0]
        expected = np.nonzero((springs == i).any(axis=1))[0]
        assert sorted(real.tolist()) == expected.tolist()
        others = slot_other[:len(real), i]
        assert (np.diff(others) > 0).all()  # sorted by the other end
        assert all(i in springs[s] and o in springs[s] and o != i for s, o in zip(real, others))
        assert (slot_other[len(real):, i] == i).all()  # padding: the zero-force spring (i, i)
        assert len(real) <= degree[i] < len(real) + multiple


@pytest.mark.parametrize("seed, pinned, damping", [(0, 0, "relative"), (3, 3, "phystwin")],
                         ids=["seed0", "seed3-pinned-phystwin-damping"])
def test_tiled_matches_reference_every_effect(seed, pinned, damping):
    """Springs (some pruned), two controllers with per-world velocities, drag and ground hits;
    pinned particles (one held by a controller) and PhysTwin's controller damping."""
    model, qd0, cqd = _system(seed, pinned=pinned, damping=damping)
    substeps = 101  # odd: the final state sits in the second tile buffer
    state, control = _run_tiled(model, qd0, cqd, substeps)
    q_ref, qd_ref = _reference(model, qd0, cqd, control, substeps)
    assert _rel_error(state.particle_q.numpy(), q_ref) <= 1e-5
    assert _rel_error(state.particle_qd.numpy(), qd_ref) <= 1e-4
    cq_ref = model.controller_q.numpy() + cqd.reshape(-1, 3) * model.params.dt * substeps
    np.testing.assert_allclose(state.controller_q.numpy(), cq_ref, atol=1e-6)
    pins = np.tile(model.particle_pinned, WORLDS)
    assert pins.sum() == WORLDS * (pinned + 1 if pinned else 0)
    np.testing.assert_array_equal(state.particle_q.numpy()[pins], model.particle_q.numpy()[pins])
    if damping == "phystwin":  # the convention matters here: the relative one gives another answer
        relative = model.params.replace(controller_damping="relative")
        twin = random_spring_system(seed, controllers=2, pinned=pinned)[0].finalize("cpu", world_count=WORLDS,
                                                                                     params=relative)
        q_relative, _ = _reference(twin, qd0, cqd, twin.control(), substeps)
        assert _rel_error(q_relative, q_ref) > 1e-3
    # the system exercised its effects: pruned springs, ground contacts, worlds that differ
    assert (np.exp(model.host_arrays()["spring_log_stiffness"]) <= model.params.spring_Y_min).any()
    b, _ = random_spring_system(seed, controllers=2)
    no_ground = b.finalize("cpu", world_count=WORLDS,
                           params=every_effect_params(particle_collision=False, ground_height=-1.0))
    q_free, _ = _reference(no_ground, qd0, cqd, control, substeps)
    assert np.abs(q_free - q_ref).max() > 1e-4
    assert np.abs(state.positions()[0] - state.positions()[1]).max() > 1e-4


def test_cooperative_blocks_run_the_same_kernel(monkeypatch):
    """Fibers with real barriers: several particles per thread (block 7 for 40 particles), idle
    lanes (block 64), two threads per particle (split 2, with an idle seventh lane), and the
    controller atomics where two controllers hold one particle."""
    model, qd0, cqd = _system(3, pinned=3, damping="phystwin")
    attached = model.control().attach_particle.numpy().reshape(WORLDS, 2, -1)[0]
    assert np.intersect1d(attached[0][attached[0] >= 0], attached[1][attached[1] >= 0]).size >= 1
    one_lane, _ = _run_tiled(model, qd0, cqd, 50, frames=2)
    monkeypatch.setattr(wp.config, "enable_cpu_blocks", True)
    assert default_block_dim("cpu", model.particle_count) == 64
    for block_dim, width, split in [(7, 6, 1), (64, 7, 1), (7, 7, 2)]:
        state, control = _run_tiled(model, qd0, cqd, 50, frames=2, block_dim=block_dim, row_width=width,
                                    split=split)
        np.testing.assert_allclose(state.particle_q.numpy(), one_lane.particle_q.numpy(), rtol=0, atol=1e-6)
        q_ref, _ = _reference(model, qd0, cqd, control, 100)
        assert _rel_error(state.particle_q.numpy(), q_ref) <= 1e-5


def test_pruned_springs_free_fall_with_drag_closed_form():
    """Every spring pruned, ground far below: v_n = g·dt·a·(1 − aⁿ)/(1 − a), a = exp(−dt·drag)."""
    b = SpringMassBuilder()
    b.add_chain((0.0, 0.0, 1.0), (0.1, 0.0, 1.0), 6, stiffness=50.0)
    params = SimParams(dt=1e-3, substeps=40, drag_damping=2.0, spring_Y_min=100.0, ground_height=-100.0)
    model = b.finalize("cpu", world_count=2, params=params)
    state, control = model.state(), model.control()
    Solver(model, mode="tiled").simulate(state, control, frames=1)
    a = np.exp(-params.dt * params.drag_damping)
    n = params.substeps
    vz = -9.8 * params.dt * a * (1 - a ** n) / (1 - a)
    np.testing.assert_allclose(state.velocities()[:, :, 2], vz, rtol=1e-5)
    np.testing.assert_allclose(state.velocities()[:, :, :2], 0.0, atol=1e-7)


def test_tiled_rejects_what_it_cannot_run():
    model, _, _ = _system(2)
    with pytest.raises(ValueError, match="particle collision"):
        b, _ = random_spring_system(0)
        Solver(b.finalize("cpu", params=every_effect_params()), mode="tiled")
    with pytest.raises(ValueError, match="block_dim must lie"):
        Solver(model, mode="tiled", block_dim=2048)
    with pytest.raises(ValueError, match="split must be 1 or 2"):
        Solver(model, mode="tiled", split=3)
    with pytest.raises(ValueError, match="row_width"):
        Solver(model, mode="tiled", row_width=5)
    with pytest.raises(ValueError, match="apply to mode='tiled' only"):
        Solver(model, mode="fused", block_dim=64)
