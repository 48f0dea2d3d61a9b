"""The twin's particle state from segmented point clouds, with the twin's prediction as the prior.

Each step the sensors give partial, noisy clouds of the object (its camera-facing surface, less
what the gripper hides); the object is the union of spheres of radius rho about its particles.
Only surface particles (``surface_particles`` on the twin's rest shape) may own cloud points:
an interior particle must not stand in for the surface of a displaced prediction. Registration
alternates, ICP-style:

1. fit each cloud point's surface normal n (its neighbours' least-variance axis, turned to face
   its sensor) and drop isolated points (flying pixels); match each point p to its nearest
   surface particle i; its residual is n·(p − x_i) − depth (depth: a surface particle's mean
   depth below the smoothed surface, < rho), kept below a limit that shrinks from
   ``capture_distance`` to ``match_distance`` over the rounds (Tukey-weighted);
2. solve one sparse system for the correction d = x − prediction:
   min  sum_points w (n·(x_i − p) + depth)²  +  smoothness · sum_springs |d_i − d_j|²  +  prior · sum_i |d_i|²
   (+ the floor: a particle found below it is held on it). A point constrains its particle only
   along n, so the cloud's bumps do not drag particles along the surface; sliding along the
   rope is seen only at its ends and bends, and otherwise follows the prediction. Occluded
   particles (the interior, the far side, under the gripper) follow their spring neighbours.

Velocities are finite differences of successive estimates over the frame (the mean velocity
over the last frame). Only arrays: the estimator never sees the simulator's true state.
Units: m, s.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["EstimatorSettings", "StateEstimate", "CloudStateEstimator", "surface_particles"]

FLOOR_WEIGHT = 1e3  # against ~1 per matched cloud point: the floor is all but hard


@dataclass(frozen=True, kw_only=True)
class EstimatorSettings:
    """particle_radius [m]: the sphere each twin particle stands for on the surface;
    match_distance [m]: largest sphere residual of a cloud point that pulls in the last round;
    capture_distance [m]: the same in the first round (the limit shrinks geometrically between
    them, so a prediction off by more than the rope's width is still drawn in);
    iterations: match-and-solve rounds; smoothness, prior: weights of the spring-graph
    smoothness of the correction and of the prediction (per particle, against one matched point
    of weight 1); max_correction [m]: a particle moves at most this far from the prediction;
    normal_neighbours: cloud points per surface-normal fit; floor [m]: the lowest height a
    particle centre can have (the twin's ground plane, e.g. the perceived table; None: no
    bound): a particle estimated below its simulator's ground would be shot out of it."""

    particle_radius: float
    match_distance: float = 0.006
    capture_distance: float = 0.015
    iterations: int = 8
    smoothness: float = 2.0
    prior: float = 0.005
    max_correction: float = 0.02
    normal_neighbours: int = 10
    floor: float | None = None

    def __post_init__(self):
        for name in ("particle_radius", "match_distance", "capture_distance", "smoothness", "prior", "max_correction"):
            if not getattr(self, name) > 0:
                raise ValueError(f"EstimatorSettings.{name} must be > 0, got {getattr(self, name)}")
        if int(self.iterations) < 1:
            raise ValueError(f"EstimatorSettings.iterations must be >= 1, got {self.iterations}")


@dataclass(frozen=True)
class StateEstimate:
    """positions (N,3) [m], velocities (N,3) [m/s]; matched (N,): summed weights of the cloud
    points pulling each particle in the last round (0: unseen); residual [m]: median sphere
    residual of the kept points."""

    positions: np.ndarray
    velocities: np.ndarray
    matched: np.ndarray
    residual: float


def surface_particles(points: np.ndarray, particle_radius: float, *, directions: int = 64,
                      min_fraction: float = 0.3, neighbours: int = 10) -> tuple[np.ndarray, float]:
    """(N,) bool: particles whose sphere shows on the surface of the union of spheres at ``points``:
    at least ``min_fraction`` of it lies outside every other sphere (a buried sphere still has
    ~10-25 % outside, in the voids between its neighbours; an outer one ~45-70 %). Also the
    mean depth [m] of a surface particle below the smoothed surface, along its normal (less
    than ``particle_radius``: the surface dips between spheres)."""
    from scipy.spatial import cKDTree

    k = np.arange(directions) + 0.5
    z = 1 - 2 * k / directions
    phi = np.pi * (1 + 5**0.5) * k
    dirs = np.c_[np.sqrt(1 - z**2) * np.cos(phi), np.sqrt(1 - z**2) * np.sin(phi), z]
    samples = (points[:, None] + particle_radius * dirs[None]).reshape(-1, 3)
    dist, _ = cKDTree(points).query(samples, k=2)
    outside = dist[:, 1] >= particle_radius * (1 - 1e-6)  # the nearest is the sample's own particle
    surface = outside.reshape(len(points), directions).mean(1) >= min_fraction
    owner = np.repeat(np.arange(len(points)), directions)
    on = outside & surface[owner]
    normals, _ = _cloud_normals(samples[on], neighbours)
    depth = np.abs((normals * (samples[on] - points[owner[on]])).sum(1))
    return surface, float(depth.mean()) if depth.size else float(particle_radius)


def _cloud_normals(cloud: np.ndarray, neighbours: int) -> tuple[np.ndarray, np.ndarray]:
    """(M,3) unit normals (unoriented: the least-variance axis of each point's nearest
    neighbours) and (M,) bool: points on a surface, not isolated (flying pixels lie apart)."""
    from scipy.spatial import cKDTree

    if len(cloud) < 3:
        return np.tile([0.0, 0.0, 1.0], (len(cloud), 1)), np.zeros(len(cloud), bool)
    dist, idx = cKDTree(cloud).query(cloud, k=min(int(neighbours), len(cloud)))
    local = cloud[idx] - cloud[idx].mean(1, keepdims=True)
    _, vectors = np.linalg.eigh(np.einsum("mka,mkb->mab", local, local))
    spread = dist[:, -1]
    return vectors[:, :, 0], spread <= 3.0 * np.median(spread)


class CloudStateEstimator:
    """Registers the twin's particles to each step's clouds (see the module docstring).

    Args:
        rest_positions: (N,3) the twin's particles at rest [m]: which of them lie on its surface
            (only those can own a cloud point: an interior particle must not stand in for the
            surface of a displaced prediction).
        springs: (S,2) particle pairs of the twin (its topology: the smoothness graph).
        frame_dt: time between successive estimates [s].
        settings: ``EstimatorSettings``.
        initial: (N,3) positions [m] the first velocity is differenced against (default: the
            first estimate itself, i.e. velocity zero).
    """

    def __init__(self, rest_positions: np.ndarray, springs: np.ndarray, *, frame_dt: float,
                 settings: EstimatorSettings, initial: np.ndarray | None = None):
        import scipy.sparse as sp

        pairs = np.asarray(springs, dtype=np.int64).reshape(-1, 2)
        rest = np.asarray(rest_positions, dtype=np.float64)
        n = len(rest)
        if pairs.size and (pairs.min() < 0 or pairs.max() >= n):
            raise ValueError(f"springs refer to particles outside [0, {n})")
        if not frame_dt > 0:
            raise ValueError(f"frame_dt must be > 0, got {frame_dt}")
        self.count, self.frame_dt, self.settings = n, float(frame_dt), settings
        rest = self._check(rest, "rest_positions")
        surface, self.depth = surface_particles(rest, settings.particle_radius, neighbours=settings.normal_neighbours)
        self.surface = np.nonzero(surface)[0]
        ones = np.ones(len(pairs))
        adj = sp.coo_matrix((ones, (pairs[:, 0], pairs[:, 1])), shape=(n, n))
        adj = (adj + adj.T).tocsr()
        laplacian = sp.diags(np.asarray(adj.sum(1)).ravel()) - adj
        self._laplacian3 = sp.kron(laplacian, sp.eye(3)).tocsr()
        self._previous = None if initial is None else self._check(initial, "initial")

    def _check(self, arr, name: str) -> np.ndarray:
        a = np.asarray(arr, dtype=np.float64)
        if a.shape != (self.count, 3) or not np.isfinite(a).all():
            raise ValueError(f"{name} must be finite with shape ({self.count}, 3), got {a.shape}")
        return a

    def _normal_terms(self, x: np.ndarray, cloud: np.ndarray, normals: np.ndarray, limit: float):
        """Per particle: A_i = sum w n nT (N,3,3) and b_i = sum w n nT t (N,3), and the kept residuals."""
        from scipy.spatial import cKDTree

        s = self.settings
        dist, nearest = cKDTree(x[self.surface]).query(cloud)
        owner = self.surface[nearest]
        # the cloud's own surface normal (facing its sensor): smooth across the bumps of the
        # sphere union, so a particle is not pulled along the surface to the nearest bump
        normal = normals
        residual = ((cloud - x[owner]) * normal).sum(1) - self.depth
        keep = (np.abs(residual) < limit) & (dist < limit + 2 * s.particle_radius)
        p, i, r, normal = cloud[keep], owner[keep], residual[keep], normal[keep]
        weight = (1 - (r / limit) ** 2) ** 2  # Tukey: far residuals barely pull
        target = p - self.depth * normal
        outer = weight[:, None, None] * normal[:, :, None] * normal[:, None, :]
        pull = np.einsum("kab,kb->ka", outer, target)
        # (float: bincount of no points at all is an integer array)
        a = np.stack([np.bincount(i, c, minlength=self.count) for c in outer.reshape(-1, 9).T], 1).astype(np.float64)
        b = np.stack([np.bincount(i, c, minlength=self.count) for c in pull.T], 1).astype(np.float64)
        return a.reshape(-1, 3, 3), b, r

    def register(self, prediction: np.ndarray, clouds, viewpoints) -> tuple[np.ndarray, np.ndarray, float]:
        """Positions (N,3) registered to the fused ``clouds`` (seen from ``viewpoints``, one (3,)
        camera centre [m] per cloud) from ``prediction``; also each particle's summed match
        weight and the median residual."""
        import scipy.sparse as sp
        from scipy.sparse.linalg import splu

        s = self.settings
        pred = self._check(prediction, "prediction")
        parts = [np.asarray(c, dtype=np.float64).reshape(-1, 3) for c in clouds]
        if len(viewpoints) != len(parts):
            raise ValueError(f"{len(parts)} clouds need as many viewpoints, got {len(viewpoints)}")
        eyes = np.concatenate([np.broadcast_to(np.asarray(v, float), c.shape) for v, c in zip(viewpoints, parts)]
                              ) if parts else np.zeros((0, 3))
        cloud = np.concatenate(parts) if parts else np.zeros((0, 3))
        ok = np.isfinite(cloud).all(1)
        cloud, eyes = cloud[ok], eyes[ok]
        normals, on_surface = _cloud_normals(cloud, s.normal_neighbours)
        cloud, eyes, normals = cloud[on_surface], eyes[on_surface], normals[on_surface]
        normals *= np.where(((eyes - cloud) * normals).sum(1) < 0, -1.0, 1.0)[:, None]  # a seen surface faces its sensor
        x, a, residual = pred.copy(), np.zeros((self.count, 3, 3)), np.zeros(0)
        pinned = np.zeros(self.count, bool) if s.floor is None else pred[:, 2] < s.floor
        rounds = int(s.iterations)
        limits = s.capture_distance * (s.match_distance / s.capture_distance) ** (np.arange(rounds) / max(rounds - 1, 1))
        n3 = 3 * self.count
        rows = (3 * np.arange(self.count)[:, None, None] + np.arange(3)[None, :, None]).repeat(3, axis=2)
        cols = rows.transpose(0, 2, 1)
        for limit in limits:
            if len(cloud) == 0:
                break
            a, b, residual = self._normal_terms(x, cloud, normals, max(limit, s.match_distance))
            if pinned.any():
                a[pinned, 2, 2] += FLOOR_WEIGHT
                b[pinned, 2] += FLOOR_WEIGHT * s.floor
            # point-to-surface: a point constrains its particle only along its normal, so the
            # rope may slide along its own surface where the cloud cannot tell (the aperture problem)
            data = sp.coo_matrix((a.ravel(), (rows.ravel(), cols.ravel())), shape=(n3, n3))
            system = data + s.prior * sp.eye(n3) + s.smoothness * self._laplacian3
            rhs = (b - np.einsum("nab,nb->na", a, pred)).ravel()
            d = splu(system.tocsc()).solve(rhs).reshape(-1, 3)
            norm = np.linalg.norm(d, axis=1, keepdims=True)
            d *= np.minimum(1.0, s.max_correction / np.maximum(norm, 1e-12))
            x = pred + d
            if s.floor is not None:
                # a particle found below the floor is held on it from the next round on, as a
                # constraint of the smooth solve (clamping alone would strain its springs)
                pinned |= x[:, 2] < s.floor
                x[:, 2] = np.maximum(x[:, 2], s.floor)
        weight = np.trace(a, axis1=1, axis2=2)
        return x, weight, float(np.median(np.abs(residual))) if residual.size else float("nan")

    def update(self, prediction: np.ndarray, clouds, viewpoints) -> StateEstimate:
        """This step's estimate from the twin's ``prediction`` (N,3) [m] and the sensors' ``clouds``
        (a list of (N_i,3) world-frame arrays, seen from ``viewpoints``: one (3,) camera centre
        each); the velocity differences it with the last estimate."""
        x, w, residual = self.register(prediction, clouds, viewpoints)
        previous = x if self._previous is None else self._previous
        velocities = (x - previous) / self.frame_dt
        self._previous = x
        return StateEstimate(x, velocities, w, residual)
