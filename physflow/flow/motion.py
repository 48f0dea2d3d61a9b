"""Imagined object motions: the paths the embedded video source renders.

Rigid: lift, carry (with clearance over obstacles, optional sideways bulge), lower and place.
Articulated: the joint's value over time. All paths use a minimum-jerk speed profile by default.
Poses are (4, 4) object-to-world matrices; rotations are interpolated by slerp.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation, Slerp

SPEED_PROFILES = ("min-jerk", "smoothstep", "sine", "linear")


def speed_profile(s: np.ndarray, kind: str = "min-jerk") -> np.ndarray:
    """Map normalised time s in [0, 1] to progress in [0, 1] (monotone, 0 -> 0, 1 -> 1).

    min-jerk, smoothstep (cubic) and sine start and stop at rest; linear does not.
    """
    s = np.clip(np.asarray(s, dtype=np.float64), 0.0, 1.0)
    if kind == "min-jerk":
        return 10 * s**3 - 15 * s**4 + 6 * s**5
    if kind == "linear":
        return s
    if kind == "smoothstep":
        return 3 * s**2 - 2 * s**3
    if kind == "sine":
        return 0.5 - 0.5 * np.cos(np.pi * s)
    raise ValueError(f"speed profile: expected one of {SPEED_PROFILES}, got {kind!r}")


def pose_matrix(position, quat_wxyz) -> np.ndarray:
    """(4, 4) pose from a position [m] and a wxyz quaternion."""
    w, x, y, z = np.asarray(quat_wxyz, dtype=np.float64)
    out = np.eye(4)
    out[:3, :3] = Rotation.from_quat([x, y, z, w]).as_matrix()
    out[:3, 3] = position
    return out


def pose_quat_wxyz(pose: np.ndarray) -> np.ndarray:
    """The wxyz quaternion of a (4, 4) pose."""
    x, y, z, w = Rotation.from_matrix(pose[:3, :3]).as_quat()
    return np.array([w, x, y, z])


def rigid_pick_place_path(start: np.ndarray, goal: np.ndarray, frame_count: int, *,
                          lift: float = 0.08, carry_height: float | None = None,
                          side_offset: float = 0.0, profile: str = "min-jerk",
                          phase_split: tuple[float, float] = (0.25, 0.75)) -> np.ndarray:
    """Object poses (T, 4, 4): lift from ``start``, carry, lower onto ``goal``.

    Args:
        start, goal: (4, 4) object-to-world poses [m].
        lift: height [m] above the higher of start and goal at which the object is carried.
        carry_height: absolute carry height [m] (e.g. obstacle tops + clearance); the higher of
            this and the lift height is used.
        side_offset: sideways bulge [m] of the carry, perpendicular to the horizontal travel.
        profile: the speed profile of each phase. phase_split: when lifting ends and lowering
            starts, as fractions of the duration.
    """
    if frame_count < 2:
        raise ValueError(f"frame_count: need at least 2, got {frame_count}")
    p0, p1 = start[:3, 3], goal[:3, 3]
    top = max(p0[2], p1[2]) + lift
    if carry_height is not None:
        top = max(top, float(carry_height))
    a, b = phase_split
    s = np.linspace(0.0, 1.0, frame_count)
    lift_s = speed_profile(s / a, profile)
    carry_s = speed_profile((s - a) / (b - a), profile)
    lower_s = speed_profile((s - b) / (1 - b), profile)
    travel = p1[:2] - p0[:2]
    side = np.array([-travel[1], travel[0]]) / max(np.linalg.norm(travel), 1e-9)
    xy = p0[:2] + carry_s[:, None] * travel + side_offset * np.sin(np.pi * carry_s)[:, None] * side
    z = np.where(s <= a, p0[2] + lift_s * (top - p0[2]),
                 np.where(s < b, top, top + lower_s * (p1[2] - top)))
    rots = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([start[:3, :3], goal[:3, :3]])))(carry_s)
    out = np.tile(np.eye(4), (frame_count, 1, 1))
    out[:, :3, :3] = rots.as_matrix()
    out[:, :2, 3] = xy
    out[:, 2, 3] = z
    return out


ROTATION_LENGTH = 0.15  # m of path per radian of turn: at most ~5 deg per frame for a tracker


def segment_lengths(keyframes: np.ndarray) -> np.ndarray:
    """(M-1,) lengths of the segments between keyframe poses (M, 4, 4): translation [m] plus
    ``ROTATION_LENGTH`` m per radian of rotation (+1 mm), so turning segments get time too
    (a mug turned 180 deg, a cup tipped 100 deg: too fast a turn loses the point tracks)."""
    keys = np.asarray(keyframes, dtype=np.float64)
    step = np.linalg.norm(np.diff(keys[:, :3, 3], axis=0), axis=1)
    rel = [Rotation.from_matrix(a[:3, :3].T @ b[:3, :3]).magnitude() for a, b in zip(keys[:-1], keys[1:])]
    return step + ROTATION_LENGTH * np.asarray(rel) + 1e-3


def keyframe_path(keyframes: np.ndarray, frame_count: int, profile: str = "min-jerk",
                  durations: np.ndarray | None = None) -> np.ndarray:
    """Object poses (T, 4, 4) through keyframe poses (M, 4, 4), M >= 2.

    Each segment between keyframes is traversed with ``profile`` (rotations by slerp) and
    takes a share of the time proportional to ``durations`` (M-1,); by default to its
    ``segment_lengths``, so the speed is even along the path.
    """
    keys = np.asarray(keyframes, dtype=np.float64)
    if keys.ndim != 3 or keys.shape[1:] != (4, 4) or len(keys) < 2:
        raise ValueError(f"keyframes: expected (M >= 2, 4, 4) poses, got {keys.shape}")
    if durations is None:
        durations = segment_lengths(keys)
    durations = np.asarray(durations, dtype=np.float64)
    if durations.shape != (len(keys) - 1,) or (durations <= 0).any():
        raise ValueError(f"durations: expected {len(keys) - 1} positive values, got {durations}")
    bounds = np.r_[0.0, np.cumsum(durations)] / durations.sum()
    s = np.linspace(0.0, 1.0, frame_count)
    idx = np.clip(np.searchsorted(bounds, s, side="right") - 1, 0, len(keys) - 2)
    frac = speed_profile((s - bounds[idx]) / (bounds[idx + 1] - bounds[idx]), profile)
    out = np.tile(np.eye(4), (frame_count, 1, 1))
    for t in range(frame_count):
        k0, k1 = keys[idx[t]], keys[idx[t] + 1]
        out[t, :3, 3] = (1 - frac[t]) * k0[:3, 3] + frac[t] * k1[:3, 3]
        rot = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([k0[:3, :3], k1[:3, :3]])))(frac[t])
        out[t, :3, :3] = rot.as_matrix()
    return out


def joint_path(q_start: float, q_goal: float, frame_count: int, *, profile: str = "min-jerk",
               hold_fraction: float = 0.1) -> np.ndarray:
    """Joint values (T,) from ``q_start`` to ``q_goal``, resting for ``hold_fraction`` at each end."""
    s = np.linspace(0.0, 1.0, frame_count)
    inner = (s - hold_fraction) / max(1.0 - 2.0 * hold_fraction, 1e-9)
    return q_start + speed_profile(inner, profile) * (q_goal - q_start)
