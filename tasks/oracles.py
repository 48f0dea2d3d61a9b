"""Scripted oracles with privileged state: proof that each success metric can be reached.

They drive the TCP with the ``"pd_ee_delta_pose"`` controller (closed loop on the TCP pose)
and read object state directly from the env. Panda only (top-down grasps with its parallel
gripper: TCP z = approach, TCP y = closing direction).
"""

from __future__ import annotations

import numpy as np
import sapien
from scipy.spatial.transform import Rotation

from .scene_base import _to_np


def grasp_quat(closing_xy, approach=(0.0, 0.0, -1.0)) -> np.ndarray:
    """wxyz of a Panda TCP approaching along ``approach`` (default top-down) whose fingers close
    along ``closing_xy`` (2,) or (3,) (made orthogonal to the approach)."""
    a = np.asarray(approach, float) / np.linalg.norm(approach)
    c = np.asarray(closing_xy, float)
    c = np.r_[c, 0.0] if c.shape == (2,) else c
    c = c - (c @ a) * a
    c /= np.linalg.norm(c)
    m = np.eye(4)
    m[:3, :3] = np.stack([np.cross(c, a), c, a], axis=1)
    return np.asarray(sapien.Pose(m).q)


class EEDriver:
    """Move the Panda TCP to poses with the end-effector delta-pose controller."""

    def __init__(self, env):
        self.env = env
        self.u = env.unwrapped
        if self.u.control_mode != "pd_ee_delta_pose":
            raise ValueError(f"EEDriver needs control_mode='pd_ee_delta_pose', env has {self.u.control_mode!r}")
        if self.u.robot_uids != "panda":
            raise ValueError(f"EEDriver oracles are written for the Panda, got {self.u.robot_uids!r}")
        self.gripper = 1.0
        self.allow_flip = True  # treat the half turn about the TCP z as the same grasp
        self.info = {}

    def tcp(self) -> np.ndarray:
        return _to_np(self.u.agent.tcp.pose.to_transformation_matrix())[0].astype(np.float64)

    max_step = 0.025  # m of TCP target motion per env step (the controller allows 0.1)

    def _action(self, pos, quat) -> np.ndarray:
        cur = self.tcp()
        dp = np.asarray(pos) - cur[:3, 3]
        dp = dp * min(1.0, self.max_step / max(np.linalg.norm(dp), 1e-9)) / 0.1
        target = Rotation.from_quat(np.r_[quat[1:], quat[0]])
        err = (target * Rotation.from_matrix(cur[:3, :3]).inv()).as_rotvec()
        if self.allow_flip and np.linalg.norm(err) > np.pi / 2:  # a parallel gripper is symmetric under a half turn about z
            target = target * Rotation.from_rotvec([0, 0, np.pi])
            err = (target * Rotation.from_matrix(cur[:3, :3]).inv()).as_rotvec()
        # measured: a positive rotation action turns the TCP negatively about the world axis
        return np.r_[dp, np.clip(-err / 0.1, -1, 1), self.gripper].astype(np.float32)

    def move(self, pos, quat, steps: int = 60, tol: float = 0.004, rot_tol: float = 0.03) -> float:
        """Step until the TCP is within ``tol`` m of ``pos`` and ``rot_tol`` rad of ``quat`` (or
        ``steps`` run out); returns the position error [m]."""
        for _ in range(steps):
            action = self._action(pos, quat)
            _, _, _, _, self.info = self.env.step(action)
            err = float(np.linalg.norm(self.tcp()[:3, 3] - np.asarray(pos)))
            if err < tol and np.abs(action[3:6]).max() * 0.1 < rot_tol:
                break
        return err

    def path(self, start, end, quat, count: int) -> None:
        """Follow the straight segment start -> end in ``count`` equal steps (one env step each)."""
        for t in np.linspace(0, 1, count + 1)[1:]:
            _, _, _, _, self.info = self.env.step(self._action((1 - t) * np.asarray(start) + t * np.asarray(end), quat))

    def set_gripper(self, closed: bool, steps: int = 10) -> None:
        self.gripper = -1.0 if closed else 1.0
        q = self.tcp()
        pos, quat = q[:3, 3], np.asarray(sapien.Pose(q).q)
        for _ in range(steps):
            _, _, _, _, self.info = self.env.step(self._action(pos, quat))

    def wait(self, steps: int) -> None:
        self.move(self.tcp()[:3, 3], np.asarray(sapien.Pose(self.tcp()).q), steps=steps, tol=0.0)


def solve_place_cup(env) -> dict:
    """Pinch the cup's wall (fingers across it, on the side facing the robot), carry it over the
    saucer, set it down, release, retreat."""
    from .objects import CUP

    d = EEDriver(env)
    u = env.unwrapped
    cup = u.actor_pose(u.obj).position
    radial = np.array([-1.0, 0.0, 0.0])
    wall = 0.5 * (CUP["r_out"] + CUP["r_in"]) * radial
    depth = CUP["height"] - 0.02
    q = grasp_quat(radial[:2])
    d.move(cup + wall + [0, 0, 0.15], q, steps=60)
    d.move(cup + wall + [0, 0, depth], q, steps=40, tol=0.003)
    d.set_gripper(True, steps=12)
    d.move(cup + wall + [0, 0, 0.15], q, steps=40)
    goal = u.task_spec().goal.goal.position
    d.move(goal + wall + [0, 0, 0.15], q, steps=60)
    d.move(goal + wall + [0, 0, depth + 0.004], q, steps=40, tol=0.003)
    d.set_gripper(False, steps=10)
    d.move(goal + [0, 0, 0.16], q, steps=30)
    d.wait(10)
    return d.info


def solve_open_drawer(env) -> dict:
    """Grasp the handle bar from above (fingers across the bar, one between bar and panel), pull
    along the drawer's axis, release."""
    d = EEDriver(env)
    g = env.unwrapped.task_spec().goal
    handle, out = g.handle_position, g.open_direction
    q = grasp_quat(out[:2])
    d.gripper = 0.4  # fingers 2.5 cm from the TCP: the inner one fits between bar and panel
    d.move(handle + [0, 0, 0.10], q, steps=80)
    d.move(handle + [0, 0, 0.03], q, steps=60, tol=0.0015)  # line up just above the bar
    d.move(handle + [0, 0, 0.004], q, steps=40, tol=0.003)
    d.set_gripper(True, steps=12)
    target = handle + [0, 0, 0.004] + (g.goal_opening + 0.02) * out
    d.path(d.tcp()[:3, 3], target, q, count=40)
    d.move(target, q, steps=20)
    d.set_gripper(False, steps=8)
    d.move(d.tcp()[:3, 3] + [0, 0, 0.1], q, steps=20)
    return d.info


def solve_straighten_rope(env, lift: float = 0.43) -> dict:
    """Grasp one end, lift the rope until it hangs clear, then lay it down along a straight line
    while moving sideways and descending at the same rate; release."""
    from .rigid_base import quat_mul, yaw_quat

    d = EEDriver(env)
    d.allow_flip = False  # the held end's direction matters
    u = env.unwrapped
    pts = u.rope_positions()
    n, length = len(pts), u.rope_config.length
    # The gripper holds the end segment rigidly, so it must be turned to point back along the
    # laying line: pick the end and laying direction (+-y) needing the smallest turn.
    best = None
    for end, inner in ((0, 8), (n - 1, n - 9)):
        t = pts[inner] - pts[end]
        for sign in (1.0, -1.0):
            turn = np.arctan2(-sign, 0.0) - np.arctan2(t[1], t[0])
            turn = (turn + np.pi) % (2 * np.pi) - np.pi
            if best is None or abs(turn) < abs(best[2]):
                best = (end, sign, turn)
    end, sign, turn = best
    q = grasp_quat([1.0, 0.0])
    q_lay = quat_mul(yaw_quat(turn), q)
    p_end = pts[end]
    d.move(p_end + [0, 0, 0.10], q, steps=60)
    d.move(np.r_[p_end[:2], 0.012], q, steps=40, tol=0.003)
    d.set_gripper(True, steps=8)
    d.path(d.tcp()[:3, 3], np.r_[p_end[:2], lift], q, count=30)
    start = np.array([0.0, -sign * 0.20, lift])
    d.move(start, q_lay, steps=80, tol=0.005)
    d.wait(30)  # let the hanging rope stop swinging
    stop = np.array([0.0, sign * (length - 0.23), 0.025])
    d.path(start, stop, q_lay, count=60)
    d.path(stop, stop + [0, sign * 0.10, 0], q_lay, count=20)  # dragging the laid rope pulls out its slack
    d.wait(10)
    d.set_gripper(False, steps=8)
    d.move(d.tcp()[:3, 3] + [0, 0, 0.1], q_lay, steps=20)
    return d.info
