"""Candidate motions for the embedded video source: natural variations and implausible ones.

A video model returns different motions for the same prompt, some of them wrong. The embedded
source imitates that: natural variations of the task's path (speed profile, carry height,
sideways bulge, timing) and, on request, implausible ones that selection must reject:
``through_table`` (the object sinks into the table), ``jump`` (it skips ahead between two
frames) and ``wrong_way`` (it moves away from the goal).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.flow.motion import joint_path, keyframe_path, rigid_pick_place_path, segment_lengths

IMPLAUSIBLE_KINDS = ("through_table", "jump", "wrong_way")
NATURAL_PROFILES = ("min-jerk", "smoothstep", "sine")  # all start and stop at rest


@dataclass(frozen=True)
class CandidateMotion:
    """One imagined motion. Exactly one of the motion fields is set.

    label: ``"natural-<i>"`` or an implausible kind. plausible: True for natural variations.
    object_poses: (T, 4, 4) object-to-world poses (rigid). joint_values: (T,) joint positions
    [m or rad] (articulated). particles: (T, P, 3) [m] (deformable).
    """

    label: str
    plausible: bool
    object_poses: np.ndarray | None = None
    joint_values: np.ndarray | None = None
    particles: np.ndarray | None = None


def _bump(frame_count: int, lo: float = 0.2, hi: float = 0.8) -> np.ndarray:
    """(T,) 0 outside [lo, hi] of the duration, a smooth hump of height 1 inside."""
    s = np.linspace(0.0, 1.0, frame_count)
    u = np.clip((s - lo) / (hi - lo), 0.0, 1.0)
    return np.sin(np.pi * u) ** 2


def skip_ahead(values: np.ndarray, rng: np.random.Generator, skip_fraction: float = 0.3) -> np.ndarray:
    """The same motion with a jump: from a middle frame on it runs ``skip_fraction`` ahead."""
    t = len(values)
    k = int(rng.integers(int(0.3 * t), int(0.5 * t)))
    skip = max(2, int(skip_fraction * t))
    idx = np.r_[np.arange(k), np.minimum(np.arange(k, t) + skip, t - 1)]
    return values[idx]


def rigid_candidates(start: np.ndarray, goal: np.ndarray, via: list[np.ndarray], frame_count: int, *,
                     count: int, implausible: tuple[str, ...] = (), table_height: float = 0.0,
                     keyframes: np.ndarray | None = None, insertion: bool = False,
                     seed: int = 0) -> list[CandidateMotion]:
    """``count`` natural variations of start -> via... -> goal, then one per ``implausible`` kind.

    Args:
        start, goal: (4, 4) object poses. via: (4, 4) poses to pass in order (may be empty: then
            the path lifts, carries and lowers). keyframes: (M, 4, 4) poses that replace the
            generated path entirely (the task config's keyframes); variations then only retime.
        table_height: table top z [m] (``through_table`` sinks the object below it).
        insertion: the path from the last via to the goal threads the object onto something
            (a mug's ring onto a peg): the variations leave that via where it is (raised, the
            ring would meet the peg's knob instead of passing it).

    The variations' sideways bulge is confined to the carry, between the first and the last via
    (so every natural candidate ends exactly at the goal).
    """
    _check_kinds(implausible)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        profile = "min-jerk" if i == 0 else str(rng.choice(NATURAL_PROFILES))
        raise_by = 0.0 if i == 0 else float(rng.uniform(0.0, 0.03))
        side = 0.0 if i == 0 else float(rng.uniform(-0.04, 0.04))
        poses = _rigid_path(start, goal, via, frame_count, profile, raise_by, side, keyframes, rng, i, insertion)
        out.append(CandidateMotion(f"natural-{i}", True, object_poses=poses))
    base = _rigid_path(start, goal, via, frame_count, "min-jerk", 0.0, 0.0, keyframes, rng, 0)
    for kind in implausible:
        if kind == "through_table":
            poses = base.copy()
            sink = (start[2, 3] - table_height) + 0.05  # the origin ends 5 cm under the table top
            poses[:, 2, 3] = np.minimum(poses[:, 2, 3], start[2, 3]) - sink * _bump(frame_count)
        elif kind == "jump":
            poses = skip_ahead(base, rng)
        else:  # wrong_way: mirror the goal (and vias) about the start, in the horizontal plane
            mirror = [_mirror_xy(p, start) for p in (list(via) + [goal])]
            poses = _rigid_path(start, mirror[-1], mirror[:-1], frame_count, "min-jerk", 0.0, 0.0,
                                None if keyframes is None else np.stack([_mirror_xy(k, start) for k in keyframes]),
                                rng, 0)
        out.append(CandidateMotion(kind, False, object_poses=poses))
    return out


def _mirror_xy(pose: np.ndarray, about: np.ndarray) -> np.ndarray:
    out = pose.copy()
    out[:2, 3] = 2 * about[:2, 3] - pose[:2, 3]
    return out


def _rigid_path(start, goal, via, frame_count, profile, raise_by, side, keyframes, rng, i, insertion=False):
    if keyframes is not None:
        keys = np.asarray(keyframes, dtype=np.float64)
    elif len(via) == 0:
        return rigid_pick_place_path(start, goal, frame_count, lift=0.08 + raise_by, side_offset=side,
                                     profile=profile)
    else:
        keys = np.stack([start] + [v.copy() for v in via] + [goal])
        keys[1:-2 if insertion else -1, 2, 3] += raise_by
    durations = segment_lengths(keys)
    if i > 0:  # timing variation: each segment 0.8x to 1.25x its even-speed share
        durations = (durations + 0.02) * rng.uniform(0.8, 1.25, size=len(durations))
    poses = keyframe_path(keys, frame_count, profile=profile, durations=durations)
    if side and len(keys) >= 4:  # bulge the carry (between the first and last via) sideways
        a, b = keys[1][:2, 3], keys[-2][:2, 3]
        travel = b - a
        length = np.linalg.norm(travel)
        if length > 1e-6:
            bounds = np.cumsum(durations) / durations.sum()
            s = np.linspace(0.0, 1.0, frame_count)
            carry = (s >= bounds[0]) & (s <= bounds[-2])  # from reaching the first via to the last
            u = np.clip((poses[:, :2, 3] - a) @ travel / length**2, 0.0, 1.0)
            normal = np.array([-travel[1], travel[0]]) / length
            poses[:, :2, 3] += (side * np.sin(np.pi * u) * carry)[:, None] * normal
    return poses


def joint_candidates(q_start: float, q_goal: float, frame_count: int, *, count: int,
                     implausible: tuple[str, ...] = (), seed: int = 0) -> list[CandidateMotion]:
    """Drawer openings (T,): natural variations (profile, +-1 cm goal), then implausible ones.

    ``through_table`` does not apply to a prismatic joint and is skipped; ``wrong_way`` opens
    only a tenth of the way and then shuts again; ``jump`` skips ahead.
    """
    _check_kinds(implausible)
    rng = np.random.default_rng(seed)
    out = []
    for i in range(count):
        profile = "min-jerk" if i == 0 else str(rng.choice(NATURAL_PROFILES))
        goal = q_goal if i == 0 else q_goal + float(rng.uniform(-0.01, 0.01))
        hold = 0.1 if i == 0 else float(rng.uniform(0.05, 0.2))
        out.append(CandidateMotion(f"natural-{i}", True,
                                   joint_values=joint_path(q_start, goal, frame_count, profile=profile,
                                                           hold_fraction=hold)))
    base = joint_path(q_start, q_goal, frame_count)
    for kind in implausible:
        if kind == "jump":
            out.append(CandidateMotion(kind, False, joint_values=skip_ahead(base, rng)))
        elif kind == "wrong_way":
            q = q_start + 0.1 * (q_goal - q_start) * _bump(frame_count, 0.1, 0.9)
            out.append(CandidateMotion(kind, False, joint_values=q))
    return out


def _check_kinds(implausible) -> None:
    bad = [k for k in implausible if k not in IMPLAUSIBLE_KINDS]
    if bad:
        raise ValueError(f"implausible: unknown kinds {bad}; expected some of {IMPLAUSIBLE_KINDS}")
