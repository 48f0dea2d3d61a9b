"""Scene obstacles packed into arrays: signed distances of many points to all of them at once,
and gradients only where asked (the optimiser needs them for the few active pairs).

Obstacle order: half-spaces, boxes, spheres (as ``physflow.plan.rigid.collision.Obstacles``
lists them). Distances in metres, negative inside.
"""

from __future__ import annotations

import numpy as np

from physflow.plan.rigid.collision import Obstacles


class PackedObstacles:
    """``Obstacles`` as arrays: normals (H,3), offsets (H,); box centres (B,3), rotations
    (B,3,3) (columns: the box axes), half extents (B,3); sphere centres (K,3), radii (K,)."""

    def __init__(self, obstacles: Obstacles):
        hs, bx, sp = obstacles.halfspaces, obstacles.boxes, obstacles.spheres
        self.normals = np.array([n for n, _ in hs], float).reshape(-1, 3)
        self.offsets = np.array([o for _, o in hs], float)
        self.box_centres = np.array([c for c, _, _ in bx], float).reshape(-1, 3)
        self.box_rotations = np.array([r for _, r, _ in bx], float).reshape(-1, 3, 3)
        self.box_halves = np.array([h for _, _, h in bx], float).reshape(-1, 3)
        self.sphere_centres = np.array([c for c, _ in sp], float).reshape(-1, 3)
        self.sphere_radii = np.array([r for _, r in sp], float)
        self.counts = (len(hs), len(bx), len(sp))

    def __len__(self) -> int:
        return sum(self.counts)

    def distances(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (..., O) [m] of every point (..., 3) to every obstacle."""
        shape = points.shape[:-1]
        # Component by component: reductions over a trailing axis of 3 cost more than the maths.
        x, y, z = np.ascontiguousarray(points.reshape(-1, 3).T)
        parts = [x * n[0] + y * n[1] + z * n[2] - off for n, off in zip(self.normals, self.offsets)]
        for c, rot, half in zip(self.box_centres, self.box_rotations, self.box_halves):
            dx, dy, dz = x - c[0], y - c[1], z - c[2]
            e = [np.abs(dx * rot[0, k] + dy * rot[1, k] + dz * rot[2, k]) - half[k] for k in range(3)]
            o = [np.maximum(v, 0.0) for v in e]
            parts.append(np.sqrt(o[0] * o[0] + o[1] * o[1] + o[2] * o[2])
                         + np.minimum(np.maximum(np.maximum(e[0], e[1]), e[2]), 0.0))
        for c, r in zip(self.sphere_centres, self.sphere_radii):
            dx, dy, dz = x - c[0], y - c[1], z - c[2]
            parts.append(np.sqrt(dx * dx + dy * dy + dz * dz) - r)
        if not parts:
            return np.zeros(shape + (0,))
        return np.stack(parts, axis=-1).reshape(shape + (len(parts),))

    def gradients(self, points: np.ndarray, index: np.ndarray) -> np.ndarray:
        """∂d/∂point (A,3) of point ``points[a]`` (A,3) to obstacle ``index[a]`` (A,)."""
        out = np.zeros_like(points)
        n_h, n_b, _ = self.counts
        h = index < n_h
        out[h] = self.normals[index[h]]
        b = (index >= n_h) & (index < n_h + n_b)
        if np.any(b):
            k = index[b] - n_h
            rot = self.box_rotations[k]
            local = np.einsum("ad,ade->ae", points[b] - self.box_centres[k], rot)
            excess = np.abs(local) - self.box_halves[k]
            pos = np.maximum(excess, 0.0)
            norm = np.linalg.norm(pos, axis=1)
            sign = np.where(local >= 0, 1.0, -1.0)
            # Outside: towards the nearest surface point; inside: out through the nearest face.
            face = np.zeros_like(local)
            face[np.arange(len(k)), np.argmax(excess, axis=1)] = 1.0
            local_grad = np.where((norm > 1e-12)[:, None], pos / np.maximum(norm, 1e-12)[:, None], face) * sign
            out[b] = np.einsum("ade,ae->ad", rot, local_grad)
        s = index >= n_h + n_b
        if np.any(s):
            diff = points[s] - self.sphere_centres[index[s] - n_h - n_b]
            out[s] = diff / np.maximum(np.linalg.norm(diff, axis=1), 1e-12)[:, None]
        return out
