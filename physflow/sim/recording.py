"""Recorded spring-mass trajectories: particle positions over frames, saved as ``.npz``.

A ``SpringMassTrajectory`` is what the viewer draws and what a run folder keeps as ``sim.npz``.
A single saved state is a trajectory of one frame. Files carry a format version; loading checks
every field and names the bad one.
"""

from __future__ import annotations

import os
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from physflow.files import open_versioned_npz

__all__ = ["SIM_TRAJECTORY_FORMAT_VERSION", "SpringMassTrajectory", "TrajectoryFormatError", "TrajectoryRecorder",
           "save_state"]

SIM_TRAJECTORY_FORMAT_VERSION = 1
_REQUIRED_KEYS = ("format_version", "particle_q", "spring_indices", "fps")


class TrajectoryFormatError(ValueError):
    """A spring-mass trajectory array or file does not have the expected layout."""


def _readonly(arr: np.ndarray) -> np.ndarray:
    arr.setflags(write=False)
    return arr


@dataclass(frozen=True)
class SpringMassTrajectory:
    """Positions of one spring-mass world over T frames.

    Attributes:
        particle_q: (T, N, 3) float32 particle positions [m], world frame.
        spring_indices: (S, 2) int32 particle pairs joined by a spring (S may be 0).
        fps: frames per second (> 0); frame t is at t / fps seconds.
        controller_q: (T, C, 3) float32 controller-point positions [m] (C may be 0).
        label: free text, e.g. the object's name.
    """

    particle_q: np.ndarray
    spring_indices: np.ndarray
    fps: float
    controller_q: np.ndarray | None = None
    label: str = ""

    def __post_init__(self) -> None:
        q = np.asarray(self.particle_q)
        if q.ndim != 3 or q.shape[2] != 3 or q.shape[0] < 1 or q.shape[1] < 1:
            raise TrajectoryFormatError(f"particle_q: expected shape (T>=1, N>=1, 3), got {q.shape}")
        if not np.issubdtype(q.dtype, np.floating):
            raise TrajectoryFormatError(f"particle_q: expected a float array, got dtype {q.dtype}")
        bad = ~np.isfinite(q).all(axis=2)
        if bad.any():
            t, i = np.argwhere(bad)[0]
            raise TrajectoryFormatError(
                f"particle_q: {int(bad.sum())} non-finite positions (first frame {t}, particle {i})")
        springs = np.asarray(self.spring_indices)
        if springs.size == 0:
            springs = springs.reshape(0, 2)
        if springs.ndim != 2 or springs.shape[1] != 2 or not np.issubdtype(springs.dtype, np.integer):
            raise TrajectoryFormatError(
                f"spring_indices: expected an integer (S, 2) array, got {springs.dtype} {springs.shape}")
        n = q.shape[1]
        out = (springs < 0) | (springs >= n)
        if out.any():
            row = int(np.argwhere(out)[0, 0])
            raise TrajectoryFormatError(
                f"spring_indices: row {row} = {springs[row].tolist()} is outside the {n} particles")
        if (springs[:, 0] == springs[:, 1]).any():
            row = int(np.nonzero(springs[:, 0] == springs[:, 1])[0][0])
            raise TrajectoryFormatError(f"spring_indices: row {row} joins particle {springs[row, 0]} to itself")
        fps = float(self.fps)
        if not np.isfinite(fps) or fps <= 0:
            raise TrajectoryFormatError(f"fps: expected a positive number, got {self.fps!r}")
        cq = np.zeros((q.shape[0], 0, 3), np.float32) if self.controller_q is None else np.asarray(self.controller_q)
        if cq.size == 0:
            cq = np.zeros((q.shape[0], 0, 3), np.float32)
        if cq.ndim != 3 or cq.shape[0] != q.shape[0] or cq.shape[2] != 3:
            raise TrajectoryFormatError(
                f"controller_q: expected shape ({q.shape[0]}, C, 3) to match particle_q, got {cq.shape}")
        if not np.isfinite(cq).all():
            raise TrajectoryFormatError("controller_q: contains non-finite positions")
        object.__setattr__(self, "particle_q", _readonly(q.astype(np.float32, copy=True)))
        object.__setattr__(self, "spring_indices", _readonly(springs.astype(np.int32, copy=True)))
        object.__setattr__(self, "controller_q", _readonly(cq.astype(np.float32, copy=True)))
        object.__setattr__(self, "fps", fps)
        object.__setattr__(self, "label", str(self.label))

    @property
    def frame_count(self) -> int:
        """T."""
        return int(self.particle_q.shape[0])

    @property
    def particle_count(self) -> int:
        """N."""
        return int(self.particle_q.shape[1])

    @property
    def spring_count(self) -> int:
        """S."""
        return int(self.spring_indices.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.frame_count - 1) / self.fps

    def spring_segments(self, frame: int) -> np.ndarray:
        """(S, 2, 3) float32 end points [m] of every spring in ``frame``."""
        return self.particle_q[frame][self.spring_indices]

    def save(self, path: str | os.PathLike) -> Path:
        """Write to ``path`` (.npz) atomically (temp file + rename)."""
        from physflow.files import write_npz_atomic

        return write_npz_atomic(path, {
            "format_version": np.int64(SIM_TRAJECTORY_FORMAT_VERSION),
            "particle_q": self.particle_q,
            "spring_indices": self.spring_indices,
            "fps": np.float64(self.fps),
            "controller_q": self.controller_q,
            "label": np.str_(self.label),
        })

    @classmethod
    def load(cls, path: str | os.PathLike) -> "SpringMassTrajectory":
        """Read a file written by :meth:`save`; raises TrajectoryFormatError naming the bad key."""
        with open_versioned_npz(path, what="SpringMassTrajectory", required=_REQUIRED_KEYS,
                                version=SIM_TRAJECTORY_FORMAT_VERSION, error=TrajectoryFormatError) as data:
            try:
                return cls(
                    particle_q=data["particle_q"], spring_indices=data["spring_indices"], fps=float(data["fps"]),
                    controller_q=data["controller_q"] if "controller_q" in data.files else None,
                    label=str(data["label"]) if "label" in data.files else "",
                )
            except TrajectoryFormatError as err:
                raise TrajectoryFormatError(f"{path}: {err}") from None


class TrajectoryRecorder:
    """Collects frames of one world of a ``SpringMassModel`` while it is simulated.

    ``record(state)`` after each ``Solver.simulate(state, control, frames=1)``; ``trajectory()``
    returns the ``SpringMassTrajectory``. ``fps`` defaults to 1 / ``params.frame_dt``.
    """

    def __init__(self, model, *, world: int = 0, fps: float | None = None, label: str = ""):
        if not 0 <= world < model.world_count:
            raise ValueError(f"world {world} does not exist (model has {model.world_count})")
        self.model = model
        self.world = int(world)
        self.fps = 1.0 / model.params.frame_dt if fps is None else float(fps)
        self.label = label
        self._springs = model.spring_indices.numpy().reshape(-1, 2).copy()
        self._frames: list[np.ndarray] = []
        self._controllers: list[np.ndarray] = []

    @property
    def frame_count(self) -> int:
        return len(self._frames)

    def record(self, state) -> None:
        """Append the positions of ``state`` (a ``State`` of this model)."""
        if state.model is not self.model:
            raise ValueError("TrajectoryRecorder.record: the state belongs to another model")
        self._frames.append(state.positions()[self.world].astype(np.float32))
        self._controllers.append(state.controller_positions()[self.world].astype(np.float32))

    def trajectory(self) -> SpringMassTrajectory:
        """The frames recorded so far (at least one)."""
        if not self._frames:
            raise ValueError("TrajectoryRecorder.trajectory: no frame recorded yet")
        return SpringMassTrajectory(np.stack(self._frames), self._springs, self.fps,
                                    controller_q=np.stack(self._controllers), label=self.label)


def save_state(path: str | os.PathLike, state, *, world: int = 0, label: str = "") -> Path:
    """Save one ``State`` (one world) as a one-frame trajectory file the viewer opens."""
    recorder = TrajectoryRecorder(state.model, world=world, label=label)
    recorder.record(state)
    return recorder.trajectory().save(path)
