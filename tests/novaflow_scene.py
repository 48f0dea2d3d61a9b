"""A box moved over a table, in NumPy only: what a generated video's tracker would report.

The tracks are the true 3D points (object faces turned to the camera, and a grid on the table),
the masks the object's projected silhouette, the depth the table plane's: the motion a
conversion must recover is known exactly, and no renderer is needed.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.flow.geometry import project, unproject
from physflow.flow.motion import pose_matrix, rigid_pick_place_path
from physflow.flow.render import look_at
from physflow.flow.types import Observation, Tracks3D

K = np.array([[300.0, 0, 159.5], [0, 300.0, 119.5], [0, 0, 1]])
E = look_at([0.55, -0.25, 0.45], [0.0, 0.0, 0.05])
SIZE = (240, 320)
HALF = np.array([0.03, 0.025, 0.04])


@dataclass
class BoxJob:
    """rgb (T,H,W,3) uint8, depth (T,H,W) [m], masks (T,H,W) bool, tracks (world), object: (N,)
    bool which tracks are on the box, poses (T,4,4) of the box, observation, fps."""

    rgb: np.ndarray
    depth: np.ndarray
    masks: np.ndarray
    tracks: Tracks3D
    on_object: np.ndarray
    poses: np.ndarray
    observation: Observation
    fps: float


def _faces(rng, n: int):
    """Points (n, 3) on the box's faces (its own frame) and their outward normals."""
    pts = rng.uniform(-1, 1, (n, 3))
    axis = rng.integers(0, 3, n)
    sign = np.where(rng.random(n) < 0.5, -1.0, 1.0)
    pts[np.arange(n), axis] = sign
    normals = np.zeros((n, 3))
    normals[np.arange(n), axis] = sign
    return pts * HALF, normals


def table_depth() -> np.ndarray:
    """(H, W) depth [m] of the plane z = 0 seen by the camera (K, E)."""
    h, w = SIZE
    ys, xs = np.mgrid[0:h, 0:w].astype(float)
    c2w = np.linalg.inv(E)
    rays = unproject(np.stack([xs, ys], -1), np.ones((h, w)), K, c2w) - c2w[:3, 3]
    return (-c2w[2, 3] / rays[..., 2]).astype(np.float32)


def box_job(frames: int = 15, seed: int = 0, goal_xy=(0.08, -0.04), yaw: float = 0.3) -> BoxJob:
    """The box lifted from (-0.05, 0.03) and placed at ``goal_xy`` turned by ``yaw`` [rad]."""
    import cv2

    rng = np.random.default_rng(seed)
    start = pose_matrix([-0.05, 0.03, HALF[2]], [1, 0, 0, 0])
    goal = pose_matrix([*goal_xy, HALF[2]], [np.cos(yaw / 2), 0, 0, np.sin(yaw / 2)])
    poses = rigid_pick_place_path(start, goal, frames)
    local, normals = _faces(rng, 400)
    dense, _ = _faces(rng, 20000)
    eye = np.linalg.inv(E)[:3, 3]
    gx, gy = np.meshgrid(np.linspace(-0.15, 0.15, 12), np.linspace(-0.12, 0.12, 10))  # in view
    table = np.stack([gx.ravel(), gy.ravel(), np.zeros(gx.size)], axis=1)
    table_px = np.rint(project(table, K, E)[0]).astype(int)
    points, visible, masks = [], [], []
    for pose in poses:
        world = local @ pose[:3, :3].T + pose[:3, 3]
        facing = ((eye - world) * (normals @ pose[:3, :3].T)).sum(axis=1) > 0
        px, _ = project(dense @ pose[:3, :3].T + pose[:3, 3], K, E)
        mask = np.zeros(SIZE, np.uint8)
        ij = np.rint(px).astype(int)
        ok = (ij[:, 0] >= 0) & (ij[:, 0] < SIZE[1]) & (ij[:, 1] >= 0) & (ij[:, 1] < SIZE[0])
        mask[ij[ok, 1], ij[ok, 0]] = 1
        mask = cv2.morphologyEx(mask, cv2.MORPH_CLOSE, np.ones((5, 5), np.uint8)).astype(bool)
        behind_box = mask[table_px[:, 1], table_px[:, 0]]  # the box hides the table there
        points.append(np.concatenate([world, table]))
        visible.append(np.concatenate([facing, ~behind_box]))
        masks.append(mask)
    points = np.stack(points)
    pixels = np.stack([project(p, K, E)[0] for p in points])
    tracks = Tracks3D(points=points, visible=np.stack(visible), pixels=pixels, fps=8.0)
    ys, xs = np.mgrid[0:SIZE[0], 0:SIZE[1]]
    rgb = np.repeat(np.stack([xs * 0.8, ys, 0 * xs + 128], -1).astype(np.uint8)[None], frames, axis=0)
    depth = np.repeat(table_depth()[None], frames, axis=0)
    on_object = np.r_[np.ones(len(local), bool), np.zeros(len(table), bool)]
    return BoxJob(rgb, depth, np.stack(masks), tracks, on_object, poses, Observation(rgb[0], K, E), 8.0)
