"""Ground truth for rendered videos: the true 3D motion of tracked surface points.

Used by tests and the accuracy benchmark; a real video has no such truth.
"""

from __future__ import annotations

import numpy as np

from physflow.flow.geometry import transform_points, unproject
from physflow.flow.track import sample_depth
from physflow.flow.types import FlowFormatError, RGBDVideo


def true_surface_motion(video: RGBDVideo, pixels0: np.ndarray, mask0: np.ndarray) -> np.ndarray:
    """True positions (T, K, 3) [m] of the surface points seen at first-frame pixels (K, 2).

    The first-frame point comes from the video's rendered (true) depth under ``mask0``; it then
    moves with the rendered object poses (rigid, drawer) or with its nearest simulated particle
    (rope: beads translate without turning).
    """
    if video.depth is None:
        raise FlowFormatError("true_surface_motion: the video has no rendered depth")
    z0 = sample_depth(video.depth[0], np.asarray(pixels0, dtype=np.float64), 2, mask0)
    p0 = unproject(pixels0, z0, video.intrinsics, video.camera_to_world())
    if video.object_poses is not None:
        local = transform_points(np.linalg.inv(video.object_poses[0]), p0)
        return np.stack([transform_points(pose, local) for pose in video.object_poses])
    if video.particles is None:
        raise FlowFormatError("true_surface_motion: the video has neither object_poses nor particles")
    parts = video.particles.astype(np.float64)
    nearest = np.argmin(np.linalg.norm(p0[:, None] - parts[0][None], axis=2), axis=1)
    return parts[:, nearest] + (p0 - parts[0, nearest])[None]
