"""The executed robot motion of a run: joint trajectory, base pose and planned end-effector waypoints.

Saved as ``robot.npz`` in a run folder. The URDF is referenced so the viewer can draw the robot
with its meshes: as ``package://<python package>/<path inside it>`` (found again wherever that
package is installed, so a run folder copied to another machine still shows its robot; see
``package_urdf_path``), as a path relative to the file's folder, or as an absolute path.
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from physflow.files import open_versioned_npz

__all__ = ["ROBOT_TRAJECTORY_FORMAT_VERSION", "PACKAGE_SCHEME", "RobotTrajectory", "RobotTrajectoryFormatError",
           "package_urdf_path", "resolve_package_path"]

PACKAGE_SCHEME = "package://"

ROBOT_TRAJECTORY_FORMAT_VERSION = 1
_REQUIRED_KEYS = ("format_version", "robot_name", "urdf_path", "joint_names", "joint_positions", "fps",
                  "base_pose", "ee_waypoints")


class RobotTrajectoryFormatError(ValueError):
    """A robot trajectory array or file does not have the expected layout."""


def _check_poses(name: str, poses: np.ndarray, leading: tuple) -> np.ndarray:
    poses = np.asarray(poses, dtype=np.float64)
    if poses.shape != leading + (4, 4):
        raise RobotTrajectoryFormatError(f"{name}: expected shape {leading + (4, 4)}, got {poses.shape}")
    if not np.isfinite(poses).all():
        raise RobotTrajectoryFormatError(f"{name}: contains non-finite values")
    flat = poses.reshape(-1, 4, 4)
    rot = flat[:, :3, :3]
    ortho = np.abs(rot @ rot.transpose(0, 2, 1) - np.eye(3)).max(axis=(1, 2))
    det = np.linalg.det(rot)
    bottom = np.abs(flat[:, 3] - np.array([0.0, 0.0, 0.0, 1.0])).max(axis=1)
    bad = (ortho > 1e-4) | (np.abs(det - 1.0) > 1e-4) | (bottom > 1e-9)
    if bad.any():
        i = int(np.nonzero(bad)[0][0])
        raise RobotTrajectoryFormatError(
            f"{name}: pose {i} is not a rigid transform (rotation error {ortho[i]:.2e}, det {det[i]:.4f}, "
            f"last row {flat[i, 3].tolist()})")
    return poses


def _package_folder(package: str) -> Path | None:
    """The folder of the importable ``package`` (dotted name), or None if it is not installed."""
    import importlib.util

    try:
        spec = importlib.util.find_spec(package)
    except (ImportError, ValueError):
        return None
    if spec is None or not spec.submodule_search_locations:
        return None
    return Path(list(spec.submodule_search_locations)[0]).resolve()


def package_urdf_path(path: str | os.PathLike, packages) -> str:
    """``path`` as ``package://<package>/<relative path>`` for the first of ``packages`` (dotted
    Python package names) whose folder holds it; ``path`` unchanged if none does."""
    full = Path(path).resolve()
    for package in packages:
        folder = _package_folder(package)
        if folder is not None and full.is_relative_to(folder):
            return f"{PACKAGE_SCHEME}{package}/{full.relative_to(folder).as_posix()}"
    return str(path)


def resolve_package_path(reference: str) -> Path:
    """The file a ``package://<package>/<path>`` reference names in this installation; raises
    ValueError naming the package if it is not installed."""
    package, _, rest = reference[len(PACKAGE_SCHEME):].partition("/")
    folder = _package_folder(package)
    if folder is None:
        raise ValueError(f"{reference}: the Python package {package!r} is not installed here")
    return folder / rest


@dataclass(frozen=True)
class RobotTrajectory:
    """A robot's executed joint trajectory over T frames and its planned EE waypoints.

    Attributes:
        robot_name: e.g. ``"panda"`` or ``"spot_arm"``.
        urdf_path: the robot's URDF: ``package://<python package>/<path>``, a path relative to
            the folder of the saved file, or an absolute path.
        joint_names: (J,) URDF joint names, in the column order of ``joint_positions``.
        joint_positions: (T, J) float64 joint values [rad for revolute, m for prismatic].
        fps: frames per second (> 0).
        base_pose: (4, 4) world-from-robot-base transform [m].
        ee_waypoints: (W, 4, 4) planned world-from-end-effector poses [m] (W may be 0).
    """

    robot_name: str
    urdf_path: str
    joint_names: tuple[str, ...]
    joint_positions: np.ndarray
    fps: float
    base_pose: np.ndarray = field(default_factory=lambda: np.eye(4))
    ee_waypoints: np.ndarray = field(default_factory=lambda: np.zeros((0, 4, 4)))

    def __post_init__(self) -> None:
        if not isinstance(self.robot_name, str) or not self.robot_name:
            raise RobotTrajectoryFormatError(f"robot_name: expected a non-empty str, got {self.robot_name!r}")
        if not isinstance(self.urdf_path, (str, os.PathLike)) or not str(self.urdf_path):
            raise RobotTrajectoryFormatError(f"urdf_path: expected a non-empty path, got {self.urdf_path!r}")
        names = tuple(str(n) for n in np.asarray(self.joint_names).reshape(-1))
        if len(set(names)) != len(names):
            raise RobotTrajectoryFormatError(f"joint_names: contains duplicates: {names}")
        q = np.asarray(self.joint_positions)
        if q.ndim != 2 or q.shape[0] < 1 or q.shape[1] != len(names):
            raise RobotTrajectoryFormatError(
                f"joint_positions: expected shape (T>=1, {len(names)}) to match joint_names, got {q.shape}")
        if not np.issubdtype(q.dtype, np.number) or not np.isfinite(q).all():
            raise RobotTrajectoryFormatError("joint_positions: expected finite numbers")
        fps = float(self.fps)
        if not np.isfinite(fps) or fps <= 0:
            raise RobotTrajectoryFormatError(f"fps: expected a positive number, got {self.fps!r}")
        waypoints = np.asarray(self.ee_waypoints, dtype=np.float64)
        if waypoints.size == 0:
            waypoints = waypoints.reshape(0, 4, 4)
        if waypoints.ndim != 3:
            raise RobotTrajectoryFormatError(f"ee_waypoints: expected shape (W, 4, 4), got {waypoints.shape}")
        waypoints = _check_poses("ee_waypoints", waypoints, (waypoints.shape[0],))
        base = _check_poses("base_pose", self.base_pose, ())
        for name, arr in (("joint_positions", q.astype(np.float64, copy=True)), ("base_pose", base.copy()),
                          ("ee_waypoints", waypoints.copy())):
            arr.setflags(write=False)
            object.__setattr__(self, name, arr)
        object.__setattr__(self, "joint_names", names)
        object.__setattr__(self, "urdf_path", str(self.urdf_path))
        object.__setattr__(self, "fps", fps)

    @property
    def frame_count(self) -> int:
        """T."""
        return int(self.joint_positions.shape[0])

    @property
    def duration(self) -> float:
        """Seconds from the first to the last frame."""
        return (self.frame_count - 1) / self.fps

    def resolved_urdf(self, relative_to: str | os.PathLike | None = None) -> Path:
        """The URDF's path here: a ``package://`` one found in the installed package, a relative
        one taken from ``relative_to`` (the saved file's folder)."""
        if self.urdf_path.startswith(PACKAGE_SCHEME):
            return resolve_package_path(self.urdf_path)
        path = Path(self.urdf_path).expanduser()
        if not path.is_absolute() and relative_to is not None:
            path = Path(relative_to) / path
        return path

    def save(self, path: str | os.PathLike) -> Path:
        """Write to ``path`` (.npz) atomically (temp file + rename)."""
        from physflow.files import write_npz_atomic

        return write_npz_atomic(path, {
            "format_version": np.int64(ROBOT_TRAJECTORY_FORMAT_VERSION),
            "robot_name": np.str_(self.robot_name),
            "urdf_path": np.str_(self.urdf_path),
            "joint_names": np.array(self.joint_names, dtype=np.str_).reshape(-1),
            "joint_positions": self.joint_positions,
            "fps": np.float64(self.fps),
            "base_pose": self.base_pose,
            "ee_waypoints": self.ee_waypoints,
        })

    @classmethod
    def load(cls, path: str | os.PathLike) -> "RobotTrajectory":
        """Read a file written by :meth:`save`; raises RobotTrajectoryFormatError naming the bad key."""
        with open_versioned_npz(path, what="RobotTrajectory", required=_REQUIRED_KEYS,
                                version=ROBOT_TRAJECTORY_FORMAT_VERSION, error=RobotTrajectoryFormatError) as data:
            try:
                return cls(
                    robot_name=str(data["robot_name"]), urdf_path=str(data["urdf_path"]),
                    joint_names=tuple(data["joint_names"].tolist()), joint_positions=data["joint_positions"],
                    fps=float(data["fps"]), base_pose=data["base_pose"], ee_waypoints=data["ee_waypoints"],
                )
            except RobotTrajectoryFormatError as err:
                raise RobotTrajectoryFormatError(f"{path}: {err}") from None
