"""End-effector paths: IK along the flow's path (the follow's last configuration, and the initial
trajectory of the follow's optimisation), and the straight TCP lines of the grasp and retreat.

``solve(target, **kw) -> IKResult`` is the executor's IK (``RigidExecutor._solve_ik``: a mobile
base kept where it stands when the arm alone reaches); every keyframe is seeded by the one
before, so the solutions stay on one branch of the arm's inverse kinematics.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.rigid.ik import IKError
from physflow.plan.rigid.kabsch import resample_poses


def straight_line(start: np.ndarray, end: np.ndarray, count: int) -> np.ndarray:
    """(count,4,4) poses from ``start`` to ``end`` (4,4): positions linear, rotations slerped."""
    return resample_poses(np.stack([start, end]), count)


def shifted(pose: np.ndarray, offset: np.ndarray) -> np.ndarray:
    """``pose`` (4,4) translated by ``offset`` (3,) [m]."""
    out = pose.copy()
    out[:3, 3] += offset
    return out


def solve_keeping_base(ik, target: np.ndarray, **kw):
    """``ik.solve(target, **kw)`` (an ``IKSolver``) with a mobile base's joints ("root_*",
    "base_*") held where ``kw["reference"]`` has them when the arm alone reaches ``target``
    (least squares over a free base drives Spot's body into the table edge); else whole-body."""
    names = ik.chain.joint_names
    base = [i for i, n in enumerate(names) if n.startswith("root_") or n.startswith("base_")]
    if base:
        try:
            fixed = {i: float(kw["reference"][i]) for i in base}
            return ik.solve(target, **{**kw, "seeds": np.array(kw["seeds"], float)}, fixed_joints=fixed)
        except IKError:
            pass
    return ik.solve(target, **kw)


def final_ik(solve, ee: np.ndarray, q_grasp: np.ndarray, bounds, seed: int) -> np.ndarray:
    """IK of the last TCP pose ee[-1] (ee (T,4,4), base frame) near q_grasp (n,); failing that,
    continued along the path (each quarter seeded by the one before): a pour's 100 deg tilt ends
    far from the grasp in joint space, beyond where a few random seeds land. Raises IKError."""
    kw = dict(random_seeds=4, seed=seed, random_bounds=bounds, max_solutions=1)
    try:
        return solve(ee[-1], seeds=q_grasp[None], reference=q_grasp, **kw).q
    except IKError as direct:
        q = q_grasp
        try:
            for k in np.linspace(0, len(ee) - 1, 5)[1:].round().astype(int):
                q = solve(ee[k], seeds=q[None], reference=q, **kw).q
        except IKError:
            raise direct from None
        return q


def path_initialisation(solve, ee: np.ndarray, q_start: np.ndarray, q_end: np.ndarray, *,
                        keyframes: int = 4) -> np.ndarray:
    """(T,n) initial trajectory through IK solutions of ``keyframes`` TCP poses along ee (T,4,4),
    each seeded by the one before (no random seeds), joined linearly in joint space from q_start
    to q_end; where a keyframe's IK fails it is left out (the plain q_start → q_end line if all
    do)."""
    T = len(ee)
    knots, values = [0], [np.asarray(q_start, float)]
    for k in np.linspace(0, T - 1, keyframes + 2)[1:-1].round().astype(int):
        try:
            values.append(solve(ee[k], seeds=values[-1][None], reference=values[-1], random_seeds=0,
                                max_solutions=1).q)
            knots.append(int(k))
        except IKError:
            continue
    knots.append(T - 1)
    values.append(np.asarray(q_end, float))
    values = np.array(values)
    steps = np.arange(T)
    return np.stack([np.interp(steps, knots, values[:, j]) for j in range(values.shape[1])], axis=1)
