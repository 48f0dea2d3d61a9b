"""Run folders of an evaluation on disk: leftovers of dead processes, and folders sent as bytes.

A run folder is written through a hidden sibling (``.<name>.partial-<pid>``) renamed into
place, so a folder that exists is complete. A process killed mid-write leaves that sibling (or
a ``.<name>.old-<pid>`` being replaced); the evaluation removes those of processes that no
longer run on this machine. A trial run by a Ray worker comes back as (sub-folders, files as
bytes) and is written here the same way.
"""

from __future__ import annotations

import os
import re
import shutil
from pathlib import Path

SCRATCH_PREFIX = "physflow-trial-"  # a Ray worker's scratch folder: physflow-trial-<pid>-<random>
_LEFTOVER = re.compile(r"\..+\.(?:partial|old)-(\d+)")


def pid_alive(pid: int) -> bool:
    """Whether process ``pid`` runs on this machine (a zombie, dead but not yet reaped, does not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    try:
        state = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()[0]
    except (OSError, IndexError):
        return True
    return state not in ("Z", "X")


def clean_dead_partials(runs: Path) -> list[str]:
    """Remove the hidden partial / old run folders in ``runs`` of processes that died; their names."""
    removed = []
    if runs.is_dir():
        for path in sorted(runs.iterdir()):
            m = _LEFTOVER.fullmatch(path.name)
            if m and path.is_dir() and not pid_alive(int(m.group(1))):
                shutil.rmtree(path, ignore_errors=True)
                removed.append(path.name)
    return removed


def clean_dead_scratch(root: Path) -> None:
    """Remove the Ray workers' scratch folders under ``root`` whose process no longer runs."""
    if not root.is_dir():
        return
    for path in root.glob(f"{SCRATCH_PREFIX}*"):
        pid = path.name.removeprefix(SCRATCH_PREFIX).split("-", 1)[0]
        if pid.isdigit() and not pid_alive(int(pid)):
            shutil.rmtree(path, ignore_errors=True)


def read_folder(folder: Path) -> tuple[list[str], list[tuple[str, bytes]]]:
    """(sub-folders, (relative POSIX path, bytes) per file) of ``folder``, sorted."""
    dirs, files = [], []
    for path in sorted(folder.rglob("*")):
        rel = path.relative_to(folder).as_posix()
        if path.is_dir():
            dirs.append(rel)
        elif path.is_file():
            files.append((rel, path.read_bytes()))
    return dirs, files


def write_folder(final: Path, dirs: list[str], files: list) -> None:
    """Write ``dirs`` and ``files`` (as from :func:`read_folder`) as the folder ``final``, through a
    hidden sibling renamed into place; a folder already there (a trial being rerun) is replaced."""
    final.parent.mkdir(parents=True, exist_ok=True)
    tmp = final.parent / f".{final.name}.partial-{os.getpid()}"
    shutil.rmtree(tmp, ignore_errors=True)
    try:
        tmp.mkdir()
        for rel in dirs:
            (tmp / rel).mkdir(parents=True, exist_ok=True)
        for rel, data in files:
            if Path(rel).is_absolute() or ".." in Path(rel).parts:
                raise ValueError(f"{final.name}: refusing file {rel!r} outside the run folder")
            (tmp / rel).parent.mkdir(parents=True, exist_ok=True)
            (tmp / rel).write_bytes(data)
        old = None
        if final.exists():
            old = final.parent / f".{final.name}.old-{os.getpid()}"
            os.rename(final, old)
        os.rename(tmp, final)
        if old is not None:
            shutil.rmtree(old, ignore_errors=True)
    except BaseException:
        shutil.rmtree(tmp, ignore_errors=True)
        raise
