"""Hang a mug on a rack by its handle.

Randomisation (per seed): mug xy in (-0.06, -0.12) +- (0.04, 0.04) m, yaw in [-pi, pi],
standing upright; rack xy in (0.08, 0.10) +- (0.03, 0.03) m, yaw in [-pi/6, pi/6]. The rack's peg
leaves the post at 0.24 m height along the rack's +y axis, tilted up 15 deg.
Goal: the mug upright with its handle ring (axis = mug y) threaded on the peg 6 cm from the
post, ring top resting on the peg. Via poses: lifted, then in front of the peg's tip.
Success: the peg axis passes through the handle ring (ring centre within the ring's inner
radius of the axis, between post and knob), the mug off the table (base >= 3 cm up), at rest.
Metrics: ring-to-peg distance [m], position along the peg [m], base height [m].
"""

from __future__ import annotations

import numpy as np
import sapien
import torch

from mani_skill.utils.registration import register_env

from .objects import MUG, RACK, build_mug, build_rack, mug_handle_centre, peg_frame
from .rigid_base import RigidTaskEnv, yaw_quat
from .spec import Box, Pose

MUG_REGION = ((-0.06, -0.12), (0.04, 0.04))
RACK_REGION = ((0.08, 0.10), (0.03, 0.03))
PEG_SLOT = 0.06  # goal position of the ring along the peg [m]
BEYOND_TIP = 0.05  # the pre-insertion pose: the ring this far beyond the peg's tip [m]
MIN_BASE_HEIGHT = 0.03


@register_env("PhysflowHangMug-v1", max_episode_steps=400)
class HangMugEnv(RigidTaskEnv):
    TASK_ID = "PhysflowHangMug-v1"
    INSTRUCTION = "hang the mug on the rack"
    OBJECT_NAME = "mug"
    INSERTION = True  # the ring threads the peg from the last via on
    # High (~60 deg down) from the front-left: the mug lifted 30 cm over the post stays in the image
    # and its turn about z is close to an in-image rotation, so rim, inside and handle stay tracked
    # (from the shared front-right view it leaves the image). From the left the resting arm hides
    # < 3 % of the mug's first-frame pixels (straight overhead it hid 85-94 %, spoiling the grasp).
    SENSOR_EYE, SENSOR_TARGET = (0.40, -0.30, 0.95), (0.0, 0.0, 0.12)

    def _build_objects(self):
        self.obj = build_mug(self.scene, "mug", seed=41)
        self.rack = build_rack(self.scene, "rack", seed=42)

    def _place_objects(self, rng, options):
        xy, yaw = self.sample_xy_yaw(rng, *MUG_REGION, (-np.pi, np.pi))
        self._place_actor(self.obj, xy, 0.0, yaw)
        rxy, ryaw = self.sample_xy_yaw(rng, *RACK_REGION, (-np.pi / 6, np.pi / 6))
        self._place_actor(self.rack, rxy, 0.0, ryaw)

    def _rack_sapien_pose(self) -> sapien.Pose:
        p = self.actor_pose(self.rack)
        return sapien.Pose(p.position, p.quaternion_wxyz)

    def _mug_pose_for_ring(self, ring_centre: np.ndarray) -> Pose:
        """Upright mug whose y axis follows the peg (rack yaw) with its ring centre at ``ring_centre``."""
        q = self.actor_pose(self.rack).quaternion_wxyz
        yaw = 2 * np.arctan2(q[3], q[0])
        rot = sapien.Pose(q=yaw_quat(yaw)).to_transformation_matrix()[:3, :3]
        return Pose(ring_centre - rot @ mug_handle_centre(), yaw_quat(yaw))

    def _goal_pose(self) -> Pose:
        start, direction = peg_frame(self._rack_sapien_pose())
        drop = MUG["handle_major"] - MUG["handle_minor"] - RACK["peg_radius"]
        return self._mug_pose_for_ring(start + PEG_SLOT * direction - np.array([0, 0, drop]))

    def _via_poses(self):
        """Lifted (30 cm, and 4 cm over the post); over the peg's tip; the ring 5 cm beyond the tip, 6 mm above the peg axis.
        The straight slide from there to the goal keeps the ring (inner radius 20 mm) within 3 mm
        of centred on the axis where it passes the knob (r = 13 mm); no segment crosses the rack.
        At 3 cm beyond the tip, Spot's arm, trailing its targets by ~8 mm, set the mug down on the
        knob while lowering it there."""
        start = self.actor_pose(self.obj)
        peg0, direction = peg_frame(self._rack_sapien_pose())
        clear = 0.02 + RACK["post_height"] + 0.04  # the mug's base 4 cm over the post's top
        lift = Pose(np.r_[start.position[:2], max(start.position[2] + 0.30, clear)], start.quaternion_wxyz)
        before_tip = self._mug_pose_for_ring(peg0 + (RACK["peg_length"] + BEYOND_TIP) * direction + [0, 0, 0.006])
        above_tip = Pose(np.r_[before_tip.position[:2], max(lift.position[2], before_tip.position[2] + 0.06)],
                         before_tip.quaternion_wxyz)
        return [lift, above_tip, before_tip]

    def _task_obstacles(self):
        """Base plate, post and peg (with its knob) as separate world AABBs."""
        p = self.actor_pose(self.rack).position
        peg0, direction = peg_frame(self._rack_sapien_pose())
        tip = peg0 + RACK["peg_length"] * direction
        knob = 0.013
        lo, hi = np.minimum(peg0, tip) - knob, np.maximum(peg0, tip) + knob
        post_half = RACK["post_height"] / 2
        return [Box("rack_base", [p[0], p[1], 0.01], [0.07, 0.07, 0.01]),
                Box("rack_post", [p[0], p[1], 0.02 + post_half], [RACK["post_radius"], RACK["post_radius"], post_half]),
                Box("rack_peg", 0.5 * (lo + hi), 0.5 * (hi - lo))]

    def _ring_state(self):
        """(ring centre (B,3) world, distance to the peg axis (B,), position along the peg (B,))."""
        mat = self.obj.pose.to_transformation_matrix()
        centre_local = torch.tensor(mug_handle_centre(), dtype=torch.float32)
        centre = mat[:, :3, :3] @ centre_local + mat[:, :3, 3]
        start, direction = peg_frame(self._rack_sapien_pose())
        start = torch.tensor(start, dtype=torch.float32)
        direction = torch.tensor(direction, dtype=torch.float32)
        rel = centre - start
        along = rel @ direction
        dist = torch.linalg.norm(rel - along[:, None] * direction, dim=-1)
        return centre, dist, along

    def _evaluate(self):
        _, dist, along = self._ring_state()
        base = self.obj.pose.p[:, 2]
        threaded = (dist < MUG["handle_major"] - MUG["handle_minor"]) & (along > 0) & (along < RACK["peg_length"])
        success = threaded & (base >= MIN_BASE_HEIGHT) & self._at_rest()
        return dict(success=success, ring_to_peg=dist, along_peg=along, base_height=base)
