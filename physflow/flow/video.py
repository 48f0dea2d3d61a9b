"""Video stage: the task-solving video(s) the flow is distilled from.

A :class:`VideoSource` yields candidate videos (NovaFlow generates N in parallel and rejects
the implausible ones). Embedded default: :class:`physflow.flow.task_video.ImaginedTaskVideoSource`
renders imagined object motions in the task's ManiSkill scene. Import: :class:`FileVideoSource`
reads a real video model's output (Wan, Veo, ...) from a file or a folder of frames.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import Iterator, Protocol

import numpy as np

from physflow.flow.io_import import load_video
from physflow.flow.types import RGBDVideo


@dataclass(frozen=True)
class VideoCandidate:
    """One candidate video. ``plausible`` is known only for imagined motions (None otherwise)."""

    label: str
    video: RGBDVideo
    plausible: bool | None = None


class VideoSource(Protocol):
    """Yields the candidate videos one at a time (each may be large: frames are not kept)."""

    def candidates(self) -> Iterator[VideoCandidate]: ...


class FileVideoSource:
    """Videos from files: each path is a video file or a folder of frames, seen by one camera.

    Args:
        paths: one path per candidate. intrinsics: (3, 3) K in OpenCV's pixel convention.
        world_to_camera: (4, 4) OpenCV extrinsics of the camera the video was generated for.
        fps: frames per second of the videos.
    """

    def __init__(self, paths, intrinsics: np.ndarray, world_to_camera: np.ndarray, fps: float) -> None:
        self.paths = [paths] if isinstance(paths, (str, bytes)) or hasattr(paths, "__fspath__") else list(paths)
        self.intrinsics, self.world_to_camera, self.fps = intrinsics, world_to_camera, float(fps)

    def candidates(self) -> Iterator[VideoCandidate]:
        for i, path in enumerate(self.paths):
            rgb = load_video(path)
            yield VideoCandidate(f"file-{i}", RGBDVideo(rgb=rgb, depth=None, intrinsics=self.intrinsics,
                                                       world_to_camera=self.world_to_camera, fps=self.fps))
