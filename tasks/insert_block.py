"""Insert a block into the matching hole of a board.

Randomisation (per seed): block xy in (-0.06, -0.13) +- (0.04, 0.04) m, yaw in [-pi/2, pi/2],
standing upright; board xy in (0.05, 0.10) +- (0.04, 0.04) m, yaw in [-pi/4, pi/4].
The hole is square, 3 mm wider than the block on each side, through the 5 cm board.
Goal: the block upright in the hole, its base on the table, yaw aligned with the board.
Success: block centre within the hole (xy offset <= clearance + 2 mm), base at most 2.5 cm
above the table (i.e. >= 2.5 cm deep in the hole), upright within 10 deg.
Metrics: xy offset [m], base height [m], tilt [rad].
"""

from __future__ import annotations

import numpy as np
import torch

from mani_skill.utils.registration import register_env

from .objects import BOARD, HOLE_CLEARANCE, build_block, build_board
from .rigid_base import RigidTaskEnv, up_axis, yaw_quat
from .spec import Box, Pose

BLOCK_REGION = ((-0.06, -0.13), (0.04, 0.04))
BOARD_REGION = ((0.05, 0.10), (0.04, 0.04))
MAX_BASE_HEIGHT, MAX_TILT = 0.025, np.deg2rad(10.0)
LIFT = 0.08  # via poses: block base this far above the board top


@register_env("PhysflowInsertBlock-v1", max_episode_steps=400)
class InsertBlockEnv(RigidTaskEnv):
    TASK_ID = "PhysflowInsertBlock-v1"
    INSTRUCTION = "insert the block into the hole of the board"
    OBJECT_NAME = "block"
    # High, from the front-right: the block's top face stays in view while it sinks into the hole
    # (from the shared lower view the board hides it, and the flow's last poses are 2-5 cm off).
    SENSOR_EYE, SENSOR_TARGET = (0.30, 0.12, 0.70), (0.0, 0.0, 0.02)

    def _build_objects(self):
        self.obj = build_block(self.scene, "block", seed=31)
        self.board = build_board(self.scene, "board", seed=32)

    def _place_objects(self, rng, options):
        xy, yaw = self.sample_xy_yaw(rng, *BLOCK_REGION, (-np.pi / 2, np.pi / 2))
        self._place_actor(self.obj, xy, 0.0, yaw)
        bxy, byaw = self.sample_xy_yaw(rng, *BOARD_REGION, (-np.pi / 4, np.pi / 4))
        self._place_actor(self.board, bxy, 0.0, byaw)

    def _goal_pose(self) -> Pose:
        board = self.actor_pose(self.board)
        # the square hole is symmetric under 90 deg turns: pick the one closest to the block's yaw
        qb = self.actor_pose(self.obj).quaternion_wxyz
        yaw_b = 2 * np.arctan2(qb[3], qb[0])
        yaw_h = 2 * np.arctan2(board.quaternion_wxyz[3], board.quaternion_wxyz[0])
        k = np.round((yaw_b - yaw_h) / (np.pi / 2))
        return Pose([board.position[0], board.position[1], 0.0], yaw_quat(yaw_h + k * np.pi / 2))

    def _via_poses(self):
        start, goal = self.actor_pose(self.obj), self._goal_pose()
        above = BOARD["height"] + LIFT
        return [Pose(start.position + [0, 0, above], start.quaternion_wxyz),
                Pose(goal.position + [0, 0, above], goal.quaternion_wxyz)]

    def _task_obstacles(self):
        p = self.actor_pose(self.board).position
        r = BOARD["half"] * np.sqrt(2)  # AABB of the board at any yaw
        return [Box("board", [p[0], p[1], BOARD["height"] / 2], [r, r, BOARD["height"] / 2])]

    def _evaluate(self):
        p = self.obj.pose.p
        board = self.board.pose.p
        xy_off = torch.linalg.norm(p[:, :2] - board[:, :2], dim=-1)
        tilt = torch.arccos(torch.clamp(up_axis(self.obj.pose.q)[:, 2], -1, 1))
        base = p[:, 2]
        success = (xy_off <= HOLE_CLEARANCE + 0.002) & (base <= MAX_BASE_HEIGHT) & (tilt <= MAX_TILT)
        return dict(success=success, xy_offset=xy_off, base_height=base, tilt=tilt)
