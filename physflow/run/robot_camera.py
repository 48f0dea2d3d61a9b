"""What the robot's camera gives: RGB, sensor depth, its own body marked from its kinematics.

:class:`RobotCamera` reads the task's sensor camera the way a robot has it. With the oracle
switches off, the robot stays in view and its pixels are found from its joint angles and link
geometry (``physflow.run.self_mask``), then removed from the depth; the depth carries a stereo
camera's errors, smoothed by the camera's own edge-preserving spatial filter
(``physflow.flow.sensor_depth``); the renderer's segmentation is not handed on.
The oracles (``physflow.run.oracle``): ``robot_hidden`` renders without the robot,
``sensor_depth`` keeps the renderer's exact depth, ``grounding`` keeps its segmentation.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class RobotView:
    """One image of the robot's camera.

    rgb (H, W, 3) uint8; depth (H, W) float32 [m] along the optical axis, 0 = no return (and
    the robot's own pixels); K (3, 3) with SAPIEN's pixel-centre convention (pixel centres at
    +0.5, as ``physflow.tasks.camera.CameraFrame``); world_to_cam, cam_to_world (4, 4) OpenCV
    convention; robot (H, W) bool the robot's own pixels; segmentation (H, W) int32 the
    renderer's labels, only where the ``grounding`` oracle is on (else None).
    """

    name: str
    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    world_to_cam: np.ndarray
    cam_to_world: np.ndarray
    robot: np.ndarray
    segmentation: np.ndarray | None = None

    @property
    def shape(self) -> tuple[int, int]:
        return self.depth.shape

    def backproject(self, mask: np.ndarray | None = None) -> np.ndarray:
        """World points (M, 3) [m] of the pixels with depth > 0 (and ``mask`` (H, W) bool)."""
        valid = self.depth > 0
        if mask is not None:
            if np.shape(mask) != valid.shape:
                raise ValueError(f"backproject: mask shape {np.shape(mask)} != image {valid.shape}")
            valid = valid & mask
        v, u = np.nonzero(valid)
        return self.pixels_to_world(np.stack([u, v], axis=1), self.depth[v, u])

    def pixels_to_world(self, pixels: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """World points (M, 3) of integer pixels (M, 2) (u, v) at ``depth`` (M,) [m]."""
        z = np.asarray(depth, np.float64)
        x = (pixels[:, 0] + 0.5 - self.K[0, 2]) * z / self.K[0, 0]
        y = (pixels[:, 1] + 0.5 - self.K[1, 2]) * z / self.K[1, 1]
        cam = np.stack([x, y, z], axis=1)
        return cam @ self.cam_to_world[:3, :3].T + self.cam_to_world[:3, 3]

    def project(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """World points (M, 3) -> pixel coordinates (M, 2) (u, v; centres at +0.5), depth (M,)."""
        pts = np.asarray(points, dtype=np.float64)
        cam = pts @ self.world_to_cam[:3, :3].T + self.world_to_cam[:3, 3]
        z = cam[:, 2]
        uv = np.stack([self.K[0, 0] * cam[:, 0] / z + self.K[0, 2], self.K[1, 1] * cam[:, 1] / z + self.K[1, 2]], 1)
        return uv, z


class RobotCamera:
    """The task env's sensor camera as the robot sees it (one per run: its noise is seeded).

    Args:
        env: a physflow task env (wrapped or not).
        truths: the run's ``physflow.run.oracle.Truths``.
        seed: the sensor noise's seed (each image draws new noise).
        noise: the depth error model (default ``StereoDepthNoise()``).
        self_mask_margin: [px] around the robot's projected body.
    """

    def __init__(self, env, truths, *, seed: int = 0, noise=None, self_mask_margin: int = 3) -> None:
        from physflow.flow.sensor_depth import StereoDepthNoise
        from physflow.run.self_mask import RobotSelfMask

        self.u = getattr(env, "unwrapped", env)
        self.truths = truths
        self.name = self.u.task_spec().camera_name
        self.noise = noise if noise is not None else StereoDepthNoise(seed=seed)
        self.self_mask = RobotSelfMask(self.u.robot_description().urdf_path, dilate_px=self_mask_margin)

    def robot_pixels(self, K: np.ndarray, world_to_cam: np.ndarray, depth: np.ndarray) -> np.ndarray:
        """(H, W) bool: the robot's pixels from its joint values and base pose now, where the
        observed ``depth`` (H, W) [m] does not see something nearer."""
        from physflow.run.observe import robot_qpos

        desc = self.u.robot_description()
        qpos = dict(zip(desc.qpos_joint_names, robot_qpos(self.u)))
        return self.self_mask.mask(qpos, self.u.robot_base_pose().matrix(), K, world_to_cam, depth.shape, depth)

    def observe(self) -> RobotView:
        """Read the camera now."""
        from physflow.flow.sensor_depth import spatial_filter
        from physflow.tasks.camera import read_camera

        hidden = self.truths.use("robot_hidden")
        if hidden:
            self.u.set_robot_visible(False)
        try:
            frame = read_camera(self.u, self.name)
        finally:
            if hidden:
                self.u.set_robot_visible(True)
        depth = frame.depth
        if not self.truths.use("sensor_depth"):  # the sensor's errors, then its own spatial filter
            depth = spatial_filter(self.noise.apply(depth, frame.K))
        robot = np.zeros(depth.shape, bool)
        if not hidden:
            robot = self.robot_pixels(frame.K, frame.world_to_cam, depth)
            depth = np.where(robot, 0.0, depth).astype(np.float32)
        segmentation = frame.segmentation if self.truths.use("grounding") else None
        return RobotView(self.name, frame.rgb, depth, frame.K, frame.world_to_cam, frame.cam_to_world, robot,
                         segmentation)
