"""Import (and export) the outputs of external models: TAPIP3D tracks, videos, depth, masks.

Layouts are checked, never guessed: a TAPIP3D file whose ``coords`` are point-major
``(N, T, 3)`` or in the camera frame raises :class:`FlowFormatError` saying so, unless the
caller states that layout (``layout="point-major"``, ``frame="camera"``), in which case it is
converted — and a statement the data contradicts is an error too.
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from physflow.flow.geometry import project, transform_points
from physflow.files import write_npz_atomic
from physflow.flow.types import FlowFormatError, Tracks3D

TAPIP3D_KEYS = ("coords", "visibs", "intrinsics", "extrinsics", "query_points")
VISIBILITY_THRESHOLD = 0.9  # TAPIP3D's visibility cut when visibs are probabilities
_FRAME_PLAUSIBLE = 0.9  # fraction of visible points that must project into the image
_IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp")


def _require(data, path: Path, keys) -> None:
    missing = [k for k in keys if k not in data.files]
    if missing:
        raise FlowFormatError(f"{path}: missing keys {missing} (has {sorted(data.files)})")


def _check_layout(coords: np.ndarray, visibs: np.ndarray, t: int, n: int, queries: np.ndarray,
                  layout: str, path: Path) -> tuple[np.ndarray, np.ndarray]:
    """Return coords (T,N,3) and visibs (T,N), checking the stated layout against the shapes."""
    if layout not in ("time-major", "point-major"):
        raise ValueError(f"layout: expected 'time-major' or 'point-major', got {layout!r}")
    time_major, point_major = (t, n, 3), (n, t, 3)
    if coords.shape not in (time_major, point_major):
        raise FlowFormatError(
            f"{path}: coords has shape {coords.shape}; with T={t} (from intrinsics/extrinsics) and "
            f"N={n} (from query_points) expected {time_major} (time-major)"
        )
    if visibs.shape != coords.shape[:2]:
        raise FlowFormatError(f"{path}: visibs has shape {visibs.shape}, coords {coords.shape}")
    if t != n:
        found = "time-major" if coords.shape == time_major else "point-major"
    else:  # shapes cannot tell: the query points sit on their own track at their query frame
        tq = np.clip(queries[:, 0].round().astype(int), 0, t - 1)
        idx = np.arange(n)
        err_tm = np.nanmedian(np.linalg.norm(coords[tq, idx] - queries[:, 1:], axis=1))
        err_pm = np.nanmedian(np.linalg.norm(coords[idx, tq] - queries[:, 1:], axis=1))
        found = layout if abs(err_tm - err_pm) < 1e-6 else ("time-major" if err_tm < err_pm else "point-major")
    if found != layout:
        raise FlowFormatError(
            f"{path}: coords look {found} {coords.shape} but layout={layout!r} was stated "
            f"(T={t}, N={n}); pass layout={found!r} if that is what the file holds"
        )
    if layout == "point-major":
        return np.swapaxes(coords, 0, 1), np.swapaxes(visibs, 0, 1)
    return coords, visibs


def _in_view_fraction(points_cam: np.ndarray, intrinsics: np.ndarray, image_size) -> float:
    """Fraction of camera-frame points (M, 3) in front of the camera and inside the image."""
    h, w = image_size
    z = points_cam[:, 2]
    front = z > 1e-3
    if not front.any():
        return 0.0
    px, _ = project(points_cam, intrinsics, np.eye(4))
    inside = front & (px[:, 0] > -0.5) & (px[:, 0] < w - 0.5) & (px[:, 1] > -0.5) & (px[:, 1] < h - 0.5)
    return float(inside.mean())


def _check_frame(coords, visible, intrinsics, extrinsics, frame: str, image_size, path: Path):
    """Return world-frame coords, checking that the stated frame fits the data."""
    if frame not in ("world", "camera"):
        raise ValueError(f"frame: expected 'world' or 'camera', got {frame!r}")
    if image_size is None:  # no video given: the principal point sits near the image centre
        image_size = (2.0 * float(intrinsics[0, 1, 2]), 2.0 * float(intrinsics[0, 0, 2]))
    fit_world, fit_camera, count = 0.0, 0.0, 0
    for t in range(coords.shape[0]):
        pts = coords[t][visible[t]]
        if len(pts) == 0:
            continue
        fit_world += _in_view_fraction(transform_points(extrinsics[t], pts), intrinsics[t], image_size) * len(pts)
        fit_camera += _in_view_fraction(pts, intrinsics[t], image_size) * len(pts)
        count += len(pts)
    if count == 0:
        raise FlowFormatError(f"{path}: no visible track point in any frame")
    fit_world, fit_camera = fit_world / count, fit_camera / count
    fits = {"world": fit_world, "camera": fit_camera}
    if fits[frame] < _FRAME_PLAUSIBLE:
        other = "camera" if frame == "world" else "world"
        hint = (f"; they fit the {other} frame ({fits[other]:.0%}): pass frame={other!r}"
                if fits[other] >= _FRAME_PLAUSIBLE else "; they fit neither frame (check the extrinsics)")
        raise FlowFormatError(
            f"{path}: only {fits[frame]:.0%} of visible coords project into the image when read in "
            f"the {frame} frame with extrinsics as world-to-camera{hint}"
        )
    if frame == "world":
        return coords
    world = np.empty_like(coords)
    for t in range(coords.shape[0]):
        world[t] = transform_points(np.linalg.inv(extrinsics[t]), coords[t])
    return world


def load_tapip3d(path: str | os.PathLike, *, fps: float, layout: str = "time-major",
                 frame: str = "world", image_size: tuple[int, int] | None = None) -> Tracks3D:
    """Read a TAPIP3D-style tracks .npz into world-frame :class:`Tracks3D`.

    Keys: ``coords (T,N,3)`` [m], ``visibs (T,N)`` bool or probability (>= 0.9 visible),
    ``intrinsics (T,3,3)``, ``extrinsics (T,4,4)`` world-to-camera, ``query_points (N,4)``
    ``[t, X, Y, Z]``. ``image_size`` (height, width) sharpens the frame check.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"load_tapip3d: no file {path}")
    with np.load(path, allow_pickle=False) as data:
        return tapip3d_tracks(data, path, fps=fps, layout=layout, frame=frame, image_size=image_size)


def tapip3d_tracks(data, where, *, fps: float, layout: str = "time-major", frame: str = "world",
                   image_size: tuple[int, int] | None = None) -> Tracks3D:
    """:func:`load_tapip3d` on an opened .npz ``data`` (``where`` names it in errors)."""
    _require(data, where, TAPIP3D_KEYS)
    coords = np.asarray(data["coords"], dtype=np.float64)
    visibs = np.asarray(data["visibs"])
    intr = np.asarray(data["intrinsics"], dtype=np.float64)
    extr = np.asarray(data["extrinsics"], dtype=np.float64)
    queries = np.asarray(data["query_points"], dtype=np.float64)
    path = where  # the messages below name it
    if intr.ndim != 3 or intr.shape[1:] != (3, 3):
        raise FlowFormatError(f"{path}: intrinsics has shape {intr.shape}, expected (T, 3, 3)")
    if extr.ndim != 3 or extr.shape[1:] != (4, 4):
        raise FlowFormatError(f"{path}: extrinsics has shape {extr.shape}, expected (T, 4, 4)")
    if intr.shape[0] != extr.shape[0]:
        raise FlowFormatError(f"{path}: intrinsics has {intr.shape[0]} frames, extrinsics {extr.shape[0]}")
    if queries.ndim != 2 or queries.shape[1] != 4:
        raise FlowFormatError(f"{path}: query_points has shape {queries.shape}, expected (N, 4)")
    t, n = intr.shape[0], queries.shape[0]
    coords, visibs = _check_layout(coords, visibs, t, n, queries, layout, path)
    visible = visibs >= VISIBILITY_THRESHOLD if visibs.dtype != np.bool_ else visibs.copy()
    bad = visible & ~np.isfinite(coords).all(axis=2)
    if bad.any():
        tb, nb = np.argwhere(bad)[0]
        raise FlowFormatError(
            f"{path}: coords has {int(bad.sum())} non-finite visible entries (first: frame {tb}, track {nb})"
        )
    world = _check_frame(coords, visible, intr, extr, frame, image_size, path)
    pixels = np.stack([project(world[i], intr[i], extr[i])[0] for i in range(t)])
    return Tracks3D(points=world, visible=visible, pixels=pixels, fps=fps)


def save_tapip3d(path: str | os.PathLike, tracks: Tracks3D, intrinsics: np.ndarray,
                 world_to_camera: np.ndarray) -> Path:
    """Write ``tracks`` in TAPIP3D's layout (time-major, world frame, per-frame cameras)."""
    t, n = tracks.frame_count, tracks.track_count
    intr = np.broadcast_to(np.asarray(intrinsics, dtype=np.float64), (t, 3, 3))
    extr = np.broadcast_to(np.asarray(world_to_camera, dtype=np.float64), (t, 4, 4))
    first = tracks.visible.argmax(axis=0)  # first visible frame of each track
    queries = np.concatenate([first[:, None], tracks.points[first, np.arange(n)]], axis=1)
    return write_npz_atomic(path, {
        "coords": tracks.points, "visibs": tracks.visible, "intrinsics": np.ascontiguousarray(intr),
        "extrinsics": np.ascontiguousarray(extr), "query_points": queries.astype(np.float32),
    })


def load_video(path: str | os.PathLike) -> np.ndarray:
    """Read a video file (mp4, ...) or a folder of frames (sorted by name) as (T, H, W, 3) uint8."""
    import imageio.v3 as iio

    path = Path(path)
    if path.is_dir():
        files = sorted(p for p in path.iterdir() if p.suffix.lower() in _IMAGE_EXTS)
        if not files:
            raise FlowFormatError(f"{path}: no image files ({', '.join(_IMAGE_EXTS)}) in the folder")
        frames = [np.asarray(iio.imread(f)) for f in files]
        for f, img in zip(files, frames):
            if img.shape[:2] != frames[0].shape[:2]:
                raise FlowFormatError(f"{f}: frame size {img.shape[:2]} differs from {files[0].name} {frames[0].shape[:2]}")
    elif path.is_file():
        frames = list(iio.imiter(path))
        if not frames:
            raise FlowFormatError(f"{path}: the video has no frames")
    else:
        raise FileNotFoundError(f"load_video: no file or folder {path}")
    video = np.stack([_to_rgb(f, path) for f in frames])
    return video


def _to_rgb(img: np.ndarray, path: Path) -> np.ndarray:
    if img.ndim == 2:
        img = np.repeat(img[..., None], 3, axis=2)
    if img.ndim != 3 or img.shape[2] not in (3, 4):
        raise FlowFormatError(f"{path}: frames have shape {img.shape}, expected (H, W, 3) RGB")
    if img.dtype != np.uint8:
        raise FlowFormatError(f"{path}: frames have dtype {img.dtype}, expected uint8")
    return img[..., :3]


def _load_stack(path, keys, what: str, frame_count, image_size) -> np.ndarray:
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what}: no file {path}")
    with np.load(path, allow_pickle=False) as data:
        key = next((k for k in keys if k in data.files), None)
        if key is None:
            raise FlowFormatError(f"{path}: expected one of the keys {list(keys)}, has {sorted(data.files)}")
        arr = np.asarray(data[key])
    if arr.ndim != 3:
        raise FlowFormatError(f"{path}: {key} has shape {arr.shape}, expected (T, H, W)")
    if frame_count is not None and arr.shape[0] != frame_count:
        raise FlowFormatError(f"{path}: {key} has {arr.shape[0]} frames, the video has {frame_count}")
    if image_size is not None and arr.shape[1:] != tuple(image_size):
        raise FlowFormatError(f"{path}: {key} frames are {arr.shape[1:]}, the video's are {tuple(image_size)}")
    return arr


def load_depth_npz(path, *, frame_count: int | None = None, image_size=None) -> np.ndarray:
    """Read depth maps (key ``depth`` or ``depths``, (T,H,W) metres) as float32, 0 = invalid."""
    return valid_depth(_load_stack(path, ("depth", "depths"), "load_depth_npz", frame_count, image_size), path)


def valid_depth(depth: np.ndarray, where, what: str = "depth") -> np.ndarray:
    """``depth`` [m] as float32 with 0 where it is negative or non-finite; a ``FlowFormatError``
    naming ``where`` and ``what`` if it is not numeric or no value is valid."""
    if not np.issubdtype(depth.dtype, np.number):
        raise FlowFormatError(f"{where}: {what} has dtype {depth.dtype}, expected numbers in metres")
    out = depth.astype(np.float32)
    out[~np.isfinite(out) | (out < 0)] = 0.0
    if not (out > 0).any():
        raise FlowFormatError(f"{where}: every {what} value is invalid (0, negative or non-finite)")
    return out


def load_masks_npz(path, *, frame_count: int | None = None, image_size=None) -> np.ndarray:
    """Read object masks (key ``masks`` or ``mask``, (T,H,W), nonzero = object) as bool."""
    masks = _load_stack(path, ("masks", "mask"), "load_masks_npz", frame_count, image_size)
    return masks.astype(bool)


def save_depth_npz(path, depth: np.ndarray) -> Path:
    """Write (T,H,W) depth [m] atomically under the key ``depth``."""
    return write_npz_atomic(path, {"depth": np.asarray(depth, dtype=np.float32)})


def save_masks_npz(path, masks: np.ndarray) -> Path:
    """Write (T,H,W) bool masks atomically under the key ``masks``."""
    return write_npz_atomic(path, {"masks": np.asarray(masks, dtype=bool)})
