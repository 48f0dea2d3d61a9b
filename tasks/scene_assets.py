"""Procedural object parts: textured visual meshes (with UVs) and primitive collision shapes.

Round parts are surfaces of revolution built here and written once as OBJ files (content-hash
names, atomic writes) into ``~/.cache/physflow/meshes`` (or ``$PHYSFLOW_CACHE/meshes``), since
SAPIEN loads textured meshes from files. Collision uses boxes and cylinders only (PhysX
primitives), so hollow parts (cups, pots, handles) are rings of boxes. Lengths in m; every part
is placed in its actor's frame, z up.
"""

from __future__ import annotations

import hashlib
import os

import numpy as np


def revolve(profile: np.ndarray, segments: int = 48, angle=(0.0, 2 * np.pi)):
    """Surface of revolution about z of ``profile`` (M,2) = (radius, z) points, in order.

    Faces wind so that the surface's visible side is to the right of the profile direction
    looking along +angle (outer wall: go up; top face: go inward).
    Returns vertices (V,3), triangles (F,3) uint32, uvs (V,2) (u along angle, v along profile).
    """
    profile = np.asarray(profile, float)
    if profile.ndim != 2 or profile.shape[1] != 2 or len(profile) < 2:
        raise ValueError(f"revolve: profile must be (M>=2, 2), got {profile.shape}")
    th = np.linspace(angle[0], angle[1], segments + 1)
    r, z = profile[:, 0], profile[:, 1]
    verts = np.stack([r[None, :] * np.cos(th)[:, None], r[None, :] * np.sin(th)[:, None],
                      np.broadcast_to(z, (len(th), len(z)))], axis=-1).reshape(-1, 3)
    seg_len = np.r_[0.0, np.cumsum(np.hypot(np.diff(r), np.diff(z)))]
    v = seg_len / max(seg_len[-1], 1e-9)
    u = (th - th[0]) / (2 * np.pi) * 4.0  # texture repeats 4x around a full circle
    uvs = np.stack(np.meshgrid(u, v, indexing="ij"), axis=-1).reshape(-1, 2)
    m = len(profile)
    i, j = np.meshgrid(np.arange(segments), np.arange(m - 1), indexing="ij")
    a, b, c, d = i * m + j, (i + 1) * m + j, i * m + j + 1, (i + 1) * m + j + 1
    tris = np.concatenate([np.stack([a, b, c], -1).reshape(-1, 3), np.stack([b, d, c], -1).reshape(-1, 3)])
    return verts, tris.astype(np.uint32), uvs


def cup_profile(r_out: float, r_in: float, height: float, bottom: float) -> np.ndarray:
    """Open cup: outer bottom -> outer wall -> rim -> inner wall -> inner bottom (radius, z)."""
    return np.array([[0, 0], [r_out, 0], [r_out, height], [r_in, height], [r_in, bottom], [0, bottom]], float)


def disk_profile(radius: float, height: float) -> np.ndarray:
    """Closed cylinder from z=0 to ``height``."""
    return np.array([[0, 0], [radius, 0], [radius, height], [0, height]], float)


def torus_profile(major: float, minor: float, n: int = 12) -> np.ndarray:
    """Circle of radius ``minor`` centred at radius ``major`` (revolve it for a torus)."""
    phi = np.linspace(0, 2 * np.pi, n + 1)
    return np.stack([major + minor * np.cos(phi), minor * np.sin(phi)], axis=1)


def _cache_dir() -> str:
    root = os.environ.get("PHYSFLOW_CACHE", os.path.join(os.path.expanduser("~"), ".cache", "physflow"))
    path = os.path.join(root, "meshes")
    os.makedirs(path, exist_ok=True)
    return path


def mesh_obj_file(verts: np.ndarray, tris: np.ndarray, uvs: np.ndarray) -> str:
    """Write the mesh (with vertex normals and UVs) as OBJ in the cache; return its path."""
    import trimesh

    normals = trimesh.Trimesh(verts, tris, process=False).vertex_normals
    lines = [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in verts]
    lines += [f"vt {u:.5f} {v:.5f}" for u, v in uvs]
    lines += [f"vn {x:.5f} {y:.5f} {z:.5f}" for x, y, z in normals]
    lines += [f"f {a+1}/{a+1}/{a+1} {b+1}/{b+1}/{b+1} {c+1}/{c+1}/{c+1}" for a, b, c in tris]
    text = "\n".join(lines) + "\n"
    path = os.path.join(_cache_dir(), hashlib.sha1(text.encode()).hexdigest()[:16] + ".obj")
    if not os.path.exists(path):
        from physflow.files import write_text_atomic

        write_text_atomic(path, text)
    return path


def add_revolved_visual(builder, profile, material, pose=None, segments: int = 48, angle=(0.0, 2 * np.pi)):
    """Add the revolved ``profile`` as a textured visual to a SAPIEN/ManiSkill actor or link builder."""
    import sapien

    path = mesh_obj_file(*revolve(profile, segments, angle))
    builder.add_visual_from_file(path, pose=pose or sapien.Pose(), material=material)


def add_ring_collision(builder, radius: float, thickness: float, z0: float, z1: float, count: int = 12,
                       physx_material=None, density: float = 500.0, angle=(0.0, 2 * np.pi), pose=None):
    """Ring of ``count`` boxes: wall of mean ``radius`` and ``thickness`` from z0 to z1 (about z)."""
    import sapien

    base = pose or sapien.Pose()
    span = angle[1] - angle[0]
    full = abs(span - 2 * np.pi) < 1e-9
    step = span / count
    half_t = radius * np.tan(step / 2) * 1.05 + 1e-4  # small overlap closes the gaps
    for k in range(count):
        th = angle[0] + (k + (0.5 if full else 0.5)) * step
        q = [np.cos(th / 2), 0, 0, np.sin(th / 2)]
        local = sapien.Pose([radius * np.cos(th), radius * np.sin(th), 0.5 * (z0 + z1)], q)
        builder.add_box_collision(pose=base * local, half_size=[thickness / 2, half_t, 0.5 * (z1 - z0)],
                                  material=physx_material, density=density)


def add_disk_collision(builder, radius: float, z0: float, z1: float, physx_material=None,
                       density: float = 500.0, pose=None):
    """Solid cylinder about z from z0 to z1 (PhysX cylinders lie along x: rotate)."""
    import sapien

    base = pose or sapien.Pose()
    local = sapien.Pose([0, 0, 0.5 * (z0 + z1)], [np.cos(np.pi / 4), 0, -np.sin(np.pi / 4), 0])
    builder.add_cylinder_collision(pose=base * local, radius=radius, half_length=0.5 * (z1 - z0),
                                   material=physx_material, density=density)


def add_arc_collision(builder, major: float, minor: float, angle, count: int, pose, physx_material=None,
                      density: float = 500.0):
    """Boxes along an arc of radius ``major`` in the xy plane of ``pose`` (a handle / torus segment)."""
    import sapien

    step = (angle[1] - angle[0]) / count
    half_len = major * np.tan(step / 2) * 1.1 + 1e-4
    for k in range(count):
        th = angle[0] + (k + 0.5) * step
        q = [np.cos(th / 2), 0, 0, np.sin(th / 2)]
        local = sapien.Pose([major * np.cos(th), major * np.sin(th), 0.0], q)
        builder.add_box_collision(pose=pose * local, half_size=[minor, half_len, minor],
                                  material=physx_material, density=density)
