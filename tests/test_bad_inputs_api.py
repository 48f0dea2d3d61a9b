"""The Python API with bad input: IK, the spring-mass builder, grasping and normals, configs built
in Python. Each case raises an error whose message names the argument and what is wrong with it."""

from __future__ import annotations

import numpy as np
import pytest

from physflow.plan.rigid.grasp import PANDA_HAND, check_cloud, complete_by_symmetry, estimate_normals, sample_grasps
from physflow.sim import BuilderError, SimParams, SpringMassBuilder


@pytest.fixture(scope="module")
def ik():
    from physflow.plan.rigid.ik import IKSolver
    from physflow.plan.rigid.kinematics import panda_chain

    return IKSolver(panda_chain())


def _reachable():
    pose = np.eye(4)
    pose[:3, :3] = np.diag([1.0, -1.0, -1.0])  # pointing down
    pose[:3, 3] = [0.45, 0.0, 0.3]
    return pose


def _spoiled(kind: str) -> np.ndarray:
    pose = _reachable()
    if kind == "nan":
        pose[1, 3] = np.nan
    elif kind == "scaled":
        pose[:3, :3] *= 1.1
    elif kind == "mirrored":
        pose[:3, 0] *= -1.0
    elif kind == "last_row":
        pose[3] = [0.0, 0.0, 0.1, 1.0]
    return pose


IK_CASES = {
    "nan": r"IKSolver\.solve: target: the pose has non-finite entries \(NaN or inf\)",
    "scaled": r"IKSolver\.solve: target: the rotation is not a rotation \(\|R R\^T - I\| = 2\.10e-01, det 1\.3310\)",
    "mirrored": r"IKSolver\.solve: target: the rotation is not a rotation \(.*det -1\.0000\)",
    "last_row": r"IKSolver\.solve: target: the last row must be 0 0 0 1, got \[0\.0, 0\.0, 0\.1, 1\.0\]",
}


@pytest.mark.parametrize("case", sorted(IK_CASES))
def test_ik_refuses_targets_that_are_not_rigid_transforms(ik, case):
    with pytest.raises(ValueError, match=IK_CASES[case]):
        ik.solve(_spoiled(case))


def test_ik_refuses_a_wrong_shape_and_bad_seeds(ik):
    with pytest.raises(ValueError, match=r"target: expected a \(4,4\) pose, got shape \(3, 4\)"):
        ik.solve(_reachable()[:3])
    seed = np.zeros(ik.chain.dof)
    seed[2] = np.nan
    with pytest.raises(ValueError, match=r"seeds\[0\] must be 7 finite joint values"):
        ik.solve(_reachable(), seeds=seed[None])


def test_ik_still_solves_a_valid_target(ik):
    result = ik.solve(_reachable())
    assert np.linalg.norm(ik.chain.fk(result.q)[:3, 3] - _reachable()[:3, 3]) < 1e-3


def _chain_builder():
    b = SpringMassBuilder()
    b.add_chain((0.0, 0.0, 0.05), (0.1, 0.0, 0.05), 5)
    return b


def test_controller_on_a_listed_particle_is_refused():
    b = _chain_builder()
    b.attach_controller(b.add_controller((0.0, 0.0, 0.05)), [0])
    with pytest.raises(BuilderError, match=r"controller 0 at \[0\.0, 0\.0, 0\.05\] lies on particle 0 \(0\.00e\+00 m apart, "
                                           r"< 0\.0001 m\): a controller spring needs a length"):
        b.finalize()


def test_controller_on_a_particle_within_its_radius_is_refused():
    b = _chain_builder()
    b.attach_controller(b.add_controller((0.05 + 2e-5, 0.0, 0.05)), radius=0.03)
    with pytest.raises(BuilderError, match=r"lies on particle 2 \(2\.00e-05 m apart"):
        b.finalize()


def test_controller_beside_a_particle_gets_its_distance_as_rest_length():
    b = _chain_builder()
    b.attach_controller(b.add_controller((0.0, 0.0, 0.051)), [0])
    model = b.finalize(params=SimParams())
    rest = model._attach_rest0[model._attach_particle0 >= 0]
    np.testing.assert_allclose(rest, [1e-3], rtol=1e-6)  # float32 on the device


def _cube_cloud():
    g = np.linspace(-0.02, 0.02, 9)
    x, y = np.meshgrid(g, g)
    top = np.c_[x.ravel(), y.ravel(), np.full(x.size, 0.04)]
    side = np.c_[x.ravel(), np.full(x.size, -0.02), (y.ravel() + 0.02)]
    return np.vstack([top, side])


CLOUD_CASES = {
    "empty": (np.zeros((0, 3)), r"points: the cloud is empty \(0 points\)"),
    "nan": (np.where(np.arange(162)[:, None] == 7, np.nan, _cube_cloud()),
            r"points: 1 of 162 points are not finite \(first at row 7: \[nan, nan, nan\]\)"),
    "flat": (np.zeros(6), r"points: expected an \(N, 3\) array of points \[m\], got shape \(6,\)"),
}


@pytest.mark.parametrize("case", sorted(CLOUD_CASES))
def test_estimate_normals_names_a_bad_cloud(case):
    points, pattern = CLOUD_CASES[case]
    with pytest.raises(ValueError, match=r"estimate_normals: " + pattern):
        estimate_normals(points, np.array([0.5, 0.0, 0.5]))


def test_estimate_normals_needs_a_finite_camera():
    with pytest.raises(ValueError, match=r"estimate_normals: camera_position must be 3 finite numbers \[m\], got \[nan"):
        estimate_normals(_cube_cloud(), np.array([np.nan, 0.0, 0.5]))


def test_grasping_names_nan_and_empty_clouds():
    pts = _cube_cloud()
    nrm = np.tile([0.0, 0.0, 1.0], (len(pts), 1))
    bad = nrm.copy()
    bad[3] = np.inf
    with pytest.raises(ValueError, match=r"sample_grasps: normals: 1 of 162 points are not finite \(first at row 3"):
        sample_grasps(pts, bad, PANDA_HAND)
    with pytest.raises(ValueError, match=r"sample_grasps: points: the cloud is empty"):
        sample_grasps(np.zeros((0, 3)), np.zeros((0, 3)), PANDA_HAND)
    with pytest.raises(ValueError, match=r"complete_by_symmetry: points: 1 of 162 points are not finite"):
        complete_by_symmetry(np.where(np.arange(162)[:, None] == 0, np.nan, pts), nrm)
    with pytest.raises(ValueError, match=r"complete_by_symmetry: normals \(3, 3\) must match points \(162, 3\)"):
        complete_by_symmetry(pts, nrm[:3])


def test_check_cloud_passes_a_good_cloud_through():
    pts = _cube_cloud()
    np.testing.assert_array_equal(check_cloud(pts.tolist(), "x"), pts)


def test_custom_object_config_with_a_key_its_executor_ignores():
    from physflow.run.config import ConfigError
    from physflow.run.custom import run_custom_rigid

    with pytest.raises(ConfigError, match=r"<config>: rigid\.mirror_cloud: applies only with rigid\.executor: ee"):
        run_custom_rigid(None, start=(0.0, 0.0, 0.0), goal=(0.1, 0.0, 0.0, 0.0), config={"rigid": {"mirror_cloud": False}})


def test_python_config_types_are_strict():
    from physflow.run.config import ConfigError, validate_config

    with pytest.raises(ConfigError, match=r"<config>: seed: Input should be a valid integer \(got True\)"):
        validate_config({"task": "PhysflowPlaceCup-v1", "seed": True})
    with pytest.raises(ConfigError, match=r"<config>: flow\.implausible\.0: Input should be 'through_table', 'jump' or "
                                          r"'wrong_way' \(got 'teleport'\)"):
        validate_config({"task": "PhysflowPlaceCup-v1", "flow": {"implausible": ["teleport"]}})
    cfg = validate_config({"task": "PhysflowPlaceCup-v1", "flow": {"implausible": ["jump"], "fps": 12}})
    assert cfg.flow.implausible == ("jump",) and cfg.flow.fps == 12.0  # lists and ints still coerced
