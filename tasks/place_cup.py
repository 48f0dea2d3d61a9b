"""Place a cup on a saucer.

Randomisation (per seed): cup xy in (-0.05, -0.12) +- (0.05, 0.05) m, yaw in [-pi, pi];
saucer xy in (0.05, 0.12) +- (0.05, 0.05) m. Both stand on the table (z = 0).
Goal: the cup upright, centred on the saucer, its base on the saucer's top.
Success: cup axis within 10 deg of vertical, xy offset from the saucer centre <= 2 cm, base
within 1 cm of the saucer top, at rest. Metrics: xy offset [m], tilt [rad], base height [m].
"""

from __future__ import annotations

import numpy as np
import torch

from mani_skill.utils.registration import register_env

from .objects import SAUCER, build_cup, build_saucer
from .rigid_base import RigidTaskEnv, up_axis
from .spec import Pose

CUP_REGION = ((-0.05, -0.12), (0.05, 0.05))
SAUCER_REGION = ((0.05, 0.12), (0.05, 0.05))
XY_TOLERANCE, Z_TOLERANCE, MAX_TILT = 0.02, 0.01, np.deg2rad(10.0)
LIFT = 0.12


@register_env("PhysflowPlaceCup-v1", max_episode_steps=400)
class PlaceCupEnv(RigidTaskEnv):
    TASK_ID = "PhysflowPlaceCup-v1"
    INSTRUCTION = "place the cup on the saucer"
    OBJECT_NAME = "cup"

    def _build_objects(self):
        self.obj = build_cup(self.scene, "cup", seed=21)
        self.saucer = build_saucer(self.scene, "saucer", seed=22)

    def _place_objects(self, rng, options):
        xy, yaw = self.sample_xy_yaw(rng, *CUP_REGION, (-np.pi, np.pi))
        self._place_actor(self.obj, xy, 0.0, yaw)
        sxy, _ = self.sample_xy_yaw(rng, *SAUCER_REGION, (0, 0))
        self._place_actor(self.saucer, sxy, 0.0, 0.0)

    def _saucer_xy(self) -> np.ndarray:
        return self.actor_pose(self.saucer).position[:2]

    def _goal_pose(self) -> Pose:
        start = self.actor_pose(self.obj)
        xy = self._saucer_xy()
        return Pose([xy[0], xy[1], SAUCER["height"]], start.quaternion_wxyz)

    def _via_poses(self):
        start, goal = self.actor_pose(self.obj), self._goal_pose()
        return [Pose(start.position + [0, 0, LIFT], start.quaternion_wxyz),
                Pose(goal.position + [0, 0, LIFT], goal.quaternion_wxyz)]

    def _evaluate(self):
        p = self.obj.pose.p
        saucer = self.saucer.pose.p
        xy_off = torch.linalg.norm(p[:, :2] - saucer[:, :2], dim=-1)
        tilt = torch.arccos(torch.clamp(up_axis(self.obj.pose.q)[:, 2], -1, 1))
        base_err = torch.abs(p[:, 2] - (saucer[:, 2] + SAUCER["height"]))
        success = (xy_off <= XY_TOLERANCE) & (tilt <= MAX_TILT) & (base_err <= Z_TOLERANCE) & self._at_rest()
        return dict(success=success, xy_offset=xy_off, tilt=tilt, base_height_error=base_err)
