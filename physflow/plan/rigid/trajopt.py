"""Trajectory optimisation over joint waypoints: a penalised least-squares problem solved by
Levenberg–Marquardt (NovaFlow's formulation), with the per-step terms built once in CasADi.

Cost (½ Σ residual²) over Q = (q_0 … q_{T-1}):
  track     w_p |p(q_t) − p*_t|² + w_R |R(q_t) − R*_t|²_F     (end-effector waypoints)
  smooth    w_s |q_t − q_{t−1}|²                               (NovaFlow's C_smooth)
  rest      w_r |q_t − q_rest|²
  limits    w_l |max(0, q − q_max)|² + |max(0, q_min − q)|²    (also projected: hard)
  velocity  w_v |max(0, |q_t − q_{t−1}| − v_max·dt)|²
  collision w_c |max(0, ε − d(sphere, obstacle)) / 1 cm|²     per robot sphere and obstacle
q_0 (and q_{T−1} if given) are hard constraints: they are not variables. Collision and velocity
weights are raised ×10 (up to ``escalations`` times) while a margin is still violated, so the
penalties behave as the hard constraints NovaFlow intends.
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solveh_banded

from physflow.plan.rigid.collision import Obstacles, RobotSpheres, sphere_obstacle_distances
from physflow.plan.rigid.kinematics import KinematicChain



@dataclass(frozen=True)
class TrajOptWeights:
    """Weights of the squared residuals (units in the module docstring). NovaFlow: limits 100,
    smooth 10, collision 15, rest 0.1; tracking weights are ours (m⁻² and per unit of |ΔR|_F²)."""

    track_position: float = 2e4
    track_rotation: float = 2e3
    smooth: float = 10.0
    rest: float = 0.1
    limits: float = 100.0
    collision: float = 15.0
    velocity: float = 100.0


@dataclass(frozen=True)
class TrajOptResult:
    """q (T,n); solve_time [s] wall clock and solve_cpu_time [s] of this process; position_error (T,) [m] and rotation_error (T,) [rad] per waypoint (NaN where
    not tracked); min_clearance [m] = min signed distance − ε over steps, spheres and
    obstacles (≥ 0 when the margin holds);
    max_limit_violation [rad]; max_velocity_ratio = max |Δq|/(v_max·dt) (≤ 1 within limits)."""

    q: np.ndarray
    status: str
    iterations: int
    solve_time: float
    cost: float
    position_error: np.ndarray
    rotation_error: np.ndarray
    min_clearance: float
    max_limit_violation: float
    max_velocity_ratio: float
    solve_cpu_time: float = float("nan")

    @property
    def max_constraint_violation(self) -> float:
        """Largest violation over limits [rad], collision margin [m] and velocity (ratio − 1)."""
        return max(self.max_limit_violation, max(0.0, -self.min_clearance), max(0.0, self.max_velocity_ratio - 1))

    @property
    def success(self) -> bool:
        return self.status == "converged"


class TrajectoryOptimizer:
    """LM trajectory optimiser for one chain and horizon; the CasADi functions are built once
    and reused across solves (targets, obstacles and weights are parameters).

    spheres: robot collision spheres (None disables collision terms); obstacles are given per
    solve, and their distances and gradients are evaluated in NumPy. dt: time between
    waypoints [s].
    """

    def __init__(
        self,
        chain: KinematicChain,
        horizon: int,
        *,
        dt: float,
        spheres: RobotSpheres | None = None,
        weights: TrajOptWeights = TrajOptWeights(),
        safety_margin: float = 0.01,
        q_rest: np.ndarray | None = None,
    ):
        import casadi as ca

        if horizon < 3:
            raise ValueError(f"horizon must be >= 3 waypoints; got {horizon}")
        if dt <= 0:
            raise ValueError(f"dt must be > 0 s; got {dt}")
        self.chain, self.horizon, self.dt, self.weights = chain, horizon, float(dt), weights
        self.spheres, self.margin = spheres, float(safety_margin)
        n = chain.dof
        self.q_rest = np.zeros(n) if q_rest is None else np.asarray(q_rest, dtype=float)
        lo, hi = chain.lower, chain.upper
        self._lo = np.where(np.isfinite(lo), lo, -1e9)
        self._hi = np.where(np.isfinite(hi), hi, 1e9)

        q = ca.SX.sym("q", n)
        target = ca.SX.sym("target", 12)  # position (3) then rotation (9, column-major)
        track_w = ca.SX.sym("track_w", 2)  # per-step multipliers of (position, rotation) weights
        q_rest_sym = ca.SX.sym("q_rest", n)
        poses = chain.symbolic_link_poses(q)
        tip = poses[chain.tip_link]
        res = ca.vertcat(
            np.sqrt(weights.track_position) * track_w[0] * (tip[:3, 3] - target[:3]),
            np.sqrt(weights.track_rotation) * track_w[1] * (ca.reshape(tip[:3, :3], 9, 1) - target[3:]),
            np.sqrt(weights.rest) * (q - q_rest_sym),
            np.sqrt(weights.limits) * ca.fmax(0, q - ca.DM(self._hi)),
            np.sqrt(weights.limits) * ca.fmax(0, ca.DM(self._lo) - q),
        )
        jac = ca.jacobian(res, q)
        outputs = [0.5 * ca.sumsqr(res), jac.T @ res, jac.T @ jac, ca.reshape(tip, 16, 1)]
        if spheres is not None:
            # Sphere Jacobians are assembled in NumPy from the joint axes and origins (6 numbers per
            # joint instead of 3·S per joint out of CasADi): ∂c/∂q_k = a_k × (c − o_k) or a_k.
            centers = ca.vertcat(*[poses[link][:3, :3] @ c + poses[link][:3, 3]
                                   for link, c in zip(spheres.links, spheres.centers)])
            active = chain.active
            frames = [poses[j.child] for j in active]
            axes = ca.vertcat(*[f[:3, :3] @ j.axis for f, j in zip(frames, active)])
            origins = ca.vertcat(*[f[:3, 3] for f in frames])
            outputs += [centers, axes, origins]
            order = {link: i for i, link in enumerate(chain.links)}
            joint_pos = [order[j.child] for j in active]
            self._moves = np.array([[order[link] >= jp for jp in joint_pos] for link in spheres.links], float)
            self._prismatic = np.array([j.kind == "prismatic" for j in active])
        step = ca.Function("trajopt_step", [q, target, track_w, q_rest_sym], outputs)
        self._step = step.map(horizon)
        # Where each step's (n,n) Hessian block lands in the banded matrix (lower triangle).
        t_idx, a_idx, b_idx = np.nonzero(np.broadcast_to(np.tril(np.ones((n, n), bool)), (horizon, n, n)))
        self._blk_t, self._blk_a, self._blk_b = t_idx, a_idx, b_idx
        self._band_rows, self._band_cols = a_idx - b_idx, t_idx * n + b_idx
        self._ik = None

    def _collision_terms(self, centers, cjac, obstacles, w_col, margins):
        """Hinge cost on (ε − d)/1 cm for every active sphere–obstacle pair, with GN terms."""
        T, n = self.horizon, self.chain.dof
        dist, dgrad = sphere_obstacle_distances(centers, self.spheres.radii, obstacles)
        viol = (margins[None, :, None] - dist) * 100.0
        active = viol > 0
        if not np.any(active):
            return 0.0, np.zeros((T, n)), np.zeros((T, n, n))
        t_i, s_i, o_i = np.nonzero(active)
        # ∂r/∂q = −100 · ∂d/∂c · ∂c/∂q for each active pair.
        dr = -100.0 * np.einsum("ak,akj->aj", dgrad[t_i, s_i, o_i], cjac[t_i, s_i])
        r = viol[t_i, s_i, o_i]
        # Sum the pairs of each step with a one-hot matrix (much faster than np.add.at).
        onehot = np.zeros((T, len(r)))
        onehot[t_i, np.arange(len(r))] = w_col
        grad = onehot @ (r[:, None] * dr)
        hess = (onehot @ (dr[:, :, None] * dr[:, None, :]).reshape(len(r), n * n)).reshape(T, n, n)
        return 0.5 * w_col * float(r @ r), grad, hess

    def _evaluate(self, Q, targets, track_w, obstacles, w_col, w_vel, margins=None):
        """Cost, gradient (T,n) and banded Gauss–Newton Hessian (2n, T·n) of the whole trajectory."""
        n, T, dt = self.chain.dof, self.horizon, self.dt
        out = self._step(Q.T, targets, track_w, self.q_rest)
        cost = float(np.sum(np.asarray(out[0])))
        grad = np.asarray(out[1]).T.copy()
        blocks = np.asarray(out[2]).reshape(n, T, n).transpose(1, 0, 2)
        if self.spheres is not None and obstacles is not None:
            n_s = len(self.spheres)
            centers = np.asarray(out[4]).T.reshape(T, n_s, 3)
            axes = np.asarray(out[5]).T.reshape(T, n, 3)
            origins = np.asarray(out[6]).T.reshape(T, n, 3)
            rel = centers[:, :, None, :] - origins[:, None, :, :]  # (T,S,n,3)
            lin = np.cross(np.broadcast_to(axes[:, None], rel.shape), rel)
            lin = np.where(self._prismatic[None, None, :, None], axes[:, None], lin)
            cjac = (lin * self._moves[None, :, :, None]).transpose(0, 1, 3, 2)  # (T,S,3,n)
            c_cost, c_grad, c_hess = self._collision_terms(centers, cjac, obstacles, w_col, margins)
            cost, grad, blocks = cost + c_cost, grad + c_grad, blocks + c_hess
        # Gauss–Newton Hessian in LAPACK lower-banded form: band[i − j, j] = H[i, j], i ≥ j.
        band = np.zeros((2 * n, T * n))
        band[self._band_rows, self._band_cols] = blocks[self._blk_t, self._blk_a, self._blk_b]
        w_s = self.weights.smooth
        delta = np.diff(Q, axis=0)
        cost += 0.5 * w_s * float(np.sum(delta**2))
        grad[1:] += w_s * delta
        grad[:-1] -= w_s * delta
        inner = np.full(T, 2.0 * w_s)
        inner[[0, -1]] = w_s
        band[0] += np.repeat(inner, n)
        band[n, : (T - 1) * n] -= w_s
        excess = np.abs(delta) - self.chain.velocity * dt
        active = excess > 0
        if np.any(active):
            cost += 0.5 * w_vel * float(np.sum(excess[active] ** 2))
            k, j = np.nonzero(active)
            g = w_vel * excess[k, j] * np.sign(delta[k, j])
            np.add.at(grad, (k + 1, j), g)
            np.add.at(grad, (k, j), -g)
            i0 = k * n + j
            np.add.at(band[0], i0, w_vel)
            np.add.at(band[0], i0 + n, w_vel)
            np.add.at(band[n], i0, -w_vel)
        return cost, grad, band, out

    def solve(
        self,
        targets: np.ndarray | None,
        q_start: np.ndarray,
        *,
        q_end: np.ndarray | None = None,
        q_init: np.ndarray | None = None,
        obstacles: Obstacles | None = None,
        track_mask: np.ndarray | None = None,
        sphere_margins: np.ndarray | None = None,
        max_iterations: int = 60,
        escalations: int = 3,
        tolerance: float = 1e-7,
    ) -> TrajOptResult:
        """Optimise T joint waypoints.

        targets: (T,4,4) end-effector poses in the base frame (None: no tracking). q_start (n,)
        is fixed; q_end (n,), if given, fixes the last waypoint. q_init (T,n): warm start; by
        default the linear interpolation q_start → q_end (NovaFlow), where q_end defaults to
        the IK solution of the last target. track_mask (T,) in [0,1] scales tracking per step.
        sphere_margins (S,) [m]: per-sphere ε (default: the safety margin for every sphere), e.g.
        smaller for a sphere that starts closer than ε to an obstacle.
        """
        t0, c0 = time.perf_counter(), time.process_time()
        n, T = self.chain.dof, self.horizon
        q_start = np.asarray(q_start, dtype=float)
        if q_start.shape != (n,):
            raise ValueError(f"q_start must be ({n},); got {q_start.shape}")
        tgt = np.zeros((12, T))
        if targets is not None:
            targets = np.asarray(targets, dtype=float)
            if targets.shape != (T, 4, 4):
                raise ValueError(f"targets must be ({T},4,4) for horizon {T}; got {targets.shape}")
            tgt[:3] = targets[:, :3, 3].T
            tgt[3:] = targets[:, :3, :3].transpose(0, 2, 1).reshape(T, 9).T  # column-major
        mask = np.ones(T) if track_mask is None else np.asarray(track_mask, dtype=float)
        if targets is None:
            mask = np.zeros(T)
        track_w = np.vstack([mask, mask])
        if q_init is None:
            end = q_end
            if end is None:
                end = q_start if targets is None else self._ik_solver().solve(
                    targets[-1], seeds=q_start[None], max_solutions=1, reference=q_start).q
            q_init = np.linspace(q_start, end, T)
        Q = np.clip(np.array(q_init, dtype=float), self._lo, self._hi)
        if Q.shape != (T, n):
            raise ValueError(f"q_init must be ({T},{n}); got {Q.shape}")
        Q[0] = q_start
        if q_end is not None:
            Q[-1] = q_end
        first, last = 1, T - 1 if q_end is not None else T
        cols = slice(first * n, last * n)
        obs = obstacles if self.spheres is not None else None
        margins = None
        if self.spheres is not None:
            margins = np.full(len(self.spheres), self.margin) if sphere_margins is None else \
                np.asarray(sphere_margins, dtype=float)
            if margins.shape != (len(self.spheres),):
                raise ValueError(f"sphere_margins must be ({len(self.spheres)},); got {margins.shape}")
        w_col, w_vel = self.weights.collision, self.weights.velocity
        lam, iters, status = 1e-3, 0, "max_iterations"
        cost, grad, band, out = self._evaluate(Q, tgt, track_w, obs, w_col, w_vel, margins)
        for round_ in range(escalations + 1):
            for _ in range(max_iterations):
                iters += 1
                sub = band[:, cols].copy()
                sub[0] += lam * sub[0] + 1e-9
                step = solveh_banded(sub, -grad[first:last].reshape(-1), lower=True, check_finite=False)
                Q_new = Q.copy()
                Q_new[first:last] += step.reshape(-1, n)
                Q_new = np.clip(Q_new, self._lo, self._hi)
                c_new, g_new, b_new, out_new = self._evaluate(Q_new, tgt, track_w, obs, w_col, w_vel, margins)
                if c_new < cost:
                    done = cost - c_new < tolerance * max(cost, 1e-12) or np.max(np.abs(step)) < 1e-7
                    Q, cost, grad, band, out = Q_new, c_new, g_new, b_new, out_new
                    lam = max(lam / 3.0, 1e-9)
                    if done:
                        status = "converged"
                        break
                else:
                    lam *= 4.0
                    if lam > 1e8:
                        status = "converged"
                        break
            clearance, vel_ratio = self._margins(Q, out, obs, margins)
            if clearance >= -1e-4 and vel_ratio <= 1.0 + 1e-3:
                break
            if round_ < escalations:
                w_col = w_col * 10 if clearance < -1e-4 else w_col
                w_vel = w_vel * 10 if vel_ratio > 1.0 + 1e-3 else w_vel
                cost, grad, band, out = self._evaluate(Q, tgt, track_w, obs, w_col, w_vel, margins)
                lam = 1e-3
            else:
                status = "constraint_violation"
        tips = np.asarray(out[3]).T.reshape(T, 4, 4).transpose(0, 2, 1)
        pos_err = np.full(T, np.nan)
        rot_err = np.full(T, np.nan)
        if targets is not None:
            tracked = mask > 0
            pos_err[tracked] = np.linalg.norm(tips[tracked, :3, 3] - targets[tracked, :3, 3], axis=1)
            rel = np.einsum("tji,tjk->tik", tips[:, :3, :3], targets[:, :3, :3])
            cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
            rot_err[tracked] = np.arccos(cos)[tracked]
        limit_violation = float(max(np.max(Q - self.chain.upper), np.max(self.chain.lower - Q), 0.0))
        return TrajOptResult(Q, status, iters, time.perf_counter() - t0, cost, pos_err, rot_err,
                             clearance, limit_violation, vel_ratio, time.process_time() - c0)

    def _margins(self, Q: np.ndarray, out, obstacles: Obstacles | None, margins=None) -> tuple[float, float]:
        vel_ratio = float(np.max(np.abs(np.diff(Q, axis=0)) / (self.chain.velocity * self.dt)))
        if self.spheres is None or obstacles is None:
            return np.inf, vel_ratio
        centers = np.asarray(out[4]).T.reshape(self.horizon, len(self.spheres), 3)
        return self._clearance_of(centers, obstacles, margins), vel_ratio

    def _clearance_of(self, centers: np.ndarray, obstacles: Obstacles, margins=None) -> float:
        dist, _ = sphere_obstacle_distances(centers, self.spheres.radii, obstacles)
        margins = np.full(len(self.spheres), self.margin) if margins is None else margins
        return float((dist - margins[None, :, None]).min()) if dist.size else np.inf

    def clearance(self, Q: np.ndarray, obstacles: Obstacles) -> float:
        """min over steps, spheres and obstacles of (signed distance − ε) [m] for Q (T,n)."""
        if self.spheres is None:
            return np.inf
        out = self._step(np.asarray(Q, dtype=float).T, np.zeros((12, self.horizon)),
                         np.zeros((2, self.horizon)), self.q_rest)
        centers = np.asarray(out[4]).T.reshape(self.horizon, len(self.spheres), 3)
        return self._clearance_of(centers, obstacles)

    def _ik_solver(self):
        from physflow.plan.rigid.ik import IKSolver

        if self._ik is None:
            self._ik = IKSolver(self.chain)
        return self._ik
