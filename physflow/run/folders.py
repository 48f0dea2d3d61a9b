"""Where a run is written, and what ``physflow run`` may replace there.

A run is built in a hidden sibling ``.<name>.partial-<pid>`` and renamed to its folder at the
end (``swap_into_place``), so the folder is complete or absent. The rules for the target folder
(``check_run_folder``), checked before the env is built and again at the swap:

* absent, or an empty folder: written;
* a physflow run folder (its ``results.json`` carries ``layout_version``, and it holds only
  files a run writes): replaced only with ``force``; the old run is removed after the new one
  is in place;
* anything else (a file, a symbolic link, a folder holding other files, the working directory
  or a folder above it): refused with ``RunFolderError``; physflow deletes nothing there.

``clean_stale_partials`` removes the partial (and moved-aside ``.old-<pid>``) folders that
killed runs left beside a run folder, once their process is gone.
"""

from __future__ import annotations

import json
import os
import re
import shutil
from pathlib import Path

from physflow.viz.run_files import FLOWS_DIR, RESULTS_FILE, ROBOT_FILE, SCENE_FILE, SIM_FILE

__all__ = ["RunFolderError", "RUN_ENTRIES", "check_run_folder", "is_run_folder", "partial_folder",
           "clean_stale_partials", "swap_into_place"]

# every name a run writes at the top of its folder
RUN_ENTRIES = frozenset({RESULTS_FILE, SCENE_FILE, FLOWS_DIR, SIM_FILE, ROBOT_FILE, "images", "plots", "video.mp4"})
_LEFTOVER = re.compile(r"^\.(?P<name>.+)\.(?:partial|old)-(?P<pid>\d+)$")


class RunFolderError(ValueError):
    """The run folder cannot be written or replaced (the message names the path and why)."""


def is_run_folder(path: Path) -> bool:
    """True if ``path`` is a folder a physflow run wrote: a ``results.json`` with a
    ``layout_version`` and nothing but the names a run writes (``RUN_ENTRIES``)."""
    path = Path(path)
    if path.is_symlink() or not path.is_dir():
        return False
    try:
        results = json.loads((path / RESULTS_FILE).read_text())
    except (OSError, UnicodeDecodeError, json.JSONDecodeError):
        return False
    if not isinstance(results, dict) or "layout_version" not in results:
        return False
    return all(entry.name in RUN_ENTRIES for entry in path.iterdir())


def _foreign_entries(path: Path) -> list[str]:
    return sorted(e.name for e in path.iterdir() if e.name not in RUN_ENTRIES)


def check_run_folder(final: Path, *, force: bool = False) -> None:
    """Raise ``RunFolderError`` unless a run may be written to ``final`` (see the module rules)."""
    final = Path(final)
    absolute = Path(os.path.abspath(final))  # ".." folded, links kept (a link is refused below)
    cwd = Path(os.path.abspath(Path.cwd()))
    if absolute == cwd or absolute in cwd.parents:
        raise RunFolderError(f"{final}: is the working directory or a folder above it; a run needs a folder "
                             "of its own (e.g. --out out/my_run)")
    if final.is_symlink():
        raise RunFolderError(f"{final}: is a symbolic link; physflow does not replace it (choose another --out)")
    if final.exists() and not final.is_dir():
        raise RunFolderError(f"{final}: is a file, not a folder; physflow does not replace it (choose another --out)")
    for parent in absolute.parents:
        if parent.exists():
            if not parent.is_dir():
                raise RunFolderError(f"{final}: cannot be created: {parent} is a file")
            if not os.access(parent, os.W_OK | os.X_OK):
                raise RunFolderError(f"{final}: cannot be created: no write permission in {parent}")
            break
    if not final.is_dir() or not any(final.iterdir()):
        return
    if is_run_folder(final):
        if not force:
            raise RunFolderError(f"{final}: holds an earlier run; pass --force to replace it, or choose another --out")
        return
    foreign = _foreign_entries(final)
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        what = f"holds {len(foreign)} entries physflow did not write ({shown})"
    else:
        what = "is not a complete physflow run (no results.json with a layout_version)"
    raise RunFolderError(f"{final}: {what}; physflow replaces only its own run folders (choose another --out)")


def partial_folder(final: Path, pid: int | None = None) -> Path:
    """The hidden sibling a run of process ``pid`` (default: this one) is built in."""
    final = Path(final)
    return final.parent / f".{final.name}.partial-{os.getpid() if pid is None else int(pid)}"


def _alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:  # another user's process
        return True
    return True


def clean_stale_partials(parent: Path) -> list[Path]:
    """Remove the ``.<name>.partial-<pid>`` / ``.<name>.old-<pid>`` folders in ``parent`` whose
    process is no longer alive (a run killed before its swap); returns the removed paths."""
    parent = Path(parent)
    removed = []
    if not parent.is_dir():
        return removed
    for entry in parent.iterdir():
        m = _LEFTOVER.match(entry.name)
        if m is None or entry.is_symlink() or not entry.is_dir():
            continue
        pid = int(m.group("pid"))
        if pid == os.getpid() or not _alive(pid):
            shutil.rmtree(entry, ignore_errors=True)
            removed.append(entry)
    return removed


def swap_into_place(tmp: Path, final: Path, *, force: bool = False) -> None:
    """Rename the finished run ``tmp`` to ``final``. The rules are checked again (the folder may
    have changed during the run); an earlier run there (``force``) is moved aside, then removed."""
    tmp, final = Path(tmp), Path(final)
    check_run_folder(final, force=force)
    old = None
    if final.is_dir() and any(final.iterdir()):
        old = final.parent / f".{final.name}.old-{os.getpid()}"
        os.rename(final, old)
    elif final.is_dir():
        final.rmdir()
    os.rename(tmp, final)
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)
