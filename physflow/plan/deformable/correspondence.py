"""From an object flow to per-particle, per-MPC-step targets (NovaFlow's correspondence set-up).

1. Association at t = 0: each flow keypoint visible in the first frame is matched to its nearest
   model particle; pairs farther apart than ``max_distance`` [m] are dropped (``"identity"``
   instead pairs keypoint k with particle k, for flows given per particle).
2. Time: the flow (T frames at ``fps``) is resampled linearly to the MPC step: step s holds the
   target at s * step_seconds; a pair is weighted 1 only where both bracketing frames are visible.
   Past the end of the flow the last target is held.
3. Offsets: optionally each pair tracks the keypoint's *displacement*, s_p(0) + f_k(t) - f_k(0),
   so a keypoint a few millimetres off its particle does not pull the rope at t = 0.
4. Grasp point: given by the caller, or the matched keypoint that moves most (largest
   displacement from its first position over visible frames).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy.spatial import cKDTree

__all__ = ["CorrespondenceTargets", "build_targets", "resample_flow", "flow_arrays", "FlowInputError"]


class FlowInputError(ValueError):
    """The flow or the particle state handed to the deformable MPC is unusable."""


@dataclass(frozen=True)
class CorrespondenceTargets:
    """Flow targets matched to model particles, on the MPC's time grid.

    Attributes:
        particle_index: (M,) int32 model particle of each pair.
        keypoint_index: (M,) int64 flow keypoint of each pair.
        targets: (S, M, 3) float32 [m] target of each pair at step s (time s * step_seconds).
        weights: (S, M) float32 in {0, 1}: 1 where the keypoint was visible.
        step_seconds: duration of one MPC step [s].
        grasp_particle: the model particle the gripper holds.
    """

    particle_index: np.ndarray
    keypoint_index: np.ndarray
    targets: np.ndarray
    weights: np.ndarray
    step_seconds: float
    grasp_particle: int

    @property
    def pair_count(self) -> int:
        return int(self.particle_index.size)

    @property
    def step_count(self) -> int:
        """Number of MPC steps the flow spans (S - 1)."""
        return int(self.targets.shape[0] - 1)

    def window(self, start: int, horizon: int) -> tuple[np.ndarray, np.ndarray]:
        """Targets (H, M, 3) and weights (H, M) of steps start+1 ... start+H, held at the end."""
        steps = np.minimum(np.arange(start + 1, start + 1 + horizon), self.step_count)
        return self.targets[steps], self.weights[steps]

    def goal_points(self) -> np.ndarray:
        """(G, 3) [m] the final targets of pairs visible in the last step (the goal shape)."""
        visible = self.weights[-1] > 0
        return self.targets[-1][visible if visible.any() else slice(None)]


def flow_arrays(flow) -> tuple[np.ndarray, np.ndarray, float]:
    """(points (T,K,3) float64, visible (T,K) bool, fps) from an ``ObjectFlow`` or a tuple.

    Accepts any object with ``points``, ``visible`` and ``fps`` attributes, or a tuple
    ``(points, visible, fps)``. Raises ``FlowInputError`` naming the bad field.
    """
    if isinstance(flow, tuple):
        if len(flow) != 3:
            raise FlowInputError(f"flow tuple must be (points, visible, fps), got {len(flow)} items")
        points, visible, fps = flow
    else:
        try:
            points, visible, fps = flow.points, flow.visible, flow.fps
        except AttributeError as exc:
            raise FlowInputError(f"flow must have points, visible and fps: {exc}") from None
    points = np.asarray(points, dtype=np.float64)
    visible = np.asarray(visible)
    if points.ndim != 3 or points.shape[2] != 3:
        raise FlowInputError(f"flow points must have shape (T, K, 3), got {points.shape}")
    if points.shape[0] == 0 or points.shape[1] == 0:
        raise FlowInputError(f"flow is empty: points shape {points.shape} (need T >= 1 and K >= 1)")
    if visible.shape != points.shape[:2]:
        raise FlowInputError(f"flow visible must have shape {points.shape[:2]}, got {visible.shape}")
    visible = visible.astype(bool)
    bad = visible & ~np.isfinite(points).all(axis=2)
    if bad.any():
        t, k = np.argwhere(bad)[0]
        raise FlowInputError(f"flow points are NaN/inf at {int(bad.sum())} visible entries (first: frame {t}, keypoint {k})")
    fps = float(fps)
    if not (math.isfinite(fps) and fps > 0):
        raise FlowInputError(f"flow fps must be a positive number, got {fps}")
    return points, visible, fps


def resample_flow(points: np.ndarray, visible: np.ndarray, fps: float, step_seconds: float) -> tuple[np.ndarray, np.ndarray]:
    """Linear resampling of (T, K, 3) points to times s * step_seconds, s = 0 ... ceil(duration / step).

    Returns (S, K, 3) positions [m] (0 where not visible) and (S, K) visibility: True where
    both bracketing frames are visible.
    """
    if not step_seconds > 0:
        raise FlowInputError(f"step_seconds must be > 0, got {step_seconds}")
    frames = points.shape[0]
    duration = (frames - 1) / fps
    steps = int(math.ceil(duration / step_seconds - 1e-9)) + 1
    # rounded so a step that lands on a frame uses that frame alone
    t = np.minimum(np.round(np.arange(steps) * step_seconds * fps, 9), frames - 1)
    lo = np.floor(t).astype(int)
    hi = np.minimum(lo + 1, frames - 1)
    frac = (t - lo)[:, None, None]
    clean = np.where(visible[..., None], points, 0.0)
    out = (1.0 - frac) * clean[lo] + frac * clean[hi]
    seen = visible[lo] & (visible[hi] | (frac[..., 0] == 0.0))
    return np.where(seen[..., None], out, 0.0), seen


def build_targets(
    flow,
    particles: np.ndarray,
    *,
    step_seconds: float,
    association: str = "nearest",
    max_distance: float = 0.02,
    offset_correct: bool = True,
    grasp_particle: int | None = None,
) -> CorrespondenceTargets:
    """Match a flow to the model's particles at t = 0 and resample it to the MPC step.

    Args:
        flow: ``ObjectFlow`` or ``(points (T,K,3), visible (T,K), fps)``; metres, world frame.
        particles: (N, 3) [m] model particle positions at t = 0 (the observed state).
        step_seconds: MPC step duration [s].
        association: ``"nearest"`` (distance-capped nearest neighbour) or ``"identity"``
            (keypoint k is particle k; requires K == N).
        max_distance: association cap [m].
        offset_correct: track displacements rather than absolute keypoint positions.
        grasp_particle: the grasped particle; None picks the keypoint that moves most.
    """
    points, visible, fps = flow_arrays(flow)
    particles = np.asarray(particles, dtype=np.float64)
    if particles.ndim != 2 or particles.shape[1] != 3 or particles.shape[0] == 0:
        raise FlowInputError(f"particles must have shape (N, 3) with N >= 1, got {particles.shape}")
    if not np.all(np.isfinite(particles)):
        raise FlowInputError("particles contain NaN or inf")
    count = points.shape[1]
    if association == "identity":
        if count != particles.shape[0]:
            raise FlowInputError(
                f"identity association needs one flow keypoint per particle: flow has {count} keypoints, "
                f"model has {particles.shape[0]} particles"
            )
        keypoints = np.flatnonzero(visible[0])
        matched = keypoints
    elif association == "nearest":
        if not max_distance > 0:
            raise FlowInputError(f"max_distance must be > 0, got {max_distance}")
        keypoints = np.flatnonzero(visible[0])
        dist, matched = cKDTree(particles).query(points[0, keypoints])
        keep = dist <= max_distance
        if not keep.any():
            closest = float(dist.min()) if dist.size else float("nan")
            raise FlowInputError(
                f"no flow keypoint lies within max_distance={max_distance} m of a particle at t=0 "
                f"(closest: {closest:.4f} m)"
            )
        keypoints, matched = keypoints[keep], matched[keep]
    else:
        raise FlowInputError(f"association must be 'nearest' or 'identity', got {association!r}")
    if keypoints.size == 0:
        raise FlowInputError("no flow keypoint is visible in the first frame")

    targets, seen = resample_flow(points[:, keypoints], visible[:, keypoints], fps, step_seconds)
    if offset_correct:
        offset = particles[matched] - points[0, keypoints]
        targets = np.where(seen[..., None], targets + offset, 0.0)

    if grasp_particle is None:
        moved = np.where(visible[:, keypoints, None], points[:, keypoints] - points[0, keypoints], 0.0)
        grasp_particle = int(matched[int(np.argmax(np.linalg.norm(moved, axis=2).max(axis=0)))])
    elif not 0 <= int(grasp_particle) < particles.shape[0]:
        raise FlowInputError(f"grasp_particle {grasp_particle} outside 0..{particles.shape[0] - 1}")

    return CorrespondenceTargets(
        particle_index=matched.astype(np.int32),
        keypoint_index=keypoints.astype(np.int64),
        targets=targets.astype(np.float32),
        weights=seen.astype(np.float32),
        step_seconds=float(step_seconds),
        grasp_particle=int(grasp_particle),
    )
