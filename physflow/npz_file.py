"""Open a versioned .npz file of physflow's, with errors that name the file and the key."""

from __future__ import annotations

import os
import zipfile
from contextlib import contextmanager
from pathlib import Path

import numpy as np

__all__ = ["open_versioned_npz"]


@contextmanager
def open_versioned_npz(path: str | os.PathLike, *, what: str, required, version: int, error: type[Exception]):
    """Yield the open ``np.load`` of ``path`` after checking it is readable, complete and of ``version``.

    ``what`` names the reader in the missing-file message; ``error`` is raised (naming ``path``)
    for an unreadable file, missing ``required`` keys or another ``format_version``.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what}.load: no file {path}")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise error(f"{path}: not a readable .npz file ({err})") from None
    with data:
        missing = [k for k in required if k not in data.files]
        if missing:
            raise error(f"{path}: missing keys {missing} (has {sorted(data.files)})")
        found = int(data["format_version"])
        if found != version:
            raise error(f"{path}: format_version {found}, this physflow reads {version}")
        yield data
