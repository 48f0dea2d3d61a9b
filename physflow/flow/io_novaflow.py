"""Readers of the NovaFlow generator server's output files, and of MegaSaM's depth.

What the NovaFlow client saves for one job (``client/ray_pipeline_client.py``, ``save_results``):

- ``tapip3d_output_<job>.npz`` (or SpaTrackerV2's ``spatracker_output_<job>.npz``, same keys):
  ``video (T,3,H,W)`` float in [0, 1], ``depths (T,H,W)`` the estimated (MegaSaM) depth the
  tracks were lifted with, ``intrinsics (T,3,3)`` at (H, W), ``extrinsics (T,4,4)``
  world-to-camera, ``coords (T,N,3)`` in that world frame, ``visibs (T,N)``,
  ``query_points (N,4) = [t, X, Y, Z]``. Depth, coords and extrinsics share the depth model's
  unknown scale: calibration against the real depth removes it
  (:mod:`physflow.flow.external`).
- ``segmentation_masks_<job>.npz``: SAM 2's ``masks (T,H,W)`` uint8 on the tracker's frames;
  ``segmentation_masks_full_<job>.npz``: the same on the generated video's frames.
- ``wan_output_<job>.mp4``: the generated video (not needed: the tracker result holds its frames).

MegaSaM's own output ``<scene>_sgd_cvd_hr.npz``: ``depths (T,H,W)``, ``intrinsic (3,3)``,
``cam_c2w (T,4,4)``. Every reader takes a path or the file's bytes (as the server sends them).
"""

from __future__ import annotations

import io
import os
import zipfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from physflow.flow.io_import import tapip3d_tracks, valid_depth
from physflow.flow.types import FlowFormatError, Tracks3D


@dataclass(frozen=True)
class DepthImage:
    """One estimated depth map and the pinhole camera of its pixel grid.

    depth: (H, W) float32 in the depth model's units (0 = invalid). intrinsics: (3, 3) K.
    """

    depth: np.ndarray
    intrinsics: np.ndarray


@dataclass(frozen=True)
class TrackerResult:
    """A TAPIP3D (or SpaTrackerV2) result, still in the tracker's world frame and scale.

    Attributes:
        tracks: points (T, N, 3) [depth-model units] in the tracker's world frame; pixels
            (T, N, 2) where frame t's camera sees them, at ``image_size``.
        intrinsics: (T, 3, 3) K of the tracker's frames. extrinsics: (T, 4, 4) world-to-camera.
        image_size: (H, W) of the tracker's frames [px].
        first_depth: frame 0's estimated depth (the depth the tracks were lifted with), or None.
    """

    tracks: Tracks3D
    intrinsics: np.ndarray
    extrinsics: np.ndarray
    image_size: tuple[int, int]
    first_depth: DepthImage | None


def open_npz(source: str | os.PathLike | bytes, where: str):
    """``np.load`` of a path or of a file's bytes, without pickles; FlowFormatError if not an npz."""
    if isinstance(source, (bytes, bytearray)):
        handle = io.BytesIO(source)
    else:
        if not Path(source).is_file():
            raise FlowFormatError(f"{where}: no such file")
        handle = source
    try:
        data = np.load(handle, allow_pickle=False)
    except (ValueError, OSError, zipfile.BadZipFile) as err:
        raise FlowFormatError(f"{where}: not a readable .npz file ({err})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise FlowFormatError(f"{where}: a single .npy array, expected an .npz archive")
    return data


def _array(data, key: str, where: str) -> np.ndarray:
    try:
        return np.asarray(data[key])
    except (ValueError, OSError, zipfile.BadZipFile) as err:  # e.g. an object array (pickle)
        raise FlowFormatError(f"{where}: {key} cannot be read without pickle ({err})") from None


def read_tracker_result(source, *, fps: float, where: str) -> TrackerResult:
    """A TAPIP3D result file (path or bytes); raises FlowFormatError naming ``where`` and the key."""
    with open_npz(source, where) as data:
        if "depths" in data.files:
            depths = _array(data, "depths", where)
            if depths.ndim != 3:
                raise FlowFormatError(f"{where}: depths has shape {depths.shape}, expected (T, H, W)")
            size = depths.shape[1:]
        elif "video" in data.files:
            depths, video = None, _array(data, "video", where)
            if video.ndim != 4 or video.shape[1] != 3:
                raise FlowFormatError(f"{where}: video has shape {video.shape}, expected (T, 3, H, W)")
            size = video.shape[2:]
        else:
            raise FlowFormatError(f"{where}: has neither depths nor video (has {sorted(data.files)}): "
                                  "the tracker's image size is unknown")
        tracks = tapip3d_tracks(data, where, fps=fps, image_size=size)
        intrinsics = _array(data, "intrinsics", where).astype(np.float64)
        extrinsics = _array(data, "extrinsics", where).astype(np.float64)
    first = None
    if depths is not None:
        if depths.shape[0] != tracks.frame_count:
            raise FlowFormatError(f"{where}: depths has {depths.shape[0]} frames, coords {tracks.frame_count}")
        first = DepthImage(valid_depth(depths[0], where, "frame-0 depths"), intrinsics[0])
    return TrackerResult(tracks, intrinsics, extrinsics, (int(size[0]), int(size[1])), first)


def read_masks(source, *, where: str, frame_count: int) -> np.ndarray:
    """SAM masks ``masks (T, H, W)`` (nonzero = object) as bool; T must be ``frame_count``."""
    with open_npz(source, where) as data:
        if "masks" not in data.files:
            raise FlowFormatError(f"{where}: missing key 'masks' (has {sorted(data.files)})")
        masks = _array(data, "masks", where)
    if masks.ndim != 3:
        raise FlowFormatError(f"{where}: masks has shape {masks.shape}, expected (T, H, W)")
    if masks.shape[0] != frame_count:
        raise FlowFormatError(f"{where}: masks has {masks.shape[0]} frames, the tracks {frame_count}")
    return masks.astype(bool)


def read_megasam_depth(source, *, where: str) -> DepthImage:
    """Frame 0 of MegaSaM's ``depths (T,H,W)`` with its ``intrinsic (3,3)``."""
    with open_npz(source, where) as data:
        missing = [k for k in ("depths", "intrinsic") if k not in data.files]
        if missing:
            raise FlowFormatError(f"{where}: missing keys {missing} (has {sorted(data.files)})")
        depths, k = _array(data, "depths", where), _array(data, "intrinsic", where)
    if depths.ndim != 3:
        raise FlowFormatError(f"{where}: depths has shape {depths.shape}, expected (T, H, W)")
    if k.shape != (3, 3) or not np.isfinite(k).all():
        raise FlowFormatError(f"{where}: intrinsic has shape {k.shape}, expected a finite (3, 3)")
    return DepthImage(valid_depth(depths[0], where, "frame-0 depths"), k.astype(np.float64))
