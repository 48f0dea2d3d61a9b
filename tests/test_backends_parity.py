"""Every backend computes the physics of the NumPy reference; the gather formulation is deterministic.

The systems pin particles (one held by the controller, some touching the other object) and are
run with both controller-damping conventions ("relative" and PhysTwin's).
"""

import os
import types

import numpy as np
import pytest

from physflow.sim import Solver

from sim_helpers import every_effect_params, random_spring_system, reference_run

SUBSTEPS = 200
RANGES_THREADS = min(2, os.cpu_count() or 1)  # the default is one thread per 128 particles: name two
# (backend, options): with particle collision on (every effect) and off (backends or modes without it)
WITH_COLLISION = [("warp", {"mode": "eager"}), ("warp-gather", {"mode": "eager"}), ("warp-gather", {"mode": "graph"}),
                  ("taichi", {"mode": "eager"})]
WITHOUT_COLLISION = [("warp", {"mode": "fused"}), ("warp-gather", {}), ("taichi", {"mode": "lanes"}),
                     ("taichi", {"mode": "lanes", "lanes": 2}), ("taichi", {"mode": "gather"}),
                     ("taichi", {"mode": "ranges", "threads": RANGES_THREADS}), ("taichi", {"mode": "ranges"}),
                     ("newton", {"mode": "graph"}), ("newton", {"mode": "eager"})]


def _case_id(case):
    name, options = case
    return "-".join([name] + [f"{k}={v}" for k, v in options.items()])


PHYSTWIN = "phystwin"  # the no-collision system with PhysTwin's controller damping


def _system(kind):
    """True: seed 0, one world, every effect; False: seed 1, three worlds (different velocities), no
    particle collision; PHYSTWIN: that one with the controller's velocity left out of its damping."""
    collision = kind is True
    seed, worlds = (0, 1) if collision else (1, 3)
    b, qd0 = random_spring_system(seed, pinned=3)
    # PhysTwin's damping differs from the relative one by c·v_c: a strong dashpot and a fast
    # controller make that difference far larger than the parity tolerance
    phystwin = kind == PHYSTWIN
    params = every_effect_params(particle_collision=collision, controller_damping="phystwin" if phystwin else "relative",
                                 dashpot_damping=60.0 if phystwin else 5.0)
    model = b.finalize("cpu", world_count=worlds, params=params)
    rng = np.random.default_rng(seed + 10)
    qd = qd0[None] + rng.normal(0.0, 0.2, (worlds,) + qd0.shape)
    cqd = rng.normal(0.0, 1.0 if phystwin else 0.3, (worlds, model.controller_count, 3))
    return model, qd, cqd


@pytest.fixture(scope="module")
def systems():
    """Per kind: (model, initial velocities, controller velocities, reference q, reference qd)."""
    out = {}
    for kind in (True, False, PHYSTWIN):
        model, qd, cqd = _system(kind)
        q_ref, qd_ref = reference_run(model, model.particle_q.numpy(), qd, cqd, model.control(), SUBSTEPS)
        out[kind] = (model, qd, cqd, q_ref, qd_ref)
    return out


def _run(model, qd, cqd, backend, options, frames=2):
    state, control = model.state(), model.control()
    state.set_velocities(qd)
    control.set_controller_velocity(cqd)
    Solver(model, backend=backend, **options).simulate(state, control, frames=frames, substeps=SUBSTEPS // frames)
    return state


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


CASES = ([(True, c) for c in WITH_COLLISION] + [(False, c) for c in WITHOUT_COLLISION]
         + [(PHYSTWIN, c) for c in WITH_COLLISION + WITHOUT_COLLISION])
CASE_IDS = ([f"collision-{_case_id(c)}" for c in WITH_COLLISION] + [f"no-collision-{_case_id(c)}" for c in WITHOUT_COLLISION]
            + [f"phystwin-damping-{_case_id(c)}" for c in WITH_COLLISION + WITHOUT_COLLISION])


@pytest.mark.parametrize("kind, case", CASES, ids=CASE_IDS)
def test_backend_matches_reference(systems, kind, case):
    model, qd, cqd, q_ref, qd_ref = systems[kind]
    state = _run(model, qd, cqd, *case)
    assert _rel(state.particle_q.numpy(), q_ref) <= 1e-4
    assert _rel(state.particle_qd.numpy(), qd_ref) <= 1e-3
    cq_expected = model.controller_q.numpy() + cqd.reshape(-1, 3) * SUBSTEPS * model.params.dt
    np.testing.assert_allclose(state.controller_q.numpy(), cq_expected, atol=1e-6)
    # pinned particles stay exactly where they started, at rest, whatever their initial velocity
    pinned = np.tile(model.particle_pinned, model.world_count)
    np.testing.assert_array_equal(state.particle_q.numpy()[pinned], model.particle_q.numpy()[pinned])
    np.testing.assert_array_equal(state.particle_qd.numpy()[pinned], 0.0)
    # the run exercised the effects: it moved, it hit the ground, and some springs are pruned
    assert np.linalg.norm(q_ref - model.particle_q.numpy()) > 1e-3
    assert (state.velocities()[..., 2] > 0).sum() >= 3
    assert (np.exp(model.host_arrays()["spring_log_stiffness"]) <= model.params.spring_Y_min).any()


def test_parity_systems_exercise_pins_and_both_dampings(systems):
    """Guard: the pins and the damping convention change the reference result, so parity tests them."""
    model, qd, cqd, q_ref, _ = systems[True]
    host = model.host_arrays()
    pinned = host["particle_pinned"]
    assert pinned.sum() == 4 and (qd[0][pinned] != 0).all()
    held = model.control().attached_particles(0)
    assert pinned[held].any() and not pinned[held].all()  # the controller pulls on a pin and on free particles
    q0 = model.rest_positions
    other = host["particle_object"] != host["particle_object"][pinned][0]
    gaps = np.linalg.norm(q0[pinned][:, None] - q0[other][None], axis=2)
    assert (gaps < model.params.collision_dist).sum() >= 3  # pins start in contact with the other object
    unpinned = random_spring_system(0)[0].finalize("cpu", params=model.params)
    free = reference_run(unpinned, q0, qd, cqd, unpinned.control(), SUBSTEPS)[0]
    assert np.abs(free - q_ref).max() > 1e-3
    model, qd, cqd, q_phystwin, _ = systems[PHYSTWIN]
    relative = model.params.replace(controller_damping="relative")
    twin = random_spring_system(1, pinned=3)[0].finalize("cpu", world_count=model.world_count, params=relative)
    q_relative = reference_run(twin, twin.particle_q.numpy(), qd, cqd, twin.control(), SUBSTEPS)[0]
    assert _rel(q_relative, q_phystwin) > 10 * 1e-4  # ten times the parity tolerance


def test_gather_agrees_with_scatter(systems):
    model, qd, cqd, _, _ = systems[True]
    scatter = _run(model, qd, cqd, "warp", {"mode": "eager"}).particle_q.numpy()
    gather = _run(model, qd, cqd, "warp-gather", {}).particle_q.numpy()
    assert _rel(gather, scatter) <= 1e-5


@pytest.mark.parametrize("collision, case", [(True, ("warp-gather", {"mode": "eager"})),
                                             (False, ("warp-gather", {"mode": "graph"})),
                                             (False, ("taichi", {"mode": "lanes"})),
                                             (False, ("taichi", {"mode": "gather"})),
                                             (False, ("taichi", {"mode": "ranges", "threads": RANGES_THREADS}))],
                         ids=["warp-gather-collision", "warp-gather-graph", "taichi-lanes", "taichi-gather",
                              "taichi-ranges"])
def test_deterministic_backends_repeat_bit_for_bit(systems, collision, case):
    model, qd, cqd, _, _ = systems[collision]
    first = _run(model, qd, cqd, *case)
    second = _run(model, qd, cqd, *case)
    assert np.array_equal(first.particle_q.numpy(), second.particle_q.numpy())
    assert np.array_equal(first.particle_qd.numpy(), second.particle_qd.numpy())


def test_taichi_ranges_bits_do_not_depend_on_the_threads(systems):
    """The ranges of mode "ranges" give the same bits on two threads, on one, and cut into launches."""
    from physflow.sim.backends.taichi import init_taichi

    model, qd, cqd, _, _ = systems[False]
    init_taichi(model.device)
    import taichi as ti

    threads = min(RANGES_THREADS, ti.lang.impl.current_cfg().cpu_max_num_threads)
    runs = []
    for probe in (False, True):
        solver = Solver(model, backend="taichi", mode="ranges", threads=threads)
        ranges = solver.backend._ranges
        if probe:  # launches of 64 substeps, alternating one thread and `threads` threads
            ranges._plan = lambda n: [(1 + (k % 2) * (threads - 1), min(64, n - 64 * k)) for k in range(-(-n // 64))]
        else:
            ranges._plan = lambda n: [(threads, n)]
        state, control = model.state(), model.control()
        state.set_velocities(qd)
        control.set_controller_velocity(cqd)
        solver.simulate(state, control, frames=1, substeps=SUBSTEPS)
        runs.append(state.particle_q.numpy())
    assert np.array_equal(runs[0], runs[1])


def test_step_equals_one_substep_frame(systems):
    """``step`` (one substep, state_in -> state_out) matches a frame of one substep on every backend."""
    model, qd, cqd, _, _ = systems[False]
    for backend, options in [("warp-gather", {}), ("taichi", {}), ("taichi", {"mode": "ranges"}), ("newton", {})]:
        solver = Solver(model, backend=backend, **options)
        a, out, control = model.state(), model.state(), model.control()
        a.set_velocities(qd)
        control.set_controller_velocity(cqd)
        b = a.copy()
        solver.step(a, out, control)
        solver.simulate(b, control, frames=1, substeps=1)
        np.testing.assert_allclose(out.particle_q.numpy(), b.particle_q.numpy(), rtol=0, atol=1e-7)
        np.testing.assert_allclose(out.controller_q.numpy(), b.controller_q.numpy(), rtol=0, atol=1e-7)


def test_taichi_refuses_a_second_arch():
    from physflow.sim.backends.taichi import init_taichi

    assert init_taichi(types.SimpleNamespace(is_cuda=False, ordinal=0)) == "cpu"
    with pytest.raises(RuntimeError, match="already initialised on 'cpu'.*cannot also run on 'cuda'"):
        init_taichi(types.SimpleNamespace(is_cuda=True, ordinal=0))
    with pytest.raises(ValueError, match="first visible GPU"):
        init_taichi(types.SimpleNamespace(is_cuda=True, ordinal=1))


@pytest.mark.parametrize("backend, options, match", [
    ("taichi", {"mode": "lanes"}, "particle collision"),
    ("taichi", {"mode": "fast"}, "unknown taichi mode"),
    ("taichi", {"mode": "lanes", "lanes": 3}, "lanes=3"),
    ("taichi", {"mode": "lanes", "threads": 2}, "threads=2 needs mode='ranges'"),
    ("taichi", {"mode": "ranges"}, "particle collision"),
    ("warp-gather", {"mode": "fused"}, "unknown warp-gather mode"),
    ("newton", {}, "particle-particle collision"),
])
def test_bad_backend_options_name_the_problem(systems, backend, options, match):
    model = systems[True][0]
    with pytest.raises(ValueError, match=match):
        Solver(model, backend=backend, **options)


def test_newton_rejects_bad_solver_and_mode(systems):
    model = systems[False][0]
    with pytest.raises(ValueError, match="unknown newton solver 'rk4'"):
        Solver(model, backend="newton", solver="rk4")
    with pytest.raises(ValueError, match="mode 'graph' is not available for solver 'xpbd'"):
        Solver(model, backend="newton", solver="xpbd", mode="graph")
