"""State estimation of the hidden volumetric rope from three noisy, partial, gripper-occluded
clouds, with a mis-identified twin's prediction as the prior: measured against the recorded
true motion, and against the prediction alone."""

import numpy as np
import pytest

from physflow.plan.deformable.state_estimate import CloudStateEstimator, EstimatorSettings, surface_particles
from physflow.sim import SimParams, Solver, SpringMassBuilder
from physflow.sim.identify.synthetic import waypoint_path
from physflow.tasks.rope_sensors import Occluder, sensor_clouds, sensors_around
from physflow.tasks.volumetric_rope import draw_hidden_rope

# drag the right end along the table, then lift it 10 cm (time [s], displacement [m])
DRAG = [(0.0, (0, 0, 0)), (0.1, (0, 0, 0)), (0.5, (-0.05, 0.12, 0.0)), (0.8, (-0.08, 0.15, 0.10)),
        (1.0, (-0.08, 0.15, 0.10))]
FRAMES = 31
GRIPPER = 0.03  # occluder radius [m]


def _gripped(builder, grip, params):
    c = builder.add_controller(grip)
    builder.attach_controller(c, radius=0.015, max_neighbours=40)
    return builder.finalize("cpu", params=params)


@pytest.fixture(scope="module")
def recording():
    """The hidden rope of seed 0 dragged by one controller point for 1 s: truth per frame."""
    rope = draw_hidden_rope(0)
    grip = np.array([rope.geometry.length / 2, 0.0, 2 * rope.geometry.radius + 0.004])
    model = _gripped(rope.builder(), grip, rope.params)
    path = waypoint_path(DRAG, grip, FRAMES, model.params.frame_dt)[:, 0]
    state, control, solver = model.state(), model.control(), Solver(model)
    truth = [rope.points.copy()]
    for t in range(1, FRAMES):
        control.set_controller_velocity(((path[t] - path[t - 1]) / model.params.frame_dt)[None])
        solver.simulate(state, control, frames=1)
        state.set_controller_positions(path[t][None])
        truth.append(state.positions()[0])
    return rope, grip, path, np.array(truth), model.params.frame_dt


def _estimator(rope, frame_dt, initial):
    settings = EstimatorSettings(particle_radius=rope.geometry.particle_radius, floor=rope.params.ground_height)
    return CloudStateEstimator(rope.points, rope.springs, frame_dt=frame_dt, settings=settings, initial=initial)


def _clouds(points, sensors, grip_at, rng):
    return sensor_clouds(points, sensors, particle_radius=0.0035, rng=rng, occluders=[Occluder(tuple(grip_at), GRIPPER)])


def test_sensors_see_a_partial_noisy_cloud_on_the_rope_surface(recording):
    rope, _, path, truth, _ = recording
    sensors = sensors_around((0.0, 0.0, 0.0))
    clouds = _clouds(truth[-1], sensors, path[-1], np.random.default_rng(0))
    assert len(clouds) == 3 and all(200 < len(c) < 3000 for c in clouds)
    fused = np.concatenate(clouds)
    gap = np.min(np.linalg.norm(fused[:, None] - truth[-1][None], axis=2), axis=1) - rope.geometry.particle_radius
    assert np.median(np.abs(gap)) < 1.5e-3 and np.mean(np.abs(gap) > 4e-3) < 0.03  # on the surface, few outliers
    held = np.linalg.norm(truth[-1] - path[-1], axis=1) < GRIPPER - rope.geometry.particle_radius
    assert held.sum() > 5 and np.linalg.norm(fused - path[-1], axis=1).min() > GRIPPER - 3e-3  # hidden by the gripper
    assert surface_particles(rope.points, rope.geometry.particle_radius)[0].sum() < rope.particle_count - 30


def test_estimate_tracks_the_recorded_motion_within_a_few_mm(recording):
    """Prior: a twin with the right topology but PhysTwin's default globals and uniform Y = 3e4 N
    at 1 kg per particle (the hidden rope: Y ~ 9.5e3 N scattered, 0.67 kg, other damping and
    friction), stepped one frame from the last estimate. Measured: estimate mean 1.9 mm, max
    11.1 mm over all 456 particles and 30 frames (the worst under the gripper, unseen); each
    step's prediction 3.0 / 12.6 mm; velocities 31 mm/s off at a mean speed of 105 mm/s. (The
    same twin run open loop, without estimation, drifts to 6.9 mm mean, 38.6 mm max.)"""
    rope, grip, path, truth, frame_dt = recording
    twin_builder = SpringMassBuilder()
    twin_builder.add_particles(rope.points)
    for i, j in rope.springs:
        twin_builder.add_spring(int(i), int(j), stiffness=3e4)
    twin = _gripped(twin_builder, grip, SimParams(ground_height=rope.params.ground_height))
    state, control, solver = twin.state(), twin.control(), Solver(twin)
    sensors = sensors_around((0.0, 0.0, 0.0))
    eyes = [s.position for s in sensors]
    rng = np.random.default_rng(1)
    estimator = _estimator(rope, frame_dt, truth[0])
    x, v = truth[0].copy(), np.zeros_like(truth[0])
    est_err, pred_err, speeds, vel_err = [], [], [], []
    for t in range(1, FRAMES):
        state.set_positions(x)
        state.set_velocities(v)
        state.set_controller_positions(path[t - 1][None])
        control.set_controller_velocity(((path[t] - path[t - 1]) / frame_dt)[None])
        solver.simulate(state, control, frames=1)
        prediction = state.positions()[0]
        estimate = estimator.update(prediction, _clouds(truth[t], sensors, path[t], rng), eyes)
        x, v = estimate.positions, estimate.velocities
        est_err.append(np.linalg.norm(x - truth[t], axis=1))
        pred_err.append(np.linalg.norm(prediction - truth[t], axis=1))
        true_v = (truth[t] - truth[t - 1]) / frame_dt
        vel_err.append(np.linalg.norm(v - true_v, axis=1).mean())
        speeds.append(np.linalg.norm(true_v, axis=1).mean())
    est_err, pred_err = np.array(est_err), np.array(pred_err)
    print(f"estimate mean {est_err.mean():.4f} max {est_err.max():.4f}; prediction mean {pred_err.mean():.4f} "
          f"max {pred_err.max():.4f}; velocity error {np.mean(vel_err):.4f} vs speed {np.mean(speeds):.4f} m/s")
    assert est_err.mean() <= 3e-3 and est_err.max() <= 12e-3, (est_err.mean(), est_err.max())
    assert est_err.mean() < 0.8 * pred_err.mean()  # each step's registration improves on its prior
    # velocities from successive estimates: the mean over the last frame, errors below the speed
    assert np.mean(vel_err) < 0.75 * np.mean(speeds), (np.mean(vel_err), np.mean(speeds))


def test_estimate_beats_a_perturbed_prediction(recording):
    """A smooth ~5 mm perturbation (in x, y and z, varying along the rope) of the true state as
    the prior, on three frames. Measured: 4.9 mm -> 1.2, 2.4, 1.2 mm mean. What remains is mostly
    sliding along the rope, which a uniform tube shows only at its ends and bends."""
    rope, _, path, truth, frame_dt = recording
    sensors = sensors_around((0.0, 0.0, 0.0))
    eyes = [s.position for s in sensors]
    rng = np.random.default_rng(2)
    for t in (10, 20, 30):
        s = rope.axial
        shift = np.c_[0.003 * np.sin(15 * s + t), 0.004 * np.cos(11 * s), 0.002 * np.sin(7 * s) + 0.002]
        prediction = truth[t] + shift
        estimator = _estimator(rope, frame_dt, None)
        estimate = estimator.update(prediction, _clouds(truth[t], sensors, path[t], rng), eyes)
        before = np.linalg.norm(prediction - truth[t], axis=1)
        after = np.linalg.norm(estimate.positions - truth[t], axis=1)
        print(f"frame {t}: prediction {before.mean():.4f} -> estimate {after.mean():.4f} m (max {after.max():.4f})")
        assert after.mean() < 0.6 * before.mean(), (t, before.mean(), after.mean())
        np.testing.assert_array_equal(estimate.velocities, 0.0)  # no earlier estimate: at rest
