"""Batched worlds equal single runs; bad input and divergence give errors that name the problem."""

import numpy as np
import pytest

from physflow.sim import BuilderError, SimParams, SimulationDivergedError, Solver, SpringMassBuilder, reference_rope

from sim_helpers import random_spring_system


@pytest.mark.parametrize("mode", ["fused", "eager", "graph"])
def test_batched_worlds_equal_single_runs(mode):
    B = 3
    b, qd0 = random_spring_system(5, objects=1)
    params = SimParams(dt=5e-5, substeps=50, dashpot_damping=5.0, spring_Y_max=3e3, controller_Y=2e3)
    rng = np.random.default_rng(1)
    qd = qd0[None] + rng.normal(0, 0.2, (B,) + qd0.shape)
    cqd = rng.normal(0, 0.3, (B, 1, 3))
    batched = b.finalize(world_count=B, params=params)
    state, control = batched.state(), batched.control()
    state.set_velocities(qd)
    control.set_controller_velocity(cqd)
    Solver(batched, mode=mode).simulate(state, control, frames=2)
    for w in range(B):
        single = b.finalize(params=params)
        s, c = single.state(), single.control()
        s.set_velocities(qd[w])
        c.set_controller_velocity(cqd[w])
        Solver(single, mode=mode).simulate(s, c, frames=2)
        np.testing.assert_allclose(state.positions()[w], s.positions()[0], rtol=0, atol=1e-6)


def test_grasp_attach_and_detach_per_world():
    b = SpringMassBuilder()
    b.add_chain((0, 0, 0.01), (0.2, 0, 0.01), 11)
    b.add_controller((0.0, 0.0, 0.01))
    model = b.finalize(world_count=2, params=SimParams(dt=5e-5, substeps=200))
    state, control = model.state(), model.control()
    assert control.attach(state, controller=0, radius=0.025, world=0) == 2  # particles 0 and 1
    control.set_controller_velocity(np.array([[[0, 0, 0.5]], [[0, 0, 0.5]]]))
    Solver(model).simulate(state, control, frames=3)  # 30 ms up at 0.5 m/s
    z = state.positions()[:, 0, 2]
    assert z[0] > 0.01 + 0.01 and z[1] < 0.011  # only world 0 holds its end
    control.detach(controller=0)
    assert control.attached_particles(0, world=0).size == 0


@pytest.mark.parametrize("make, match", [
    (lambda b: b.add_particles(np.zeros((0, 3))), "empty"),
    (lambda b: b.add_particles([[0, 0, np.nan]]), "non-finite"),
    (lambda b: b.add_particles([[0, 0, 0]], mass=-1.0), "mass"),
    (lambda b: (b.add_particles([[0, 0, 0], [1, 0, 0]]), b.add_spring(0, 1), b.add_spring(1, 0)), "duplicate"),
    (lambda b: (b.add_particles([[0, 0, 0], [0, 0, 0]]), b.add_spring(0, 1)), "rest length"),
    (lambda b: (b.add_particles([[0, 0, 0]]), b.add_spring(0, 3)), "outside"),
    (lambda b: b.finalize(), "no particles"),
    (lambda b: b.add_particles([[0, 0, 0], [1, 0, 0]], pinned=[True]), r"pinned must be a bool or \(2,\) bools"),
    (lambda b: b.add_particles([[0, 0, 0]], pinned=1), "pinned must be a bool"),
    (lambda b: (b.add_particles([[0, 0, 0]]), b.pin([1])), r"pin needs particle indices in \[0, 1\)"),
])
def test_bad_builder_input(make, match):
    with pytest.raises(BuilderError, match=match):
        make(SpringMassBuilder())


def test_bad_dt():
    with pytest.raises(ValueError, match="dt"):
        SimParams(dt=0.0)
    b = SpringMassBuilder()
    b.add_particle([0, 0, 1])
    model = b.finalize()
    with pytest.raises(ValueError, match="dt"):
        Solver(model).step(model.state(), model.state(), model.control(), dt=-1e-3)


def test_divergence_names_particles_frame_and_remedy():
    b = reference_rope(height=0.05)
    model = b.finalize(params=SimParams(dt=2e-3, substeps=50, spring_Y_max=1e5))
    state = model.state()
    q = b.positions()
    q[10] += (0, 0, 0.01)  # a kick for the unstable explicit step to amplify
    state.set_positions(q)
    with pytest.raises(SimulationDivergedError, match=r"frame \d+.*particle.*Reduce dt") as err:
        Solver(model).simulate(state, model.control(), frames=5)
    assert err.value.particles and err.value.frame >= 0


def test_reference_rope_matches_phystwin_size():
    b = reference_rope()
    assert b.particle_count == 432
    assert 5800 <= b.spring_count <= 6400
