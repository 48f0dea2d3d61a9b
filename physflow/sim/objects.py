"""Python API for your own objects: a mesh file or a point cloud -> a physflow object.

Deformable (spring-mass, as PhysTwin builds it): particles are the cloud's points (a mesh is
sampled: surface points, optionally the volume) thinned to ``spacing``; each particle is joined
by a spring to its neighbours within ``spring_radius``, at most ``max_neighbours`` of them (a
KD-tree search, nearest first), rest length = their distance now. The result is a
``SpringMassBuilder`` the simulator and the deformable MPC take directly.

Rigid: the mesh with a collision model for PhysX, either a convex decomposition (V-HACD via
trimesh + vhacdx) or primitives (one oriented box per connected part), ready to be placed in a
ManiSkill task by ``physflow.run.custom``.

>>> obj = rigid_from_mesh("bracket.obj", collision="convex", max_hulls=8)
>>> soft = deformable_from_points(cloud, spacing=0.01, spring_radius=0.025, stiffness=3e3)
Units: metres; meshes are taken in their own frame, z up, scaled by ``scale``.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np


class CustomObjectError(ValueError):
    """An input mesh or point cloud cannot be turned into an object (the message says why)."""


@dataclass(frozen=True)
class DeformableObject:
    """particles (N,3) [m], springs (S,2) int particle pairs, stiffness Y [N] per spring, and
    the ``SpringMassBuilder`` holding them."""

    name: str
    particles: np.ndarray
    springs: np.ndarray
    stiffness: float
    builder: object

    def translated(self, offset) -> "DeformableObject":
        """The same object moved by ``offset`` (3,) [m]."""
        return build_spring_mass(self.name, self.particles + np.asarray(offset, float), self.springs, self.stiffness)


@dataclass(frozen=True)
class RigidObject:
    """vertices (V,3), faces (F,3) of the visual mesh in the object frame [m] (base at z = 0,
    centred in xy); collision: ``"convex"`` or ``"primitives"``; hulls: convex parts as
    (vertices, faces) (convex); boxes: (centre (3,), half_size (3,), rotation (3,3)) (primitives)."""

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    collision: str
    hulls: tuple = ()
    boxes: tuple = ()

    @property
    def height(self) -> float:
        return float(self.vertices[:, 2].max())


def _load_mesh(path, scale: float):
    import trimesh

    path = Path(path)
    if not path.is_file():
        raise CustomObjectError(f"mesh file not found: {path}")
    try:
        mesh = trimesh.load(path, force="mesh")
    except Exception as err:  # trimesh raises many types for unreadable files
        raise CustomObjectError(f"{path}: cannot read a mesh ({err})") from None
    if len(mesh.faces) == 0:
        raise CustomObjectError(f"{path}: the mesh has no faces")
    mesh.apply_scale(float(scale))
    return mesh


def _check_cloud(points, what: str = "points") -> np.ndarray:
    pts = np.asarray(points, dtype=np.float64)
    if pts.ndim != 2 or pts.shape[1] != 3 or len(pts) < 2:
        raise CustomObjectError(f"{what}: expected an (N>=2, 3) array, got shape {pts.shape}")
    if not np.isfinite(pts).all():
        raise CustomObjectError(f"{what}: {int((~np.isfinite(pts).all(1)).sum())} rows are not finite")
    return pts


def thin_points(points: np.ndarray, spacing: float) -> np.ndarray:
    """Keep one point per ``spacing``-sized voxel (the one nearest the voxel centre), in input order.

    The voxel centres form a lattice of pitch ``spacing`` [m] through the cloud's lowest corner
    (min x, min y, min z), so voxel k along an axis spans min + (k ± 1/2)·spacing. A regular grid
    of that pitch then has each point at a voxel centre, far from the borders where rounding
    would put two neighbours in one voxel, and is kept whole; and the result moves with the cloud.
    """
    pts = _check_cloud(points)
    if not spacing > 0:
        raise CustomObjectError(f"spacing must be > 0, got {spacing}")
    scaled = (pts - pts.min(axis=0)) / spacing
    cell = np.floor(scaled + 0.5).astype(np.int64)
    dist = np.linalg.norm(scaled - cell, axis=1)
    order = np.lexsort((dist, cell[:, 2], cell[:, 1], cell[:, 0]))
    _, first = np.unique(cell[order], axis=0, return_index=True)
    return pts[np.sort(order[first])]


def connect_springs(points: np.ndarray, spring_radius: float, max_neighbours: int) -> np.ndarray:
    """(S,2) unique pairs i<j of particles within ``spring_radius`` [m], at most ``max_neighbours``
    nearest per particle (PhysTwin's topology rule)."""
    from scipy.spatial import cKDTree

    pts = _check_cloud(points)
    dist, idx = cKDTree(pts).query(pts, k=min(int(max_neighbours) + 1, len(pts)), distance_upper_bound=spring_radius)
    pairs = set()
    for i in range(len(pts)):
        for d, j in zip(dist[i, 1:], idx[i, 1:]):
            if np.isfinite(d) and j < len(pts):
                pairs.add((min(i, int(j)), max(i, int(j))))
    if not pairs:
        raise CustomObjectError(f"no two particles lie within spring_radius={spring_radius} m; raise it")
    return np.array(sorted(pairs), dtype=np.int32)


def build_spring_mass(name: str, particles: np.ndarray, springs: np.ndarray, stiffness: float) -> DeformableObject:
    from physflow.sim import SpringMassBuilder

    builder = SpringMassBuilder()
    builder.add_particles(np.asarray(particles, float))
    for i, j in springs:
        builder.add_spring(int(i), int(j), stiffness=float(stiffness))
    return DeformableObject(name, np.asarray(particles, float), np.asarray(springs, np.int32), float(stiffness), builder)


def deformable_from_points(points, *, name: str = "object", spacing: float = 0.01, spring_radius: float = 0.025,
                           max_neighbours: int = 12, stiffness: float = 3e3) -> DeformableObject:
    """A spring-mass object from a point cloud (N,3) [m] (see the module docstring)."""
    pts = thin_points(points, spacing)
    springs = connect_springs(pts, spring_radius, max_neighbours)
    reached = np.zeros(len(pts), bool)
    reached[springs.ravel()] = True
    if not reached.all():
        raise CustomObjectError(f"{int((~reached).sum())} particles have no spring within "
                                f"spring_radius={spring_radius} m; raise it or lower spacing")
    return build_spring_mass(name, pts, springs, stiffness)


def deformable_from_mesh(path, *, name: str | None = None, scale: float = 1.0, spacing: float = 0.01,
                         volume: bool = True, spring_radius: float = 0.025, max_neighbours: int = 12,
                         stiffness: float = 3e3, seed: int = 0) -> DeformableObject:
    """A spring-mass object from a mesh file: surface samples (and interior ones if ``volume`` and
    the mesh is watertight), thinned to ``spacing`` [m]."""
    import trimesh

    mesh = _load_mesh(path, scale)
    count = int(max(200, 20 * mesh.area / spacing**2))
    surface, _ = trimesh.sample.sample_surface_even(mesh, count, seed=seed)
    pts = [np.asarray(surface)]
    if volume and mesh.is_watertight:  # uniform in the bounds, kept inside: seeded, so one mesh gives one object
        box = np.random.default_rng(seed).uniform(*mesh.bounds, size=(count, 3))
        pts.append(box[mesh.contains(box)])
    return deformable_from_points(np.concatenate(pts), name=name or Path(path).stem, spacing=spacing,
                                  spring_radius=spring_radius, max_neighbours=max_neighbours, stiffness=stiffness)


def _centred(mesh):
    """Move the mesh so its base is at z = 0 and its bounding box is centred in xy."""
    lo, hi = mesh.bounds
    mesh.apply_translation([-(lo[0] + hi[0]) / 2, -(lo[1] + hi[1]) / 2, -lo[2]])
    return mesh


def rigid_from_trimesh(mesh, *, name: str = "object", collision: str = "convex", max_hulls: int = 8) -> RigidObject:
    """A rigid object from a ``trimesh.Trimesh`` (see ``rigid_from_mesh``)."""
    if collision not in ("convex", "primitives"):
        raise CustomObjectError(f"collision must be 'convex' or 'primitives', got {collision!r}")
    mesh = _centred(mesh.copy())
    hulls, boxes = (), ()
    if collision == "convex":
        try:
            parts = mesh.convex_decomposition(maxConvexHulls=int(max_hulls))
        except Exception:  # no V-HACD backend: one hull per connected part
            parts = [p.convex_hull for p in mesh.split(only_watertight=False)]
        parts = parts if isinstance(parts, list) else [parts]
        hulls = tuple((np.asarray(p.vertices if hasattr(p, "vertices") else p["vertices"], float),
                       np.asarray(p.faces if hasattr(p, "faces") else p["faces"], np.int64)) for p in parts)
    else:
        found = []
        for part in mesh.split(only_watertight=False) or [mesh]:
            obb = part.bounding_box_oriented
            found.append((obb.primitive.transform[:3, 3].copy(), np.asarray(obb.primitive.extents) / 2,
                          obb.primitive.transform[:3, :3].copy()))
        boxes = tuple(found)
    return RigidObject(name, np.asarray(mesh.vertices, float), np.asarray(mesh.faces, np.int64), collision,
                       hulls, boxes)


def rigid_from_mesh(path, *, name: str | None = None, scale: float = 1.0, collision: str = "convex",
                    max_hulls: int = 8) -> RigidObject:
    """A rigid object from a mesh file (OBJ, STL, PLY, GLB...), scaled by ``scale``."""
    return rigid_from_trimesh(_load_mesh(path, scale), name=name or Path(path).stem, collision=collision,
                              max_hulls=max_hulls)


def rigid_from_points(points, *, name: str = "object", collision: str = "convex") -> RigidObject:
    """A rigid object from a point cloud (N,3) [m]: its convex hull."""
    import trimesh

    pts = _check_cloud(points)
    try:
        hull = trimesh.PointCloud(pts).convex_hull
    except Exception as err:
        raise CustomObjectError(f"points: no convex hull (flat or degenerate cloud?): {err}") from None
    return rigid_from_trimesh(hull, name=name, collision=collision, max_hulls=1)
