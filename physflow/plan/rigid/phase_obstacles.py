"""Which obstacles each phase of a rigid plan is checked against, and with what margins.

The scene's boxes are coarse AABBs. The one around the grasp point is the object being grasped
(the cabinet around a drawer's handle): never an obstacle once the gripper goes for it. Boxes
the flow carries the TCP into are the goal (the rack a mug hangs on, the board a block goes
in): the grasp approach and the held object are still checked against them (the object may
touch its goal only where the flow puts it there, ``physflow.plan.rigid.held_object``), but
the arm's own spheres are not during the follow and the retreat, whose hand must reach into
them. Margins are per sphere and obstacle pair ((S,O), obstacle order as ``Obstacles``
lists them); a sphere that starts closer than ε to an obstacle (Spot's body over the table
edge) keeps its start distance less 1 mm: it may leave, not go deeper.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.plan.rigid.collision import Obstacles, RobotSpheres
from physflow.plan.rigid.kinematics import KinematicChain
from physflow.plan.rigid.packed_obstacles import PackedObstacles


def boxes_containing(obstacles: Obstacles, points: np.ndarray) -> np.ndarray:
    """(B,) bool: the boxes of ``obstacles`` that contain any of ``points`` (N,3)."""
    points = np.atleast_2d(points)
    return np.array([bool(np.any(np.all(np.abs((points - c) @ rot) <= half, axis=1)))
                     for c, rot, half in obstacles.boxes], bool)


def margin_check(spheres: RobotSpheres, chain: KinematicChain, obstacles: Obstacles, margins):
    """``accept(q) -> bool`` for IK: every sphere at least its margin (S,) [m] from every obstacle."""
    packed = PackedObstacles(obstacles)
    return lambda q: bool(np.all(packed.distances(spheres.world(chain, q)) - spheres.radii[:, None]
                                 >= np.asarray(margins)[:, None]))


def pair_margins(spheres: RobotSpheres, chain: KinematicChain, q: np.ndarray, obstacles: Obstacles,
                 margin: float) -> np.ndarray:
    """(S,O) margins [m]: ``margin``, or a pair's distance at ``q`` less 1 mm where smaller."""
    centres = spheres.world(chain, q)
    dist = PackedObstacles(obstacles).distances(centres) - spheres.radii[:, None]
    return np.minimum(margin, dist - 1e-3)


@dataclass
class PhaseObstacles:
    """obstacles (base frame) for the grasp approach, the follow and the retreat (the scene
    without the grasped object's boxes); goal (O,) bool: the boxes the follow's TCP path enters;
    arm_margins (S,O) [m] of the arm spheres for the grasp approach; held: the held object's
    spheres (None: not modelled)."""

    obstacles: Obstacles
    goal: np.ndarray
    arm_margins: np.ndarray
    held: RobotSpheres | None = None

    @classmethod
    def of(cls, obstacles: Obstacles, grasp_point: np.ndarray, tcp_path: np.ndarray, spheres: RobotSpheres,
           chain: KinematicChain, q_now: np.ndarray, margin: float, held: RobotSpheres | None = None):
        """For a grasp at ``grasp_point`` (3,) and a follow along ``tcp_path`` (T,3), base frame."""
        grasped = boxes_containing(obstacles, grasp_point[None])
        kept = Obstacles(list(obstacles.halfspaces), [b for b, g in zip(obstacles.boxes, grasped) if not g],
                         list(obstacles.spheres))
        n_h = len(kept.halfspaces)
        goal = np.zeros(n_h + len(kept.boxes) + len(kept.spheres), bool)
        goal[n_h:n_h + len(kept.boxes)] = boxes_containing(kept, tcp_path)
        return cls(kept, goal, pair_margins(spheres, chain, q_now, kept, margin), held)

    def follow_margins(self, steps: int) -> np.ndarray:
        """(steps,S,O) arm margins for the follow and the retreat: the goal boxes unchecked."""
        out = np.where(self.goal[None], -np.inf, self.arm_margins)
        return np.broadcast_to(out, (steps,) + out.shape)

    def approach_margins(self, steps: int) -> np.ndarray:
        """(steps,S,O) arm margins for the grasp approach: every kept obstacle checked."""
        return np.broadcast_to(self.arm_margins, (steps,) + self.arm_margins.shape)

    def held_moved(self, in_hand: np.ndarray) -> "PhaseObstacles":
        """The same phase with the held spheres moved by ``in_hand`` (4,4), TCP frame (a grasp
        that pushed the object, an in-hand slip seen at a checkpoint)."""
        from dataclasses import replace

        from physflow.plan.rigid.held_object import moved_in_hand

        return self if self.held is None else replace(self, held=moved_in_hand(self.held, in_hand))

    def free(self, spheres: RobotSpheres, chain: KinematicChain, q: np.ndarray, follow: bool = False) -> bool:
        """Whether configuration q (n,) keeps the arm margins (``follow``: the goal boxes skipped)."""
        centres = spheres.world(chain, q)
        dist = PackedObstacles(self.obstacles).distances(centres) - spheres.radii[:, None]
        need = np.where(self.goal[None], -np.inf, self.arm_margins) if follow else self.arm_margins
        return bool(np.all(dist >= need))
