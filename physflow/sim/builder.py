"""``SpringMassBuilder``: collect particles, springs and controller points, then ``finalize``."""

from __future__ import annotations

import math

import numpy as np

from .errors import BuilderError
from .params import SimParams

__all__ = ["SpringMassBuilder"]

MIN_REST_LENGTH = 1e-4  # [m] PhysTwin drops point-cloud springs shorter than this


def _as_points(points, name: str) -> np.ndarray:
    arr = np.asarray(points, dtype=np.float64)
    if arr.ndim == 1 and arr.shape == (3,):
        arr = arr[None]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise BuilderError(f"{name} must have shape (N, 3), got {arr.shape}")
    if arr.shape[0] == 0:
        raise BuilderError(f"{name} is empty: at least one point is needed")
    bad = ~np.isfinite(arr).all(axis=1)
    if bad.any():
        raise BuilderError(f"{name} has non-finite coordinates at rows {np.nonzero(bad)[0][:10].tolist()}")
    return arr


class SpringMassBuilder:
    """Collects a spring-mass object in Python lists; ``finalize(device)`` makes the static model.

    Stiffness is PhysTwin's Y [N] (force per unit strain); a spring of rest length L acts as k = Y/L.
    Pinned particles (``add_particles(..., pinned=True)`` or ``pin``) get inverse mass 0, as Newton
    pins them, and hold their position: see ``SpringMassModel``.
    """

    def __init__(self):
        self._points: list[np.ndarray] = []
        self._mass: list[np.ndarray] = []
        self._pinned: list[np.ndarray] = []
        self._object: list[np.ndarray] = []
        self._springs: dict[tuple[int, int], tuple[float, float]] = {}
        self._controllers: list[np.ndarray] = []
        self._attachments: list[tuple[int, np.ndarray | None, float, int]] = []
        self._object_count = 0

    # -- particles ---------------------------------------------------------------------------
    @property
    def particle_count(self) -> int:
        return int(sum(len(p) for p in self._points))

    @property
    def spring_count(self) -> int:
        return len(self._springs)

    @property
    def controller_count(self) -> int:
        return len(self._controllers)

    def positions(self) -> np.ndarray:
        """All particle positions added so far, (N, 3) [m]."""
        return np.concatenate(self._points) if self._points else np.zeros((0, 3))

    def add_particles(self, points, *, mass: float | np.ndarray = 1.0, object_id: int | None = None,
                      pinned: bool | np.ndarray = False) -> np.ndarray:
        """Add particles at ``points`` (N, 3) [m] with ``mass`` [kg]; returns their indices.

        Particles of one call form one object (for particle–particle collision) unless
        ``object_id`` names an existing one. ``pinned``: a bool, or (N,) bools, for particles
        that hold their position (inverse mass 0; ``mass`` is kept for the record).
        """
        pts = _as_points(points, "points")
        m = np.broadcast_to(np.asarray(mass, dtype=np.float64), (len(pts),)).copy()
        if not np.isfinite(m).all() or (m <= 0).any():
            raise BuilderError(f"mass must be finite and > 0, got min {m.min()!r}")
        pin = np.asarray(pinned)
        if pin.dtype != np.bool_ or pin.shape not in ((), (len(pts),)):
            raise BuilderError(f"pinned must be a bool or ({len(pts)},) bools, got {pin.dtype} of shape {pin.shape}")
        if object_id is None:
            object_id = self._object_count
        self._object_count = max(self._object_count, object_id + 1)
        start = self.particle_count
        self._points.append(pts)
        self._mass.append(m)
        self._pinned.append(np.broadcast_to(pin, (len(pts),)).copy())
        self._object.append(np.full(len(pts), object_id, dtype=np.int32))
        return np.arange(start, start + len(pts))

    def add_particle(self, position, *, mass: float = 1.0, object_id: int | None = None, pinned: bool = False) -> int:
        """Add one particle; returns its index."""
        return int(self.add_particles(position, mass=mass, object_id=object_id, pinned=bool(pinned))[0])

    def pin(self, ids) -> None:
        """Pin particles already added (indices): they hold their position from then on."""
        idx = np.asarray(ids, dtype=np.int64).ravel()
        n = self.particle_count
        if idx.size == 0 or idx.min() < 0 or idx.max() >= n:
            raise BuilderError(f"pin needs particle indices in [0, {n}), got {idx.tolist()[:10]}")
        flat = np.concatenate(self._pinned)
        flat[idx] = True
        self._pinned = [flat]  # one block is enough: only the concatenation is ever read

    # -- springs -----------------------------------------------------------------------------
    def add_spring(self, i: int, j: int, *, stiffness: float = 3e4, rest_length: float | None = None) -> None:
        """Spring between particles i and j with Y = ``stiffness`` [N]; rest = current distance by default."""
        n = self.particle_count
        i, j = int(i), int(j)
        if not (0 <= i < n and 0 <= j < n):
            raise BuilderError(f"spring ({i}, {j}) refers to a particle outside [0, {n})")
        if i == j:
            raise BuilderError(f"spring ({i}, {j}) connects a particle to itself")
        key = (min(i, j), max(i, j))
        if key in self._springs:
            raise BuilderError(f"duplicate spring ({i}, {j}): particles {key} are already connected")
        if rest_length is None:
            pts = self.positions()
            rest_length = float(np.linalg.norm(pts[j] - pts[i]))
        if not math.isfinite(rest_length) or rest_length < MIN_REST_LENGTH:
            raise BuilderError(f"spring ({i}, {j}) has rest length {rest_length!r} m; it must be >= {MIN_REST_LENGTH} m "
                               "(coincident particles?)")
        if not math.isfinite(stiffness) or stiffness <= 0:
            raise BuilderError(f"spring ({i}, {j}) stiffness must be finite and > 0, got {stiffness!r}")
        self._springs[key] = (float(rest_length), float(stiffness))

    def add_springs_from_points(self, ids=None, *, radius: float = 0.02, max_neighbours: int = 30,
                                stiffness: float = 3e4) -> int:
        """Connect each particle to at most ``max_neighbours`` nearest ones within ``radius`` [m].

        PhysTwin's construction: an open3d KD-tree hybrid search per point, pairs deduplicated,
        pairs shorter than 1e-4 m dropped, pairs already connected kept as they are. Returns the
        number of springs added.
        """
        import open3d as o3d

        if radius <= 0 or max_neighbours < 1:
            raise BuilderError(f"radius must be > 0 and max_neighbours >= 1, got {radius!r}, {max_neighbours!r}")
        all_pts = self.positions()
        ids = np.arange(len(all_pts)) if ids is None else np.asarray(ids, dtype=np.int64)
        if ids.size == 0:
            raise BuilderError("add_springs_from_points got no particle ids")
        pts = all_pts[ids]
        cloud = o3d.geometry.PointCloud(o3d.utility.Vector3dVector(pts))
        tree = o3d.geometry.KDTreeFlann(cloud)
        added = 0
        for a in range(len(pts)):
            _, nbrs, _ = tree.search_hybrid_vector_3d(pts[a], radius, max_neighbours + 1)
            for b in nbrs:
                if b == a:
                    continue
                i, j = int(ids[a]), int(ids[b])
                key = (min(i, j), max(i, j))
                rest = float(np.linalg.norm(all_pts[j] - all_pts[i]))
                if key in self._springs or rest <= MIN_REST_LENGTH:
                    continue
                self._springs[key] = (rest, float(stiffness))
                added += 1
        return added

    # -- controllers -------------------------------------------------------------------------
    def add_controller(self, position) -> int:
        """Add a kinematic controller point (a gripper or hand point) at ``position`` [m]."""
        self._controllers.append(_as_points(position, "controller position")[0])
        return len(self._controllers) - 1

    def attach_controller(self, controller: int, particles=None, *, radius: float = 0.04,
                          max_neighbours: int = 50) -> None:
        """Attach a controller to ``particles`` (indices), or to its nearest ones within ``radius``.

        Attachments become controller springs (Y = ``SimParams.controller_Y``) in ``model.control()``,
        of rest length the controller's distance to the particle at ``finalize``: a controller
        closer than ``MIN_REST_LENGTH`` to a particle it is attached to is a ``BuilderError`` there.
        """
        if not 0 <= controller < len(self._controllers):
            raise BuilderError(f"controller {controller} does not exist (have {len(self._controllers)})")
        idx = None if particles is None else np.asarray(particles, dtype=np.int64).ravel()
        if idx is not None and (idx.size == 0 or idx.min() < 0 or idx.max() >= self.particle_count):
            raise BuilderError(f"attach_controller particles must be in [0, {self.particle_count}), got {idx}")
        self._attachments.append((controller, idx, float(radius), int(max_neighbours)))

    # -- shapes ------------------------------------------------------------------------------
    def add_rope(self, start, end, *, tube_radius: float = 0.004, ring_size: int = 6, ring_count: int = 72,
                 spring_radius: float = 0.02, max_neighbours: int = 30, stiffness: float = 3e4) -> np.ndarray:
        """A rope as PhysTwin's: a tube of ``ring_count`` rings of ``ring_size`` particles, springs from the cloud."""
        from .shapes import rope_points

        ids = self.add_particles(rope_points(start, end, tube_radius=tube_radius, ring_size=ring_size,
                                             ring_count=ring_count))
        self.add_springs_from_points(ids, radius=spring_radius, max_neighbours=max_neighbours, stiffness=stiffness)
        return ids

    def add_chain(self, start, end, count: int, *, stiffness: float = 3e4, bending: bool = True) -> np.ndarray:
        """A thin rope: ``count`` particles on a line, springs to the next (and, with bending, next-but-one)."""
        if count < 2:
            raise BuilderError(f"a chain needs count >= 2 particles, got {count}")
        a, b = _as_points(start, "start")[0], _as_points(end, "end")[0]
        ids = self.add_particles(a + np.linspace(0.0, 1.0, count)[:, None] * (b - a))
        for k in range(count - 1):
            self.add_spring(ids[k], ids[k + 1], stiffness=stiffness)
            if bending and k + 2 < count:
                self.add_spring(ids[k], ids[k + 2], stiffness=stiffness)
        return ids

    def add_cloth_grid(self, origin, size, resolution, *, stiffness: float = 3e4) -> np.ndarray:
        """A cloth: an (nx, ny) grid spanning ``size`` (sx, sy) [m] in the xy plane at ``origin``.

        Structural, shear and bending (next-but-one) springs. Returns ids, row-major (ny, nx).
        """
        from .shapes import grid_points

        nx, ny = (int(r) for r in resolution)
        if nx < 2 or ny < 2:
            raise BuilderError(f"cloth resolution must be >= (2, 2), got {resolution}")
        ids = self.add_particles(grid_points(origin, size, (nx, ny))).reshape(ny, nx)
        for y in range(ny):
            for x in range(nx):
                for dx, dy in ((1, 0), (0, 1), (1, 1), (1, -1), (2, 0), (0, 2)):
                    if 0 <= x + dx < nx and 0 <= y + dy < ny:
                        self.add_spring(ids[y, x], ids[y + dy, x + dx], stiffness=stiffness)
        return ids

    # -- finalize ----------------------------------------------------------------------------
    def finalize(self, device: str = "cpu", *, world_count: int = 1, params: SimParams | None = None,
                 requires_grad: bool = False):
        """Build the static ``SpringMassModel`` on ``device`` with ``world_count`` copies of the object."""
        from .model import SpringMassModel

        if self.particle_count == 0:
            raise BuilderError("the builder has no particles: add particles before finalize()")
        if world_count < 1:
            raise BuilderError(f"world_count must be >= 1, got {world_count}")
        params = params or SimParams()
        params.validate()
        pts = self.positions()
        springs = np.array(list(self._springs.keys()), dtype=np.int32).reshape(-1, 2)
        values = np.array(list(self._springs.values()), dtype=np.float64).reshape(-1, 2)
        attach = self._resolve_attachments(pts, params)
        return SpringMassModel(
            device=device, world_count=world_count, params=params,
            rest_positions=pts, mass=np.concatenate(self._mass), pinned=np.concatenate(self._pinned),
            particle_object=np.concatenate(self._object),
            spring_indices=springs, spring_rest_length=values[:, 0], spring_log_stiffness=np.log(values[:, 1]),
            controller_positions=np.array(self._controllers, dtype=np.float64).reshape(-1, 3),
            attachments=attach, requires_grad=requires_grad,
        )

    def _resolve_attachments(self, pts: np.ndarray, params: SimParams) -> list[list[tuple[int, float]]]:
        """Per controller, the (particle, rest length) pairs of its springs."""
        per = [[] for _ in self._controllers]
        for c, idx, radius, k in self._attachments:
            pos = self._controllers[c]
            if idx is None:
                d = np.linalg.norm(pts - pos, axis=1)
                idx = np.argsort(d)[:k]
                idx = idx[d[idx] <= radius]
                if idx.size == 0:
                    raise BuilderError(f"controller {c} at {pos.tolist()} has no particle within {radius} m")
            for p in idx:
                rest = float(np.linalg.norm(pts[p] - pos))
                if rest < MIN_REST_LENGTH:  # a zero-length spring has no direction; clamped, it diverges
                    raise BuilderError(f"controller {c} at {pos.tolist()} lies on particle {int(p)} ({rest:.2e} m "
                                       f"apart, < {MIN_REST_LENGTH} m): a controller spring needs a length; place "
                                       "the controller beside the particle (e.g. 1 mm above it)")
                per[c].append((int(p), rest))
        cap = params.controller_max_neighbours
        for c, lst in enumerate(per):
            if len(lst) > cap:
                raise BuilderError(f"controller {c} has {len(lst)} attachments, more than "
                                   f"SimParams.controller_max_neighbours = {cap}")
        return per
