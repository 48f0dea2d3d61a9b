"""Inverse kinematics: damped least squares (Levenberg–Marquardt) from several seeds.

Pose error = position [m] and the rotation-matrix difference R − R*, whose Frobenius norm is
2√2·sin(θ/2) for a rotation error θ. Solutions are projected into the joint limits every step.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.plan.rigid.kinematics import KinematicChain


class IKError(RuntimeError):
    """No seed reached the target pose within tolerance."""


@dataclass(frozen=True)
class IKResult:
    """q (n,) joint values; position_error [m]; rotation_error [rad]; seed index that won."""

    q: np.ndarray
    position_error: float
    rotation_error: float
    seed_index: int


def rotation_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Geodesic angle [rad] between two rotation matrices."""
    cos = (np.trace(a.T @ b) - 1.0) / 2.0
    return float(np.arccos(np.clip(cos, -1.0, 1.0)))


def check_pose(pose, name: str, tol: float = 1e-4) -> np.ndarray:
    """``pose`` as a (4,4) float array if it is a finite rigid transform (orthonormal rotation
    with det +1 within ``tol``, last row 0 0 0 1); else ValueError naming ``name`` and the fault."""
    pose = np.asarray(pose, dtype=float)
    if pose.shape != (4, 4):
        raise ValueError(f"{name}: expected a (4,4) pose, got shape {pose.shape}")
    if not np.isfinite(pose).all():
        raise ValueError(f"{name}: the pose has non-finite entries (NaN or inf): {pose.tolist()}")
    rot = pose[:3, :3]
    ortho = float(np.abs(rot @ rot.T - np.eye(3)).max())
    det = float(np.linalg.det(rot))
    if ortho > tol or abs(det - 1.0) > tol:
        raise ValueError(f"{name}: the rotation is not a rotation (|R R^T - I| = {ortho:.2e}, det {det:.4f}); "
                         "scaled, sheared or mirrored poses have no IK solution")
    if np.abs(pose[3] - [0.0, 0.0, 0.0, 1.0]).max() > 1e-9:
        raise ValueError(f"{name}: the last row must be 0 0 0 1, got {pose[3].tolist()}")
    return pose


class IKSolver:
    """IK for one chain; the CasADi residual/Jacobian function is built once.

    rotation_weight scales the 9 rotation residuals against the 3 position ones [m per unit].
    """

    def __init__(self, chain: KinematicChain, *, rotation_weight: float = 0.1):
        import casadi as ca

        self.chain = chain
        q = ca.SX.sym("q", chain.dof)
        target = ca.SX.sym("target", 4, 4)
        pose = chain.symbolic_link_poses(q)[chain.tip_link]
        res = ca.vertcat(pose[:3, 3] - target[:3, 3],
                         rotation_weight * ca.reshape(pose[:3, :3] - target[:3, :3], 9, 1))
        self._fn = ca.Function("ik_residual", [q, target], [res, ca.jacobian(res, q)])

    def _refine(self, q: np.ndarray, target: np.ndarray, iterations: int, mask: np.ndarray):
        lam = 1e-3
        r, jac = (np.asarray(v) for v in self._fn(q, target))
        r = r.ravel()
        cost = r @ r
        for _ in range(iterations):
            jm = jac[:, mask]
            step = np.zeros_like(q)
            step[mask] = -np.linalg.solve(jm.T @ jm + lam * np.eye(mask.sum()), jm.T @ r)
            q_new = self.chain.clip(q + step)
            r_new, jac_new = (np.asarray(v) for v in self._fn(q_new, target))
            r_new = r_new.ravel()
            cost_new = r_new @ r_new
            if cost_new < cost:
                q, r, jac, cost = q_new, r_new, jac_new, cost_new
                lam = max(lam / 3.0, 1e-7)
                if cost < 1e-14:
                    break
            else:
                lam *= 5.0
                if lam > 1e6:
                    break
        return q

    def solve(
        self,
        target: np.ndarray,
        seeds: np.ndarray | None = None,
        *,
        random_seeds: int = 8,
        seed: int = 0,
        position_tol: float = 1e-3,
        rotation_tol: float = np.radians(1.0),
        iterations: int = 100,
        fixed_joints: dict[int, float] | None = None,
        reference: np.ndarray | None = None,
        accept=None,
        max_solutions: int = 3,
        random_bounds: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> IKResult:
        """Joint values reaching ``target`` (4,4) in the chain's base frame.

        seeds: (S,n) starting points tried first; then ``random_seeds`` uniform draws inside the
        limits (seeded). Among solutions within tolerance, the one closest to ``reference``
        (default: the first seed) wins. ``accept(q) -> bool`` can reject e.g. colliding ones.
        fixed_joints: {index: value} held constant. Stops after ``max_solutions`` successes.
        random_bounds: (lo, hi) box for the random seeds (default: the joint limits). Raises IKError with the best errors reached;
        ValueError (naming it) for a target that is not a finite rigid transform or a bad seed.
        """
        target = check_pose(target, "IKSolver.solve: target")
        chain = self.chain
        lo, hi = chain.lower.copy(), chain.upper.copy()
        lo[~np.isfinite(lo)], hi[~np.isfinite(hi)] = -np.pi, np.pi
        if random_bounds is not None:
            lo, hi = (np.asarray(b, dtype=float) for b in random_bounds)
        rng = np.random.default_rng(seed)
        tried = [] if seeds is None else [np.asarray(s, dtype=float) for s in np.atleast_2d(seeds)]
        for i, s in enumerate(tried):
            if s.shape != (chain.dof,) or not np.isfinite(s).all():
                raise ValueError(f"IKSolver.solve: seeds[{i}] must be {chain.dof} finite joint values, got {s.tolist()}")
        tried += list(rng.uniform(lo, hi, size=(random_seeds, chain.dof)))
        mask = np.ones(chain.dof, dtype=bool)
        for idx, value in (fixed_joints or {}).items():
            mask[idx] = False
            for s in tried:
                s[idx] = value
        ref = tried[0] if reference is None else np.asarray(reference, dtype=float)
        best, best_err = None, (np.inf, np.inf)
        found, rejected = [], 0
        for k, q0 in enumerate(tried):
            q = self._refine(chain.clip(q0), target, iterations, mask)
            pose = chain.fk(q)
            pos_err = float(np.linalg.norm(pose[:3, 3] - target[:3, 3]))
            rot_err = rotation_angle(pose[:3, :3], target[:3, :3])
            if pos_err <= position_tol and rot_err <= rotation_tol:
                if accept is None or accept(q):
                    found.append(IKResult(q, pos_err, rot_err, k))
                    if len(found) >= max_solutions:
                        break
                else:
                    rejected += 1
                continue
            if pos_err + 0.1 * rot_err < best_err[0] + 0.1 * best_err[1]:
                best, best_err = q, (pos_err, rot_err)
        if found:
            return min(found, key=lambda r: float(np.linalg.norm(r.q - ref)))
        where = np.round(target[:3, 3], 3).tolist()
        if rejected:
            raise IKError(f"IK for the pose at {where} m (base frame): all {rejected} solutions found collide "
                          "with an obstacle; free the space around the object or choose another grasp")
        raise IKError(
            f"IK failed for the pose at {where} m (base frame) after {len(tried)} seeds: best position "
            f"error {best_err[0] * 1000:.1f} mm, rotation {np.degrees(best_err[1]):.1f} deg; the pose is "
            "likely out of reach or outside the joint limits"
        )
