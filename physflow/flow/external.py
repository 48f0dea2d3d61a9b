"""Candidates an external tracker already tracked: from its world frame and scale to the robot's.

The NovaFlow server (and a user running its models elsewhere) hands back, per generated
video, TAPIP3D tracks lifted with a monocular depth model (MegaSaM) whose scale is unknown and
whose world frame is its own, plus SAM 2's object masks. :class:`TrackedCandidate` carries one
such result; the generator places it in the robot's world:

1. frame 0's estimated depth is resampled on the real camera's pixel grid (through both
   cameras' intrinsics: the video's frames may have another resolution than the observation)
   and calibrated against the observed depth (NovaFlow's median ratio, ``calibrate.py``), giving
   the scale ``s``;
2. every track point is moved into the tracker's frame-0 camera (its ``extrinsics[0]``), scaled
   by ``s`` and carried into the world by the real camera's pose: ``X = C2W · (s · E0 · x)``;
3. grounding keeps the tracks on the SAM masks (``ground.py``), as for the embedded tracker.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from physflow.flow.calibrate import CalibrationResult, MedianScaleCalibrator
from physflow.flow.geometry import transform_points
from physflow.flow.io_novaflow import DepthImage, TrackerResult
from physflow.flow.types import FlowFormatError, Observation, Tracks3D


@dataclass(frozen=True)
class TrackedCandidate:
    """One candidate video that an external tracker tracked (or whose generation failed).

    Attributes:
        label: the candidate's name (e.g. ``seed42``). source: where it came from, for the
            flow's ``source`` (``novaflow``, ``artifacts``).
        tracker: the tracker's result, or None when ``error`` says why there is none.
        masks: (T, Hm, Wm) bool object masks (SAM 2); their pixel grid is the tracker's, or
            the generated video's at another resolution (mapped as the server resizes).
        depth: frame 0's estimated depth overriding the tracker result's own (a MegaSaM
            file), or None.
        error: why this candidate has no result (a failed job, a malformed file), or None.
        plausible: unknown for a generated video (None), as for any real video model.
    """

    label: str
    source: str
    tracker: TrackerResult | None = None
    masks: np.ndarray | None = None
    depth: DepthImage | None = None
    error: str | None = None
    plausible: bool | None = None


def depth_on_observation(depth: DepthImage, observation: Observation) -> np.ndarray:
    """(H, W) float32: ``depth`` sampled (nearest pixel) where the observation's pixels look.

    Both images are of the same camera, so an observation pixel's ray ``K_obs^-1 [u, v, 1]``
    lands at ``K_depth`` times that ray; pixels falling outside the depth image get 0.
    """
    h, w = observation.image_size
    v, u = np.mgrid[0:h, 0:w].astype(np.float64)
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(observation.intrinsics).T
    pix = rays @ np.asarray(depth.intrinsics, dtype=np.float64).T
    x = np.rint(pix[..., 0] / pix[..., 2]).astype(int)
    y = np.rint(pix[..., 1] / pix[..., 2]).astype(int)
    dh, dw = depth.depth.shape
    inside = (x >= 0) & (x < dw) & (y >= 0) & (y < dh)
    out = np.zeros((h, w), np.float32)
    out[inside] = depth.depth[y[inside], x[inside]]
    return out


def calibrate_tracked(candidate: TrackedCandidate, observation: Observation, reference_depth: np.ndarray,
                      reference_valid: np.ndarray | None, calibrator: MedianScaleCalibrator) -> CalibrationResult:
    """Scale from the candidate's estimated frame-0 depth to the observed depth [m]."""
    depth = candidate.depth if candidate.depth is not None else candidate.tracker.first_depth
    if depth is None:
        raise FlowFormatError(f"{candidate.label}: the tracker result has no depths and no MegaSaM depth "
                              "was given: the tracks' scale cannot be calibrated")
    if np.shape(reference_depth) != observation.image_size:
        raise FlowFormatError(f"{candidate.label}: the reference depth {np.shape(reference_depth)} and the "
                              f"observation {observation.image_size} differ in size")
    return calibrator.calibrate(depth_on_observation(depth, observation), reference_depth, reference_valid)


def mask_pixels(pixels: np.ndarray, tracker_size: tuple[int, int], mask_size: tuple[int, int]) -> np.ndarray:
    """Tracker pixels (..., 2) (x, y) on a mask grid of another size: the server resizes frames
    with corner pixels aligned (its intrinsics scale by (new - 1) / (old - 1))."""
    (th, tw), (mh, mw) = tracker_size, mask_size
    scale = np.array([(mw - 1) / max(tw - 1, 1), (mh - 1) / max(th - 1, 1)], np.float32)
    return np.asarray(pixels, np.float32) * scale


def tracks_in_world(candidate: TrackedCandidate, calibration: CalibrationResult,
                    observation: Observation) -> Tracks3D:
    """The candidate's tracks in the robot's world [m], pixels on its masks' grid."""
    result = candidate.tracker
    tracks = result.tracks
    if candidate.masks is None:
        raise FlowFormatError(f"{candidate.label}: no object masks to ground the tracks with")
    if candidate.masks.shape[0] != tracks.frame_count:
        raise FlowFormatError(f"{candidate.label}: {candidate.masks.shape[0]} mask frames for "
                              f"{tracks.frame_count} tracked frames")
    scaled = np.diag([calibration.scale] * 3 + [1.0])
    to_world = np.linalg.inv(observation.world_to_camera) @ scaled @ result.extrinsics[0]
    points = transform_points(to_world, tracks.points).astype(np.float32)
    pixels = mask_pixels(tracks.pixels, result.image_size, candidate.masks.shape[1:])
    return Tracks3D(points=points, visible=tracks.visible, pixels=pixels, fps=tracks.fps)
