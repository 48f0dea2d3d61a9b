"""Bad input files for the bad-input tests, and a snapshot of a folder to prove nothing was written."""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np

from physflow.flow.types import ObjectFlow


def flow(kind: str = "rigid", frames: int = 8, points: int = 12) -> ObjectFlow:
    """A small valid flow: ``points`` keypoints moving 1 cm per frame along x."""
    rng = np.random.default_rng(0)
    start = rng.uniform(-0.03, 0.03, (points, 3)) + [0.0, 0.0, 0.05]
    pts = start[None] + np.arange(frames)[:, None, None] * np.array([0.01, 0.0, 0.0])
    return ObjectFlow(pts.astype(np.float32), np.ones((frames, points), bool), 8.0, "cup", kind)


def flow_arrays(kind: str = "rigid") -> dict:
    """The arrays ``ObjectFlow.save`` writes, to be spoiled one at a time."""
    f = flow(kind)
    return {"format_version": np.int64(1), "points": f.points, "visible": f.visible, "fps": np.float64(f.fps),
            "object_name": np.str_(f.object_name), "object_kind": np.str_(f.object_kind), "source": np.str_("test")}


def write_bad_flow(folder: Path, case: str) -> Path:
    """A flow file spoiled as ``case`` says, in ``folder``."""
    path = Path(folder) / "flow.npz"
    arrays = flow_arrays()
    if case == "truncated":
        flow().save(path)
        data = path.read_bytes()
        path.write_bytes(data[: len(data) // 2])
    elif case == "empty":
        path.write_bytes(b"")
    elif case == "text":
        path.write_text("points: not an array\n")
    elif case == "npy":
        with open(path, "wb") as fh:  # np.save would append .npy to the name
            np.save(fh, flow().points)
    elif case == "corrupt_member":
        flow().save(path)
        data = bytearray(path.read_bytes())
        at = data.find(b"points.npy") + 400  # inside the stored (uncompressed) points array
        data[at:at + 8] = b"\xff" * 8
        path.write_bytes(bytes(data))
    else:
        spoil = {
            "fps_array": ("fps", np.array([8.0, 8.0])),
            "fps_text": ("fps", np.str_("fast")),
            "version_99": ("format_version", np.int64(99)),
            "version_text": ("format_version", np.str_("1")),
            "version_array": ("format_version", np.array([1, 1])),
            "kind_unknown": ("object_kind", np.str_("liquid")),
            "nan_visible": ("points", np.where(np.arange(12)[None, :, None] == 3, np.nan, arrays["points"])),
        }
        if case == "missing_visible":
            del arrays["visible"]
        else:
            key, value = spoil[case]
            arrays[key] = value
        np.savez(path, **arrays)
    return path


def snapshot(root: Path) -> dict:
    """Every path under ``root`` with its size and modification time (files) or None (folders)."""
    out = {}
    for dirpath, dirnames, filenames in os.walk(root):
        for name in dirnames + filenames:
            p = Path(dirpath) / name
            st = p.lstat()
            out[str(p.relative_to(root))] = None if p.is_dir() and not p.is_symlink() else (st.st_size, st.st_mtime_ns)
    return out
