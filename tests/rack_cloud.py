"""A point cloud of HangMug's rack as the robot's camera sees it, with no renderer: its surface
(base plate, post, peg, knob; ``physflow.tasks.objects.build_rack``) sampled every few mm, the
part facing the camera kept, depth-like noise added, made a ``Cluster``. Test fixture."""

from __future__ import annotations

import numpy as np

from physflow.flow.scene_clusters import Cluster, footprint
from physflow.tasks.hang_mug import HangMugEnv
from physflow.tasks.objects import RACK


def rz(yaw: float) -> np.ndarray:
    """(3, 3) rotation by ``yaw`` [rad] about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def _cylinder(radius, length, step):
    """Side of a cylinder along local z from 0 to ``length``: (points, outward normals)."""
    a = np.arange(0.0, 2 * np.pi, step / radius)
    z = np.arange(0.0, length, step)
    a, z = np.meshgrid(a, z)
    n = np.stack([np.cos(a), np.sin(a), np.zeros_like(a)], axis=-1).reshape(-1, 3)
    return n * radius + np.c_[np.zeros((n.shape[0], 2)), z.ravel()], n


def rack_surface(step=0.003):
    """(points, outward normals) (N, 3) of the rack's surface in its own frame."""
    parts = []
    g = np.linspace(-0.07, 0.07, int(0.14 / step) + 1)
    u, v = [m.ravel() for m in np.meshgrid(g, g)]
    parts.append((np.c_[u, v, np.full_like(u, 0.02)], np.tile([0.0, 0.0, 1.0], (len(u), 1))))
    s = np.linspace(0.0, 0.02, int(0.02 / step) + 1)
    e, h = [m.ravel() for m in np.meshgrid(g, s)]
    for axis, sign in ((0, 1), (0, -1), (1, 1), (1, -1)):
        p = np.zeros((len(e), 3))
        p[:, axis], p[:, 1 - axis], p[:, 2] = sign * 0.07, e, h
        n = np.zeros_like(p)
        n[:, axis] = sign
        parts.append((p, n))
    post, n = _cylinder(RACK["post_radius"], RACK["post_height"], step)
    parts.append((post + [0.0, 0.0, 0.02], n))
    tilt = RACK["peg_tilt"]
    axis = np.array([0.0, np.cos(tilt), np.sin(tilt)])
    frame = np.stack([[1.0, 0.0, 0.0], np.cross(axis, [1.0, 0.0, 0.0]), axis], axis=1)  # local z -> the peg
    peg, n = _cylinder(RACK["peg_radius"], RACK["peg_length"], step)
    start = np.array([0.0, 0.0, RACK["peg_z"]])
    parts.append((peg @ frame.T + start, n @ frame.T))
    rng = np.random.default_rng(0)
    knob = rng.normal(size=(600, 3))
    knob /= np.linalg.norm(knob, axis=1, keepdims=True)
    parts.append((knob * 0.013 + start + RACK["peg_length"] * axis, knob))
    return np.concatenate([p for p, _ in parts]), np.concatenate([n for _, n in parts])


def rack_cluster(xy, yaw, *, table_z=0.0, eye=HangMugEnv.SENSOR_EYE, noise=0.0015, seed=0) -> Cluster:
    """The ``Cluster`` of a rack at ``xy``, ``yaw`` on a table at ``table_z`` as the camera at
    ``eye`` sees it: the surface facing the camera, with ``noise`` [m] on every point."""
    local, normals = rack_surface()
    rot = rz(yaw)
    points = local @ rot.T + np.r_[xy, table_z]
    facing = np.einsum("ij,ij->i", normals @ rot.T, np.asarray(eye) - points) > 0
    points = points[facing] + np.random.default_rng(seed).normal(0.0, noise, (int(facing.sum()), 3))
    centre, size, fyaw = footprint(points)
    z = points[:, 2]
    return Cluster(np.arange(len(points)), points, np.array([0.45, 0.32, 0.2]), centre, size, fyaw,
                   float(np.percentile(z, 98)), table_z)
