"""Render RGB, depth and segmentation from a SAPIEN scene through a pinhole camera.

The camera is given in OpenCV convention (K and world-to-camera extrinsics, as ManiSkill's
``intrinsic_cv`` / ``extrinsic_cv``); it is added to the scene as a SAPIEN camera with the same
K and pose, so a video rendered here lines up pixel-for-pixel with the task's sensor camera.
sapien is imported inside the functions that need it.
"""

from __future__ import annotations

from typing import Callable

import numpy as np

# Columns: SAPIEN camera axes (x forward, y left, z up) written in OpenCV camera axes.
_SAPIEN_FROM_CV = np.array([[0.0, -1.0, 0.0], [0.0, 0.0, -1.0], [1.0, 0.0, 0.0]])


def sapien_camera_pose(world_to_camera: np.ndarray):
    """The sapien.Pose of a SAPIEN camera whose OpenCV extrinsics are ``world_to_camera`` (4, 4)."""
    import sapien

    cam_to_world = np.linalg.inv(np.asarray(world_to_camera, dtype=np.float64))
    mat = np.eye(4)
    mat[:3, :3] = cam_to_world[:3, :3] @ _SAPIEN_FROM_CV
    mat[:3, 3] = cam_to_world[:3, 3]
    return sapien.Pose(mat.astype(np.float32))


def look_at(eye, target, up=(0.0, 0.0, 1.0)) -> np.ndarray:
    """OpenCV world-to-camera (4, 4) for a camera at ``eye`` [m] looking at ``target`` [m]."""
    eye = np.asarray(eye, dtype=np.float64)
    fwd = np.asarray(target, dtype=np.float64) - eye
    fwd /= np.linalg.norm(fwd)
    right = np.cross(fwd, up)
    if np.linalg.norm(right) < 1e-9:
        raise ValueError("look_at: the view direction is parallel to 'up'")
    right /= np.linalg.norm(right)
    down = np.cross(fwd, right)
    rot = np.stack([right, down, fwd])
    out = np.eye(4)
    out[:3, :3] = rot
    out[:3, 3] = -rot @ eye
    return out


class SapienVideoCamera:
    """A camera added to a ``sapien.Scene`` that captures RGB (uint8), depth [m] and actor ids.

    SAPIEN places pixel i's centre at i + 0.5 in the K it is given (a principal point of W/2 is
    the image centre), while OpenCV puts it at i. ``intrinsics`` here is SAPIEN's (and so
    ManiSkill's ``intrinsic_cv``); :attr:`intrinsics_cv` is the same camera in OpenCV's
    convention, the one to lift pixels with (half a pixel is ~0.6 mm at 0.7 m).

    Args:
        scene: the sapien.Scene to render (for a ManiSkill env on CPU: ``env.scene.sub_scenes[0]``).
        intrinsics: (3, 3) K in pixels. world_to_camera: (4, 4) OpenCV extrinsics.
        width, height: image size in pixels. near, far: clipping distances [m].
    """

    def __init__(self, scene, intrinsics: np.ndarray, world_to_camera: np.ndarray, width: int,
                 height: int, *, near: float = 0.01, far: float = 10.0,
                 name: str = "physflow_video_camera") -> None:
        import sapien

        self.scene = scene
        self.intrinsics = np.asarray(intrinsics, dtype=np.float64)
        self.intrinsics_cv = self.intrinsics.copy()
        self.intrinsics_cv[:2, 2] -= 0.5
        self.world_to_camera = np.asarray(world_to_camera, dtype=np.float64)
        self.width, self.height, self.far = int(width), int(height), float(far)
        self.entity = sapien.Entity()
        self.entity.name = name
        # Picture formats and the shader pack are global in SAPIEN and ManiSkill changes them
        # (its "minimal" pack has no Position picture): ask for the default pack's explicitly.
        previous = sapien.render.get_camera_shader_dir()
        sapien.render.set_camera_shader_dir("default")
        sapien.render.set_picture_format("Color", "r32g32b32a32sfloat")
        sapien.render.set_picture_format("ColorRaw", "r32g32b32a32sfloat")
        sapien.render.set_picture_format("PositionSegmentation", "r32g32b32a32sfloat")
        self.component = sapien.render.RenderCameraComponent(self.width, self.height)
        self.component.set_focal_lengths(float(self.intrinsics[0, 0]), float(self.intrinsics[1, 1]))
        self.component.set_principal_point(float(self.intrinsics[0, 2]), float(self.intrinsics[1, 2]))
        self.component.near, self.component.far = float(near), float(far)
        self.entity.add_component(self.component)
        self.entity.set_pose(sapien_camera_pose(self.world_to_camera))
        scene.add_entity(self.entity)
        sapien.render.set_camera_shader_dir(previous)

    def capture(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Render now: rgb (H, W, 3) uint8, depth (H, W) float32 [m] (0 = nothing), seg (H, W) int32."""
        self.scene.update_render()
        self.component.take_picture()
        color = self.component.get_picture("Color")
        position = self.component.get_picture("Position")
        seg = self.component.get_picture("Segmentation")
        if color.dtype == np.uint8:
            rgb = np.ascontiguousarray(color[..., :3])
        else:
            rgb = (np.clip(color[..., :3], 0.0, 1.0) * 255.0 + 0.5).astype(np.uint8)
        depth = -position[..., 2]  # SAPIEN camera space looks down -z
        depth = np.where((depth > 0) & (depth < self.far), depth, 0.0).astype(np.float32)
        return rgb, depth, seg[..., 1].astype(np.int32)

    def render_sequence(self, set_frame: Callable[[int], None], frame_count: int):
        """Call ``set_frame(t)`` then capture, for t in 0..frame_count-1; returns stacked arrays."""
        rgbs, depths, segs = [], [], []
        for t in range(frame_count):
            set_frame(t)
            rgb, depth, seg = self.capture()
            rgbs.append(rgb)
            depths.append(depth)
            segs.append(seg)
        return np.stack(rgbs), np.stack(depths), np.stack(segs)

    def remove(self) -> None:
        """Take the camera out of the scene."""
        self.scene.remove_entity(self.entity)
