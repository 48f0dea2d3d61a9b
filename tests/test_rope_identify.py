"""The rope twin identified from sensed clouds of a probe (physflow.run.rope_identify)."""

import numpy as np
import pytest

from physflow.run import rope_identify as ri
from physflow.run.rope_probe import TRAIN_PROBE, ProbeRecord, probe_path
from physflow.run.rope_sensing import TWIN_SPACING, TWIN_VALUES

FPS = 20.0


def _recorded_probe(values: dict, waypoints=TRAIN_PROBE, seed: int = 0):
    """A twin-structured plant with hidden ``values`` probed along ``waypoints`` by the 8-point
    gripper, seen by three noisy depth sensors: (twin at the defaults, its ProbeRecord, the
    plant's particles each frame)."""
    from physflow.tasks.rope_coupling import RopeConfig, RopeCoupling
    from physflow.tasks.rope_sensors import Occluder, sensor_clouds, sensors_around
    from physflow.tasks.volumetric_rope import RopeGeometry, build_hidden_rope

    geometry = RopeGeometry(spacing=TWIN_SPACING, jitter=0.0)
    floor = geometry.particle_radius
    plant = build_hidden_rope(values, geometry=geometry, ground_height=floor)
    twin = build_hidden_rope(TWIN_VALUES, geometry=geometry, ground_height=floor)
    coupling = RopeCoupling(RopeConfig(), hidden=plant)
    grip = np.eye(4)
    grip[:3, 3] = plant.centreline[0] + [0.005, 0.0, 0.0]
    coupling.reset(plant.points, grip)
    assert coupling.grasp() > 0
    sensors = sensors_around((0.0, 0.0, 0.0))
    rng = np.random.default_rng(seed)
    start = grip[:3, 3].copy()
    out = np.array([[-1.0, 0, 0], [0, -1.0, 0], [0, 0, 1.0]])  # end 0 of a rope along +x points to -x
    path = probe_path(waypoints, int(round(max(w[0] for w in waypoints) * FPS)) + 1, FPS) @ out
    grips, clouds, truth = [], [], []
    for k, d in enumerate(path):
        grip = grip.copy()
        grip[:3, 3] = start + d
        if k:
            coupling.advance(grip, 1.0 / FPS)
        x = coupling.positions().astype(np.float64)
        grips.append(grip)
        truth.append(x)
        clouds.append(sensor_clouds(x, sensors, particle_radius=geometry.particle_radius, rng=rng,
                                    occluders=[Occluder(tuple(grip[:3, 3]), 0.03)]))
    record = ProbeRecord(FPS, np.array(grips), clouds, np.array(truth[:1]).repeat(len(path), 0), end=0)
    return twin, record, np.array(truth)


HIDDEN = {**TWIN_VALUES, "spring_Y": 8e3, "dashpot_damping": 40.0, "drag_damping": 1.2, "ground_friction": 0.7}


@pytest.mark.slow
def test_identification_recovers_hidden_globals_from_sensed_clouds():
    """Stiffness and friction from three noisy partial clouds per frame of a 2.2 s probe,
    starting at PhysTwin's defaults (Y 3.75x, friction 0.43x the hidden values)."""
    twin, record, truth = _recorded_probe(HIDDEN)
    fit = ri.identify_twin(twin, record, grasp_radius=0.02)
    err = {k: fit.values[k] / HIDDEN[k] - 1 for k in ri.IDENTIFIED}
    print(fit.record(), err)
    assert fit.history[-1] < fit.history[0]
    assert max(abs(e) for e in err.values()) < 0.25, err
    before = ri.predict(twin, record, {k: TWIN_VALUES[k] for k in ri.IDENTIFIED}, grasp_radius=0.02)
    after = ri.predict(twin, record, fit.values, grasp_radius=0.02)
    gap = [1e3 * np.linalg.norm(p - truth, axis=2).mean() for p in (before, after)]
    print("mean distance to the plant [mm], default / identified:", gap)
    assert gap[1] < 0.5 * gap[0]


def test_probe_path_is_linear_between_waypoints_and_held_after():
    path = probe_path(((0.0, (0, 0, 0)), (0.5, (0.1, 0, 0.05)), (1.0, (0.1, 0.2, 0.05))), 31, 20.0)
    assert path.shape == (31, 3)
    np.testing.assert_allclose(path[5], [0.05, 0.0, 0.025])  # t = 0.25 s
    np.testing.assert_allclose(path[15], [0.1, 0.1, 0.05])  # t = 0.75 s
    np.testing.assert_allclose(path[20:], np.tile([0.1, 0.2, 0.05], (11, 1)))


def test_prediction_error_is_orientation_free_and_per_horizon():
    line = np.c_[np.linspace(0.0, 0.04, 5), np.zeros(5), np.zeros(5)]  # evenly spaced: resampling keeps it
    truth = line[None] + np.linspace(0.0, 0.1, 61)[:, None, None] * [0.0, 1.0, 0.5]
    weights = np.eye(5)
    shifted = truth.copy()
    shifted[1:21] += [0.002, 0.0, 0.0]  # 2 mm off for the first second, 0 after
    err = ri.prediction_error(shifted, weights, truth[:, ::-1], fps=20.0)
    np.testing.assert_allclose(err["1s"], (2.0, 2.0))
    np.testing.assert_allclose(err["3s"], (2.0 / 3.0, 2.0))
