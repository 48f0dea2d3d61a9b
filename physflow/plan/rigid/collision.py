"""Collision model for planning: the robot as spheres on chain links, the scene as primitives.

Robot spheres are fitted automatically to each link's URDF collision geometry (meshes, boxes,
cylinders, spheres): the link's points are clustered (k-means) and each cluster is covered by
one sphere, so the spheres contain every collision vertex (conservative).
Scene obstacles are half-spaces (the table: points with n·x ≤ offset are inside), oriented
boxes and spheres (a point cloud becomes small spheres). Signed distances are in metres,
negative inside, with analytic gradients (NumPy, vectorised over steps and spheres).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physflow.plan.rigid.kinematics import KinematicChain


@dataclass(frozen=True)
class RobotSpheres:
    """Spheres attached to chain links: links[i] carries a sphere at centers[i] (link frame) [m]."""

    links: tuple[str, ...]
    centers: np.ndarray  # (S,3) [m]
    radii: np.ndarray  # (S,) [m]

    def __len__(self) -> int:
        return len(self.links)

    def world(self, chain: KinematicChain, q: np.ndarray) -> np.ndarray:
        """Sphere centres (S,3) [m] in the chain's base frame at joint values q."""
        out = np.empty((len(self), 3))
        for link in set(self.links):
            pose = chain.fk(q, link)
            idx = [i for i, name in enumerate(self.links) if name == link]
            out[idx] = self.centers[idx] @ pose[:3, :3].T + pose[:3, 3]
        return out


@dataclass
class Obstacles:
    """Scene primitives in the planning (base) frame.

    halfspaces: list of (normal (3,), offset) — inside where n·x < offset.
    boxes: list of (center (3,), rotation (3,3), half_extents (3,)).
    spheres: list of (center (3,), radius).
    """

    halfspaces: list = field(default_factory=list)
    boxes: list = field(default_factory=list)
    spheres: list = field(default_factory=list)

    def add_table(self, height: float) -> "Obstacles":
        """The table top z = height [m] as a half-space (solid below)."""
        self.halfspaces.append((np.array([0.0, 0.0, 1.0]), float(height)))
        return self

    def add_box(self, center, half_extents, rotation=None) -> "Obstacles":
        rot = np.eye(3) if rotation is None else np.asarray(rotation, dtype=float)
        half = np.asarray(half_extents, dtype=float)
        if half.shape != (3,) or np.any(half <= 0):
            raise ValueError(f"box half_extents must be 3 positive numbers [m]; got {half_extents}")
        self.boxes.append((np.asarray(center, dtype=float), rot, half))
        return self

    def add_points(self, points: np.ndarray, radius: float = 0.01, max_points: int = 16, seed: int = 0):
        """A point cloud (N,3) [m] as at most ``max_points`` spheres (farthest-point subsample)."""
        pts = np.asarray(points, dtype=float).reshape(-1, 3)
        for p in _farthest_points(pts, max_points, seed):
            self.spheres.append((p, float(radius)))
        return self

    def transformed(self, transform: np.ndarray) -> "Obstacles":
        """The same obstacles expressed in another frame: x_new = transform @ x_old."""
        rot, trans = transform[:3, :3], transform[:3, 3]
        out = Obstacles()
        for n, off in self.halfspaces:
            n_new = rot @ n
            out.halfspaces.append((n_new, off + n_new @ trans))
        for c, r, h in self.boxes:
            out.boxes.append((rot @ c + trans, rot @ r, h))
        for c, r in self.spheres:
            out.spheres.append((rot @ c + trans, r))
        return out


def _farthest_points(points: np.ndarray, count: int, seed: int) -> np.ndarray:
    if len(points) <= count:
        return points
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(len(points)))]
    dist = np.linalg.norm(points - points[chosen[0]], axis=1)
    for _ in range(count - 1):
        chosen.append(int(np.argmax(dist)))
        dist = np.minimum(dist, np.linalg.norm(points - points[chosen[-1]], axis=1))
    return points[chosen]


def signed_distances(centers: np.ndarray, radii: np.ndarray, obstacles: Obstacles) -> np.ndarray:
    """Signed distance (S,) [m] from each sphere's surface to the nearest obstacle."""
    dist, _ = sphere_obstacle_distances(np.asarray(centers, dtype=float)[None], radii, obstacles)
    if dist.shape[-1] == 0:
        return np.full(len(centers), np.inf)
    return dist[0].min(axis=1)


def sphere_obstacle_distances(
    centers: np.ndarray, radii: np.ndarray, obstacles: Obstacles
) -> tuple[np.ndarray, np.ndarray]:
    """Signed distances and their gradients for every (sphere, obstacle) pair.

    centers: (T,S,3) [m]; radii: (S,) [m]. Returns d (T,S,O) [m] (negative = penetration)
    and ∂d/∂center (T,S,O,3), obstacles ordered half-spaces, boxes, spheres.
    """
    dists, grads = [], []
    for n, off in obstacles.halfspaces:
        n = np.asarray(n, dtype=float)
        dists.append(centers @ n - off - radii)
        grads.append(np.broadcast_to(n, centers.shape))
    for c, rot, half in obstacles.boxes:
        local = (centers - c) @ rot
        excess = np.abs(local) - half
        pos = np.maximum(excess, 0.0)
        outside = np.linalg.norm(pos, axis=-1)
        sign = np.where(local >= 0, 1.0, -1.0)
        is_out = outside > 1e-12
        k = np.argmax(excess, axis=-1)
        inside_dir = np.zeros_like(local)
        np.put_along_axis(inside_dir, k[..., None], 1.0, axis=-1)
        local_grad = np.where(is_out[..., None], pos / np.maximum(outside, 1e-12)[..., None], inside_dir) * sign
        dists.append(np.where(is_out, outside, np.minimum(excess.max(axis=-1), 0.0)) - radii)
        grads.append(local_grad @ rot.T)
    for c, r in obstacles.spheres:
        diff = centers - c
        norm = np.linalg.norm(diff, axis=-1)
        dists.append(norm - r - radii)
        grads.append(diff / np.maximum(norm, 1e-12)[..., None])
    if not dists:
        shape = centers.shape[:-1] + (0,)
        return np.zeros(shape), np.zeros(shape + (3,))
    return np.stack(dists, axis=-1), np.stack(grads, axis=-2)


# --- sphere fitting --------------------------------------------------------------------------
def _geometry_points(geometry, urdf_dir: Path, rng: np.random.Generator) -> np.ndarray | None:
    import trimesh

    if geometry.box is not None:
        mesh = trimesh.creation.box(extents=np.asarray(geometry.box.size, dtype=float))
    elif geometry.cylinder is not None:
        mesh = trimesh.creation.cylinder(radius=geometry.cylinder.radius, height=geometry.cylinder.length)
    elif geometry.sphere is not None:
        mesh = trimesh.creation.icosphere(radius=geometry.sphere.radius, subdivisions=2)
    elif geometry.mesh is not None:
        path = urdf_dir / geometry.mesh.filename.replace("package://", "")
        mesh = trimesh.load(str(path), force="mesh")
        if geometry.mesh.scale is not None:
            mesh.apply_scale(geometry.mesh.scale)
    else:
        return None
    samples, _ = trimesh.sample.sample_surface(mesh, 300, seed=int(rng.integers(1 << 31)))
    return np.vstack([np.asarray(mesh.vertices), samples])


def _cover_with_spheres(points: np.ndarray, max_spheres: int, seed: int) -> list[tuple[np.ndarray, float]]:
    """k-means clusters of the link's points, each covered by one sphere (centre: the cluster's
    bounding-box centre, radius: its farthest point). Cluster count grows with elongation."""
    from scipy.cluster.vq import kmeans2

    extent = np.ptp(points, axis=0)
    spread = np.sort(extent)
    count = int(np.clip(np.round(spread[2] / max(spread[1], 1e-3)) + max_spheres - 1, 1, 2 * max_spheres))
    count = min(count, len(points))
    _, labels = kmeans2(points, count, seed=seed, minit="++")
    spheres = []
    for k in range(count):
        chunk = points[labels == k]
        if len(chunk) == 0:
            continue
        centre = 0.5 * (chunk.min(axis=0) + chunk.max(axis=0))
        spheres.append((centre, float(np.linalg.norm(chunk - centre, axis=1).max())))
    return spheres


def spheres_from_urdf(
    urdf: str | Path,
    chain: KinematicChain,
    *,
    max_per_link: int = 4,
    skip_links: tuple[str, ...] = (),
    include_static: bool = False,
    offchain_joint_values: dict[str, float] | None = None,
    seed: int = 0,
) -> RobotSpheres:
    """Fit spheres to the collision geometry of every link rigidly attached to the chain.

    Links off the chain (e.g. fingers) are attached to their nearest chain ancestor with the
    joint values in ``offchain_joint_values`` (default 0). Links in ``skip_links`` are ignored,
    and so, unless ``include_static``, are links before the first active joint (they never move).
    """
    import yourdfpy

    urdf = Path(urdf)
    robot = yourdfpy.URDF.load(str(urdf), load_meshes=False, build_scene_graph=False,
                               build_collision_scene_graph=False, load_collision_meshes=False).robot
    values = offchain_joint_values or {}
    by_child = {j.child: j for j in robot.joints}
    on_chain = set(chain.links)
    rng = np.random.default_rng(seed)
    static = set()
    for link_name in chain.links:
        static.add(link_name)
        joint = next((j for j in chain.joints if j.child == link_name), None)
        if joint is not None and joint.kind != "fixed":
            static.discard(link_name)
            break
    links, centers, radii = [], [], []
    for link in robot.links:
        if link.name in skip_links or not link.collisions:
            continue
        # Pose of this link in its nearest chain ancestor's frame.
        offset, name = np.eye(4), link.name
        while name not in on_chain:
            joint = by_child.get(name)
            if joint is None:
                break
            step = np.eye(4) if joint.origin is None else np.asarray(joint.origin, dtype=float)
            value = values.get(joint.name, 0.0)
            if joint.type == "prismatic":
                move = np.eye(4)
                move[:3, 3] = np.asarray(joint.axis, dtype=float) * value
                step = step @ move
            elif joint.type in ("revolute", "continuous") and value != 0.0:
                from scipy.spatial.transform import Rotation

                move = np.eye(4)
                move[:3, :3] = Rotation.from_rotvec(np.asarray(joint.axis, dtype=float) * value).as_matrix()
                step = step @ move
            offset = step @ offset
            name = joint.parent
        if name not in on_chain or (name in static and not include_static):
            continue
        pts = []
        for col in link.collisions:
            p = _geometry_points(col.geometry, urdf.parent, rng)
            if p is None:
                continue
            origin = np.eye(4) if col.origin is None else np.asarray(col.origin, dtype=float)
            pts.append(p @ origin[:3, :3].T + origin[:3, 3])
        if not pts:
            continue
        pts = np.vstack(pts) @ offset[:3, :3].T + offset[:3, 3]
        for centre, radius in _cover_with_spheres(pts, max_per_link, seed):
            links.append(name)
            centers.append(centre)
            radii.append(radius)
    if not links:
        raise ValueError(f"{urdf.name}: no collision geometry on the chain {chain.base_link}->{chain.tip_link}")
    return RobotSpheres(tuple(links), np.array(centers), np.array(radii))
