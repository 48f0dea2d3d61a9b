"""Stage-2 gradients: the taped frame matches the solver's forward run and central finite differences."""

import numpy as np
import pytest

from physflow.sim import SimParams
from physflow.sim.identify import frame_targets, simulate_path
from physflow.sim.identify.loss import LossWeights
from physflow.sim.identify.synthetic import rope_problem
from physflow.sim.identify.tape import FrameTape

# the ground lies far below: stick-slip contact is not differentiable, so the check avoids it
PARAMS = SimParams(dt=2.5e-4, substeps=128, dashpot_damping=100.0, drag_damping=1.5, ground_friction=0.5,
                   ground_elasticity=0.3, controller_Y=1e4, ground_height=-1.0)


@pytest.fixture(scope="module")
def small_rope():
    """A 12-particle rope (5x stiffer far half) hanging from the moving controller; a guess with Y = 3e3."""
    problem = rope_problem(count=12, frames=16, params=PARAMS, halves_ratio=5.0)
    guess = problem.guess_builder(3e3).finalize("cpu", params=PARAMS)
    return problem, guess


def _advance(tape, model, path, frames):
    """Positions/velocities after ``frames`` frames of the taped stepper (not recorded), and the frame before."""
    q = model.rest_positions.copy()
    qd = np.zeros_like(q)
    q_prev = q.copy()
    for t in range(frames):
        tape.run(q, qd, path[t:t + 2], record=False)
        q, qd, q_prev = tape.final_state()
    return q, qd, q_prev


def test_taped_frames_match_the_solver(small_rope):
    problem, guess = small_rope
    path = problem.train.controller_points
    reference = simulate_path(guess, path)
    tape = FrameTape(guess, guess.control(), guess.spring_log_stiffness.numpy(), frames=3)
    q, qd = guess.rest_positions.copy(), np.zeros((guess.particle_count, 3))
    for t in range(0, 15, 3):
        tape.run(q, qd, path[t:t + 4], record=False)
        q, qd, _ = tape.final_state()
        np.testing.assert_allclose(q, reference[t + 3], atol=2e-5)
    assert np.abs(reference[-1] - reference[0]).max() > 0.05  # the rope did move


def test_taped_frames_honour_pins_and_phystwin_controller_damping(small_rope):
    """The taped stepper with the rope's far end pinned and PhysTwin's controller damping follows the
    solver with the same settings, and those settings change the motion."""
    problem, _ = small_rope
    path = problem.train.controller_points
    builder = problem.guess_builder(3e3)
    far_end = builder.particle_count - 1
    builder.pin([far_end])
    model = builder.finalize("cpu", params=PARAMS.replace(controller_damping="phystwin"))
    reference = simulate_path(model, path[:7])
    tape = FrameTape(model, model.control(), model.spring_log_stiffness.numpy(), frames=3)
    q, qd = model.rest_positions.copy(), np.zeros((model.particle_count, 3))
    for t in (0, 3):
        tape.run(q, qd, path[t:t + 4], record=False)
        q, qd, _ = tape.final_state()
        np.testing.assert_allclose(q, reference[t + 3], atol=2e-5)
    np.testing.assert_allclose(q[far_end], model.rest_positions[far_end], atol=1e-7)
    free = simulate_path(problem.guess_builder(3e3).finalize("cpu", params=PARAMS), path[:7])
    assert np.abs(free[-1] - reference[-1]).max() > 1e-2
    builder.pin([far_end])
    relative = simulate_path(builder.finalize("cpu", params=PARAMS), path[:4])
    assert np.abs(relative[3] - reference[3]).max() > 5e-5  # well above the 2e-5 the tape is held to


@pytest.mark.parametrize("window", [1, 2])
def test_log_stiffness_gradient_matches_central_differences(small_rope, window):
    problem, guess = small_rope
    obs = problem.train
    path = obs.controller_points
    log_y = np.full(guess.spring_count, np.log(3e3))
    tape = FrameTape(guess, guess.control(), log_y, frames=window)
    t = 10  # the rope swings under the dragged end: every spring is stretched
    q, qd, q_prev = _advance(tape, guess, path, t)
    idx = np.arange(guess.particle_count)
    targets = [frame_targets(obs, idx, t + f, LossWeights(acceleration=0.01), guess.device) for f in range(window)]

    def loss(values, record=False):
        tape.log_stiffness.assign(values.astype(np.float32))
        tape.set_history(q_prev)
        return tape.run(q, qd, path[t:t + window + 1], targets, record=record)

    assert loss(log_y, record=True) > 0
    grad, _ = tape.backward()
    checked = np.argsort(-np.abs(grad))[:4]
    eps = 0.05
    for s in checked:
        step = np.zeros_like(log_y)
        step[s] = eps
        fd = (loss(log_y + step) - loss(log_y - step)) / (2 * eps)
        assert abs(grad[s] - fd) <= 1e-2 * abs(fd), f"spring {s}: tape {grad[s]:.6g} vs central FD {fd:.6g}"


def test_drag_gradient_sign_and_size(small_rope):
    """The drag rate enters every substep smoothly; its taped gradient matches finite differences in the air."""
    problem, guess = small_rope
    obs = problem.train
    path = obs.controller_points
    tape = FrameTape(guess, guess.control(), np.full(guess.spring_count, np.log(3e3)),
                     (100.0, 4.5, 0.3, 0.5))
    t = 10
    q, qd, q_prev = _advance(tape, guess, path, t)
    targets = [frame_targets(obs, np.arange(guess.particle_count), t, LossWeights(acceleration=0.0), guess.device)]
    tape.set_history(q_prev)
    tape.run(q, qd, path[t:t + 2], targets)
    _, grad = tape.backward()

    def loss(drag):
        tape.globals.assign(np.array([100.0, drag, 0.3, 0.5], dtype=np.float32))
        return tape.run(q, qd, path[t:t + 2], targets, record=False)

    fd = (loss(4.5 * 1.05) - loss(4.5 / 1.05)) / (4.5 * 1.05 - 4.5 / 1.05)
    assert np.sign(grad[1]) == np.sign(fd) and abs(grad[1] - fd) <= 0.2 * abs(fd)
