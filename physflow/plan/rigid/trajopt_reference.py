"""The trajectory-optimisation problem solved to optimality by IPOPT: the reference that says
whether a case is feasible and what the best trajectory costs (benchmarks and tests; not on
the run path, where ``physflow.plan.rigid.trajopt.TrajectoryOptimizer`` plans).

Same variables, cost and data as the Levenberg–Marquardt optimiser, with its penalties made
hard constraints:

  minimise   ½ Σ_t [m_t² (w_p |p(q_t) − p*_t|² + w_R |R(q_t) − R*_t|²_F) + w_r |q_t − q_rest|²]
             + ½ w_s Σ_t |q_t − q_{t−1}|²
  subject to q_min ≤ q_t ≤ q_max,  |q_t − q_{t−1}| ≤ v_max·dt,
             d(sphere_s(q_t), obstacle_o) ≥ ε_{t,s}                 (every step, sphere, obstacle)
             |p(q_t) − p*_t| ≤ tol_p,  angle(R(q_t), R*_t) ≤ tol_R   (tracked steps, m_t > 0)

so a case is feasible when IPOPT finds a point meeting every constraint (a local solver: a
"not found" is the best available answer, not a proof). q_0 and, if given, q_{T−1} are fixed.
Constraints are scaled to O(1) (mm², fractions of the tolerance, cm) so that IPOPT's absolute
constraint tolerance means the same for all of them.
"""

from __future__ import annotations

import time

import numpy as np

from physflow.plan.rigid.collision import Obstacles
from physflow.plan.rigid.trajopt import TrajectoryOptimizer, TrajOptResult


def _box_distance(ca, c, centre, rot, half):
    """Signed distance [m] of point c to an oriented box (rot columns: the box axes)."""
    excess = ca.fabs(rot.T @ (c - centre)) - half
    outside = ca.sqrt(ca.sumsqr(ca.fmax(excess, 0)) + 1e-14)
    return outside + ca.fmin(ca.mmax(excess), 0)


class ReferenceTrajectorySolver:
    """IPOPT (CasADi ``nlpsol``, exact Hessians, MUMPS) on ``optimizer``'s problem (its chain,
    horizon, dt, robot spheres, weights, margin and rest pose; no attached spheres).
    position_tolerance [m], rotation_tolerance [rad]: the tracking constraints; the NLP is built
    once per obstacle count and reused. max_cpu_seconds: IPOPT's CPU budget per solve (a case it
    cannot settle in it is labelled by where it stopped, not waited on)."""

    def __init__(self, optimizer: TrajectoryOptimizer, *, position_tolerance: float = 0.005,
                 rotation_tolerance: float = np.radians(2.0), max_iterations: int = 3000,
                 max_cpu_seconds: float = 30.0):
        self.opt = optimizer
        self.position_tolerance, self.rotation_tolerance = float(position_tolerance), float(rotation_tolerance)
        self.max_iterations, self.max_cpu_seconds = int(max_iterations), float(max_cpu_seconds)
        self._solvers: dict = {}

    def _step_function(self, counts: tuple[int, int, int]):
        """Per-step (objective term, tracking constraints (2), collision constraints (S·O))."""
        import casadi as ca

        opt, chain = self.opt, self.opt.chain
        w = opt.weights
        n_h, n_b, n_s = counts
        q = ca.SX.sym("q", chain.dof)
        target = ca.SX.sym("target", 12)
        mask = ca.SX.sym("mask")
        poses = chain.symbolic_link_poses(q)
        tip = poses[chain.tip_link]
        rot = ca.reshape(tip[:3, :3], 9, 1)
        d_pos, d_rot = tip[:3, 3] - target[:3], rot - target[3:]
        cost = 0.5 * mask**2 * (w.track_position * ca.sumsqr(d_pos) + w.track_rotation * ca.sumsqr(d_rot)) \
            + 0.5 * w.rest * ca.sumsqr(q - opt.q_rest)
        # tr(Rᵀ R*) = 1 + 2 cos θ, so 3 − tr = 2 (1 − cos θ); both constraints are ≤ 1 when met.
        trace = ca.dot(rot, target[3:])
        track = ca.vertcat(ca.sumsqr(d_pos) / self.position_tolerance**2,
                           (3 - trace) / (2 * (1 - np.cos(self.rotation_tolerance))))
        inputs = [q, target, mask]
        col = []
        if opt.spheres is not None and sum(counts):
            n_o = n_h + n_b + n_s
            margins = ca.SX.sym("margins", len(opt.spheres) * n_o)
            half_p, box_p, sph_p = ca.SX.sym("h", 4, n_h), ca.SX.sym("b", 15, n_b), ca.SX.sym("s", 4, n_s)
            inputs += [margins, half_p, box_p, sph_p]
            for s, (link, centre) in enumerate(zip(opt.spheres.links, opt.spheres.centers)):
                c = poses[link][:3, :3] @ centre + poses[link][:3, 3]
                r = float(opt.spheres.radii[s])
                dists = [ca.dot(half_p[:3, k], c) - half_p[3, k] for k in range(n_h)]
                dists += [_box_distance(ca, c, box_p[:3, k], ca.reshape(box_p[3:12, k], 3, 3), box_p[12:, k])
                          for k in range(n_b)]
                dists += [ca.norm_2(c - sph_p[:3, k]) - sph_p[3, k] for k in range(n_s)]
                col += [(d - r - margins[s * n_o + k]) / 0.01 for k, d in enumerate(dists)]
        return ca.Function("reference_step", inputs, [cost, track, ca.vertcat(*col)]), len(inputs) > 3

    def _solver(self, counts: tuple[int, int, int], fixed_end: bool):
        import casadi as ca

        key = (counts, fixed_end)
        if key in self._solvers:
            return self._solvers[key]
        opt, n, T = self.opt, self.opt.chain.dof, self.opt.horizon
        step, collides = self._step_function(counts)
        m = T - 1 - int(fixed_end)  # free waypoints: 1 .. m
        x = ca.MX.sym("x", n * m)
        q_start, q_end = ca.MX.sym("q_start", n), ca.MX.sym("q_end", n)
        targets, masks = ca.MX.sym("targets", 12, m), ca.MX.sym("masks", 1, m)
        free = ca.reshape(x, n, m)
        params = [q_start, q_end, targets, masks]
        args = [free, targets, masks]
        n_h, n_b, n_s = counts
        if collides:
            margins = ca.MX.sym("margins", len(opt.spheres) * sum(counts), m)
            obs = [ca.MX.sym("h", 4, n_h), ca.MX.sym("b", 15, n_b), ca.MX.sym("s", 4, n_s)]
            params += [margins] + obs
            args += [margins] + [ca.repmat(o, 1, m) for o in obs]
        cost, track, col = step.map(m)(*args)
        full = ca.horzcat(q_start, free, q_end) if fixed_end else ca.horzcat(q_start, free)
        delta = ca.diff(full, 1, 1)
        vel = ca.DM(np.where(np.isfinite(opt.chain.velocity), opt.chain.velocity, 1e9) * opt.dt)
        f = ca.sum2(cost) + 0.5 * opt.weights.smooth * ca.sumsqr(delta)
        g = ca.vertcat(ca.vec(delta / ca.repmat(vel, 1, delta.shape[1])), ca.vec(track), ca.vec(col))
        p = ca.vertcat(*[ca.vec(v) for v in params])
        options = {"print_time": False, "ipopt.print_level": 0, "ipopt.sb": "yes",
                   "ipopt.max_iter": self.max_iterations,
                   "ipopt.max_cpu_time": self.max_cpu_seconds, "expand": True}
        solver = ca.nlpsol("trajopt_reference", "ipopt", {"x": x, "f": f, "g": g, "p": p}, options)
        self._solvers[key] = (solver, m, delta.shape[1], track.numel(), col.numel())
        return self._solvers[key]

    def solve(self, targets: np.ndarray | None, q_start: np.ndarray, *, q_end: np.ndarray | None = None,
              q_init: np.ndarray | None = None, obstacles: Obstacles | None = None,
              track_mask: np.ndarray | None = None, sphere_margins: np.ndarray | None = None) -> TrajOptResult:
        """IPOPT from ``q_init`` (T,n) (default: the optimiser's own initialisation), arguments
        as ``TrajectoryOptimizer.solve``. status "converged" when IPOPT reports an optimum
        (Solve_Succeeded or Solved_To_Acceptable_Level), else IPOPT's return status; the
        errors and clearances are measured by ``TrajectoryOptimizer.assess``, the cost by
        ``TrajectoryOptimizer.cost`` (IPOPT's objective leaves out the fixed waypoints' terms)."""
        opt, n, T = self.opt, self.opt.chain.dof, self.opt.horizon
        q_start = np.asarray(q_start, float)
        problem = opt.problem(targets, q_start, q_end=q_end, q_init=q_init, obstacles=obstacles,
                              track_mask=track_mask, sphere_margins=sphere_margins)
        obs = problem.obstacles
        counts = (0, 0, 0) if obs is None else (len(obs.halfspaces), len(obs.boxes), len(obs.spheres))
        solver, m, n_vel, n_track, n_col = self._solver(counts, q_end is not None)
        free = slice(1, 1 + m)
        tgt = problem.targets_flat[:, free]
        mask = problem.mask[free]
        end = q_start if q_end is None else np.asarray(q_end, float)
        p = [q_start, end, tgt.T.ravel(), mask]
        lbg = [-np.ones(n_vel * n), np.full(2 * m, -np.inf), np.zeros(n_col)]
        ubg = [np.ones(n_vel * n), np.where(np.repeat(mask, 2) > 0, 1.0, np.inf), np.full(n_col, np.inf)]
        if opt.spheres is not None and sum(counts):
            # An unchecked pair (margin −inf) as a bound 1 km away: IPOPT takes no infinities here.
            p.append(np.maximum(problem.margins[free], -1e3).ravel())
            p.append(np.array([np.r_[nrm, off] for nrm, off in obs.halfspaces]).ravel())
            p.append(np.array([np.r_[c, r.T.ravel(), h] for c, r, h in obs.boxes]).ravel())
            p.append(np.array([np.r_[c, r] for c, r in obs.spheres]).ravel())
        lo, hi = opt.chain.lower, opt.chain.upper
        t0, c0 = time.perf_counter(), time.process_time()
        sol = solver(x0=problem.q_init[free].ravel(), p=np.concatenate([np.ravel(v) for v in p]),
                     lbx=np.tile(np.where(np.isfinite(lo), lo, -1e9), m),
                     ubx=np.tile(np.where(np.isfinite(hi), hi, 1e9), m),
                     lbg=np.concatenate(lbg), ubg=np.concatenate(ubg))
        wall, cpu = time.perf_counter() - t0, time.process_time() - c0
        stats = solver.stats()
        Q = problem.q_init.copy()
        Q[free] = np.asarray(sol["x"]).reshape(m, n)
        ok = stats["return_status"] in ("Solve_Succeeded", "Solved_To_Acceptable_Level")
        return opt.assess(Q, problem, status="converged" if ok else stats["return_status"],
                          iterations=int(stats["iter_count"]), solve_time=wall, solve_cpu_time=cpu,
                          cost=opt.cost(Q, problem))
