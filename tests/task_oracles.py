"""Scripted oracles with privileged state: proof that each task's success metric can be reached.

They drive the Panda's TCP with physflow's TCP driver (``pd_ee_delta_pose``, closed loop on the
TCP pose) and read object state directly from the env (top-down grasps with its parallel
gripper: TCP z = approach, TCP y = closing direction). Test fixtures, not part of physflow.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation

from physflow.run.plants import TcpDriver


def grasp_rotation(closing_xy, approach=(0.0, 0.0, -1.0)) -> np.ndarray:
    """(3,3) rotation of a Panda TCP approaching along ``approach`` (default top-down) whose
    fingers close along ``closing_xy`` (2,) or (3,) (made orthogonal to the approach)."""
    a = np.asarray(approach, float) / np.linalg.norm(approach)
    c = np.asarray(closing_xy, float)
    c = np.r_[c, 0.0] if c.shape == (2,) else c
    c = c - (c @ a) * a
    c /= np.linalg.norm(c)
    return np.stack([np.cross(c, a), c, a], axis=1)


class OracleDriver(TcpDriver):
    """The TCP driver on the Panda, with straight paths and the oracles' tolerances."""

    def __init__(self, env, **kw):
        super().__init__(env, **kw)
        if self.uid != "panda":
            raise ValueError(f"the oracles are written for the Panda, got {self.uid!r}")

    def move(self, position, rotation, *, steps: int = 60, tol: float = 0.004, rot_tol: float = 0.03) -> float:
        return super().move(position, rotation, steps=steps, tol=tol, rot_tol=rot_tol)

    def path(self, start, end, rotation, count: int) -> None:
        """Follow the straight segment start -> end in ``count`` equal steps (one control step each)."""
        for s in np.linspace(0, 1, count + 1)[1:]:
            self.step_toward((1 - s) * np.asarray(start) + s * np.asarray(end), rotation)


def solve_place_cup(env) -> dict:
    """Pinch the cup's wall (fingers across it, on the side facing the robot), carry it over the
    saucer, set it down, release, retreat."""
    from physflow.tasks.objects import CUP

    d = OracleDriver(env)
    u = env.unwrapped
    cup = u.actor_pose(u.obj).position
    radial = np.array([-1.0, 0.0, 0.0])
    wall = 0.5 * (CUP["r_out"] + CUP["r_in"]) * radial
    depth = CUP["height"] - 0.02
    q = grasp_rotation(radial[:2])
    d.move(cup + wall + [0, 0, 0.15], q, steps=60)
    d.move(cup + wall + [0, 0, depth], q, steps=40, tol=0.003)
    d.set_gripper(True, steps=12)
    d.move(cup + wall + [0, 0, 0.15], q, steps=40)
    goal = u.task_spec().goal.goal.position
    d.move(goal + wall + [0, 0, 0.15], q, steps=60)
    d.move(goal + wall + [0, 0, depth + 0.004], q, steps=40, tol=0.003)
    d.set_gripper(False, steps=10)
    d.move(goal + [0, 0, 0.16], q, steps=30)
    d.hold(10)
    return d.info


def solve_open_drawer(env) -> dict:
    """Grasp the handle bar from above (fingers across the bar, one between bar and panel), pull
    along the drawer's axis, release."""
    d = OracleDriver(env, open_target=0.4)  # fingers 2.5 cm from the TCP: the inner one fits between bar and panel
    g = env.unwrapped.task_spec().goal
    handle, out = g.handle_position, g.open_direction
    q = grasp_rotation(out[:2])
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

    d = OracleDriver(env, half_turn_symmetric=False)  # the held end's direction matters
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
    q = grasp_rotation([1.0, 0.0])
    q_lay = Rotation.from_rotvec([0.0, 0.0, turn]).as_matrix() @ q
    p_end = pts[end]
    d.move(p_end + [0, 0, 0.10], q, steps=60)
    d.move(np.r_[p_end[:2], 0.012], q, steps=40, tol=0.003)
    d.set_gripper(True, steps=8)
    d.path(d.tcp()[:3, 3], np.r_[p_end[:2], lift], q, count=30)
    start = np.array([0.0, -sign * 0.20, lift])
    d.move(start, q_lay, steps=80, tol=0.005)
    d.hold(30)  # let the hanging rope stop swinging
    stop = np.array([0.0, sign * (length - 0.23), 0.025])
    d.path(start, stop, q_lay, count=60)
    d.path(stop, stop + [0, sign * 0.10, 0], q_lay, count=20)  # dragging the laid rope pulls out its slack
    d.hold(10)
    d.set_gripper(False, steps=8)
    d.move(d.tcp()[:3, 3] + [0, 0, 0.1], q_lay, steps=20)
    return d.info
