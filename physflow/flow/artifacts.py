"""Artifact import: candidates from the files the NovaFlow client saves, one folder per candidate.

For users who ran the generator's models elsewhere (the NovaFlow server and its client, or
TAPIP3D, SAM 2 and MegaSaM by hand). The layout, as ``client/ray_pipeline_client.py`` saves a
job (and as ``flow.source: novaflow`` keeps each job in the run folder's ``novaflow/``)::

    ROOT/<candidate>/tapip3d_output_<job>.npz       the tracker result (or spatracker_output_<job>.npz)
    ROOT/<candidate>/segmentation_masks_<job>.npz   SAM 2's masks on the tracker's frames
                                                    (or segmentation_masks_full_<job>.npz)
    ROOT/<candidate>/<scene>_sgd_cvd_hr.npz         optional: MegaSaM's depth, used for calibration
    ROOT/<candidate>/start.png                      optional: the first frame the video started from
    ROOT/<candidate>/wan_output_<job>.mp4, ...      the generated video and the rest (not read)

Each candidate folder becomes a :class:`physflow.flow.external.TrackedCandidate` (file formats:
:mod:`physflow.flow.io_novaflow`). A ``start.png`` that is not this run's first frame (another
size, or a mean difference over ``START_FRAME_TOLERANCE`` grey levels) rejects the candidate:
its tracks belong to another scene.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path
from typing import Iterator

import numpy as np

from physflow.flow.external import TrackedCandidate
from physflow.flow.io_novaflow import read_masks, read_megasam_depth, read_tracker_result
from physflow.flow.types import FlowFormatError, Observation

TRACKER_PATTERNS = ("tapip3d_output_*.npz", "spatracker_output_*.npz")
MASK_PATTERNS = ("segmentation_masks_*.npz",)  # the ``_full`` masks only when there are no others
MEGASAM_PATTERN = "*sgd_cvd_hr.npz"
START_FRAME_TOLERANCE = 8.0  # mean |difference| [grey levels] between start.png and the observation


@dataclass(frozen=True)
class CandidateFiles:
    """The files of one candidate folder (``megasam``, ``start``: None when absent)."""

    label: str
    tracker: Path
    masks: Path
    megasam: Path | None = None
    start: Path | None = None


def _one(folder: Path, patterns, what: str, exclude: str | None = None) -> Path | None:
    found = sorted({p for pat in patterns for p in folder.glob(pat) if not (exclude and exclude in p.name)})
    if len(found) > 1:
        raise FlowFormatError(f"{folder}: {len(found)} {what} files ({', '.join(p.name for p in found)}); keep one")
    return found[0] if found else None


def candidate_files(folder: str | os.PathLike) -> CandidateFiles:
    """The tracker, mask, MegaSaM and start files of one candidate folder; FlowFormatError if
    the tracker result or the masks are missing or ambiguous."""
    folder = Path(folder)
    tracker = _one(folder, TRACKER_PATTERNS, "tracker result")
    if tracker is None:
        raise FlowFormatError(f"{folder}: no tracker result ({' or '.join(TRACKER_PATTERNS)})")
    masks = _one(folder, MASK_PATTERNS, "mask", exclude="_full_") or _one(
        folder, ("segmentation_masks_full_*.npz",), "full-resolution mask")
    if masks is None:
        raise FlowFormatError(f"{folder}: no SAM masks (segmentation_masks_<job>.npz)")
    start = folder / "start.png"
    return CandidateFiles(folder.name, tracker, masks, _one(folder, (MEGASAM_PATTERN,), "MegaSaM depth"),
                          start if start.is_file() else None)


def artifact_folders(root: str | os.PathLike) -> list[CandidateFiles]:
    """Every candidate folder under ``root`` (sorted by name), checked; FlowFormatError naming
    the folder and the missing file otherwise."""
    root = Path(root)
    if not root.is_dir():
        raise FlowFormatError(f"{root}: not a folder")
    folders = sorted(p for p in root.iterdir() if p.is_dir() and not p.name.startswith("."))
    if not folders:
        raise FlowFormatError(f"{root}: no candidate folders (one per generated video)")
    return [candidate_files(f) for f in folders]


def check_start_frame(start: np.ndarray, observation: Observation, where: str) -> None:
    """FlowFormatError unless the (H, W, 3) ``start`` frame is the observation's image."""
    if start.shape != observation.rgb.shape:
        raise FlowFormatError(f"{where}: {start.shape[1]}x{start.shape[0]}, this run's first frame is "
                              f"{observation.rgb.shape[1]}x{observation.rgb.shape[0]}: generated from another view")
    diff = float(np.abs(start.astype(np.float32) - observation.rgb.astype(np.float32)).mean())
    if diff > START_FRAME_TOLERANCE:
        raise FlowFormatError(f"{where}: differs from this run's first frame by {diff:.1f} grey levels on "
                              f"average (> {START_FRAME_TOLERANCE:g}): generated from another scene")


def _name(source, given: str | None, what: str) -> str:
    if given is not None:
        return given
    return f"<{what} bytes>" if isinstance(source, (bytes, bytearray)) else str(source)


def tracked_candidate(label: str, source: str, tracker, masks, *, fps: float, megasam=None,
                      names: tuple[str | None, str | None, str | None] = (None, None, None)) -> TrackedCandidate:
    """A TrackedCandidate from the tracker result, masks and optional MegaSaM depth (paths or
    bytes; ``names`` the file names for messages, default the paths)."""
    result = read_tracker_result(tracker, fps=fps, where=_name(tracker, names[0], "tracker result"))
    mask_array = read_masks(masks, where=_name(masks, names[1], "masks"), frame_count=result.tracks.frame_count)
    depth = None if megasam is None else read_megasam_depth(megasam, where=_name(megasam, names[2], "depth"))
    return TrackedCandidate(label, source, tracker=result, masks=mask_array, depth=depth)


class ArtifactVideoSource:
    """Candidates from an artifact folder (layout above), for the real first frame ``observation``.

    fps: frames per second of the generated videos (Wan 2.1's 41 frames: 16).
    """

    def __init__(self, root: str | os.PathLike, observation: Observation, *, fps: float) -> None:
        self.root, self.observation, self.fps = Path(root), observation, float(fps)
        self.folders = artifact_folders(self.root)

    def candidates(self) -> Iterator[TrackedCandidate]:
        import cv2

        for files in self.folders:
            try:
                if files.start is not None:
                    start = cv2.imread(str(files.start), cv2.IMREAD_COLOR)
                    if start is None:
                        raise FlowFormatError(f"{files.start}: not a readable image")
                    check_start_frame(start[..., ::-1], self.observation, str(files.start))
                candidate = tracked_candidate(files.label, "artifacts", files.tracker, files.masks, fps=self.fps,
                                              megasam=files.megasam)
            except FlowFormatError as err:
                candidate = TrackedCandidate(files.label, "artifacts", error=str(err))
            yield candidate
