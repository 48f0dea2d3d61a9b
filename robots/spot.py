"""Spot with arm as a ManiSkill agent (uid ``"spot_arm"``), from the URDF in ``spot_urdf``.

Action layout per control mode (concatenated in this order):

- ``"pd_joint_pos"``: base (x [m], y [m], yaw [rad], absolute targets in the mount frame),
  arm (6 absolute joint targets, rad), gripper (1 absolute target, rad: 0 closed, -1.2 open).
- ``"pd_ee_delta_pose"``: arm (6-D TCP delta [dx, dy, dz, rx, ry, rz], normalised [-1, 1] =
  +-0.1 m / +-0.1 rad, IK rooted at the ``body`` link), gripper (absolute, rad), base (3 deltas
  on the held base target, +-0.1 m / rad per step).

Gravity: the legs are welded to the body and the body rides on planar virtual joints, so it
cannot fall; ManiSkill's ``balance_passive_force`` (on by default) cancels gravity on every link
(including the arm), so PD targets are tracked without sag. Objects in the scene feel gravity.
"""

from __future__ import annotations

from copy import deepcopy

import numpy as np
import sapien

from mani_skill.agents.base_agent import BaseAgent, Keyframe
from mani_skill.agents.controllers import (
    PDEEPoseControllerConfig,
    PDJointPosControllerConfig,
    deepcopy_dict,
)
from mani_skill.agents.registration import register_agent
from mani_skill.utils import sapien_utils

from .spot_urdf import (
    ARM_JOINTS, ARM_READY, ARM_STOWED, BASE_JOINTS, GRIPPER_CLOSED, GRIPPER_JOINT, GRIPPER_OPEN,
    TCP_LINK, write_spot_urdfs,
)

_URDF, _IK_URDF = write_spot_urdfs()


@register_agent()
class SpotArm(BaseAgent):
    uid = "spot_arm"
    urdf_path = _URDF
    urdf_config = dict(
        _materials=dict(jaw=dict(static_friction=2.0, dynamic_friction=2.0, restitution=0.0)),
        link=dict(arm_link_fngr=dict(material="jaw", patch_radius=0.05, min_patch_radius=0.05),
                  arm_link_wr1=dict(material="jaw", patch_radius=0.05, min_patch_radius=0.05)),
    )
    # primitive-shape links touch each other at the joints: self-collision would only jam them
    disable_self_collisions = True
    keyframes = dict(
        stand=Keyframe(pose=sapien.Pose(), qpos=np.concatenate([np.zeros(3), ARM_STOWED[:6], [GRIPPER_CLOSED]])),
        arm_stowed=Keyframe(pose=sapien.Pose(), qpos=np.concatenate([np.zeros(3), ARM_STOWED])),
        arm_ready=Keyframe(pose=sapien.Pose(), qpos=np.concatenate([np.zeros(3), ARM_READY])),
    )
    arm_joint_names = list(ARM_JOINTS)
    gripper_joint_names = [GRIPPER_JOINT]
    base_joint_names = list(BASE_JOINTS)
    ee_link_name = TCP_LINK
    arm_stiffness, arm_damping, arm_force_limit = 2e3, 2e2, 300.0
    base_stiffness, base_damping, base_force_limit = 1e5, 1e4, 1e5
    # The jaw's first contact is often a top edge with the object on the table: the reaction of a
    # strong squeeze (40 N m, ~600 N at the jaw) pushed the PD-held arm away and the object with it.
    # 1.5 N m (~25 N at the jaw's ~6 cm lever) holds the task objects with the jaws' friction of 2.
    gripper_stiffness, gripper_damping, gripper_force_limit = 300.0, 1.5, 1.5

    @property
    def _controller_configs(self):
        arm_joint = PDJointPosControllerConfig(
            self.arm_joint_names, lower=None, upper=None, stiffness=self.arm_stiffness,
            damping=self.arm_damping, force_limit=self.arm_force_limit, normalize_action=False)
        arm_ee = PDEEPoseControllerConfig(
            joint_names=self.arm_joint_names, pos_lower=-0.1, pos_upper=0.1, rot_lower=-0.1,
            rot_upper=0.1, stiffness=self.arm_stiffness, damping=self.arm_damping,
            force_limit=self.arm_force_limit, ee_link=self.ee_link_name, urdf_path=_IK_URDF,
            root_link_name="body")
        gripper = PDJointPosControllerConfig(
            self.gripper_joint_names, lower=GRIPPER_OPEN - 0.2, upper=GRIPPER_CLOSED + 0.05,
            stiffness=self.gripper_stiffness, damping=self.gripper_damping, force_limit=self.gripper_force_limit,
            normalize_action=False)
        base_abs = PDJointPosControllerConfig(
            self.base_joint_names, lower=None, upper=None, stiffness=self.base_stiffness,
            damping=self.base_damping, force_limit=self.base_force_limit, normalize_action=False)
        base_delta = PDJointPosControllerConfig(
            self.base_joint_names, lower=-0.1, upper=0.1, stiffness=self.base_stiffness,
            damping=self.base_damping, force_limit=self.base_force_limit, use_delta=True,
            use_target=True)
        configs = dict(
            pd_joint_pos=dict(base=base_abs, arm=arm_joint, gripper=gripper),
            pd_ee_delta_pose=dict(arm=arm_ee, gripper=deepcopy(gripper), base=base_delta),
        )
        return deepcopy_dict(configs)

    def _after_init(self):
        links = self.robot.get_links()
        self.tcp = sapien_utils.get_obj_by_name(links, TCP_LINK)
        self.body_link = sapien_utils.get_obj_by_name(links, "body")
        self.finger_link = sapien_utils.get_obj_by_name(links, "arm_link_fngr")
        self.palm_link = sapien_utils.get_obj_by_name(links, "arm_link_wr1")

    def is_grasping(self, obj, min_force: float = 0.5):
        """True where both jaws press on ``obj`` with at least ``min_force`` N."""
        import torch

        f1 = torch.linalg.norm(self.scene.get_pairwise_contact_forces(self.finger_link, obj), axis=1)
        f2 = torch.linalg.norm(self.scene.get_pairwise_contact_forces(self.palm_link, obj), axis=1)
        return (f1 >= min_force) & (f2 >= min_force)

    def is_static(self, threshold: float = 0.2):
        import torch

        qvel = self.robot.get_qvel()[..., 3:-1]
        return torch.max(torch.abs(qvel), 1)[0] <= threshold
