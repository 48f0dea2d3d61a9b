"""A small SAPIEN scene with known motion: a textured box moved over a textured table.

It serves tests and the accuracy benchmark: the rendered video carries the true object poses,
so the flow's error against the true 3D motion of the tracked surface points is measurable.
"""

from __future__ import annotations

import numpy as np

from physflow.flow.render import SapienVideoCamera, look_at
from physflow.flow.types import RGBDVideo


def procedural_texture(seed: int, size: int = 64, cells: int = 16) -> np.ndarray:
    """A (size, size, 4) uint8 RGBA texture of random colour cells with a fine speckle.

    Cell corners give a point tracker features at several scales.
    """
    rng = np.random.default_rng(seed)
    coarse = rng.integers(30, 230, size=(cells, cells, 3))
    rep = -(-size // cells)
    img = np.kron(coarse, np.ones((rep, rep, 1)))[:size, :size]
    img = img + rng.integers(-25, 26, size=(size, size, 1))
    out = np.full((size, size, 4), 255, dtype=np.uint8)
    out[..., :3] = np.clip(img, 0, 255).astype(np.uint8)
    return out


def _textured_material(seed: int):
    import sapien

    tex = sapien.render.RenderTexture2D(procedural_texture(seed), "R8G8B8A8Unorm", filter_mode="linear")
    mat = sapien.render.RenderMaterial(base_color=[1.0, 1.0, 1.0, 1.0], roughness=0.9)
    mat.base_color_texture = tex
    return mat


class SyntheticBoxScene:
    """Table top at ``table_height`` [m] (world z up) and a box of ``half_size`` [m] on it.

    The camera looks at the table centre from ``camera_eye``; ``render(poses)`` moves the box
    through the (T, 4, 4) object-to-world poses and returns the RGB-D video.
    """

    def __init__(self, *, width: int = 640, height: int = 480, fovy_deg: float = 55.0,
                 table_height: float = 0.0, half_size=(0.035, 0.03, 0.04),
                 camera_eye=(0.55, -0.25, 0.45), camera_target=(0.0, 0.0, 0.05), seed: int = 0):
        import sapien

        self.table_height = float(table_height)
        self.half_size = np.asarray(half_size, dtype=np.float64)
        self.scene = sapien.Scene()
        self.scene.set_ambient_light([0.45, 0.45, 0.45])
        self.scene.add_directional_light([0.2, 0.4, -1.0], [0.7, 0.7, 0.7])
        table = self.scene.create_actor_builder()
        table.add_box_visual(half_size=[0.6, 0.6, 0.02], material=_textured_material(seed + 101))
        self.table = table.build_kinematic(name="table")
        self.table.set_pose(sapien.Pose([0.0, 0.0, self.table_height - 0.02]))
        box = self.scene.create_actor_builder()
        box.add_box_visual(half_size=self.half_size.tolist(), material=_textured_material(seed))
        self.box = box.build_kinematic(name="box")
        fy = 0.5 * height / np.tan(np.deg2rad(fovy_deg) / 2)
        self.intrinsics = np.array([[fy, 0, width / 2], [0, fy, height / 2], [0, 0, 1.0]])
        self.world_to_camera = look_at(camera_eye, camera_target)
        self.camera = SapienVideoCamera(self.scene, self.intrinsics, self.world_to_camera, width, height)
        self.rest_pose = np.eye(4)
        self.rest_pose[2, 3] = self.table_height + self.half_size[2]

    def render(self, poses: np.ndarray, fps: float = 16.0) -> RGBDVideo:
        """Render the box through poses (T, 4, 4); returns the video with true poses attached."""
        import sapien

        poses = np.asarray(poses, dtype=np.float64)

        def set_frame(t: int) -> None:
            self.box.set_pose(sapien.Pose(poses[t].astype(np.float32)))

        rgb, depth, seg = self.camera.render_sequence(set_frame, len(poses))
        return RGBDVideo(
            rgb=rgb, depth=depth, intrinsics=self.camera.intrinsics_cv, world_to_camera=self.world_to_camera,
            fps=fps, segmentation=seg,
            segment_ids={"box": (self.box.per_scene_id,), "table": (self.table.per_scene_id,)},
            object_poses=poses,
        )
