"""Exploratory interactions with the rope before the task: what identification fits (PhysTwin's
recorded interactions, made by the robot itself).

A probe grasps one end of the perceived rope (``ManiSkillRopePlant.grasp_at``), moves the pinch
point along ``waypoints`` — piecewise-linear displacements in the end's frame (along the rope's
outward axis, across it, up) — one control step a frame, lowers it back, and releases. Every
frame records what a robot has: the pinch point's pose (from its kinematics) and the three depth
sensors' clouds (``PerceivedRope.last_clouds``), plus the perceived state. ``witness``, given by an
evaluation (never by a planner), records the plant's truth beside them for scoring predictions.
Units: m, s.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

__all__ = ["TRAIN_PROBE", "HELDOUT_PROBE", "ProbeMissed", "ProbeRecord", "probe_path", "run_probe"]

# (time [s], (out along the rope's axis, across it, up) [m]) from the grasp; held after the last
TRAIN_PROBE = ((0.0, (0.0, 0.0, 0.0)), (0.4, (0.0, 0.0, 0.04)), (0.9, (0.0, 0.05, 0.04)), (1.2, (0.0, 0.05, 0.04)),
               (1.7, (0.0, 0.0, 0.04)), (2.0, (0.0, 0.0, 0.004)), (2.2, (0.0, 0.0, 0.004)))
HELDOUT_PROBE = ((0.0, (0.0, 0.0, 0.0)), (0.5, (0.03, 0.0, 0.05)), (1.0, (0.03, -0.05, 0.05)),
                 (1.5, (0.03, -0.05, 0.05)), (2.2, (0.0, 0.0, 0.05)), (2.7, (0.0, 0.0, 0.004)),
                 (3.0, (0.0, 0.0, 0.004)))


class ProbeMissed(RuntimeError):
    """The probe's grasp closed on no particle of the perceived rope (its end estimated off)."""


@dataclass
class ProbeRecord:
    """One probe, frame 0 the grasp (the rope at rest), one frame per control step.

    Attributes:
        fps: frames per second (the env's control frequency).
        grips: (T, 4, 4) the pinch point's world pose [m] each frame.
        clouds: T lists of the sensors' (M_i, 3) clouds [m].
        estimates: (T, N, 3) the perceived twin particles [m].
        end: the rope end held (0 or count − 1 of the centreline).
        truth: (T, P, 3) the plant's particles [m] when an evaluation's ``witness`` recorded them.
    """

    fps: float
    grips: np.ndarray
    clouds: list
    estimates: np.ndarray
    end: int
    truth: np.ndarray | None = field(default=None, repr=False)

    @property
    def frame_count(self) -> int:
        return len(self.grips)

    @property
    def duration(self) -> float:
        return (self.frame_count - 1) / self.fps

    def fused_clouds(self) -> tuple:
        """One (M, 3) cloud a frame: the sensors' clouds joined."""
        return tuple(np.concatenate(c) if len(c) else np.zeros((0, 3)) for c in self.clouds)


def probe_path(waypoints, frame_count: int, fps: float) -> np.ndarray:
    """(frame_count, 3) displacements [m] in the end's frame, linear between ``waypoints``."""
    times = np.array([w[0] for w in waypoints], dtype=np.float64)
    disp = np.array([w[1] for w in waypoints], dtype=np.float64)
    t = np.arange(int(frame_count)) / float(fps)
    return np.stack([np.interp(t, times, disp[:, a]) for a in range(3)], axis=1)


def _end_frame(points: np.ndarray, end: int) -> np.ndarray:
    """(3,3) rows: the rope's outward axis at ``end`` (horizontal), across it, up."""
    inner = points[min(5, len(points) - 1)] if end == 0 else points[max(len(points) - 6, 0)]
    out = points[end, :2] - inner[:2]
    out = out / max(np.linalg.norm(out), 1e-9)
    return np.array([[out[0], out[1], 0.0], [-out[1], out[0], 0.0], [0.0, 0.0, 1.0]])


def run_probe(plant, perceived, waypoints, *, end: int | None = None, witness=None) -> ProbeRecord:
    """Grasp an end, follow ``waypoints``, lower and release; returns the ``ProbeRecord``.

    plant: the run's ``ManiSkillRopePlant`` built with ``perceived`` (a ``PerceivedRope``);
    end: the centreline end to hold (None: the one nearer the gripper now); witness: an
    evaluation's callable returning the plant's truth (P, 3) each frame, or None.
    """
    points = perceived.centreline()
    if end is None:
        grip = plant.grip_point()
        end = 0 if np.linalg.norm(points[0] - grip) <= np.linalg.norm(points[-1] - grip) else len(points) - 1
    frame = _end_frame(points, end)
    driver = plant.driver
    outer = driver.on_step

    def estimate(env):  # every control step: the estimate follows the release and climb too
        if outer is not None:
            outer(env)
        perceived.update(driver.closed)

    driver.on_step = estimate
    try:
        record = _probe(plant, perceived, waypoints, end, frame, witness)
    finally:
        driver.on_step = outer
    perceived.update(False)
    return record


def _probe(plant, perceived, waypoints, end: int, frame: np.ndarray, witness) -> ProbeRecord:
    points = perceived.centreline()
    if plant.grasp_at(points[end]) == 0:
        raise ProbeMissed(f"rope probe: the gripper closed on no particle at the rope's end {end}")
    fps = float(plant.u.control_freq)
    duration = max(w[0] for w in waypoints)
    path = probe_path(waypoints, int(round(duration * fps)) + 1, fps) @ frame
    start = plant.grip_point()
    grips, clouds, estimates, truth = [], [], [], []

    def record():
        grips.append(plant.u.grip_matrix().copy())
        clouds.append([np.asarray(c, dtype=np.float64) for c in perceived.last_clouds])
        estimates.append(perceived.positions.copy())
        if witness is not None:
            truth.append(np.asarray(witness(), dtype=np.float64).copy())

    record()
    for target in path[1:]:
        plant.driver.step_toward(plant._tcp_for_grip(start + target), plant.rotation)
        record()
    plant.release()
    return ProbeRecord(fps, np.array(grips), clouds, np.array(estimates), int(end),
                       np.array(truth) if witness is not None else None)
