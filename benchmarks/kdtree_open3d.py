"""A SciPy stand-in for the three open3d calls the spring builder makes, for GPU machines without open3d.

``SpringMassBuilder.add_springs_from_points`` uses ``open3d.geometry.PointCloud``,
``open3d.utility.Vector3dVector`` and ``KDTreeFlann.search_hybrid_vector_3d`` (the at most
``max_nn`` nearest points within ``radius``, nearest first). ``install()`` registers a module
with the same three names backed by ``scipy.spatial.cKDTree`` when open3d cannot be imported;
``tests/test_gpu_path_kdtree.py`` checks that it gives the reference rope the same springs.
"""

from __future__ import annotations

import sys
import types

import numpy as np


class _PointCloud:
    def __init__(self, points):
        self.points = np.asarray(points, dtype=np.float64)


class _KDTreeFlann:
    def __init__(self, cloud: _PointCloud):
        from scipy.spatial import cKDTree

        self._points = cloud.points
        self._tree = cKDTree(self._points)

    def search_hybrid_vector_3d(self, query, radius: float, max_nn: int):
        """(count, indices, squared distances) of the <= max_nn nearest points within radius."""
        dist, idx = self._tree.query(np.asarray(query, dtype=np.float64), k=int(max_nn),
                                     distance_upper_bound=float(radius))
        dist, idx = np.atleast_1d(dist), np.atleast_1d(idx)
        keep = np.isfinite(dist)
        return int(keep.sum()), idx[keep].tolist(), (dist[keep] ** 2).tolist()


def module() -> types.ModuleType:
    """A module object exposing ``geometry.PointCloud``, ``geometry.KDTreeFlann``, ``utility.Vector3dVector``."""
    o3d = types.ModuleType("open3d")
    o3d.geometry = types.SimpleNamespace(PointCloud=_PointCloud, KDTreeFlann=_KDTreeFlann)
    o3d.utility = types.SimpleNamespace(Vector3dVector=lambda a: np.asarray(a, dtype=np.float64))
    o3d.__doc__ = __doc__
    return o3d


def install() -> bool:
    """Register the stand-in as ``open3d`` if the real package is missing; True if it did."""
    try:
        import open3d  # noqa: F401

        return False
    except ImportError:
        sys.modules["open3d"] = module()
        return True
