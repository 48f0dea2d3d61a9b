"""The actionable 3D object flow: the generator's output and every executor's input.

``ObjectFlow`` holds K object keypoints tracked over T frames in the world frame (the ManiSkill
scene frame, metres, z up). Saved as ``.npz`` with a format version; loading checks the
version and every field, so a file written by another tool fails with the field named.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physflow.files import open_versioned_npz, write_npz_atomic

FLOW_FORMAT_VERSION = 1
OBJECT_KINDS = ("rigid", "articulated", "deformable")
_NPZ_KEYS = ("format_version", "points", "visible", "fps", "object_name", "object_kind")


class FlowFormatError(ValueError):
    """A flow, track, depth or mask array or file does not have the expected layout."""


@dataclass(frozen=True)
class ObjectFlow:
    """3D trajectories of K keypoints on one object over T frames.

    Attributes:
        points: (T, K, 3) float32, metres, world frame. Entries where ``visible`` is False
            carry no information (they may be NaN); consumers must mask them.
        visible: (T, K) bool, True where the keypoint was tracked in that frame.
        fps: frames per second of the flow (> 0).
        object_name: the object the flow belongs to (e.g. ``"mug"``).
        object_kind: ``"rigid"``, ``"articulated"`` or ``"deformable"``.
        source: free text saying where the flow came from (e.g. ``"embedded"``, a file name).
    """

    points: np.ndarray
    visible: np.ndarray
    fps: float
    object_name: str
    object_kind: str
    source: str = field(default="")

    def __post_init__(self) -> None:
        points = np.asarray(self.points)
        visible = np.asarray(self.visible)
        if points.ndim != 3 or points.shape[2] != 3:
            raise FlowFormatError(f"ObjectFlow.points: expected shape (T, K, 3), got {points.shape}")
        if not np.issubdtype(points.dtype, np.floating):
            raise FlowFormatError(f"ObjectFlow.points: expected a float array, got dtype {points.dtype}")
        if visible.shape != points.shape[:2]:
            raise FlowFormatError(
                f"ObjectFlow.visible: expected shape {points.shape[:2]} (T, K) to match points, "
                f"got {visible.shape}"
            )
        if visible.dtype != np.bool_:
            raise FlowFormatError(f"ObjectFlow.visible: expected dtype bool, got {visible.dtype}")
        if points.shape[0] < 1 or points.shape[1] < 1:
            raise FlowFormatError(f"ObjectFlow.points: needs T >= 1 and K >= 1, got {points.shape}")
        bad = visible & ~np.isfinite(points).all(axis=2)
        if bad.any():
            t, k = np.argwhere(bad)[0]
            raise FlowFormatError(
                f"ObjectFlow.points: {int(bad.sum())} visible entries are not finite "
                f"(first at frame {t}, point {k})"
            )
        fps = float(self.fps)
        if not np.isfinite(fps) or fps <= 0:
            raise FlowFormatError(f"ObjectFlow.fps: expected a positive number, got {self.fps!r}")
        if self.object_kind not in OBJECT_KINDS:
            raise FlowFormatError(
                f"ObjectFlow.object_kind: expected one of {OBJECT_KINDS}, got {self.object_kind!r}"
            )
        if not isinstance(self.object_name, str) or not self.object_name:
            raise FlowFormatError(f"ObjectFlow.object_name: expected a non-empty str, got {self.object_name!r}")
        points = points.astype(np.float32, copy=True)
        points.setflags(write=False)
        visible = visible.copy()
        visible.setflags(write=False)
        object.__setattr__(self, "points", points)
        object.__setattr__(self, "visible", visible)
        object.__setattr__(self, "fps", fps)

    @property
    def frame_count(self) -> int:
        """T, the number of frames."""
        return int(self.points.shape[0])

    @property
    def point_count(self) -> int:
        """K, the number of keypoints."""
        return int(self.points.shape[1])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.frame_count - 1) / self.fps

    def times(self) -> np.ndarray:
        """(T,) float64 seconds of each frame, starting at 0."""
        return np.arange(self.frame_count, dtype=np.float64) / self.fps

    def select_points(self, index: np.ndarray) -> "ObjectFlow":
        """A flow with only the keypoints ``index`` (int indices or a (K,) bool mask)."""
        return ObjectFlow(
            self.points[:, index], self.visible[:, index], self.fps,
            self.object_name, self.object_kind, self.source,
        )

    def save(self, path: str | os.PathLike) -> Path:
        """Write the flow to ``path`` (.npz) atomically: a temp file renamed into place."""
        arrays = {
            "format_version": np.int64(FLOW_FORMAT_VERSION),
            "points": self.points,
            "visible": self.visible,
            "fps": np.float64(self.fps),
            "object_name": np.str_(self.object_name),
            "object_kind": np.str_(self.object_kind),
            "source": np.str_(self.source),
        }
        return write_npz_atomic(path, arrays)

    @classmethod
    def load(cls, path: str | os.PathLike) -> "ObjectFlow":
        """Read a flow written by :meth:`save`; raises FlowFormatError naming the file and the bad
        field (an empty, truncated or non-.npz file, a missing key, a ``format_version`` other
        than ``FLOW_FORMAT_VERSION``, or an ``fps`` / name / kind that is not a single value)."""
        path = Path(path)
        with open_versioned_npz(path, what="ObjectFlow", required=_NPZ_KEYS, version=FLOW_FORMAT_VERSION,
                                error=FlowFormatError) as data:
            scalars = {}
            for key in ("fps", "object_name", "object_kind") + (("source",) if "source" in data.files else ()):
                value = data[key]
                if value.shape != ():
                    raise FlowFormatError(f"{path}: {key}: expected a single value, got an array of shape "
                                          f"{value.shape}")
                scalars[key] = value
            if scalars["fps"].dtype.kind not in "iuf":
                raise FlowFormatError(f"{path}: fps: expected a number, got dtype {scalars['fps'].dtype}")
            try:
                return cls(
                    points=data["points"], visible=data["visible"], fps=float(scalars["fps"]),
                    object_name=str(scalars["object_name"]), object_kind=str(scalars["object_kind"]),
                    source=str(scalars["source"]) if "source" in scalars else str(path),
                )
            except FlowFormatError as err:
                raise FlowFormatError(f"{path}: {err}") from None


@dataclass(frozen=True)
class RGBDVideo:
    """An RGB-D video from one static pinhole camera (OpenCV convention: x right, y down, z forward).

    Attributes:
        rgb: (T, H, W, 3) uint8 frames.
        depth: (T, H, W) float32 metres along the optical axis, 0 where invalid; or None.
        intrinsics: (3, 3) float64 camera matrix K, pixels.
        world_to_camera: (4, 4) float64 extrinsics, maps world points to camera points.
        fps: frames per second.
        segmentation: (T, H, W) int32 per-pixel segment ids, or None.
        segment_ids: object name -> tuple of segment ids that belong to it.
        object_poses: (T, 4, 4) float64 true object-to-world poses of the moved rigid object
            (known only for rendered videos; used to measure flow error), or None.
        particles: (T, P, 3) float32 true particle positions of a deformable object, or None.
    """

    rgb: np.ndarray
    depth: np.ndarray | None
    intrinsics: np.ndarray
    world_to_camera: np.ndarray
    fps: float
    segmentation: np.ndarray | None = None
    segment_ids: dict = field(default_factory=dict)
    object_poses: np.ndarray | None = None
    particles: np.ndarray | None = None

    def __post_init__(self) -> None:
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 4 or rgb.shape[3] != 3 or rgb.dtype != np.uint8:
            raise FlowFormatError(f"RGBDVideo.rgb: expected (T, H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        t, h, w = rgb.shape[:3]
        if t < 2:
            raise FlowFormatError(f"RGBDVideo.rgb: needs at least 2 frames, got {t}")
        if self.depth is not None:
            depth = np.asarray(self.depth)
            if depth.shape != (t, h, w):
                raise FlowFormatError(f"RGBDVideo.depth: expected shape {(t, h, w)} to match rgb, got {depth.shape}")
            object.__setattr__(self, "depth", depth.astype(np.float32, copy=False))
        if self.segmentation is not None:
            seg = np.asarray(self.segmentation)
            if seg.shape != (t, h, w):
                raise FlowFormatError(
                    f"RGBDVideo.segmentation: expected shape {(t, h, w)} to match rgb, got {seg.shape}"
                )
            object.__setattr__(self, "segmentation", seg.astype(np.int32, copy=False))
        k = np.asarray(self.intrinsics, dtype=np.float64)
        if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise FlowFormatError(f"RGBDVideo.intrinsics: expected a finite (3, 3) K with fx, fy > 0, got {k}")
        e = np.asarray(self.world_to_camera, dtype=np.float64)
        if e.shape != (4, 4) or not np.isfinite(e).all():
            raise FlowFormatError(f"RGBDVideo.world_to_camera: expected a finite (4, 4) matrix, got shape {e.shape}")
        if self.object_poses is not None and np.shape(self.object_poses) != (t, 4, 4):
            raise FlowFormatError(
                f"RGBDVideo.object_poses: expected shape {(t, 4, 4)}, got {np.shape(self.object_poses)}"
            )
        if self.particles is not None and (np.ndim(self.particles) != 3 or np.shape(self.particles)[0] != t):
            raise FlowFormatError(f"RGBDVideo.particles: expected (T={t}, P, 3), got {np.shape(self.particles)}")
        if not float(self.fps) > 0:
            raise FlowFormatError(f"RGBDVideo.fps: expected a positive number, got {self.fps!r}")
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "intrinsics", k)
        object.__setattr__(self, "world_to_camera", e)
        object.__setattr__(self, "fps", float(self.fps))

    @property
    def frame_count(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return int(self.rgb.shape[1]), int(self.rgb.shape[2])

    def camera_to_world(self) -> np.ndarray:
        """(4, 4) inverse of ``world_to_camera``."""
        return np.linalg.inv(self.world_to_camera)

    def object_mask(self, name: str) -> np.ndarray:
        """(T, H, W) bool mask of the object ``name`` from the segmentation."""
        if self.segmentation is None:
            raise FlowFormatError("RGBDVideo.segmentation: this video has none; import masks instead")
        if name not in self.segment_ids:
            raise FlowFormatError(
                f"RGBDVideo.segment_ids: no object {name!r} (has {sorted(self.segment_ids)})"
            )
        return np.isin(self.segmentation, np.asarray(self.segment_ids[name], dtype=np.int32))


@dataclass(frozen=True)
class Tracks3D:
    """Dense point tracks of a whole scene, before grounding to one object.

    Attributes:
        points: (T, N, 3) float32 metres, world frame (meaningless where not visible).
        visible: (T, N) bool.
        pixels: (T, N, 2) float32 image coordinates (x, y) of each track in each frame.
        fps: frames per second.
    """

    points: np.ndarray
    visible: np.ndarray
    pixels: np.ndarray
    fps: float

    def __post_init__(self) -> None:
        p = np.asarray(self.points, dtype=np.float32)
        v = np.asarray(self.visible)
        px = np.asarray(self.pixels, dtype=np.float32)
        if p.ndim != 3 or p.shape[2] != 3:
            raise FlowFormatError(f"Tracks3D.points: expected (T, N, 3), got {p.shape}")
        if v.shape != p.shape[:2] or v.dtype != np.bool_:
            raise FlowFormatError(f"Tracks3D.visible: expected bool {p.shape[:2]}, got {v.dtype} {v.shape}")
        if px.shape != p.shape[:2] + (2,):
            raise FlowFormatError(f"Tracks3D.pixels: expected {p.shape[:2] + (2,)}, got {px.shape}")
        bad = v & ~np.isfinite(p).all(axis=2)
        if bad.any():
            raise FlowFormatError(f"Tracks3D.points: {int(bad.sum())} visible entries are not finite")
        object.__setattr__(self, "points", p)
        object.__setattr__(self, "pixels", px)
        object.__setattr__(self, "fps", float(self.fps))

    @property
    def frame_count(self) -> int:
        return int(self.points.shape[0])

    @property
    def track_count(self) -> int:
        return int(self.points.shape[1])


@dataclass(frozen=True)
class Observation:
    """The robot's real first camera frame: what a video model is conditioned on.

    Attributes:
        rgb: (H, W, 3) uint8 image.
        intrinsics: (3, 3) float64 K in OpenCV's pixel convention (pixel centres at integers).
        world_to_camera: (4, 4) float64 extrinsics of the camera (OpenCV axes).
    """

    rgb: np.ndarray
    intrinsics: np.ndarray
    world_to_camera: np.ndarray

    def __post_init__(self) -> None:
        rgb = np.asarray(self.rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise FlowFormatError(f"Observation.rgb: expected (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        k = np.asarray(self.intrinsics, dtype=np.float64)
        if k.shape != (3, 3) or not np.isfinite(k).all() or k[0, 0] <= 0 or k[1, 1] <= 0:
            raise FlowFormatError(f"Observation.intrinsics: expected a finite (3, 3) K with fx, fy > 0, got {k}")
        e = np.asarray(self.world_to_camera, dtype=np.float64)
        if e.shape != (4, 4) or not np.isfinite(e).all():
            raise FlowFormatError(f"Observation.world_to_camera: expected a finite (4, 4) matrix, got shape {e.shape}")
        object.__setattr__(self, "rgb", rgb)
        object.__setattr__(self, "intrinsics", k)
        object.__setattr__(self, "world_to_camera", e)

    @property
    def image_size(self) -> tuple[int, int]:
        """(height, width) in pixels."""
        return int(self.rgb.shape[0]), int(self.rgb.shape[1])
