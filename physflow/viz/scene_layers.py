"""The viewer's scene layers: point cloud, flow candidates, spring-mass object, robot.

Each layer owns a subtree of the viser scene, turns on and off with ``visible``, and shows the
frame of time ``t`` [s] with ``set_time(t)`` (frame = round(t · fps), held at the last frame).
viser is imported by the callers (the viewer), never at ``import physflow``.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

__all__ = ["time_colors", "line_colors", "frame_at", "CloudLayer", "FlowLayer", "SpringMassLayer", "RobotLayer",
           "ROBOT_MESHES", "load_robot_urdf", "joint_column_map"]

# Viridis at 0, 0.25, 0.5, 0.75, 1 (RGB 0..255): dark purple (start) to yellow (end).
_VIRIDIS = np.array([[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=np.float64)
FLOW_OTHER_GREY = np.array([150, 150, 150], dtype=np.float64)
PARTICLE_COLOR = (235, 120, 30)
SPRING_COLOR = (90, 90, 110)
CONTROLLER_COLOR = (220, 30, 60)


def time_colors(values) -> np.ndarray:
    """Viridis-like uint8 RGB for values in [0, 1] (clipped): (..., 3)."""
    v = np.clip(np.asarray(values, dtype=np.float64), 0.0, 1.0) * (len(_VIRIDIS) - 1)
    lo = np.minimum(np.floor(v).astype(int), len(_VIRIDIS) - 2)
    w = (v - lo)[..., None]
    return np.round(_VIRIDIS[lo] * (1 - w) + _VIRIDIS[lo + 1] * w).astype(np.uint8)


def line_colors(srgb) -> np.ndarray:
    """uint8 colours to give viser line segments so they show as ``srgb``: its line material
    takes vertex colours as linear and encodes them to sRGB on output, which would wash them out."""
    c = np.asarray(srgb, dtype=np.float64) / 255.0
    linear = np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)
    return np.round(255.0 * linear).astype(np.uint8)


def frame_at(t: float, fps: float, frame_count: int) -> int:
    """Index of the frame shown at time ``t`` [s]: nearest frame, clamped to [0, frame_count-1]."""
    return int(min(max(round(t * fps), 0), frame_count - 1))


class CloudLayer:
    """The scene's static coloured point cloud."""

    def __init__(self, server, cloud, *, name: str = "/scene_cloud", point_size: float = 0.002):
        self.node = server.scene.add_point_cloud(name, cloud.points, cloud.colors, point_size=point_size,
                                                 point_shape="circle", point_shading="flat", precision="float32")

    @property
    def visible(self) -> bool:
        return self.node.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.node.visible = bool(value)

    def set_time(self, t: float) -> None:
        """Static: nothing changes with time."""


class FlowLayer:
    """One flow candidate: its tracks coloured by time, and its keypoints at the current frame.

    The selected candidate is drawn thick in full colour; the others thin and faded to grey.
    At most ``max_tracks`` keypoints are drawn (an even stride over K) so large flows stay light.
    """

    def __init__(self, server, flow, *, name: str, selected: bool, max_tracks: int = 300):
        self.flow = flow
        stride = max(1, int(np.ceil(flow.point_count / max_tracks)))
        self.keypoints = np.arange(0, flow.point_count, stride)
        pts = flow.points[:, self.keypoints]
        vis = flow.visible[:, self.keypoints]
        self.root = server.scene.add_frame(name, show_axes=False)
        segments, colors = self.track_segments(pts, vis, selected)
        self.tracks = None
        if len(segments):  # screen-space widths [px] stay crisp at any zoom
            self.tracks = server.scene.add_line_segments(f"{name}/tracks", segments, line_colors(colors),
                                                         thickness=3.0 if selected else 1.5, thickness_units="screen")
        self._now_color = np.array((255, 40, 200) if selected else (120, 120, 120), dtype=np.uint8)
        self.now = server.scene.add_point_cloud(f"{name}/now", *self._now_points(0),
                                                point_size=0.008 if selected else 0.005, point_shape="circle",
                                                point_shading="flat", precision="float32")

    @staticmethod
    def track_segments(points: np.ndarray, visible: np.ndarray, selected: bool):
        """(M, 2, 3) segments between consecutive visible frames of each track, and their colours.

        points (T, K, 3) [m], visible (T, K). Colour goes from purple (first frame) to yellow (last).
        """
        t_count = points.shape[0]
        both = visible[:-1] & visible[1:]
        t_idx, k_idx = np.nonzero(both)
        segments = np.stack([points[t_idx, k_idx], points[t_idx + 1, k_idx]], axis=1).astype(np.float32)
        denom = max(t_count - 1, 1)
        ends = np.stack([t_idx, t_idx + 1], axis=1) / denom
        colors = time_colors(ends).astype(np.float64)
        if not selected:
            colors = 0.35 * colors + 0.65 * FLOW_OTHER_GREY
        return segments, np.round(colors).astype(np.uint8)

    def _now_points(self, frame: int):
        """Visible keypoints of ``frame`` and their colours; a frame with none gives one placeholder
        point (viser needs at least one) that the caller hides."""
        vis = self.flow.visible[frame, self.keypoints]
        pts = self.flow.points[frame, self.keypoints][vis]
        if len(pts) == 0:
            pts = self.flow.points[0, self.keypoints[:1]]
        pts = np.nan_to_num(pts).astype(np.float32)
        return pts, np.broadcast_to(self._now_color, pts.shape).copy()

    @property
    def visible(self) -> bool:
        return self.root.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root.visible = bool(value)

    def set_time(self, t: float) -> None:
        frame = frame_at(t, self.flow.fps, self.flow.frame_count)
        pts, cols = self._now_points(frame)
        self.now.points, self.now.colors = pts, cols
        self.now.visible = bool(self.flow.visible[frame, self.keypoints].any())


class SpringMassLayer:
    """Particles, springs and controller points of a recorded spring-mass trajectory."""

    def __init__(self, server, sim, *, name: str = "/sim", point_size: float = 0.01, max_springs: int = 20000):
        self.sim = sim
        self.root = server.scene.add_frame(name, show_axes=False)
        q0 = sim.particle_q[0]
        self.particles = server.scene.add_point_cloud(f"{name}/particles", q0, PARTICLE_COLOR, point_size=point_size,
                                                      point_shape="circle", point_shading="gradient",
                                                      precision="float32")
        stride = max(1, int(np.ceil(sim.spring_count / max_springs)))
        self.spring_rows = np.arange(0, sim.spring_count, stride)
        self.springs = None
        if len(self.spring_rows):
            self.springs = server.scene.add_line_segments(
                f"{name}/springs", self._segments(0), line_colors(SPRING_COLOR), thickness=0.0008)
        self.controllers = None
        if sim.controller_q.shape[1]:
            self.controllers = server.scene.add_point_cloud(
                f"{name}/controllers", sim.controller_q[0], CONTROLLER_COLOR, point_size=2.5 * point_size,
                point_shape="circle", point_shading="flat", precision="float32")
        self.frame = 0

    def _segments(self, frame: int) -> np.ndarray:
        return self.sim.particle_q[frame][self.sim.spring_indices[self.spring_rows]]

    @property
    def visible(self) -> bool:
        return self.root.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root.visible = bool(value)

    def set_time(self, t: float) -> None:
        frame = frame_at(t, self.sim.fps, self.sim.frame_count)
        if frame == self.frame:
            return
        self.frame = frame
        self.particles.points = self.sim.particle_q[frame]
        if self.springs is not None:
            self.springs.points = self._segments(frame)
        if self.controllers is not None:
            self.controllers.points = self.sim.controller_q[frame]


ROBOT_MESHES = ("visual", "collision")


def load_robot_urdf(robot, folder: Path | None, meshes: str = "visual"):
    """Load the robot's URDF with its ``meshes`` ("visual" or the lighter "collision") via yourdfpy.

    Raises ValueError naming the file when it is missing or cannot be parsed.
    """
    import yourdfpy
    from functools import partial

    if meshes not in ROBOT_MESHES:
        raise ValueError(f"robot meshes must be one of {ROBOT_MESHES}, got {meshes!r}")
    path = robot.resolved_urdf(folder)
    if not path.is_file():
        raise ValueError(f"robot URDF {path} (urdf_path of {robot.robot_name!r}) does not exist")
    visual = meshes == "visual"
    try:
        return yourdfpy.URDF.load(str(path), build_scene_graph=visual, load_meshes=visual,
                                  build_collision_scene_graph=not visual, load_collision_meshes=not visual,
                                  filename_handler=partial(yourdfpy.filename_handler_magic, dir=str(path.parent)))
    except Exception as err:  # noqa: BLE001  (yourdfpy raises many types for a bad URDF)
        raise ValueError(f"robot URDF {path} could not be loaded: {type(err).__name__}: {err}") from None


def joint_column_map(urdf, joint_names) -> tuple[np.ndarray, tuple[str, ...]]:
    """For each actuated URDF joint, its column in the recorded joint_positions (−1: not recorded).

    Recorded joints that the URDF drives through a mimic joint are ignored; a recorded name the
    URDF does not have at all is an error. Returns (columns (A,), names of unrecorded joints).
    """
    actuated = list(urdf.actuated_joint_names)
    known = set(urdf.joint_map)
    unknown = [n for n in joint_names if n not in known]
    if unknown:
        raise ValueError(f"recorded joints {unknown} are not in the URDF (its actuated joints: {actuated})")
    column = {n: i for i, n in enumerate(joint_names)}
    columns = np.array([column.get(n, -1) for n in actuated], dtype=int)
    return columns, tuple(n for n, c in zip(actuated, columns) if c < 0)


class RobotLayer:
    """The robot from its URDF following the recorded joints, and the planned EE waypoints."""

    def __init__(self, server, robot, urdf, *, name: str = "/robot", meshes: str = "visual"):
        from viser.extras import ViserUrdf
        import viser.transforms as vtf

        self.robot = robot
        self.columns, self.unrecorded = joint_column_map(urdf, robot.joint_names)
        base = robot.base_pose
        self.root = server.scene.add_frame(name, show_axes=False, position=base[:3, 3],
                                           wxyz=vtf.SO3.from_matrix(base[:3, :3]).wxyz)
        visual = meshes == "visual"
        self.urdf = ViserUrdf(server, urdf, root_node_name=name, load_meshes=visual, load_collision_meshes=not visual,
                              collision_mesh_color_override=(0.85, 0.85, 0.88))
        self._rest = np.zeros(len(self.columns))
        self.waypoints = None
        self.waypoint_path = None
        wp_poses = robot.ee_waypoints
        self.waypoint_root = server.scene.add_frame("/ee_waypoints", show_axes=False)
        if len(wp_poses):
            wxyz = np.stack([vtf.SO3.from_matrix(p[:3, :3]).wxyz for p in wp_poses])
            self.waypoints = server.scene.add_batched_axes("/ee_waypoints/axes", wxyz, wp_poses[:, :3, 3],
                                                           axes_length=0.04, axes_radius=0.002)
            if len(wp_poses) > 1:
                pos = wp_poses[:, :3, 3]
                seg = np.stack([pos[:-1], pos[1:]], axis=1).astype(np.float32)
                ends = np.stack([np.arange(len(seg)), np.arange(1, len(seg) + 1)], axis=1) / (len(seg))
                self.waypoint_path = server.scene.add_line_segments("/ee_waypoints/path", seg,
                                                                    line_colors(time_colors(ends)),
                                                                    thickness=0.002)
        self.frame = -1
        self.set_time(0.0)

    def configuration(self, frame: int) -> np.ndarray:
        """(A,) actuated joint values of ``frame`` in the URDF's order (0 for unrecorded joints)."""
        q = self.robot.joint_positions[frame]
        return np.where(self.columns >= 0, q[np.maximum(self.columns, 0)], self._rest)

    @property
    def visible(self) -> bool:
        return self.root.visible

    @visible.setter
    def visible(self, value: bool) -> None:
        self.root.visible = bool(value)

    def set_time(self, t: float) -> None:
        frame = frame_at(t, self.robot.fps, self.robot.frame_count)
        if frame != self.frame:
            self.frame = frame
            self.urdf.update_cfg(self.configuration(frame))
