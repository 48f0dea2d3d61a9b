"""Gripper-volume checks of grasp candidates: finger, palm, table, closing region, swinging jaw.

All boxes are in TCP coordinates (approach, closing, breadth) [m] of a
``physflow.plan.rigid.grasp.GripperModel``; points arrive as (A, M, 3) local coordinates, one set per
sampled approach direction.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class JawBoxes:
    """The open gripper's volumes as (lo, hi) corners, and ``reach``: the largest distance [m] of
    any of them from the TCP (points further away cannot collide)."""

    gripper: object
    finger: tuple
    fixed_finger: tuple
    palm: tuple
    between: tuple
    reach: float

    @classmethod
    def of(cls, g) -> "JawBoxes":
        w, mid = g.max_width, g.opening_centre
        finger = (np.array([-g.finger_depth, mid + w / 2, -g.finger_breadth / 2]),
                  np.array([g.finger_tip, mid + w / 2 + g.finger_thickness, g.finger_breadth / 2]))
        fixed = (np.array([-g.finger_depth, mid - w / 2 - g.finger_thickness, -g.finger_breadth / 2]),
                 np.array([g.finger_tip, mid - w / 2, g.finger_breadth / 2]))
        palm = (np.array([-g.finger_depth - g.palm_depth, -g.palm_half_width, -g.palm_half_breadth]),
                np.array([-g.finger_depth, g.palm_half_width, g.palm_half_breadth]))
        between = (np.array([-g.finger_depth, mid - w / 2, -g.finger_breadth / 2]),
                   np.array([g.finger_tip, mid + w / 2, g.finger_breadth / 2]))
        reach = float(np.linalg.norm(np.maximum(np.maximum(np.abs(palm[0]), np.abs(finger[1])), np.abs(fixed[0]))))
        return cls(g, finger, fixed, palm, between, reach)


def feasible_approaches(jaws: JawBoxes, local: np.ndarray, center: np.ndarray, frames: np.ndarray, *,
                        far_contact: float, table_height: float | None, table_clearance: float,
                        min_points_between: int, rejects: dict) -> np.ndarray:
    """(A,) bool: the approaches (``frames`` (A,3,3), columns approach/closing/breadth) for which
    the open gripper with its TCP at ``center`` hits no object point, stays ``table_clearance``
    over the table, holds ``min_points_between`` points between its jaws and, for a swinging jaw,
    first touches the far contact (``far_contact``: its closing coordinate [m]). Counts each
    rejection's first failed check in ``rejects``."""
    g = jaws.gripper
    if g.open_jaw_segment is None:
        moving_hit = in_box(local, *jaws.finger)
    else:
        moving_hit = near_segment(local, g.open_jaw_segment, g.open_jaw_radius, g.finger_breadth / 2)
    checks = [("finger collision", ~(moving_hit | in_box(local, *jaws.fixed_finger)).any(axis=1)),
              ("palm collision", ~in_box(local, *jaws.palm).any(axis=1))]
    if table_height is not None:
        low = np.array([lowest_point(center, f, g) for f in frames])
        checks.append(("table collision", low >= table_height + table_clearance))
    checks.append(("too few points between fingers", in_box(local, *jaws.between).sum(axis=1) >= min_points_between))
    if g.swing is not None:
        # The swinging jaw must first touch the far contact's side, not a wall it sweeps over.
        first = swing_first_contact(local, g.swing, g.finger_breadth / 2)
        checks.append(("swinging jaw hits elsewhere", np.abs(first - far_contact) <= 0.01))
    ok = np.ones(len(frames), bool)
    for name, passed in checks:
        rejects[name] += int((ok & ~passed).sum())
        ok &= passed
    return ok


def in_box(local: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    return np.all((local >= lo) & (local <= hi), axis=-1)


def swing_first_contact(local: np.ndarray, jaw, half_breadth: float,
                        step: float = 0.04) -> np.ndarray:
    """(A,) closing coordinate [m] of the nearest-to-the-fixed-jaw point the swinging jaw
    touches first while closing from its open angle (inf where it closes on nothing).

    local: (A,M,3) points in TCP coordinates (approach, closing, breadth) per approach.
    """
    rel_a = local[..., 0] - jaw.pivot[0]
    rel_d = local[..., 1] - jaw.pivot[1]
    across = np.abs(local[..., 2]) <= half_breadth
    first = np.full(local.shape[0], np.inf)
    pending = np.ones(local.shape[0], bool)
    for phi in np.arange(jaw.open_angle, -1e-9, -step):
        c, s = np.cos(phi), np.sin(phi)
        along = rel_a * c + rel_d * s
        normal = -rel_a * s + rel_d * c
        hit = across & (along >= 0) & (along <= jaw.length) & (normal >= jaw.face) & (normal <= jaw.back)
        now = pending & hit.any(axis=1)
        if now.any():
            first[now] = np.where(hit[now], local[now][..., 1], np.inf).min(axis=1)
            pending &= ~now
        if not pending.any():
            break
    return first


def near_segment(local: np.ndarray, segment, radius: float, half_breadth: float) -> np.ndarray:
    """(…,M) bool: points within ``radius`` of a segment in the (approach, closing) plane."""
    (a0, d0), (a1, d1) = segment
    start, span = np.array([a0, d0]), np.array([a1 - a0, d1 - d0])
    rel = local[..., :2] - start
    t = np.clip(rel @ span / (span @ span), 0.0, 1.0)
    dist = np.linalg.norm(rel - t[..., None] * span, axis=-1)
    return (dist <= radius) & (np.abs(local[..., 2]) <= half_breadth)


def lowest_point(center: np.ndarray, frame: np.ndarray, g) -> float:
    # center: the TCP
    """Lowest world z of the open fingers' and palm's boxes."""
    w, mid = g.max_width, g.opening_centre
    corners = []
    for lo, hi in [((-g.finger_depth, mid - w / 2 - g.finger_thickness, -g.finger_breadth / 2),
                    (g.finger_tip, mid + w / 2 + g.finger_thickness, g.finger_breadth / 2)),
                   ((-g.finger_depth - g.palm_depth, -g.palm_half_width, -g.palm_half_breadth),
                    (-g.finger_depth, g.palm_half_width, g.palm_half_breadth))]:
        for x in (lo[0], hi[0]):
            for y in (lo[1], hi[1]):
                for z in (lo[2], hi[2]):
                    corners.append(center + frame @ np.array([x, y, z]))
    return float(np.min(np.array(corners)[:, 2]))
