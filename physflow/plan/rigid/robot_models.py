"""Planning models of physflow's robots: kinematic chain, collision spheres, gripper, rest pose.

Panda: panda_link0 → panda_hand_tcp, 7 joints. Spot: root → arm_tcp through the planar virtual
base joints (x, y, yaw) and the 6 arm joints: whole-body, 9 joints. Spheres on the hand
(``hand_links``) are listed apart so phases near the object can leave them out.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache

import numpy as np

from physflow.plan.rigid.collision import RobotSpheres, spheres_from_urdf
from physflow.plan.rigid.grasp import PANDA_HAND, SPOT_GRIPPER, GripperModel
from physflow.plan.rigid.kinematics import KinematicChain


@dataclass(frozen=True)
class RobotModel:
    """uid; chain; spheres (all) and arm_spheres (without the hand); gripper; rest (n,) in
    chain order; gripper_symmetric: a 180° turn about the approach gives the same grasp;
    rotation_tolerance_deg: the largest TCP rotation error [deg] of a trackable flow path."""

    uid: str
    chain: KinematicChain
    spheres: RobotSpheres
    arm_spheres: RobotSpheres
    gripper: GripperModel
    rest: np.ndarray
    gripper_symmetric: bool
    rotation_tolerance_deg: float = 5.0

    def chain_q(self, qpos: dict) -> np.ndarray:
        """Chain-order joint values from {joint name: value}; raises naming a missing joint."""
        missing = [n for n in self.chain.joint_names if n not in qpos]
        if missing:
            raise KeyError(f"robot state lacks joints {missing} of the {self.uid} chain")
        return np.array([qpos[n] for n in self.chain.joint_names], dtype=float)

    def ik_bounds(self, q_now: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Box for random IK seeds: joint limits, and for a mobile base ±0.6 m / ±0.8 rad of now."""
        lo, hi = self.chain.lower.copy(), self.chain.upper.copy()
        for i, name in enumerate(self.chain.joint_names):
            if name.startswith("root_") or name.startswith("base_"):
                span = 0.8 if "yaw" in name else 0.6
                lo[i], hi[i] = q_now[i] - span, q_now[i] + span
        return np.maximum(lo, self.chain.lower), np.minimum(hi, self.chain.upper)


def _subset(spheres: RobotSpheres, drop: set[str]) -> RobotSpheres:
    keep = [i for i, link in enumerate(spheres.links) if link not in drop]
    return RobotSpheres(tuple(spheres.links[i] for i in keep), spheres.centers[keep], spheres.radii[keep])


@lru_cache(maxsize=4)
def robot_model(uid: str) -> RobotModel:
    """The planning model of ``uid`` ("panda" or "spot_arm")."""
    from physflow.robots import robot_description

    desc = robot_description(uid)
    if uid == "panda":
        chain = KinematicChain.from_urdf(desc.urdf_path, desc.tcp_link, desc.ik_root_link)
        opening = {j: desc.gripper_open for j in desc.gripper_joint_names}
        spheres = spheres_from_urdf(desc.urdf_path, chain, offchain_joint_values=opening)
        hand, gripper, symmetric, rot_tol = {"panda_hand"}, PANDA_HAND, True, 5.0
    elif uid == "spot_arm":
        chain = KinematicChain.from_urdf(desc.urdf_path, desc.tcp_link)
        opening = {j: desc.gripper_open for j in desc.gripper_joint_names}
        # The legs are welded in the standing pose below the body; they only meet the floor.
        legs = tuple(f"{leg}_{part}" for leg in ("fl", "fr", "hl", "hr") for part in ("hip", "uleg", "lleg"))
        spheres = spheres_from_urdf(desc.urdf_path, chain, offchain_joint_values=opening, max_per_link=6,
                                    skip_links=legs)
        # The 6-DoF arm cannot trade a joint for orientation as the 7-DoF Panda does: a pour's
        # 100 deg tilt is tracked within ~8 deg, not 5.
        hand, gripper, symmetric, rot_tol = {"arm_link_wr1"}, SPOT_GRIPPER, False, 8.0
    else:
        raise ValueError(f"robot_model: unknown robot {uid!r}; known 'panda', 'spot_arm'")
    home = dict(zip(desc.qpos_joint_names, desc.home_qpos))
    rest = np.array([home.get(n, 0.0) for n in chain.joint_names])
    return RobotModel(uid, chain, spheres, _subset(spheres, hand), gripper, rest, symmetric, rot_tol)
