"""The flow of a task's reference motion: the object keypoints moved along the TaskSpec's
start → via → goal poses (rigid) or along the drawer's opening (articulated).

This is the flow a perfect generator would return; tests and benchmarks use it to measure the
executor alone. Points in the world frame [m].
"""

from __future__ import annotations

import numpy as np


def reference_flow(spec, points0: np.ndarray, *, frame_count: int = 41, fps: float = 16.0,
                   max_points: int = 256, seed: int = 0):
    """ObjectFlow of ``spec``'s reference motion, tracking up to ``max_points`` of ``points0`` (K,3).

    spec: a ``physflow.tasks.spec.TaskSpec`` with a rigid or articulated goal.
    """
    from physflow.flow.motion import joint_path, keyframe_path
    from physflow.flow.types import ObjectFlow
    from physflow.tasks.spec import ArticulatedGoal, RigidGoal

    pts = np.asarray(points0, dtype=np.float64).reshape(-1, 3)
    if len(pts) == 0:
        raise ValueError("reference_flow: no object points to track")
    if len(pts) > max_points:
        pts = pts[np.random.default_rng(seed).choice(len(pts), max_points, replace=False)]
    goal = spec.goal
    if isinstance(goal, RigidGoal):
        keys = np.stack([goal.start.matrix()] + [v.matrix() for v in goal.via] + [goal.goal.matrix()])
        poses = keyframe_path(keys, frame_count)
        motion = poses @ np.linalg.inv(keys[0])
    elif isinstance(goal, ArticulatedGoal):
        opening = joint_path(goal.start_opening, goal.goal_opening, frame_count) - goal.start_opening
        motion = np.tile(np.eye(4), (frame_count, 1, 1))
        motion[:, :3, 3] = opening[:, None] * np.asarray(goal.open_direction)[None]
    else:
        raise ValueError(f"reference_flow: {type(goal).__name__} is not a rigid or articulated goal")
    points = np.einsum("tij,kj->tki", motion[:, :3, :3], pts) + motion[:, None, :3, 3]
    return ObjectFlow(points.astype(np.float32), np.ones(points.shape[:2], dtype=bool), fps,
                      spec.object_name, spec.object_kind, source="reference motion")
