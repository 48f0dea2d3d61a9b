"""The SciPy stand-in for open3d (used on GPU machines without open3d) builds the same springs."""

import os
import sys

import numpy as np
import pytest

sys.path.insert(0, os.path.join(os.path.dirname(__file__), "..", "benchmarks"))

import kdtree_open3d  # noqa: E402


def test_standin_builds_the_reference_rope_springs(monkeypatch):
    pytest.importorskip("open3d")
    from physflow.sim import reference_rope

    real = reference_rope(height=0.5)
    monkeypatch.setitem(sys.modules, "open3d", kdtree_open3d.module())
    standin = reference_rope(height=0.5)
    assert standin.spring_count == real.spring_count == 6156
    assert set(standin._springs) == set(real._springs)
    rest = np.array([real._springs[k][0] - standin._springs[k][0] for k in real._springs])
    assert np.abs(rest).max() == 0.0


def test_standin_search_is_nearest_first_within_radius():
    rng = np.random.default_rng(1)
    pts = rng.uniform(size=(200, 3))
    o3d = kdtree_open3d.module()
    tree = o3d.geometry.KDTreeFlann(o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts)))
    count, idx, d2 = tree.search_hybrid_vector_3d(pts[7], 0.2, 10)
    brute = np.linalg.norm(pts - pts[7], axis=1)
    expected = np.argsort(brute)[:10]
    expected = expected[brute[expected] <= 0.2]
    assert count == len(idx) == len(expected) and idx[0] == 7
    assert idx == expected.tolist()
    np.testing.assert_allclose(d2, brute[expected] ** 2)
