"""Read a sensor camera: RGB, metric depth, segmentation, intrinsics and pose.

Two sources:

- an observation dict from an env made with ``obs_mode="rgb+depth+segmentation"`` (ManiSkill's
  ``obs["sensor_data"][name]`` and ``obs["sensor_param"][name]``);
- the env itself: the camera is rendered now (whatever the obs_mode), after applying any
  kinematic changes (``set_object_pose``, ``set_robot_visible(False)``...).

Conventions: ``K`` is the 3x3 pinhole matrix (pixels); ``world_to_cam`` is 4x4 in OpenCV
convention (x right, y down, z forward); ``depth`` is float32 metres along the optical axis,
0 where nothing was hit; ``segmentation`` is the per-pixel visual-body id (``TaskSpec.segmentation_ids``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class CameraFrame:
    """One camera image. Shapes: rgb (H,W,3) uint8, depth (H,W) float32 m, segmentation (H,W) int32."""

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    segmentation: np.ndarray
    K: np.ndarray
    world_to_cam: np.ndarray
    cam_to_world: np.ndarray

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])

    def backproject(self, mask: np.ndarray | None = None) -> np.ndarray:
        """World points (M,3) m of the pixels with depth > 0 (and ``mask`` (H,W) bool if given)."""
        valid = self.depth > 0
        if mask is not None:
            if mask.shape != valid.shape:
                raise ValueError(f"backproject: mask shape {mask.shape} != image {valid.shape}")
            valid &= mask
        v, u = np.nonzero(valid)
        z = self.depth[v, u].astype(np.float64)
        x = (u + 0.5 - self.K[0, 2]) * z / self.K[0, 0]
        y = (v + 0.5 - self.K[1, 2]) * z / self.K[1, 1]
        cam = np.stack([x, y, z, np.ones_like(z)], axis=1)
        return (cam @ self.cam_to_world.T)[:, :3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (M,3) -> pixel coords (M,2) (u, v; pixel centres at +0.5) and depth (M,)."""
        pts = np.asarray(points, dtype=np.float64)
        cam = pts @ self.world_to_cam[:3, :3].T + self.world_to_cam[:3, 3]
        z = cam[:, 2]
        uv = np.stack([self.K[0, 0] * cam[:, 0] / z + self.K[0, 2],
                       self.K[1, 1] * cam[:, 1] / z + self.K[1, 2]], axis=1)
        return uv, z


def _np(x) -> np.ndarray:
    if hasattr(x, "detach"):
        x = x.detach().cpu().numpy()
    return np.asarray(x)


def _first(x) -> np.ndarray:
    """Drop the env batch dimension (num_envs must be 1 to read a single frame)."""
    arr = _np(x)
    if arr.shape[0] != 1:
        raise ValueError(f"read_camera: batch of {arr.shape[0]} envs; read one env at a time")
    return arr[0]


def _frame_from(name: str, images: dict, params: dict) -> CameraFrame:
    for key in ("rgb", "depth", "segmentation"):
        if key not in images:
            raise KeyError(f"read_camera: camera {name!r} has no {key!r} image "
                           f"(make the env with obs_mode='rgb+depth+segmentation' or pass the env)")
    rgb = _first(images["rgb"])[..., :3].astype(np.uint8)
    # ManiSkill's depth is int16 millimetres (H,W,1); convert to float metres.
    depth = _first(images["depth"])[..., 0].astype(np.float32) / 1000.0
    seg = _first(images["segmentation"])[..., 0].astype(np.int32)
    K = _first(params["intrinsic_cv"]).astype(np.float64)
    ext = _first(params["extrinsic_cv"]).astype(np.float64)
    world_to_cam = np.eye(4)
    world_to_cam[:3, :] = ext[:3, :]
    return CameraFrame(name=name, rgb=rgb, depth=depth, segmentation=seg, K=K,
                       world_to_cam=world_to_cam, cam_to_world=np.linalg.inv(world_to_cam))


def read_camera(source, name: str = "base_camera") -> CameraFrame:
    """A ``CameraFrame`` from an observation dict or from an env (rendered now).

    ``source``: the obs dict returned by ``env.reset``/``env.step`` (needs sensor_data and
    sensor_param), or a (wrapped) ManiSkill env. Raises KeyError naming a missing camera/image.
    """
    if isinstance(source, dict):
        if "sensor_data" not in source or "sensor_param" not in source:
            raise KeyError("read_camera: observation has no 'sensor_data'/'sensor_param' "
                           "(use obs_mode='rgb+depth+segmentation')")
        if name not in source["sensor_data"]:
            raise KeyError(f"read_camera: no camera {name!r}; have {list(source['sensor_data'])}")
        return _frame_from(name, source["sensor_data"][name], source["sensor_param"][name])
    env = getattr(source, "unwrapped", source)
    sensors = env.scene.sensors
    if name not in sensors:
        raise KeyError(f"read_camera: no camera {name!r}; have {list(sensors)}")
    for obj in env._hidden_objects:
        obj.hide_visual()
    env.scene.update_render(update_sensors=True, update_human_render_cameras=False)
    cam = sensors[name]
    cam.capture()
    images = cam.get_obs(rgb=True, depth=True, position=False, segmentation=True)
    for obj in env._hidden_objects:
        obj.show_visual()
    return _frame_from(name, images, cam.get_params())


def camera_calibration(source, name: str = "base_camera") -> tuple[np.ndarray, np.ndarray, tuple[int, int]]:
    """(K (3,3), world_to_cam (4,4) OpenCV, (H, W)) of an env's sensor camera, without taking
    an image: what a calibrated camera is known by before it looks."""
    env = getattr(source, "unwrapped", source)
    sensors = env.scene.sensors
    if name not in sensors:
        raise KeyError(f"camera_calibration: no camera {name!r}; have {list(sensors)}")
    cam = sensors[name]
    params = cam.get_params()
    world_to_cam = np.eye(4)
    world_to_cam[:3, :] = _first(params["extrinsic_cv"]).astype(np.float64)[:3, :]
    return _first(params["intrinsic_cv"]).astype(np.float64), world_to_cam, (int(cam.config.height),
                                                                             int(cam.config.width))
