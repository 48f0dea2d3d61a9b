"""The robot's own pixels in its camera image, from its kinematics (not the renderer's labels).

A robot knows its link geometry (the URDF's collision meshes, which enclose the visual ones), its
joint angles and where its camera is, so it can mark the pixels its own body covers and leave
them out of what it perceives. :class:`RobotSelfMask` poses the meshes by forward kinematics
(``yourdfpy``) at the joint values, projects their triangles with the camera's K and pose and
fills them; a margin of ``dilate_px`` covers calibration slack and the silhouette's blur.
"""

from __future__ import annotations

from functools import lru_cache

import numpy as np


@lru_cache(maxsize=4)
def _urdf(path: str):
    import yourdfpy

    return yourdfpy.URDF.load(path, build_scene_graph=False, load_meshes=False, build_collision_scene_graph=True,
                              load_collision_meshes=True)


class RobotSelfMask:
    """Pixels of a robot in a pinhole image.

    Args:
        urdf_path: the robot's URDF (its collision meshes are used).
        dilate_px: margin [px] added around the projected silhouette.
    """

    def __init__(self, urdf_path: str, *, dilate_px: int = 3) -> None:
        self.urdf = _urdf(str(urdf_path))
        if self.urdf.collision_scene is None:
            raise ValueError(f"RobotSelfMask: {urdf_path} has no collision meshes")
        self.dilate_px = int(dilate_px)

    def triangles_world(self, qpos: dict, base_pose: np.ndarray) -> np.ndarray:
        """(F, 3, 3) world vertices [m] of the collision triangles at joint values ``qpos``
        ({joint name: value}; joints not in the URDF's actuated set are ignored) with the root
        link at ``base_pose`` (4, 4)."""
        cfg = {n: float(qpos[n]) for n in self.urdf.actuated_joint_names if n in qpos}
        self.urdf.update_cfg(cfg)
        scene = self.urdf.collision_scene
        tris = []
        for node in scene.graph.nodes_geometry:
            transform, name = scene.graph[node]
            mesh = scene.geometry[name]
            v = mesh.vertices @ transform[:3, :3].T + transform[:3, 3]
            tris.append(v[mesh.faces])
        tris = np.concatenate(tris, axis=0)
        base = np.asarray(base_pose, float)
        return tris @ base[:3, :3].T + base[:3, 3]

    def mask(self, qpos: dict, base_pose: np.ndarray, K: np.ndarray, world_to_cam: np.ndarray,
             shape: tuple[int, int], depth: np.ndarray | None = None, depth_tolerance: float = 0.02) -> np.ndarray:
        """(H, W) bool: the pixels the robot covers (OpenCV camera ``world_to_cam`` (4, 4), K (3, 3)
        with SAPIEN's pixel-centre convention: pixel (u, v) spans [u, u + 1)).

        depth: the observed depth (H, W) [m] (0 = no return): a pixel then counts only where
        what the camera saw is not nearer than the robot's body there by more than
        ``depth_tolerance`` [m] (the robot behind an object does not hide it).
        """
        import cv2

        h, w = shape
        tris = self.triangles_world(qpos, base_pose).reshape(-1, 3)
        e = np.asarray(world_to_cam, float)
        cam = (tris @ e[:3, :3].T + e[:3, 3]).reshape(-1, 3, 3)
        front = (cam[..., 2] > 0.02).all(axis=1)  # triangles crossing the camera plane are left out
        cam = cam[front]
        uv = np.stack([K[0, 0] * cam[..., 0] / cam[..., 2] + K[0, 2],
                       K[1, 1] * cam[..., 1] / cam[..., 2] + K[1, 2]], axis=-1) - 0.5
        inside = ((uv[..., 0] > -w) & (uv[..., 0] < 2 * w) & (uv[..., 1] > -h) & (uv[..., 1] < 2 * h)).all(axis=1)
        uv, near = uv[inside], cam[inside][..., 2].min(axis=1)
        # painter's order, far to near: each pixel keeps the nearest depth of the triangles over it
        # (one triangle at a time: fillPoly fills a list of overlapping polygons even-odd)
        zbuf = np.full((h, w), np.inf, np.float32)
        for k in np.argsort(-near):
            cv2.fillConvexPoly(zbuf, np.round(uv[k] * 16).astype(np.int32), float(near[k]), lineType=cv2.LINE_8,
                               shift=4)
        if self.dilate_px > 0:  # the margin takes the nearest body depth around it
            size = 2 * self.dilate_px + 1  # (beyond the image edge: the edge's own, not erode's finite default)
            zbuf = cv2.erode(zbuf, cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (size, size)),
                             borderType=cv2.BORDER_REPLICATE)
        out = np.isfinite(zbuf)
        if depth is not None:
            out &= (depth <= 0) | (depth >= zbuf - depth_tolerance)
        return out
