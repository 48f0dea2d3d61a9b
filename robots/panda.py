"""Franka Panda: ManiSkill's ``panda`` agent, used as is.

Its controller modes cover physflow's needs: ``"pd_joint_pos"`` (absolute targets for the 7 arm
joints + one gripper value in m, per finger, 0 closed .. 0.04 open) for executing planned
trajectories, and ``"pd_ee_delta_pose"`` (6-D TCP delta in the base frame, normalised to
[-1, 1] = +-0.1 m / +-0.1 rad, + gripper in [-1, 1]) for closed-loop use.
Gravity: ManiSkill compensates the passive forces (gravity, Coriolis) on the arm links
(``balance_passive_force=True``), so PD targets are tracked without sag.
"""

from __future__ import annotations

import numpy as np

from . import RobotDescription

PANDA_ARM_JOINTS = tuple(f"panda_joint{i}" for i in range(1, 8))
PANDA_GRIPPER_JOINTS = ("panda_finger_joint1", "panda_finger_joint2")
PANDA_TCP_LINK = "panda_hand_tcp"
# ManiSkill's "rest" keyframe: arm ready above the table, gripper open.
PANDA_REST_QPOS = np.array([0.0, np.pi / 8, 0.0, -5 * np.pi / 8, 0.0, 3 * np.pi / 4, np.pi / 4, 0.04, 0.04])
# Retracted: shoulder leaned back, elbow folded, hand up over the base, gripper open.
PANDA_RETRACT_QPOS = np.array([0.0, -1.2, 0.0, -2.6, 0.0, 1.6, np.pi / 4, 0.04, 0.04])


def panda_urdf_path() -> str:
    """Absolute path of ManiSkill's panda_v2.urdf in the installed mani_skill (meshes beside it)."""
    import importlib.util
    from pathlib import Path

    spec = importlib.util.find_spec("mani_skill")
    if spec is None or spec.origin is None:
        raise ModuleNotFoundError("mani_skill is not installed; it ships the Panda URDF")
    path = Path(spec.origin).parent / "assets" / "robots" / "panda" / "panda_v2.urdf"
    if not path.is_file():
        raise FileNotFoundError(f"Panda URDF missing from mani_skill: {path}")
    return str(path)


def panda_description() -> RobotDescription:
    """The Panda's ``RobotDescription`` (qpos order: 7 arm joints, then the two fingers)."""
    return RobotDescription(
        uid="panda",
        urdf_path=panda_urdf_path(),
        tcp_link=PANDA_TCP_LINK,
        ik_root_link="panda_link0",
        qpos_joint_names=PANDA_ARM_JOINTS + PANDA_GRIPPER_JOINTS,
        arm_joint_names=PANDA_ARM_JOINTS,
        gripper_joint_names=PANDA_GRIPPER_JOINTS,
        base_joint_names=(),
        gripper_open=0.04,
        gripper_closed=0.0,
        home_qpos=PANDA_REST_QPOS.copy(),
        retract_qpos=PANDA_RETRACT_QPOS.copy(),
        turn_joint="panda_joint1",
    )
