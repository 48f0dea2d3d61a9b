"""The flaws of generated videos, added to the embedded imaginer's candidates (seeded).

A video model asked to put the cup on the saucer does not end exactly there, shakes the object
a little on the way, and shows a hand carrying it. :func:`flawed_poses` gives a rigid path an
end pose off by a few cm and degrees (reached gradually, as a drifting generation does) and a
wobble; :func:`paint_hand` draws a hand-like occluder over the object in every frame it is
carried, nearer to the camera than the object (its pixels hide part of the object, and its depth
says it is in front). Units: m, rad; poses (T, 4, 4) object-to-world.
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np

from physflow.flow.types import RGBDVideo


def _rz(yaw: float) -> np.ndarray:
    c, s = np.cos(yaw), np.sin(yaw)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def flawed_poses(poses: np.ndarray, rng: np.random.Generator, *, end_position: float = 0.01,
                 end_yaw: float = np.deg2rad(2.0), wobble: float = 0.003) -> np.ndarray:
    """(T, 4, 4) ``poses`` with an end pose off by N(0, ``end_position``) per horizontal axis
    and N(0, ``end_yaw``) about the vertical, blended in along the path, plus a wobble: a
    horizontal sine of amplitude ``wobble`` [m] and 1.5-3 cycles, zero at both ends."""
    poses = np.array(poses, dtype=np.float64)
    t_count = len(poses)
    s = np.linspace(0.0, 1.0, t_count)
    blend = s * s * (3 - 2 * s)  # the drift builds up smoothly
    offset = np.r_[rng.normal(0.0, end_position, 2), 0.0] if end_position > 0 else np.zeros(3)
    yaw = float(rng.normal(0.0, end_yaw)) if end_yaw > 0 else 0.0
    cycles, phase = rng.uniform(1.5, 3.0), rng.uniform(0, 2 * np.pi)
    direction = rng.normal(size=2)
    direction = np.r_[direction / max(np.linalg.norm(direction), 1e-9), 0.0]
    shake = wobble * np.sin(2 * np.pi * cycles * s + phase) * np.sin(np.pi * s)
    for t in range(t_count):
        turn = _rz(blend[t] * yaw)
        centre = poses[t, :3, 3]
        poses[t, :3, :3] = turn @ poses[t, :3, :3]
        poses[t, :3, 3] = centre + blend[t] * offset + shake[t] * direction
    return poses


def _skin(rng: np.random.Generator, shape: tuple[int, int]) -> np.ndarray:
    """(H, W, 3) uint8 skin-coloured texture with creases (features a tracker can follow)."""
    base = np.array([205, 150, 120], float) + rng.normal(0, 8, 3)
    noise = rng.normal(0, 14, shape)
    img = base[None, None, :] + noise[..., None] * np.array([1.0, 0.85, 0.75])
    return np.clip(img, 0, 255).astype(np.uint8)


def paint_hand(video: RGBDVideo, object_poses: np.ndarray, rng: np.random.Generator, *, grip_height: float = 0.06,
               size: float = 0.045, in_front: float = 0.03, moving: float = 0.005) -> RGBDVideo:
    """``video`` with a hand-like occluder (a palm ellipse and three finger ellipses, textured)
    over the object's grip point (``grip_height`` m above its origin) in the frames where the
    object has moved more than ``moving`` m from its start; ``size`` [m] the palm's width,
    drawn ``in_front`` [m] nearer than the object."""
    import cv2

    rgb, depth = video.rgb.copy(), None if video.depth is None else video.depth.copy()
    k, e = video.intrinsics, video.world_to_camera
    h, w = video.image_size
    tex = _skin(rng, (h, w))
    tilt = rng.uniform(0, 180)
    start = object_poses[0, :3, 3]
    for t in range(video.frame_count):
        pose = object_poses[t]
        if np.linalg.norm(pose[:3, 3] - start) < moving:
            continue
        grip = pose[:3, :3] @ np.array([0.0, 0.0, grip_height]) + pose[:3, 3]
        cam = e[:3, :3] @ grip + e[:3, 3]
        if cam[2] <= 0.05:
            continue
        u, v = k[0, 0] * cam[0] / cam[2] + k[0, 2], k[1, 1] * cam[1] / cam[2] + k[1, 2]
        r = k[0, 0] * size / cam[2] / 2
        mask = np.zeros((h, w), np.uint8)
        cv2.ellipse(mask, (int(round(u)), int(round(v - 0.8 * r))), (int(r), int(0.7 * r)), tilt, 0, 360, 1, -1)
        for f in (-1, 0, 1):  # fingers wrapped over the object's far side
            cv2.ellipse(mask, (int(round(u + f * 0.45 * r)), int(round(v + 0.2 * r))), (max(1, int(0.18 * r)),
                        max(1, int(0.6 * r))), tilt, 0, 360, 1, -1)
        hand = mask.astype(bool)
        rgb[t][hand] = tex[hand]
        if depth is not None:
            depth[t][hand] = max(cam[2] - in_front, 0.05)
    return replace(video, rgb=rgb, depth=depth)
