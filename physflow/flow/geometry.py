"""Pinhole camera geometry (OpenCV convention: x right, y down, z forward), NumPy only."""

from __future__ import annotations

import numpy as np


def transform_points(matrix: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Apply a (4, 4) rigid transform to points (..., 3); returns (..., 3) float64."""
    points = np.asarray(points, dtype=np.float64)
    return points @ matrix[:3, :3].T + matrix[:3, 3]


def project(points_world: np.ndarray, intrinsics: np.ndarray, world_to_camera: np.ndarray):
    """Project world points (..., 3) [m] to pixels.

    Returns ``(pixels (..., 2) float64 (x, y), depth (...,) float64 [m] along the optical axis)``.
    Points behind the camera get depth <= 0 and meaningless pixels.
    """
    cam = transform_points(world_to_camera, points_world)
    z = cam[..., 2]
    safe = np.where(np.abs(z) > 1e-9, z, 1e-9)
    x = intrinsics[0, 0] * cam[..., 0] / safe + intrinsics[0, 2]
    y = intrinsics[1, 1] * cam[..., 1] / safe + intrinsics[1, 2]
    return np.stack([x, y], axis=-1), z


def unproject(pixels: np.ndarray, depth: np.ndarray, intrinsics: np.ndarray,
              camera_to_world: np.ndarray) -> np.ndarray:
    """Lift pixels (..., 2) (x, y) with depth (...,) [m] to world points (..., 3) float64."""
    pixels = np.asarray(pixels, dtype=np.float64)
    depth = np.asarray(depth, dtype=np.float64)
    x = (pixels[..., 0] - intrinsics[0, 2]) / intrinsics[0, 0] * depth
    y = (pixels[..., 1] - intrinsics[1, 2]) / intrinsics[1, 1] * depth
    cam = np.stack([x, y, depth], axis=-1)
    return transform_points(camera_to_world, cam)


def depth_to_points(depth: np.ndarray, intrinsics: np.ndarray, camera_to_world: np.ndarray) -> np.ndarray:
    """(H, W) depth [m] -> (H, W, 3) world points (pixel centres at integer coordinates)."""
    h, w = depth.shape
    ys, xs = np.mgrid[0:h, 0:w].astype(np.float64)
    return unproject(np.stack([xs, ys], axis=-1), depth, intrinsics, camera_to_world)
