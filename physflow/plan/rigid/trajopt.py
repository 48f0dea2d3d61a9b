"""Trajectory optimisation over joint waypoints: a penalised least-squares problem solved by
Levenberg–Marquardt (NovaFlow's formulation); the terms are in ``trajopt_terms``.

Cost (½ Σ residual²) over Q = (q_0 … q_{T-1}):
  track     w_p |p(q_t) − p*_t|² + w_R |R(q_t) − R*_t|²_F     (end-effector waypoints)
  smooth    w_s |q_t − q_{t−1}|²                               (NovaFlow's C_smooth)
  rest      w_r |q_t − q_rest|²
  limits    w_l |max(0, q − q_max)|² + |max(0, q_min − q)|²    (iterates are also projected)
  velocity  w_v |max(0, |q_t − q_{t−1}| − v_max·dt)|²
  collision w_c |max(0, ε − d(sphere, obstacle)) / 1 cm|²     per sphere and obstacle (the
            hinge acts 1 mm beyond ε, ``trajopt_terms.MARGIN_BUFFER``)
The spheres are the robot's (on its links) and, optionally, ones attached to the TCP (a held
object, ``physflow.plan.rigid.held_object``). q_0 (and q_{T−1} if given) are fixed.

The schedule: Marquardt-scaled LM steps with Nielsen's damping update (the gain ratio of the
actual to the predicted decrease sets λ, so a plateau shrinks λ instead of ending the solve);
while a margin is still violated once the steps stall, the collision and velocity weights are
raised ×10 (up to ``escalations`` times), so the penalties act as the hard constraints NovaFlow
intends; then, given tracking tolerances, the steps still beyond them get that error's weight
raised ×10 (a margin that pushes the TCP off its path is traded back within tolerance, e.g.
for some of the rotation's). ``physflow.plan.rigid.trajopt_reference`` solves the same
problem with hard constraints by IPOPT (benchmarks and tests).
"""

from __future__ import annotations

import time
from dataclasses import dataclass

import numpy as np
from scipy.linalg import solveh_banded

from physflow.plan.rigid.collision import Obstacles, RobotSpheres
from physflow.plan.rigid.kinematics import KinematicChain
from physflow.plan.rigid.packed_obstacles import PackedObstacles
from physflow.plan.rigid.trajopt_terms import Problem, TrajectoryTerms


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
    """q (T,n); cost: the objective at the final (escalated) weights; solve_time [s] wall clock
    and solve_cpu_time [s] of this process; position_error (T,) [m] and rotation_error (T,)
    [rad] per waypoint (NaN where not tracked); min_clearance [m] = min signed distance − ε over steps, spheres (the attached
    ones included) and obstacles (≥ 0 when the margin holds); max_limit_violation [rad];
    max_velocity_ratio = max |Δq|/(v_max·dt) (≤ 1 within limits)."""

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

    def within(self, position_tolerance: float, rotation_tolerance: float, violation: float = 1e-3) -> bool:
        """Every tracked waypoint within the tolerances [m], [rad] and the constraints met."""
        pos = np.nan_to_num(self.position_error, nan=0.0)
        rot = np.nan_to_num(self.rotation_error, nan=0.0)
        return bool(np.all(pos <= position_tolerance) and np.all(rot <= rotation_tolerance)
                    and self.max_constraint_violation <= violation)


class TrajectoryOptimizer:
    """LM trajectory optimiser for one chain and horizon; the kinematics function is built once
    and reused across solves (targets, obstacles, held-object spheres and weights vary).

    spheres: robot collision spheres (None disables collision terms); obstacles are given per
    solve. dt: time between waypoints [s]. Not thread-safe (evaluates into fixed buffers).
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
        if horizon < 3:
            raise ValueError(f"horizon must be >= 3 waypoints; got {horizon}")
        if dt <= 0:
            raise ValueError(f"dt must be > 0 s; got {dt}")
        self.chain, self.horizon, self.dt, self.weights = chain, horizon, float(dt), weights
        self.spheres, self.margin = spheres, float(safety_margin)
        n = self.dof = chain.dof  # (the chain's properties rebuild their lists on every call)
        self._step_limit = chain.velocity * self.dt  # [rad or m] per step
        self.q_rest = np.zeros(n) if q_rest is None else np.asarray(q_rest, dtype=float)
        self.terms = TrajectoryTerms(chain, horizon, spheres)
        self._lo, self._hi = self.terms.lower, self.terms.upper
        # Where each step's (n,n) Hessian block lands in the banded matrix (lower triangle).
        t_idx, a_idx, b_idx = np.nonzero(np.broadcast_to(np.tril(np.ones((n, n), bool)), (horizon, n, n)))
        self._blk = (t_idx, a_idx, b_idx)
        self._band_rows, self._band_cols = a_idx - b_idx, t_idx * n + b_idx
        self._ik = None

    # --- the problem ---------------------------------------------------------------------------
    def problem(self, targets: np.ndarray | None, q_start: np.ndarray, *, q_end: np.ndarray | None = None,
                q_init: np.ndarray | None = None, obstacles: Obstacles | None = None,
                track_mask: np.ndarray | None = None, sphere_margins: np.ndarray | None = None,
                attached: RobotSpheres | None = None, attached_margins: np.ndarray | None = None) -> Problem:
        """The checked, normalised data of one solve (arguments as ``solve``)."""
        n, T = self.dof, self.horizon
        q_start = np.asarray(q_start, dtype=float)
        if q_start.shape != (n,):
            raise ValueError(f"q_start must be ({n},); got {q_start.shape}")
        if targets is not None:
            targets = np.asarray(targets, dtype=float)
            if targets.shape != (T, 4, 4):
                raise ValueError(f"targets must be ({T},4,4) for horizon {T}; got {targets.shape}")
        mask = np.zeros(T) if targets is None else (
            np.ones(T) if track_mask is None else np.asarray(track_mask, dtype=float))
        if mask.shape != (T,):
            raise ValueError(f"track_mask must be ({T},); got {mask.shape}")
        if q_end is not None:
            q_end = np.asarray(q_end, dtype=float)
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
        if attached is not None and any(link != self.chain.tip_link for link in attached.links):
            raise ValueError(f"attached spheres must sit on the tip link {self.chain.tip_link!r}")
        held = np.zeros((0, 3)) if attached is None else np.asarray(attached.centers, float).reshape(-1, 3)
        held_r = np.zeros(0) if attached is None else np.asarray(attached.radii, float)
        use = self.spheres is not None and obstacles is not None
        margins = None
        packed = PackedObstacles(obstacles) if use else None
        if use:
            n_obs = len(packed)
            margins = np.concatenate([self._margins_of(sphere_margins, len(self.spheres), n_obs, "sphere_margins"),
                                      self._margins_of(attached_margins, len(held), n_obs, "attached_margins")], axis=1)
        return Problem(targets, mask, q_start, q_end, Q, obstacles if use else None, packed, held, held_r, margins)

    def _margins_of(self, margins, count: int, n_obs: int, name: str) -> np.ndarray:
        """(T,count,O) margins [m] from None (the safety margin), (count,), (T,count) or
        (T,count,O); −inf leaves a pair unchecked."""
        T = self.horizon
        if margins is None:
            return np.full((T, count, n_obs), self.margin)
        m = np.asarray(margins, dtype=float)
        if m.shape == (count,):
            m = m[None, :, None]
        elif m.shape == (T, count):
            m = m[:, :, None]
        elif m.shape != (T, count, n_obs):
            raise ValueError(f"{name} must be ({count},), ({T},{count}) or ({T},{count},{n_obs}); got {m.shape}")
        return np.broadcast_to(m, (T, count, n_obs)).copy()

    def _radii(self, problem: Problem) -> np.ndarray:
        link = self.spheres.radii if self.spheres is not None else np.zeros(0)
        return np.concatenate([link, problem.attached_radii])

    # --- evaluation ----------------------------------------------------------------------------
    def _evaluate(self, Q: np.ndarray, problem: Problem, w_col: float, w_vel: float):
        """Cost, gradient (T,n), banded Gauss–Newton Hessian (2n, T·n) and the kinematics."""
        n, T, w = self.dof, self.horizon, self.weights
        kin = self.terms.kinematics(Q, problem.attached)
        cost, grad, blocks = self.terms.tracking(kin, problem, w.track_position, w.track_rotation)
        if problem.packed is not None:
            c_cost, c_grad, c_blocks = self.terms.collision(kin, problem, self._radii(problem), w_col)
            cost, grad, blocks = cost + c_cost, grad + c_grad, blocks + c_blocks
        rest = Q - self.q_rest
        over = np.maximum(Q - self._hi, 0.0) - np.maximum(self._lo - Q, 0.0)
        cost += 0.5 * (w.rest * float(np.sum(rest**2)) + w.limits * float(np.sum(over**2)))
        grad = grad + w.rest * rest + w.limits * over
        # Gauss–Newton Hessian in LAPACK lower-banded form: band[i − j, j] = H[i, j], i ≥ j.
        band = np.zeros((2 * n, T * n))
        band[self._band_rows, self._band_cols] = blocks[self._blk]
        band[0] += w.rest + w.limits * (over != 0).ravel()
        delta = np.diff(Q, axis=0)
        cost += 0.5 * w.smooth * float(np.sum(delta**2))
        grad[1:] += w.smooth * delta
        grad[:-1] -= w.smooth * delta
        inner = np.full(T, 2.0 * w.smooth)
        inner[[0, -1]] = w.smooth
        band[0] += np.repeat(inner, n)
        band[n, : (T - 1) * n] -= w.smooth
        excess = np.abs(delta) - self._step_limit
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
        return cost, grad, band, kin

    # --- solving -------------------------------------------------------------------------------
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
        attached: RobotSpheres | None = None,
        attached_margins: np.ndarray | None = None,
        max_iterations: int = 60,
        escalations: int = 3,
        tolerance: float = 1e-3,
        stall: float = 1e-3,
        position_tolerance: float | None = None,
        rotation_tolerance: float | None = None,
    ) -> TrajOptResult:
        """Optimise T joint waypoints.

        targets: (T,4,4) end-effector poses in the base frame (None: no tracking). q_start (n,)
        is fixed; q_end (n,), if given, fixes the last waypoint. q_init (T,n): warm start (e.g.
        the previous plan's trajectory); by default the linear interpolation q_start → q_end
        (NovaFlow), where q_end defaults to the IK solution of the last target. track_mask (T,)
        in [0,1] scales tracking per step. sphere_margins (S,), (T,S) or (T,S,O) [m]: ε per
        robot sphere (and step, and obstacle in ``Obstacles`` order: half-spaces, boxes,
        spheres), default the safety margin, e.g. smaller for a sphere that starts closer than ε
        to an obstacle; −inf leaves a pair unchecked. attached: spheres on the tip link (a held
        object, TCP frame) checked against the obstacles too, with attached_margins (A,), (T,A)
        or (T,A,O) [m].
        max_iterations: LM steps per weight level; tolerance: the relative decrease (actual
        and predicted) below which a weight level has converged; stall: the relative decrease
        below which a level with a margin still violated is left for higher weights.
        position_tolerance [m], rotation_tolerance [rad]: once the margins hold, tracked steps
        still beyond these get the weight of the error that is off raised ×10 (up to
        ``escalations`` times; the last iterate meeting every margin is kept).
        """
        t0, c0 = time.perf_counter(), time.process_time()
        problem = self.problem(targets, q_start, q_end=q_end, q_init=q_init, obstacles=obstacles,
                               track_mask=track_mask, sphere_margins=sphere_margins, attached=attached,
                               attached_margins=attached_margins)
        T = self.horizon
        Q = problem.q_init.copy()
        first, last = 1, T - 1 if problem.q_end is not None else T
        w_col, w_vel = self.weights.collision, self.weights.velocity
        iters, col_rounds, track_rounds = 0, 0, 0
        met = None  # the last iterate meeting every margin: what a tracking escalation may not lose
        cost, grad, band, kin = self._evaluate(Q, problem, w_col, w_vel)
        while True:
            Q, cost, kin, count, status = self._iterate(Q, problem, w_col, w_vel, (cost, grad, band, kin), first, last,
                                                        max_iterations, tolerance, stall, col_rounds < escalations)
            iters += count
            if not self._constraints_met(Q, kin, problem):
                if col_rounds == escalations:
                    status = "constraint_violation"
                    break
                clearance, vel_ratio = self._constraint_margins(Q, kin, problem)
                w_col = w_col * 10 if clearance < -1e-4 else w_col
                w_vel = w_vel * 10 if vel_ratio > 1.0 + 1e-3 else w_vel
                col_rounds += 1
            else:
                met = (Q, cost, kin, status)
                off = self._off_track(kin, problem, position_tolerance, rotation_tolerance)
                if not off.any() or track_rounds == escalations:
                    break
                # ×10 on the weight that is off at those steps only: the other error may grow
                # within its tolerance (a hand turned off an obstacle to reach its position).
                problem.boost[off] *= np.sqrt(10.0)
                track_rounds += 1
            cost, grad, band, kin = self._evaluate(Q, problem, w_col, w_vel)
        if status == "constraint_violation" and met is not None:
            Q, cost, kin, status = met
        return self.assess(Q, problem, status=status, iterations=iters, solve_time=time.perf_counter() - t0,
                           solve_cpu_time=time.process_time() - c0, cost=cost, kin=kin)

    def _iterate(self, Q, problem: Problem, w_col: float, w_vel: float, state, first: int, last: int,
                 max_iterations: int, tolerance: float, stall: float, may_escalate: bool):
        """LM steps at fixed weights from Q with its (cost, gradient, band, kinematics) ``state``
        until converged, out of steps, or (``may_escalate``) stalled with a margin violated.
        Returns Q, cost, kinematics, the steps taken and the status."""
        n = self.dof
        cols = slice(first * n, last * n)
        cost, grad, band, kin = state
        lam, nu, status = 1e-3, 2.0, "max_iterations"
        for count in range(1, max_iterations + 1):
            sub = band[:, cols].copy()
            diag = sub[0].copy()
            sub[0] += lam * diag + 1e-9
            g = grad[first:last].reshape(-1)
            step = solveh_banded(sub, -g, lower=True, check_finite=False)
            predicted = 0.5 * float(step @ (lam * diag * step - g))
            Q_new = Q.copy()
            Q_new[first:last] += step.reshape(-1, n)
            np.clip(Q_new, self._lo, self._hi, out=Q_new)
            c_new, g_new, b_new, k_new = self._evaluate(Q_new, problem, w_col, w_vel)
            gain = (cost - c_new) / max(predicted, 1e-300)
            if gain > 0:
                scale = tolerance * max(cost, 1e-12)
                small = cost - c_new < scale and predicted < scale
                stalled = cost - c_new < stall * max(cost, 1e-12)
                Q, cost, grad, band, kin = Q_new, c_new, g_new, b_new, k_new
                lam *= max(1.0 / 3.0, 1.0 - (2.0 * gain - 1.0) ** 3)
                nu = 2.0
                if small or np.max(np.abs(step)) < 1e-7:
                    return Q, cost, kin, count, "converged"
                # Creeping along a violated margin: raise the weights now rather than crawl.
                if stalled and may_escalate and not self._constraints_met(Q, kin, problem):
                    return Q, cost, kin, count, status
            else:
                lam *= nu
                nu *= 2.0
                if lam > 1e10:
                    return Q, cost, kin, count, "converged"
        return Q, cost, kin, max_iterations, status

    def _off_track(self, kin, problem: Problem, position_tolerance, rotation_tolerance) -> np.ndarray:
        """(T,2) bool: tracked steps whose position / rotation is beyond its tolerance [m], [rad]."""
        off = np.zeros((self.horizon, 2), bool)
        if problem.targets is None:
            return off
        tracked = problem.mask > 0
        if position_tolerance is not None:
            off[:, 0] = np.linalg.norm(kin.tips[:, :3, 3] - problem.targets[:, :3, 3], axis=1) > position_tolerance
        if rotation_tolerance is not None:
            rel = np.einsum("tji,tjk->tik", kin.tips[:, :3, :3], problem.targets[:, :3, :3])
            off[:, 1] = np.trace(rel, axis1=1, axis2=2) < 1 + 2 * np.cos(rotation_tolerance)
        return off & tracked[:, None]

    def cost(self, Q: np.ndarray, problem: Problem) -> float:
        """The module docstring's cost of Q (T,n) at the base weights (zero penalties when the
        margins and limits hold)."""
        return self._evaluate(np.asarray(Q, dtype=float), problem, self.weights.collision, self.weights.velocity)[0]

    def _constraints_met(self, Q: np.ndarray, kin, problem: Problem) -> bool:
        clearance, vel_ratio = self._constraint_margins(Q, kin, problem)
        return clearance >= -1e-4 and vel_ratio <= 1.0 + 1e-3

    def _constraint_margins(self, Q: np.ndarray, kin, problem: Problem) -> tuple[float, float]:
        vel_ratio = float(np.max(np.abs(np.diff(Q, axis=0)) / self._step_limit))
        if problem.packed is None:
            return np.inf, vel_ratio
        d = self.terms.distances(kin, problem, self._radii(problem))
        return (float(d.min()) if d.size else np.inf), vel_ratio

    def assess(self, Q: np.ndarray, problem: Problem, *, status: str, iterations: int, solve_time: float,
               solve_cpu_time: float, cost: float, kin=None) -> TrajOptResult:
        """The result for trajectory Q (T,n) of ``problem``: tracking errors, clearance, limits."""
        kin = self.terms.kinematics(Q, problem.attached) if kin is None else kin
        T = self.horizon
        pos_err, rot_err = np.full(T, np.nan), np.full(T, np.nan)
        if problem.targets is not None:
            tracked, tgt, tips = problem.mask > 0, problem.targets, kin.tips
            pos_err[tracked] = np.linalg.norm(tips[tracked, :3, 3] - tgt[tracked, :3, 3], axis=1)
            rel = np.einsum("tji,tjk->tik", tips[:, :3, :3], tgt[:, :3, :3])
            cos = np.clip((np.trace(rel, axis1=1, axis2=2) - 1) / 2, -1, 1)
            rot_err[tracked] = np.arccos(cos)[tracked]
        clearance, vel_ratio = self._constraint_margins(Q, kin, problem)
        limit_violation = float(max(np.max(Q - self.chain.upper), np.max(self.chain.lower - Q), 0.0))
        return TrajOptResult(Q, status, iterations, solve_time, cost, pos_err, rot_err, clearance,
                             limit_violation, vel_ratio, solve_cpu_time)

    def clearance(self, Q: np.ndarray, obstacles: Obstacles, *, attached: RobotSpheres | None = None,
                  attached_margins: np.ndarray | None = None) -> float:
        """min over steps, spheres and obstacles of (signed distance − ε) [m] for Q (T,n)."""
        if self.spheres is None:
            return np.inf
        Q = np.asarray(Q, dtype=float)
        problem = self.problem(None, Q[0], q_init=Q, obstacles=obstacles, attached=attached,
                               attached_margins=attached_margins)
        kin = self.terms.kinematics(Q, problem.attached)
        d = self.terms.distances(kin, problem, self._radii(problem))
        return float(d.min()) if d.size else np.inf

    def _ik_solver(self):
        from physflow.plan.rigid.ik import IKSolver

        if self._ik is None:
            self._ik = IKSolver(self.chain)
        return self._ik
