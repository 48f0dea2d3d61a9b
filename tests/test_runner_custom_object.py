"""Custom objects: spring topology and thinning against counted answers, rigid collision models
against the mesh's geometry, input errors, and the README example end to end."""

import json
import sys
from pathlib import Path

import numpy as np
import pytest
import trimesh

from physflow.sim.objects import (CustomObjectError, connect_springs, deformable_from_points, rigid_from_mesh,
                                    rigid_from_trimesh, thin_points)


def _grid(n: int, spacing: float) -> np.ndarray:
    i, j = np.meshgrid(np.arange(n), np.arange(n), indexing="ij")
    return np.c_[i.ravel(), j.ravel(), np.zeros(n * n)] * spacing


def test_springs_join_grid_neighbours_within_radius():
    pts = _grid(5, 0.01)
    assert len(connect_springs(pts, 0.0105, 12)) == 2 * 5 * 4  # edges only
    assert len(connect_springs(pts, 0.0145, 12)) == 2 * 5 * 4 + 2 * 4 * 4  # plus both diagonals
    # at most max_neighbours nearest per particle: 2 keeps fewer than all 4-neighbour edges of inner points
    capped = connect_springs(pts, 0.0105, 2)
    assert len(capped) < 40 and np.bincount(capped.ravel(), minlength=25).min() >= 1


def test_thinning_keeps_one_point_per_voxel_the_one_nearest_its_centre():
    rng = np.random.default_rng(0)
    cloud = rng.uniform(0, 0.02, size=(2000, 3))
    kept = thin_points(cloud, 0.01)
    # voxel centres at the cloud's lowest corner + k·0.01, k = 0, 1, 2 per axis: 27 voxels
    cells = np.floor((cloud - cloud.min(0)) / 0.01 + 0.5).astype(int)
    centre = cloud.min(0) + cells * 0.01
    expected = []
    for cell in np.unique(cells, axis=0):
        members = np.flatnonzero((cells == cell).all(1))
        expected.append(members[np.argmin(np.linalg.norm(cloud[members] - centre[members], axis=1))])
    assert len(expected) == 27
    np.testing.assert_array_equal(kept, cloud[np.sort(expected)])


@pytest.mark.parametrize("pitch, origin", [(0.01, (0.0, 0.0, 0.0)), (0.01, (0.1234, -0.5, 0.07)),
                                           (0.003, (0.3, 0.3, 0.3)), (0.007, (-1.0, 2.0, 0.5))])
def test_thinning_a_regular_grid_at_its_pitch_keeps_every_point(pitch, origin):
    """Grid points lie on voxel borders of a lattice through the origin, where 0.03/0.01 = 2.9999...
    used to drop every other point; a grid of pitch = spacing must come back whole."""
    i, j, k = np.meshgrid(np.arange(12), np.arange(9), np.arange(7), indexing="ij")
    grid = np.asarray(origin) + np.c_[i.ravel(), j.ravel(), k.ravel()] * pitch
    np.testing.assert_array_equal(thin_points(grid, pitch), grid)
    shifted = grid + np.array([5.0, -3.0, 0.25])  # anywhere in space
    assert len(thin_points(shifted, pitch)) == len(grid)
    # at 3 x the pitch a voxel keeps the grid point at its centre (every third one per axis), the
    # last, part-filled voxel the point nearest its centre: x 0 3 6 9 11, y 0 3 6 8, z 0 3 6
    ijk = np.c_[i.ravel(), j.ravel(), k.ravel()]
    keep = np.isin(ijk[:, 0], [0, 3, 6, 9, 11]) & np.isin(ijk[:, 1], [0, 3, 6, 8]) & np.isin(ijk[:, 2], [0, 3, 6])
    np.testing.assert_array_equal(thin_points(grid, 3 * pitch), grid[keep])


def test_deformable_from_points_builds_the_spring_mass_model():
    soft = deformable_from_points(_grid(4, 0.01), spacing=0.005, spring_radius=0.0105, stiffness=500.0)
    assert soft.particles.shape == (16, 3) and len(soft.springs) == 24
    model = soft.builder.finalize("cpu")
    assert model.particle_count == 16
    with pytest.raises(CustomObjectError, match="have no spring within spring_radius"):
        deformable_from_points(np.array([[0, 0, 0], [0.01, 0, 0], [0.5, 0, 0]]), spacing=0.001,
                               spring_radius=0.02)


def test_deformable_from_mesh_is_the_same_object_each_time(tmp_path):
    """One mesh and seed give one object (the volume's samples are seeded too); its particles fill
    the watertight block, the thinned spacing about the one asked for."""
    from physflow.sim.objects import deformable_from_mesh

    path = tmp_path / "block.obj"
    trimesh.creation.box([0.09, 0.06, 0.035]).export(path)
    a, b = (deformable_from_mesh(path, spacing=0.01, spring_radius=0.018) for _ in range(2))
    np.testing.assert_array_equal(a.particles, b.particles)
    np.testing.assert_array_equal(a.springs, b.springs)
    assert (np.abs(a.particles) <= np.array([0.045, 0.03, 0.0175]) + 1e-9).all()
    inner = (np.abs(a.particles) < np.array([0.035, 0.02, 0.0075])).all(axis=1)
    assert inner.sum() >= 10  # the interior is filled, not only the surface


def test_rigid_primitives_recover_the_boxes():
    a = trimesh.creation.box([0.06, 0.02, 0.04])
    b = trimesh.creation.box([0.02, 0.02, 0.04])
    b.apply_translation([0.1, 0.0, 0.0])
    obj = rigid_from_trimesh(trimesh.util.concatenate([a, b]), collision="primitives")
    halves = sorted(tuple(np.round(np.sort(h), 4)) for _, h, _ in obj.boxes)
    assert halves == [(0.01, 0.01, 0.02), (0.01, 0.02, 0.03)]
    assert np.isclose(obj.vertices[:, 2].min(), 0.0) and np.isclose(obj.height, 0.04)


def test_rigid_convex_decomposition_covers_the_mesh(tmp_path):
    path = tmp_path / "box.obj"
    trimesh.creation.box([0.05, 0.03, 0.02]).export(path)
    obj = rigid_from_mesh(path, collision="convex", max_hulls=2)
    volume = sum(trimesh.Trimesh(v, f).convex_hull.volume for v, f in obj.hulls)
    assert obj.name == "box" and volume == pytest.approx(0.05 * 0.03 * 0.02, rel=0.1)


def test_bad_inputs_name_the_problem(tmp_path):
    with pytest.raises(CustomObjectError, match=r"mesh file not found: .*missing.obj"):
        rigid_from_mesh(tmp_path / "missing.obj")
    with pytest.raises(CustomObjectError, match=r"expected an \(N>=2, 3\) array, got shape \(4, 2\)"):
        deformable_from_points(np.zeros((4, 2)))
    with pytest.raises(CustomObjectError, match="collision must be 'convex' or 'primitives'"):
        rigid_from_trimesh(trimesh.creation.box([0.1, 0.1, 0.1]), collision="spheres")


@pytest.mark.slow
def test_custom_object_example_runs(tmp_path):
    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "examples"))
    try:
        import custom_object as example
    finally:
        sys.path.pop(0)
    results = example.main(["--out", str(tmp_path / "bracket"), "--fast"])
    saved = json.loads((tmp_path / "bracket" / "results.json").read_text())
    assert saved["success"] == results["success"] and saved["task"] == "PhysflowCustomRigid-v1"
    # seed 0 succeeds: the bracket ends within 2 cm of a goal 25 cm from where it started
    # (the example's start (-0.06, -0.10), goal (0.06, 0.12))
    assert results["success"], results["message"]
    assert results["metrics"]["position_error"] <= 0.02
    from physflow.viz.robot_trajectory import RobotTrajectory

    q = RobotTrajectory.load(tmp_path / "bracket" / "robot.npz").joint_positions[:, :7]
    assert (q.max(axis=0) - q.min(axis=0)).max() > 0.2  # the arm moved
