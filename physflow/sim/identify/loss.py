"""Observed motion for system identification, and the losses that compare a simulation with it.

``MotionObservation`` is what identification fits: K tracked points over T frames (an
``ObjectFlow``-like array with visibility), the path of the C controller points that moved the
object, and optionally one observed point cloud per frame for a Chamfer term. Frame 0 is the
object at rest in the model's rest pose; frame t is t·frame_dt later.

Losses (metres):
* tracking: distance between tracked point k and its particle p(k), over visible entries;
* Chamfer: from each observed cloud point to the nearest simulated particle (the cloud is a
  partial view, so only this direction is meaningful);
* acceleration: squared difference of simulated and observed second differences of tracked
  points, x(t+1) − 2x(t) + x(t−1) [m], where visible in all three frames (smooths the fit
  without pulling it away from the observed motion).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["MotionObservation", "ObservationError", "LossWeights", "tracking_error", "chamfer_error",
           "chamfer_to_clouds", "trajectory_loss"]

FIRST_FRAME_TOLERANCE = 0.05  # [m] a tracked point this far from its particle at frame 0 is a mismatch


class ObservationError(ValueError):
    """An observation does not fit the model (the message names the field, shape or value)."""


@dataclass(frozen=True, kw_only=True)
class LossWeights:
    """Weights of the identification loss terms (tracking has weight 1).

    Attributes:
        chamfer: weight of the Chamfer term (used only when the observation has clouds).
        acceleration: weight of the acceleration term (stage 2; PhysTwin uses 0.01).
    """

    chamfer: float = 1.0
    acceleration: float = 0.01

    def __post_init__(self):
        for name in ("chamfer", "acceleration"):
            v = getattr(self, name)
            if not (np.isfinite(v) and v >= 0):
                raise ValueError(f"LossWeights.{name} must be finite and >= 0, got {v!r}")


@dataclass(frozen=True)
class MotionObservation:
    """Observed motion of one object moved by kinematic controller points.

    Attributes:
        points: (T, K, 3) tracked point positions [m], world frame; ignored where not visible.
        visible: (T, K) bool; all False with ``clouds`` given: a cloud-only observation, fitted
            by the Chamfer term alone (depth sensors that give clouds but no tracks).
        controller_points: (T, C, 3) controller point positions [m] at every frame (C must equal
            the model's controller count, in the builder's order).
        fps: frames per second; must equal 1 / SimParams.frame_dt of the model it is fitted with.
        tracked_particles: (K,) particle index of each tracked point; None: K equals the particle
            count and point k is particle k.
        clouds: optional sequence of T arrays (M_t, 3) [m], an observed point cloud per frame.
    """

    points: np.ndarray
    visible: np.ndarray
    controller_points: np.ndarray
    fps: float
    tracked_particles: np.ndarray | None = None
    clouds: tuple | None = field(default=None)

    def __post_init__(self):
        pts = np.asarray(self.points, dtype=np.float64)
        vis = np.asarray(self.visible)
        ctrl = np.asarray(self.controller_points, dtype=np.float64)
        if pts.ndim != 3 or pts.shape[2] != 3:
            raise ObservationError(f"points must have shape (T, K, 3), got {pts.shape}")
        T, K = pts.shape[:2]
        if T < 2 or K < 1:
            raise ObservationError(f"points need T >= 2 frames and K >= 1 points, got shape {pts.shape}")
        if vis.shape != (T, K):
            raise ObservationError(f"visible must have shape {(T, K)} to match points (T, K, 3), got {vis.shape}")
        if vis.dtype != np.bool_:
            raise ObservationError(f"visible must be a bool array, got dtype {vis.dtype}")
        if not vis[1:].any() and self.clouds is None:
            raise ObservationError("all tracked points are invisible in frames 1..T-1 and there are no clouds: "
                                   "nothing to fit")
        bad = vis & ~np.isfinite(pts).all(axis=2)
        if bad.any():
            t, k = np.argwhere(bad)[0]
            raise ObservationError(f"points has {int(bad.sum())} visible non-finite entries (NaN/inf), "
                                   f"first at frame {t}, point {k}")
        if ctrl.ndim != 3 or ctrl.shape[0] != T or ctrl.shape[2] != 3:
            raise ObservationError(f"controller_points must have shape ({T}, C, 3) to match {T} frames, "
                                   f"got {ctrl.shape}")
        if not np.isfinite(ctrl).all():
            raise ObservationError("controller_points contains non-finite values (NaN/inf)")
        fps = float(self.fps)
        if not (np.isfinite(fps) and fps > 0):
            raise ObservationError(f"fps must be a finite number > 0, got {self.fps!r}")
        idx = None
        if self.tracked_particles is not None:
            idx = np.asarray(self.tracked_particles)
            if idx.shape != (K,) or not np.issubdtype(idx.dtype, np.integer):
                raise ObservationError(f"tracked_particles must be ({K},) integers, got {idx.shape} {idx.dtype}")
            idx = idx.astype(np.int64)
        clouds = None
        if self.clouds is not None:
            if len(self.clouds) != T:
                raise ObservationError(f"clouds must hold one cloud per frame ({T}), got {len(self.clouds)}")
            clouds = []
            for t, c in enumerate(self.clouds):
                c = np.asarray(c, dtype=np.float64).reshape(-1, 3) if np.size(c) else np.zeros((0, 3))
                if not np.isfinite(c).all():
                    raise ObservationError(f"clouds[{t}] contains non-finite values (NaN/inf)")
                clouds.append(c)
            clouds = tuple(clouds)
        object.__setattr__(self, "points", np.where(vis[..., None], pts, 0.0))
        object.__setattr__(self, "visible", vis.copy())
        object.__setattr__(self, "controller_points", ctrl)
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "tracked_particles", idx)
        object.__setattr__(self, "clouds", clouds)

    @classmethod
    def from_object_flow(cls, flow, controller_points, *, tracked_particles=None, clouds=None):
        """From an ``physflow.flow.ObjectFlow`` (points, visible, fps) and the controller path."""
        return cls(points=flow.points, visible=flow.visible, controller_points=controller_points, fps=flow.fps,
                   tracked_particles=tracked_particles, clouds=clouds)

    @property
    def frame_count(self) -> int:
        return int(self.points.shape[0])

    def particle_index(self, particle_count: int) -> np.ndarray:
        """(K,) particle of each tracked point, checked against a model of ``particle_count`` particles."""
        K = self.points.shape[1]
        if self.tracked_particles is None:
            if K != particle_count:
                raise ObservationError(f"points track K = {K} points but the model has {particle_count} "
                                       "particles; pass tracked_particles to say which particle each point is")
            return np.arange(K)
        idx = self.tracked_particles
        if idx.min() < 0 or idx.max() >= particle_count:
            raise ObservationError(f"tracked_particles must lie in [0, {particle_count}), got "
                                   f"[{idx.min()}, {idx.max()}]")
        return idx

    def check_model(self, rest_positions: np.ndarray, controller_count: int, frame_dt: float) -> np.ndarray:
        """Check that this observation fits a model; returns the (K,) tracked particle indices."""
        idx = self.particle_index(len(rest_positions))
        C = self.controller_points.shape[1]
        if C != controller_count:
            raise ObservationError(f"controller_points has C = {C} points per frame but the model has "
                                   f"{controller_count} controllers")
        if abs(frame_dt * self.fps - 1.0) > 1e-6:
            raise ObservationError(f"observation fps {self.fps} does not match the model's frame rate "
                                   f"1/(dt·substeps) = {1.0 / frame_dt:.6g}")
        vis0 = self.visible[0]
        if vis0.any():
            gap = np.linalg.norm(self.points[0, vis0] - rest_positions[idx[vis0]], axis=1)
            if gap.max() > FIRST_FRAME_TOLERANCE:
                k = int(np.flatnonzero(vis0)[np.argmax(gap)])
                raise ObservationError(f"tracked point {k} is {gap.max():.3f} m from its particle {idx[k]} at "
                                       f"frame 0; the model's rest pose must be the first observed frame")
        return idx


def tracking_error(traj: np.ndarray, obs: MotionObservation, particle_index: np.ndarray,
                   frames: slice = slice(1, None)) -> float:
    """Mean distance [m] between simulated (T, N, 3) tracked particles and visible observed points."""
    vis = obs.visible[frames]
    if not vis.any():  # a cloud-only observation
        return 0.0
    sim = traj[frames][:, particle_index]
    d = np.linalg.norm(sim - obs.points[frames], axis=2)
    return float(d[vis].mean())


def chamfer_to_clouds(traj: np.ndarray, clouds, frames: slice = slice(1, None)) -> float:
    """Mean over frames of the mean distance [m] from each cloud point (``clouds``: one (M_t, 3)
    array a frame, empty ones skipped) to the nearest simulated particle of (T, N, 3) ``traj``."""
    from scipy.spatial import cKDTree

    total, count = 0.0, 0
    for t in range(len(traj))[frames]:
        if len(clouds[t]):
            total += float(cKDTree(traj[t]).query(clouds[t])[0].mean())
            count += 1
    return total / max(count, 1)


def chamfer_error(traj: np.ndarray, obs: MotionObservation, frames: slice = slice(1, None)) -> float:
    """Mean over frames of the mean distance [m] from observed cloud points to the nearest particle."""
    return 0.0 if obs.clouds is None else chamfer_to_clouds(traj, obs.clouds, frames)


def trajectory_loss(traj: np.ndarray, obs: MotionObservation, particle_index: np.ndarray,
                    weights: LossWeights = LossWeights()) -> float:
    """Stage-1 objective [m]: tracking error + chamfer weight · Chamfer error over frames 1..T−1."""
    loss = tracking_error(traj, obs, particle_index)
    if obs.clouds is not None and weights.chamfer > 0:
        loss += weights.chamfer * chamfer_error(traj, obs)
    return loss
