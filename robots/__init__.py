"""Robots of physflow: ManiSkill's Franka Panda and a Spot-with-arm agent built here.

``robot_description(uid)`` gives what a planner needs without creating an env: the URDF path,
the TCP link, joint names in the articulation's qpos order, gripper values and the home qpos.
The ManiSkill agents themselves live in ``physflow.robots.panda`` (controller settings on top
of ManiSkill's ``panda``) and ``physflow.robots.spot`` (uid ``"spot_arm"``); importing
``physflow.tasks`` registers both.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

ROBOT_UIDS = ("panda", "spot_arm")
CONTROL_DT = 0.05  # s per control step of both robots in physflow's tasks (20 Hz, ManiSkill's default)


@dataclass(frozen=True)
class RobotDescription:
    """Static facts about one robot.

    ``qpos_joint_names``: every active joint, in the order of ``robot.get_qpos()``.
    ``arm_joint_names`` / ``gripper_joint_names`` / ``base_joint_names``: subsets of it; base
    joints are planar virtual joints (x [m], y [m], yaw [rad]) in the robot's mount frame.
    ``gripper_open`` / ``gripper_closed``: joint target for each gripper joint [m or rad].
    ``home_qpos``: (len(qpos_joint_names),) the "rest"/"arm ready" keyframe.
    ``ik_root_link``: the link the end-effector controller's IK is expressed in.
    ``retract_qpos``: (len(qpos_joint_names),) the arm folded up, away from the table in front
    (gripper as at home): the family of first-look poses, turned about ``turn_joint`` (the arm's
    vertical shoulder joint), that ``physflow.run.look_pose`` chooses from.
    """

    uid: str
    urdf_path: str
    tcp_link: str
    ik_root_link: str
    qpos_joint_names: tuple[str, ...]
    arm_joint_names: tuple[str, ...]
    gripper_joint_names: tuple[str, ...]
    base_joint_names: tuple[str, ...]
    gripper_open: float
    gripper_closed: float
    home_qpos: np.ndarray
    retract_qpos: np.ndarray
    turn_joint: str


def robot_description(uid: str) -> RobotDescription:
    """The ``RobotDescription`` of ``uid`` ("panda" or "spot_arm"); generates Spot's URDF if needed."""
    if uid == "panda":
        from .panda import panda_description

        return panda_description()
    if uid == "spot_arm":
        from .spot_urdf import spot_description

        return spot_description()
    raise ValueError(f"robot_description: unknown robot uid {uid!r}; known {ROBOT_UIDS}")
