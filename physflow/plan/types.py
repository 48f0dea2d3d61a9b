"""What the rigid executor reads (ExecutorObservation) and returns (Plan).

Poses are (4,4) matrices, world frame (the ManiSkill scene frame) unless a name says otherwise;
metres and radians. Joint trajectories are in the order of ``Plan.joint_names``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


FAILURE_CLASSES = ("video", "tracking", "grasp", "execution")  # NovaFlow's four failure classes


class PlanningError(RuntimeError):
    """The request cannot be planned; the message says why and what to change.

    ``kind``: the failure class it stands for (``FAILURE_CLASSES``): ``tracking`` (no object
    motion can be recovered from the flow), ``grasp`` (no grasp on the observed object) or
    ``execution`` (no feasible, reachable, collision-free plan).
    """

    def __init__(self, message: str, *, kind: str = "execution"):
        if kind not in FAILURE_CLASSES:
            raise ValueError(f"PlanningError: kind must be one of {FAILURE_CLASSES}, got {kind!r}")
        super().__init__(message)
        self.kind = kind


@dataclass(frozen=True)
class ExecutorObservation:
    """The initial observation a plan is made from.

    depth (H,W) [m] along the optical axis (0 = no hit); object_mask (H,W) bool; K (3,3)
    pixels; cam_to_world (4,4) OpenCV convention; robot_qpos {joint name: value};
    robot_base (4,4) world pose of the robot's root link (the kinematic chain's base);
    obstacles: world AABBs as (centre (3,), half_size (3,)) [m]; table_height [m];
    object_kind "rigid" or "articulated".
    """

    depth: np.ndarray
    object_mask: np.ndarray
    K: np.ndarray
    cam_to_world: np.ndarray
    robot_qpos: dict
    robot_base: np.ndarray
    obstacles: tuple = ()
    table_height: float = 0.0
    object_kind: str = "rigid"

    def __post_init__(self):
        if self.depth.ndim != 2 or self.object_mask.shape != self.depth.shape:
            raise ValueError(f"depth (H,W) and object_mask must match; got {self.depth.shape}, "
                             f"{self.object_mask.shape}")
        for name, shape in (("K", (3, 3)), ("cam_to_world", (4, 4)), ("robot_base", (4, 4))):
            if np.shape(getattr(self, name)) != shape:
                raise ValueError(f"{name} must be {shape}; got {np.shape(getattr(self, name))}")
        if self.object_kind not in ("rigid", "articulated"):
            raise ValueError(f"object_kind must be 'rigid' or 'articulated'; got {self.object_kind!r}")


@dataclass
class PlanSegment:
    """One phase: joint targets q (N,n) and the gripper command per step (N,) bool, True = closed."""

    name: str
    q: np.ndarray
    closed: np.ndarray
    result: object = None  # the TrajOptResult that made it, if any


@dataclass
class Plan:
    """A full manipulation plan, phases in execution order.

    grasp: the chosen ``physflow.plan.rigid.grasp.Grasp``; object_poses (T,4,4): object motion from
    frame 0 (Kabsch); ee_targets (T,4,4): T_ee(t) = T_obj(t)·T_grasp in the world frame;
    timings [s] per stage; context: what ``RigidExecutor.replan_after_grasp`` needs (the
    planner's obstacles and margins), None for a plan made elsewhere.
    """

    robot_uid: str
    joint_names: list[str]
    segments: list[PlanSegment]
    grasp: object
    object_poses: np.ndarray
    ee_targets: np.ndarray
    timings: dict = field(default_factory=dict)
    context: dict | None = field(default=None, repr=False, compare=False)

    def stacked(self) -> tuple[np.ndarray, np.ndarray]:
        """All phases concatenated: q (N,n), closed (N,)."""
        return (np.concatenate([s.q for s in self.segments]),
                np.concatenate([s.closed for s in self.segments]))

    def segment(self, name: str) -> PlanSegment:
        for s in self.segments:
            if s.name == name:
                return s
        raise KeyError(f"plan has no segment {name!r}; segments: {[s.name for s in self.segments]}")
