"""The cost terms of ``physflow.plan.rigid.trajopt`` for a whole trajectory Q (T,n): value,
gradient and the banded Gauss–Newton Hessian.

Only forward kinematics runs in CasADi (one mapped function over the horizon, evaluated into
preallocated arrays); the Jacobians are geometric (∂p/∂q_k = a_k × (p − o_k) for a revolute
joint with axis a_k through o_k, a_k for a prismatic one), so the tracking and collision terms
are a few batched NumPy products. For the rotation residual R − R* the Gauss–Newton block is
2·w_R·A Aᵀ (A: the revolute axes), because Σ_c (a_k × R_c)·(a_l × R_c) = 2 a_k·a_l for a
rotation matrix R with columns R_c.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.plan.rigid.collision import RobotSpheres
from physflow.plan.rigid.kinematics import KinematicChain
from physflow.plan.rigid.packed_obstacles import PackedObstacles

COLLISION_UNIT = 0.01  # [m]: collision residuals are margin violations in cm
# [m] The hinge acts this far beyond ε, so a converged trajectory ends just inside the margin
# instead of chattering on it (Panda benchmark: at most 16 LM steps instead of 32).
MARGIN_BUFFER = 0.001


@dataclass
class Kinematics:
    """Per step: tips (T,4,4) TCP poses; centres (T,S,3) sphere centres (link spheres, then the
    attached ones) [m]; axes, origins (T,n,3) of the active joints, base frame."""

    tips: np.ndarray
    centres: np.ndarray
    axes: np.ndarray
    origins: np.ndarray


@dataclass
class Problem:
    """One solve's data, checked and normalised by ``TrajectoryOptimizer.problem``.

    targets (T,4,4) or None; mask (T,) tracking multiplier per step, and boost (T,2) the
    optimiser's own multipliers of its position and rotation weights; q_start, q_end (n,) (q_end
    None: free); q_init (T,n) the initial trajectory (clipped, ends fixed); obstacles
    (``Obstacles`` or None: no collision terms) and packed (their arrays); attached (A,3)
    sphere centres in the TCP frame [m] with attached_radii (A,) (a held object); margins
    (T,S,O) [m] per step, sphere (link spheres, then the attached ones) and obstacle (−inf:
    unchecked)."""

    targets: np.ndarray | None
    mask: np.ndarray
    q_start: np.ndarray
    q_end: np.ndarray | None
    q_init: np.ndarray
    obstacles: object
    packed: PackedObstacles | None
    attached: np.ndarray
    attached_radii: np.ndarray
    margins: np.ndarray | None
    boost: np.ndarray | None = None

    def __post_init__(self):
        if self.boost is None:
            self.boost = np.ones((len(self.mask), 2))

    @property
    def targets_flat(self) -> np.ndarray:
        """(12,T): position, then the rotation column-major (zeros without targets)."""
        T = len(self.mask)
        out = np.zeros((12, T))
        if self.targets is not None:
            out[:3] = self.targets[:, :3, 3].T
            out[3:] = self.targets[:, :3, :3].transpose(0, 2, 1).reshape(T, 9).T
        return out


def cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """a × b over the last axis (3) with broadcasting; np.cross's axis handling costs more than
    the product at these sizes."""
    out = np.empty(np.broadcast_shapes(a.shape, b.shape))
    out[..., 0] = a[..., 1] * b[..., 2] - a[..., 2] * b[..., 1]
    out[..., 1] = a[..., 2] * b[..., 0] - a[..., 0] * b[..., 2]
    out[..., 2] = a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]
    return out


class TrajectoryTerms:
    """Forward kinematics and cost terms for one chain, horizon and set of link spheres."""

    def __init__(self, chain: KinematicChain, horizon: int, spheres: RobotSpheres | None):
        import casadi as ca

        self.chain, self.horizon, self.spheres = chain, horizon, spheres
        n = self.dof = chain.dof
        q = ca.SX.sym("q", n)
        poses = chain.symbolic_link_poses(q)
        active = chain.active
        links = spheres.links if spheres is not None else ()
        centres = [poses[link][:3, :3] @ c + poses[link][:3, 3]
                   for link, c in zip(links, spheres.centers if spheres is not None else [])]
        outputs = [ca.reshape(poses[chain.tip_link], 16, 1),
                   ca.vertcat(*centres) if centres else ca.SX(0, 1),
                   ca.vertcat(*[poses[j.child][:3, :3] @ j.axis for j in active]),
                   ca.vertcat(*[poses[j.child][:3, 3] for j in active])]
        self._fk = ca.Function("trajectory_fk", [q], outputs).map(horizon)
        # Evaluated into fixed arrays: CasADi's DM -> NumPy conversion costs more than the FK.
        self._buffer, self._eval = self._fk.buffer()
        self._q = np.zeros(n * horizon)
        self._out = [np.zeros(self._fk.nnz_out(i)) for i in range(self._fk.n_out())]
        self._buffer.set_arg(0, memoryview(self._q))
        for i, out in enumerate(self._out):
            self._buffer.set_res(i, memoryview(out))
        order = {link: i for i, link in enumerate(chain.links)}
        joint_pos = [order[j.child] for j in active]
        self._moves = np.array([[order[link] >= jp for jp in joint_pos] for link in links], float).reshape(-1, n)
        self.prismatic = np.array([j.kind == "prismatic" for j in active])
        lo, hi = chain.lower, chain.upper
        self.lower = np.where(np.isfinite(lo), lo, -1e9)
        self.upper = np.where(np.isfinite(hi), hi, 1e9)

    def kinematics(self, Q: np.ndarray, attached: np.ndarray) -> Kinematics:
        """FK of Q (T,n), with the attached sphere centres (A,3, TCP frame) moved along."""
        T, n = self.horizon, self.dof
        self._q[:] = Q.ravel()
        self._eval()
        tips = self._out[0].reshape(T, 4, 4).transpose(0, 2, 1).copy()
        centres = self._out[1].reshape(T, len(self._moves), 3)
        if len(attached):
            held = attached @ tips[:, :3, :3].transpose(0, 2, 1) + tips[:, None, :3, 3]
            centres = np.concatenate([centres, held], axis=1)
        else:
            centres = centres.copy()
        return Kinematics(tips, centres, self._out[2].reshape(T, n, 3).copy(), self._out[3].reshape(T, n, 3).copy())

    def _linear(self, axes, origins, points):
        """∂point/∂q_k (..., n, 3) for points (..., 3) moved by every joint."""
        lin = cross(axes, points[..., None, :] - origins)
        if self.prismatic.any():
            lin[..., self.prismatic, :] = axes[..., self.prismatic, :]
        return lin

    def tracking(self, kin: Kinematics, problem: Problem, w_pos: float, w_rot: float):
        """½ Σ m_t² (w_p |p − p*|² + w_R |R − R*|²_F): cost, gradient (T,n), GN blocks (T,n,n)."""
        T, n = self.horizon, self.dof
        if problem.targets is None or not np.any(problem.mask):
            return 0.0, np.zeros((T, n)), np.zeros((T, n, n))
        m2_pos = (problem.mask * problem.boost[:, 0]) ** 2
        m2_rot = (problem.mask * problem.boost[:, 1]) ** 2
        tgt = problem.targets
        e_p = kin.tips[:, :3, 3] - tgt[:, :3, 3]
        rot = kin.tips[:, :3, :3]
        e_r = rot - tgt[:, :3, :3]
        lin = self._linear(kin.axes, kin.origins, kin.tips[:, :3, 3])
        ang = np.where(self.prismatic[None, :, None], 0.0, kin.axes)
        # ∂/∂q_k ½|R − R*|² = Σ_c (a_k × R_c)·E_c = a_k · Σ_c R_c × E_c
        twist = cross(rot.transpose(0, 2, 1), e_r.transpose(0, 2, 1)).sum(axis=1)
        wp, wr = w_pos * m2_pos, w_rot * m2_rot
        cost = 0.5 * float(wp @ np.sum(e_p**2, axis=1) + wr @ np.sum(e_r**2, axis=(1, 2)))
        # Batched matmul: several times faster than einsum for these (T,n,3) products.
        grad = wp[:, None] * (lin @ e_p[:, :, None])[..., 0] + wr[:, None] * (ang @ twist[:, :, None])[..., 0]
        blocks = (wp[:, None, None] * (lin @ lin.transpose(0, 2, 1))
                  + 2.0 * wr[:, None, None] * (ang @ ang.transpose(0, 2, 1)))
        return cost, grad, blocks

    def collision(self, kin: Kinematics, problem: Problem, radii: np.ndarray, w_col: float):
        """½ w_c Σ max(0, (ε + 1 mm − d)/1 cm)² over sphere–obstacle pairs (``MARGIN_BUFFER``):
        cost, gradient, GN blocks.

        radii (S,): link spheres, then the attached ones. Gradients only for the active pairs."""
        T, n = self.horizon, self.dof
        packed = problem.packed
        grad, blocks = np.zeros((T, n)), np.zeros((T, n, n))
        if packed is None or not len(packed):
            return 0.0, grad, blocks
        dist = packed.distances(kin.centres) - radii[None, :, None]
        viol = (problem.margins + MARGIN_BUFFER - dist) / COLLISION_UNIT
        t_i, s_i, o_i = np.nonzero(viol > 0)
        if not len(t_i):
            return 0.0, grad, blocks
        r = viol[t_i, s_i, o_i]
        points = kin.centres[t_i, s_i]
        g_c = packed.gradients(points, o_i)
        lin = self._linear(kin.axes[t_i], kin.origins[t_i], points)  # (A,n,3)
        moves = np.vstack([self._moves, np.ones((kin.centres.shape[1] - len(self._moves), n))])
        dr = -(lin @ g_c[:, :, None])[..., 0] * moves[s_i] / COLLISION_UNIT
        # np.nonzero lists the pairs step by step: sum each step's run (no BLAS: its threads cost
        # more than these small products).
        steps, starts = np.unique(t_i, return_index=True)
        grad[steps] = w_col * np.add.reduceat(r[:, None] * dr, starts, axis=0)
        blocks[steps] = w_col * np.add.reduceat(dr[:, :, None] * dr[:, None, :], starts, axis=0)
        return 0.5 * w_col * float(np.dot(r, r)), grad, blocks

    def distances(self, kin: Kinematics, problem: Problem, radii: np.ndarray) -> np.ndarray:
        """(T,S,O) signed distance − margin [m] of every sphere to every obstacle."""
        if problem.packed is None or not len(problem.packed):
            return np.zeros(kin.centres.shape[:2] + (0,))
        return problem.packed.distances(kin.centres) - radii[None, :, None] - problem.margins
