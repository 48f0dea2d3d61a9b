"""Identification inputs and outputs: bad observations raise clear errors; the fitted file round-trips."""

import numpy as np
import pytest

from physflow.sim import SimParams
from physflow.sim.identify import IdentifyConfig, check_gradient_backend, identify, simulate_path
from physflow.sim.identify.io import IdentifiedFormatError, IdentifiedModel
from physflow.sim.identify.loss import MotionObservation, ObservationError
from physflow.sim.identify.params import ParamRange, ParamSpace
from physflow.sim.identify.synthetic import rope_problem

PARAMS = SimParams(dt=2.5e-4, substeps=128, dashpot_damping=50.0, drag_damping=1.5, ground_friction=0.5,
                   ground_elasticity=0.3, controller_Y=1e4)


@pytest.fixture(scope="module")
def problem():
    return rope_problem(count=10, frames=6, params=PARAMS)


def _obs(problem, **changes):
    o = problem.train
    fields = dict(points=o.points, visible=o.visible, controller_points=o.controller_points, fps=o.fps)
    fields.update(changes)
    return MotionObservation(**fields)


def test_mismatched_shapes_are_named(problem):
    o = problem.train
    with pytest.raises(ObservationError, match="visible must have shape"):
        _obs(problem, visible=o.visible[:, :-1])
    with pytest.raises(ObservationError, match="controller_points must have shape"):
        _obs(problem, controller_points=o.controller_points[:-1])
    with pytest.raises(ObservationError, match=r"points must have shape \(T, K, 3\)"):
        _obs(problem, points=o.points[..., :2])
    short = _obs(problem, points=o.points[:, :-1], visible=o.visible[:, :-1])
    with pytest.raises(ObservationError, match="pass tracked_particles"):
        short.check_model(problem.builder.positions(), 1, PARAMS.frame_dt)
    with pytest.raises(ObservationError, match="controllers"):
        o.check_model(problem.builder.positions(), 2, PARAMS.frame_dt)
    with pytest.raises(ObservationError, match="fps"):
        o.check_model(problem.builder.positions(), 1, 2 * PARAMS.frame_dt)
    moved = o.points.copy()
    moved[0] += 0.2
    with pytest.raises(ObservationError, match="rest pose must be the first observed frame"):
        _obs(problem, points=moved).check_model(problem.builder.positions(), 1, PARAMS.frame_dt)


def test_all_invisible_and_nans_are_refused(problem):
    o = problem.train
    with pytest.raises(ObservationError, match="all tracked points are invisible"):
        _obs(problem, visible=np.zeros_like(o.visible))
    nan = o.points.copy()
    nan[3, 4, 1] = np.nan
    with pytest.raises(ObservationError, match="frame 3, point 4"):
        _obs(problem, points=nan)
    hidden = o.visible.copy()
    hidden[3, 4] = False
    assert np.isfinite(_obs(problem, points=nan, visible=hidden).points).all()  # masked NaNs are fine
    bad_ctrl = o.controller_points.copy()
    bad_ctrl[2, 0, 0] = np.inf
    with pytest.raises(ObservationError, match="controller_points contains non-finite"):
        _obs(problem, controller_points=bad_ctrl)
    with pytest.raises(ObservationError, match="clouds must hold one cloud per frame"):
        _obs(problem, clouds=[o.points[0]])


def test_backends_without_gradients_are_refused():
    for name in ("taichi", "newton"):
        with pytest.raises(NotImplementedError, match="has no gradients"):
            check_gradient_backend(name)
    check_gradient_backend("warp")


def test_bad_space_and_config_are_named(problem):
    with pytest.raises(ValueError, match="not searchable"):
        ParamRange("gravity", 0.0, 1.0)
    with pytest.raises(ValueError, match="log range needs low > 0"):
        ParamRange("drag_damping", 0.0, 1.0, log=True)
    with pytest.raises(ValueError, match="step_every"):
        IdentifyConfig(step_every="never")
    with pytest.raises(ValueError, match="cannot be fitted by gradient"):
        IdentifyConfig(stage2_globals=("collision_dist",))
    space = ParamSpace(["spring_Y"])
    with pytest.raises(ValueError, match="spring_Y_max"):
        identify(problem.builder, problem.train, params=PARAMS.replace(spring_Y_max=1e3), space=space,
                 initial={"spring_Y": 500.0}, config=IdentifyConfig(cma_iterations=0, adam_epochs=0))
    with pytest.raises(ValueError, match="rebuild="):
        identify(problem.builder, problem.train, params=PARAMS, space=ParamSpace(["object_radius"]),
                 initial={"object_radius": 0.02}, config=IdentifyConfig(cma_iterations=0, adam_epochs=0))
    with pytest.raises(ValueError, match="outside its search range"):
        identify(problem.builder, problem.train, params=PARAMS, space=space, initial={"spring_Y": 1e7},
                 config=IdentifyConfig(cma_iterations=0, adam_epochs=0))


def test_identified_file_round_trips_and_simulates_the_same(problem, tmp_path):
    space = ParamSpace([ParamRange("spring_Y", 1e2, 3e4, log=True), "drag_damping"])
    result = identify(problem.guess_builder(3e3), problem.train, params=PARAMS, space=space,
                      initial={"spring_Y": 3e3, "drag_damping": 2.0},
                      config=IdentifyConfig(cma_iterations=2, cma_population=4, adam_epochs=1, adam_lr=1e-2))
    assert len(result.info["stage1_history"]) == 3 and len(result.info["stage2_history"]) == 1
    path = result.save(tmp_path / "twin.npz")
    loaded = IdentifiedModel.load(path)
    np.testing.assert_array_equal(loaded.spring_log_stiffness, result.spring_log_stiffness)
    assert loaded.params == result.params and loaded.fitted == pytest.approx(result.fitted)
    a = simulate_path(result.finalize(controllers=True), problem.heldout.controller_points)
    b = simulate_path(loaded.finalize(controllers=True), problem.heldout.controller_points)
    np.testing.assert_array_equal(a, b)
    assert loaded.finalize(world_count=3).world_count == 3  # what the MPC instantiates
    with np.load(path) as data:
        arrays = {k: data[k] for k in data.files if k != "spring_rest_length"}
    np.savez(tmp_path / "broken.npz", **arrays)
    with pytest.raises(IdentifiedFormatError, match="spring_rest_length"):
        IdentifiedModel.load(tmp_path / "broken.npz")


def test_identified_file_keeps_pins_and_reads_files_without_them(problem, tmp_path):
    builder = problem.guess_builder(3e3)
    builder.pin([0, 3])
    model = builder.finalize("cpu", params=PARAMS.replace(controller_damping="phystwin"))
    twin = IdentifiedModel.from_model(model)
    np.testing.assert_array_equal(np.flatnonzero(twin.pinned), [0, 3])
    np.testing.assert_array_equal(twin.mass, model.particle_mass)  # finite: a pin keeps its mass
    loaded = IdentifiedModel.load(twin.save(tmp_path / "pinned.npz"))
    assert loaded.params.controller_damping == "phystwin"
    rebuilt = loaded.finalize()
    np.testing.assert_array_equal(rebuilt.particle_inv_mass.numpy()[[0, 3]], 0.0)
    assert (rebuilt.particle_inv_mass.numpy()[[1, 2]] > 0).all()
    with np.load(tmp_path / "pinned.npz") as data:  # a file written before pins existed
        arrays = {k: data[k] for k in data.files if k != "pinned"}
    np.savez(tmp_path / "old.npz", **arrays)
    assert not IdentifiedModel.load(tmp_path / "old.npz").pinned.any()
    with pytest.raises(IdentifiedFormatError, match=r"IdentifiedModel.pinned: expected \(10,\) bool"):
        IdentifiedModel(**{**{f: getattr(twin, f) for f in twin.__dataclass_fields__}, "pinned": np.zeros(3, bool)})
