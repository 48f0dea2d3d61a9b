"""Water a plant: pour from a cup of water into the plant's pot.

Randomisation (per seed): cup xy in (-0.11, -0.12) +- (0.04, 0.04) m, yaw in [-pi, pi];
pot xy in (0.02, 0.12) +- (0.03, 0.03) m (5 cm nearer the robot than the other tasks: the pour's
final grip lies beyond the pot, and at 0.70-0.72 m from the Panda's base it was out of reach). Water is a visual surface inside the cup (not simulated).
Goal: the cup tilted 100 deg towards the pot, its lip 6 cm above the pot's centre.
Success: cup axis tilted past 70 deg (pouring) with the lowest rim point inside the pot's
opening (xy within the inner radius) and above the pot's rim.
Metrics: tilt [rad], lip-to-pot xy distance [m], lip height above the rim [m].
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from .objects import CUP, POT, build_cup, build_pot
from .rigid_base import RigidTaskEnv, quat_mul, up_axis
from .spec import Box, Pose

CUP_REGION = ((-0.11, -0.12), (0.04, 0.04))
POT_REGION = ((0.02, 0.12), (0.03, 0.03))
GOAL_TILT, POUR_TILT = np.deg2rad(100.0), np.deg2rad(70.0)
LIP_ABOVE_POT = 0.06


@register_env("PhysflowWaterPlant-v1", max_episode_steps=400)
class WaterPlantEnv(RigidTaskEnv):
    TASK_ID = "PhysflowWaterPlant-v1"
    INSTRUCTION = "water the plant with the cup"
    OBJECT_NAME = "cup"
    # From the front-left, high: the pour's tilt axis (horizontal, across the cup-to-pot line) points
    # roughly at the camera, so the cup's seen side stays in view while it tilts, and the lifted cup
    # stays in the image over the pot (the shared front-right view loses it behind the pot and the top edge).
    SENSOR_EYE, SENSOR_TARGET = (0.40, -0.40, 0.50), (-0.05, 0.0, 0.15)

    def _build_objects(self):
        self.obj = build_cup(self.scene, "cup", seed=51, color=(0.9, 0.9, 0.92), water=True)
        self.pot = build_pot(self.scene, "pot", seed=52)

    def _place_objects(self, rng, options):
        xy, yaw = self.sample_xy_yaw(rng, *CUP_REGION, (-np.pi, np.pi))
        self._place_actor(self.obj, xy, 0.0, yaw)
        pxy, _ = self.sample_xy_yaw(rng, *POT_REGION, (0, 0))
        self._place_actor(self.pot, pxy, 0.0, 0.0)
        self._start = self.actor_pose(self.obj)

    def _goal_pose(self) -> Pose:
        start, pot = self._start, self.actor_pose(self.pot).position
        u = pot[:2] - start.position[:2]
        u = np.r_[u / np.linalg.norm(u), 0.0]
        axis = np.cross([0, 0, 1.0], u)
        q_tilt = np.r_[np.cos(GOAL_TILT / 2), np.sin(GOAL_TILT / 2) * axis]
        q = quat_mul(q_tilt, start.quaternion_wxyz)
        r_start = sapien.Pose(q=start.quaternion_wxyz).to_transformation_matrix()[:3, :3]
        lip_local = r_start.T @ (CUP["r_out"] * u) + np.array([0, 0, CUP["height"]])
        r_goal = sapien.Pose(q=q).to_transformation_matrix()[:3, :3]
        lip_target = np.array([pot[0], pot[1], POT["height"] + LIP_ABOVE_POT])
        return Pose(lip_target - r_goal @ lip_local, q)

    def _via_poses(self):
        start, goal = self._start, self._goal_pose()
        pot = self.actor_pose(self.pot).position
        u = (pot[:2] - start.position[:2]) / np.linalg.norm(pot[:2] - start.position[:2])
        pre = np.r_[pot[:2] - u * (POT["r_out"] + CUP["r_out"] + 0.02), POT["height"] + 0.04]
        return [Pose(start.position + [0, 0, 0.15], start.quaternion_wxyz), Pose(pre, start.quaternion_wxyz)]

    def _task_obstacles(self):
        p = self.actor_pose(self.pot).position
        return [Box("pot", [p[0], p[1], 0.09], [POT["r_out"], POT["r_out"], 0.09])]

    def _lowest_rim_point(self) -> torch.Tensor:
        """(B,3) world position of the rim point lowest in z."""
        mat = self.obj.pose.to_transformation_matrix()
        axis = mat[:, :3, 2]
        top = mat[:, :3, 3] + CUP["height"] * axis
        down = torch.tensor([0.0, 0.0, -1.0]).expand_as(axis)
        in_plane = down - (down * axis).sum(-1, keepdim=True) * axis
        norm = torch.linalg.norm(in_plane, dim=-1, keepdim=True).clamp_min(1e-6)
        return top + CUP["r_out"] * in_plane / norm

    def _evaluate(self):
        tilt = torch.arccos(torch.clamp(up_axis(self.obj.pose.q)[:, 2], -1, 1))
        lip = self._lowest_rim_point()
        pot = self.pot.pose.p
        lip_xy = torch.linalg.norm(lip[:, :2] - pot[:, :2], dim=-1)
        lip_h = lip[:, 2] - (pot[:, 2] + POT["height"])
        success = (tilt >= POUR_TILT) & (lip_xy <= POT["r_in"]) & (lip_h > 0)
        return dict(success=success, tilt=tilt, lip_to_pot_xy=lip_xy, lip_above_rim=lip_h)
