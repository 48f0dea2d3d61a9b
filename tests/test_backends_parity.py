"""Every backend computes the physics of the NumPy reference; the gather formulation is deterministic."""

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


def _system(collision: bool):
    """Seed 0, one world, every effect; or seed 1, three worlds (different velocities), no particle collision."""
    seed, worlds = (0, 1) if collision else (1, 3)
    b, qd0 = random_spring_system(seed)
    model = b.finalize("cpu", world_count=worlds, params=every_effect_params(particle_collision=collision))
    rng = np.random.default_rng(seed + 10)
    qd = qd0[None] + rng.normal(0.0, 0.2, (worlds,) + qd0.shape)
    cqd = rng.normal(0.0, 0.3, (worlds, model.controller_count, 3))
    return model, qd, cqd


@pytest.fixture(scope="module")
def systems():
    """Per collision flag: (model, initial velocities, controller velocities, reference q, reference qd)."""
    out = {}
    for collision in (True, False):
        model, qd, cqd = _system(collision)
        q_ref, qd_ref = reference_run(model, model.particle_q.numpy(), qd, cqd, model.control(), SUBSTEPS)
        out[collision] = (model, qd, cqd, q_ref, qd_ref)
    return out


def _run(model, qd, cqd, backend, options, frames=2):
    state, control = model.state(), model.control()
    state.set_velocities(qd)
    control.set_controller_velocity(cqd)
    Solver(model, backend=backend, **options).simulate(state, control, frames=frames, substeps=SUBSTEPS // frames)
    return state


def _rel(a, b):
    return np.linalg.norm(a - b) / np.linalg.norm(b)


@pytest.mark.parametrize("collision, case", [(True, c) for c in WITH_COLLISION] + [(False, c) for c in WITHOUT_COLLISION],
                         ids=[f"collision-{_case_id(c)}" for c in WITH_COLLISION]
                         + [f"no-collision-{_case_id(c)}" for c in WITHOUT_COLLISION])
def test_backend_matches_reference(systems, collision, case):
    model, qd, cqd, q_ref, qd_ref = systems[collision]
    state = _run(model, qd, cqd, *case)
    assert _rel(state.particle_q.numpy(), q_ref) <= 1e-4
    assert _rel(state.particle_qd.numpy(), qd_ref) <= 1e-3
    cq_expected = model.controller_q.numpy() + cqd.reshape(-1, 3) * SUBSTEPS * model.params.dt
    np.testing.assert_allclose(state.controller_q.numpy(), cq_expected, atol=1e-6)
    # the run exercised the effects: it moved, it hit the ground, and some springs are pruned
    assert np.linalg.norm(q_ref - model.particle_q.numpy()) > 1e-3
    assert (state.velocities()[..., 2] > 0).sum() >= 3
    assert (np.exp(model.host_arrays()["spring_log_stiffness"]) <= model.params.spring_Y_min).any()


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
