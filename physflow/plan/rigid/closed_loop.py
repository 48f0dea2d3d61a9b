"""Closed-loop pieces of the rigid executor: a follow split at a checkpoint, and the held
object's observed offset from where the flow says it should be.

A plan's follow can be cut (``split_follow``) so the arm pauses at a checkpoint; there (and once
the jaws have closed) the camera's view of the object, registered to the first observation moved
by the flow's pose (``observed_offset``), says how far off the object is, and the rest is re-planned
for it (``RigidExecutor.replan_after_grasp`` / ``replan_rest``). Poses (4,4) world; metres.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.rigid.grasp import NoGraspError, object_points_from_depth
from physflow.plan.rigid.in_hand import register_clouds
from physflow.plan.types import ExecutorObservation, Plan, PlanSegment


def split_follow(plan: Plan, fraction: float, hold_steps: int) -> Plan:
    """``plan`` with its follow phase cut after ``fraction`` of its steps into "follow" and
    "follow_end" (the re-planning point of ``RigidExecutor.replan_rest``); the cut pose is held for
    ``hold_steps`` so the arm has caught up with it when the object is looked at there."""
    from dataclasses import replace

    if not 0.0 < fraction < 1.0:
        raise ValueError(f"split_follow: fraction must be in (0, 1), got {fraction}")
    names = [sg.name for sg in plan.segments]
    i = names.index("follow")
    seg = plan.segments[i]
    cut = max(1, int(round(fraction * len(seg.result.q))))
    hold = int(hold_steps)
    head = PlanSegment("follow", np.vstack([seg.q[:cut], np.tile(seg.q[cut - 1], (hold, 1))]),
                       np.r_[seg.closed[:cut], np.ones(hold, bool)], seg.result)
    tail = PlanSegment("follow_end", seg.q[cut:], seg.closed[cut:], seg.result)
    return replace(plan, segments=plan.segments[:i] + [head, tail] + plan.segments[i + 1:])


def follow_cut(plan: Plan, hold_steps: int) -> int | None:
    """The follow step a ``split_follow`` plan pauses after (its "follow" phase runs steps
    0..cut-1, then holds), None for a plan that is not split."""
    if "follow_end" not in [sg.name for sg in plan.segments]:
        return None
    return len(plan.segment("follow").q) - int(hold_steps)


def observed_offset(seen: ExecutorObservation, now: ExecutorObservation, expected: np.ndarray, *,
                    min_error: float = 0.001, max_error: float = 0.02, max_rms: float = 0.003):
    """(4,4) world transform E taking the object's first-seen cloud (``seen``), moved by
    ``expected``, onto the cloud the camera sees ``now`` (ICP); None to keep the plan: E moves
    the cloud's centre less than ``min_error`` or more than ``max_error`` [m] (an implausible
    registration), the fit's residual exceeds ``max_rms`` [m], or the camera sees none of the
    object ``now`` (the hand hides it)."""
    first = object_points_from_depth(seen.depth, seen.object_mask, seen.K, seen.cam_to_world)
    first = first @ expected[:3, :3].T + expected[:3, 3]
    try:
        error, rms = register_clouds(first, object_points_from_depth(now.depth, now.object_mask, now.K,
                                                                     now.cam_to_world))
    except (ValueError, NoGraspError):
        return None
    c = first.mean(axis=0)
    moved = np.linalg.norm(error[:3, :3] @ c + error[:3, 3] - c)
    return error if min_error <= moved <= max_error and rms <= max_rms else None
