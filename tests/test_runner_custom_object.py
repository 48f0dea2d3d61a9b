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


def test_thinning_keeps_one_point_per_voxel():
    rng = np.random.default_rng(0)
    cloud = rng.uniform(0, 0.02, size=(2000, 3))
    kept = thin_points(cloud, 0.01)
    cells = np.floor(kept / 0.01).astype(int)
    assert len(kept) == 8 and len(np.unique(cells, axis=0)) == 8


def test_deformable_from_points_builds_the_spring_mass_model():
    soft = deformable_from_points(_grid(4, 0.01), spacing=0.005, spring_radius=0.0105, stiffness=500.0)
    assert soft.particles.shape == (16, 3) and len(soft.springs) == 24
    model = soft.builder.finalize("cpu")
    assert model.particle_count == 16
    with pytest.raises(CustomObjectError, match="have no spring within spring_radius"):
        deformable_from_points(np.array([[0, 0, 0], [0.01, 0, 0], [0.5, 0, 0]]), spacing=0.001,
                               spring_radius=0.02)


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
    if results["success"]:
        assert results["metrics"]["position_error"] <= 0.02
    else:
        assert results["failure_class"] in ("video", "tracking", "grasp", "execution")
