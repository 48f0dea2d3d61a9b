"""Grounding stage: keep the tracks that belong to the named object.

Masks come from the first frame's grounded mask carried through the video
(``physflow.flow.mask_propagation.PropagatedMaskGrounder``; Grounded-SAM2 stands here in
NovaFlow), from the renderer's segmentation (:class:`SegmentationGrounder`, the ``grounding``
oracle of ``physflow.run``) or from a masks ``.npz``. A track is kept if it starts on the object's mask (of the
first frame, or of the frame a re-seeding tracker started it on), stays visible long enough, and
neither jumps nor breaks local rigidity with the neighbours it started with.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from physflow.flow.io_import import load_masks_npz
from physflow.flow.types import FlowFormatError, ObjectFlow, RGBDVideo, Tracks3D


class ObjectGrounder(Protocol):
    """Returns (T, H, W) bool masks of ``object_name`` in every frame of ``video``."""

    def masks(self, video: RGBDVideo, object_name: str) -> np.ndarray: ...


class SegmentationGrounder:
    """Masks from the video's segmentation ids of the named object."""

    def masks(self, video: RGBDVideo, object_name: str) -> np.ndarray:
        masks = video.object_mask(object_name)
        if not masks[0].any():
            raise FlowFormatError(f"SegmentationGrounder: the mask of {object_name!r} on the first frame is empty")
        return masks


class MaskFileGrounder:
    """Masks from a ``.npz`` (key ``masks``, (T, H, W), nonzero = object)."""

    def __init__(self, path) -> None:
        self.path = path

    def masks(self, video: RGBDVideo, object_name: str) -> np.ndarray:
        masks = load_masks_npz(self.path, frame_count=video.frame_count, image_size=video.image_size)
        if not masks[0].any():
            raise FlowFormatError(f"{self.path}: the mask of {object_name!r} on the first frame is empty")
        return masks


@dataclass(frozen=True)
class GroundingReport:
    """How many tracks each filter removed (counts of tracks), and which input tracks were kept.

    ``kept_index``: (K,) int indices into the input tracks of the flow's points, in order.
    """

    tracks_in: int
    off_mask: int
    too_short: int
    jumping: int
    non_rigid: int
    kept: int
    kept_index: np.ndarray = field(default=None, repr=False, compare=False)


def _on_mask(pixels: np.ndarray, mask: np.ndarray) -> np.ndarray:
    h, w = mask.shape
    x = np.clip(np.rint(pixels[:, 0]).astype(int), 0, w - 1)
    y = np.clip(np.rint(pixels[:, 1]).astype(int), 0, h - 1)
    return mask[y, x]


def _jump_score(points: np.ndarray, visible: np.ndarray) -> np.ndarray:
    """Per track: the largest deviation [m] of a frame-to-frame step from the median step."""
    step = points[1:] - points[:-1]
    both = visible[1:] & visible[:-1]
    score = np.zeros(points.shape[1])
    for t in range(step.shape[0]):
        idx = np.nonzero(both[t])[0]
        if len(idx) == 0:
            continue
        dev = np.linalg.norm(step[t, idx] - np.median(step[t, idx], axis=0), axis=1)
        score[idx] = np.maximum(score[idx], dev)
    return score


def _rigidity_score(points: np.ndarray, visible: np.ndarray, neighbours: int) -> np.ndarray:
    """Per track: median over its first-frame neighbours of the largest change [m] of their distance."""
    from scipy.spatial import cKDTree

    n = points.shape[1]
    if n < 2:
        return np.zeros(n)
    k = min(neighbours, n - 1)
    _, nbr = cKDTree(points[0]).query(points[0], k=k + 1)
    nbr = nbr[:, 1:]
    d0 = np.linalg.norm(points[0][:, None] - points[0][nbr], axis=2)  # (N, k)
    worst = np.zeros((n, k))
    for t in range(1, points.shape[0]):
        both = visible[t][:, None] & visible[t][nbr]
        dt = np.linalg.norm(points[t][:, None] - points[t][nbr], axis=2)
        worst = np.where(both, np.maximum(worst, np.abs(dt - d0)), worst)
    return np.median(worst, axis=1)


def _starts(visible: np.ndarray) -> np.ndarray:
    """(N,) first visible frame of each track (T for a track never visible)."""
    seen = visible.any(axis=0)
    return np.where(seen, np.argmax(visible, axis=0), visible.shape[0])


def ground_tracks(tracks: Tracks3D, masks: np.ndarray, *, object_name: str, object_kind: str,
                  min_visible: float = 0.6, min_frames: int | None = None, jump_tolerance: float = 0.02,
                  rigidity_tolerance: float | None = None, neighbours: int = 8,
                  mask_margin_px: int = 2, source: str = "") -> tuple[ObjectFlow, GroundingReport]:
    """Filter scene tracks down to the object's :class:`ObjectFlow`.

    Args:
        tracks: scene tracks (T, N); a track may start after frame 0 (a re-seeding tracker).
            masks: (T, H, W) bool object masks.
        min_visible: smallest fraction of frames a kept track is visible in.
        min_frames: if given, a track needs only this many visible frames instead (with
            re-seeded tracks: a late one ends the flow, an early one dies as the object turns;
            each links its neighbours in time).
        jump_tolerance: largest deviation [m] of a track's frame step from the median step.
        rigidity_tolerance: largest change [m] of distances to first-frame neighbours; default
            1 cm for rigid and articulated objects, 3 cm for deformable ones.
        mask_margin_px: a track is hidden in frames where it is further than this off the mask.
    """
    import cv2

    masks = np.asarray(masks, dtype=bool)
    t_count = tracks.frame_count
    if masks.ndim != 3 or masks.shape[0] != t_count:
        raise FlowFormatError(f"ground_tracks: masks have shape {masks.shape}, the tracks {t_count} frames")
    if not masks[0].any():
        raise FlowFormatError(f"ground_tracks: the mask of {object_name!r} on the first frame is empty")
    if rigidity_tolerance is None:
        rigidity_tolerance = 0.03 if object_kind == "deformable" else 0.01
    n_in = tracks.track_count
    first = _starts(tracks.visible)
    seen = first < t_count
    on_start = np.zeros(n_in, bool)
    for t in np.unique(first[seen]):
        sel = np.flatnonzero(first == t)
        on_start[sel] = _on_mask(tracks.pixels[t, sel], masks[t])
    idx = np.nonzero(on_start)[0]
    first = first[idx]
    off_mask = n_in - len(idx)
    kernel = np.ones((2 * mask_margin_px + 1,) * 2, np.uint8)
    visible = tracks.visible[:, idx].copy()
    for t in range(1, t_count):
        near = cv2.dilate(masks[t].astype(np.uint8), kernel).astype(bool)
        visible[t] &= _on_mask(tracks.pixels[t, idx], near) | (first == t)
    # A track hidden once stays hidden: re-appearing on the mask is not re-identification.
    started = np.arange(t_count)[:, None] >= first[None]
    visible = np.cumprod(visible | ~started, axis=0).astype(bool) & started
    points = tracks.points[:, idx]
    if min_frames is None:
        long_enough = visible.mean(axis=0) >= min_visible
    else:
        long_enough = visible.sum(axis=0) >= min_frames
    too_short = int((~long_enough).sum())
    points, visible, idx, first = points[:, long_enough], visible[:, long_enough], idx[long_enough], first[long_enough]
    calm = _jump_score(points, visible) <= jump_tolerance
    jumping = int((~calm).sum())
    points, visible, idx, first = points[:, calm], visible[:, calm], idx[calm], first[calm]
    rigid = np.zeros(points.shape[1], bool)
    for t in np.unique(first):  # neighbours of a track: those seeded with it, on its first frame
        sel = np.flatnonzero(first == t)
        rigid[sel] = _rigidity_score(points[t:, sel], visible[t:, sel], neighbours) <= rigidity_tolerance
    non_rigid = int((~rigid).sum())
    points, visible, idx = points[:, rigid], visible[:, rigid], idx[rigid]
    report = GroundingReport(n_in, off_mask, too_short, jumping, non_rigid, int(points.shape[1]), idx)
    if points.shape[1] == 0:
        raise FlowFormatError(f"ground_tracks: no track of {object_name!r} survived grounding ({report})")
    flow = ObjectFlow(points=points, visible=visible, fps=tracks.fps, object_name=object_name,
                      object_kind=object_kind, source=source)
    return flow, report
