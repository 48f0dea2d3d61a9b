"""What a task tells the rest of physflow: object, goal, obstacles, table, camera.

Every physflow task env exposes ``env.unwrapped.task_spec() -> TaskSpec``. The spec is a
snapshot taken at the time of the call (after ``reset`` it describes the episode's initial
state). All poses are in the world (= ManiSkill scene) frame, metres, quaternions **wxyz**.

Env methods that come with it (see ``tasks/scene_base.py``):

- ``set_object_pose(position (3,), quaternion_wxyz (4,))``: rigid tasks, place the object
  kinematically (velocities zeroed, no physics step) -- for rendering a flow video;
- ``set_drawer_opening(opening_m)``: drawer task, set the prismatic joint position;
- ``set_rope_particles(points (N,3))``: rope task, set the particle positions (zero velocity);
- ``set_robot_visible(visible: bool)``: hide or show every robot link to all cameras;
- ``robot_description()``: the agent's URDF path, TCP link, joint names (``physflow.robots``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Union

import numpy as np

TASK_KINDS = ("rigid", "articulated", "deformable")


def _frozen_array(value, shape: tuple, name: str) -> np.ndarray:
    """Return ``value`` as a read-only float64 array, checking its shape (-1 = any)."""
    arr = np.array(value, dtype=np.float64)
    if arr.ndim != len(shape) or any(s != -1 and s != a for s, a in zip(shape, arr.shape)):
        raise ValueError(f"{name}: expected shape {shape}, got {arr.shape}")
    if not np.all(np.isfinite(arr)):
        raise ValueError(f"{name}: contains non-finite values")
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class Pose:
    """A rigid pose: ``position`` (3,) m and unit ``quaternion_wxyz`` (4,)."""

    position: np.ndarray
    quaternion_wxyz: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "position", _frozen_array(self.position, (3,), "Pose.position"))
        q = _frozen_array(self.quaternion_wxyz, (4,), "Pose.quaternion_wxyz")
        norm = float(np.linalg.norm(q))
        if abs(norm - 1.0) > 1e-3:
            raise ValueError(f"Pose.quaternion_wxyz: norm {norm:.4f} is not 1")
        q = q / norm
        q.setflags(write=False)
        object.__setattr__(self, "quaternion_wxyz", q)

    def matrix(self) -> np.ndarray:
        """Homogeneous 4x4 transform (object -> world)."""
        w, x, y, z = self.quaternion_wxyz
        rot = np.array([
            [1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)],
            [2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)],
            [2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)],
        ])
        out = np.eye(4)
        out[:3, :3] = rot
        out[:3, 3] = self.position
        return out


@dataclass(frozen=True)
class Box:
    """Axis-aligned box in world: ``centre`` (3,) m, ``half_size`` (3,) m, and its name."""

    name: str
    centre: np.ndarray
    half_size: np.ndarray

    def __post_init__(self):
        object.__setattr__(self, "centre", _frozen_array(self.centre, (3,), f"Box({self.name}).centre"))
        hs = _frozen_array(self.half_size, (3,), f"Box({self.name}).half_size")
        if np.any(hs <= 0):
            raise ValueError(f"Box({self.name}).half_size must be > 0, got {hs}")
        object.__setattr__(self, "half_size", hs)

    def contains(self, points: np.ndarray) -> np.ndarray:
        """(M,3) points -> (M,) bool, True inside (or on) the box."""
        return np.all(np.abs(np.asarray(points) - self.centre) <= self.half_size, axis=-1)


@dataclass(frozen=True)
class RigidGoal:
    """Rigid object: current pose, goal pose, and via poses the motion should pass (in order).

    ``insertion``: the path from the last via to the goal threads the object onto something (the
    mug's ring onto the peg), so that via is a precise pre-insertion pose, not a waypoint to vary.
    """

    start: Pose
    goal: Pose
    via: tuple[Pose, ...] = ()
    insertion: bool = False


@dataclass(frozen=True)
class ArticulatedGoal:
    """Drawer: pull the prismatic ``joint_name`` of ``articulation_name`` to ``goal_opening`` m.

    ``open_direction`` (3,) is the unit world direction the drawer moves when opening;
    ``handle_link`` is the link to grasp and ``handle_position`` (3,) its grasp point now.
    """

    articulation_name: str
    joint_name: str
    handle_link: str
    start_opening: float
    goal_opening: float
    open_direction: np.ndarray
    handle_position: np.ndarray

    def __post_init__(self):
        d = _frozen_array(self.open_direction, (3,), "ArticulatedGoal.open_direction")
        object.__setattr__(self, "open_direction", d)
        object.__setattr__(self, "handle_position",
                           _frozen_array(self.handle_position, (3,), "ArticulatedGoal.handle_position"))


@dataclass(frozen=True)
class DeformableGoal:
    """Rope: particle positions now and at the goal, both (N,3) m, same particle order."""

    start_particles: np.ndarray
    goal_particles: np.ndarray

    def __post_init__(self):
        s = _frozen_array(self.start_particles, (-1, 3), "DeformableGoal.start_particles")
        g = _frozen_array(self.goal_particles, (-1, 3), "DeformableGoal.goal_particles")
        if s.shape != g.shape:
            raise ValueError(f"DeformableGoal: start {s.shape} and goal {g.shape} differ")
        object.__setattr__(self, "start_particles", s)
        object.__setattr__(self, "goal_particles", g)


Goal = Union[RigidGoal, ArticulatedGoal, DeformableGoal]
_GOAL_FOR_KIND = {"rigid": RigidGoal, "articulated": ArticulatedGoal, "deformable": DeformableGoal}


@dataclass(frozen=True)
class TaskSpec:
    """One task instance as the flow generator and executors see it.

    ``segmentation_ids``: ids of the object's visual bodies in the camera's segmentation image
    (``CameraFrame.segmentation``); for the drawer, the drawer link(s); for the rope, its beads.
    ``obstacles``: world AABBs the robot and the object must clear (table, rack, board, cabinet...).
    ``table_height``: z of the table top in m (the rope's ground).
    ``camera_name``: the sensor camera to read with ``physflow.tasks.camera.read_camera``.
    ``robot_uid``: "panda" or "spot_arm".
    """

    task_id: str
    instruction: str
    object_name: str
    object_kind: str
    segmentation_ids: tuple[int, ...]
    goal: Goal
    obstacles: tuple[Box, ...]
    table_height: float
    camera_name: str = "base_camera"
    robot_uid: str = "panda"
    extras: dict = field(default_factory=dict)

    def __post_init__(self):
        if self.object_kind not in TASK_KINDS:
            raise ValueError(f"TaskSpec.object_kind: {self.object_kind!r} not in {TASK_KINDS}")
        want = _GOAL_FOR_KIND[self.object_kind]
        if not isinstance(self.goal, want):
            raise ValueError(f"TaskSpec.goal: kind {self.object_kind!r} needs {want.__name__}, "
                             f"got {type(self.goal).__name__}")
        if len(self.segmentation_ids) == 0:
            raise ValueError("TaskSpec.segmentation_ids: empty")
        object.__setattr__(self, "segmentation_ids", tuple(int(i) for i in self.segmentation_ids))
        object.__setattr__(self, "obstacles", tuple(self.obstacles))
