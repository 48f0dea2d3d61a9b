"""Files physflow writes and reads: atomic writes (readers see the old file or the whole new one,
never a half-written one) and versioned ``.npz`` files with errors that name the file and key."""

from __future__ import annotations

import os
import tempfile
import zipfile
import zlib
from contextlib import contextmanager
from pathlib import Path
from typing import Callable

import numpy as np

__all__ = ["write_atomic", "write_bytes_atomic", "write_text_atomic", "write_npz_atomic", "write_figure_atomic",
           "open_versioned_npz"]


def write_atomic(path: str | os.PathLike, write: Callable[[str], None]) -> Path:
    """Call ``write(tmp_path)`` on a temporary file beside ``path``, then rename it into place.

    The temporary name keeps ``path``'s suffix (writers such as ``np.savez`` or ffmpeg choose
    the format from it). The file gets the mode a plain ``open`` would (0666 minus the umask);
    on any error the temporary file is removed and ``path`` is left as it was.
    """
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fd, tmp = tempfile.mkstemp(prefix=f".{path.stem}.", suffix=".tmp" + path.suffix, dir=path.parent)
    os.close(fd)
    try:
        write(tmp)
        umask = os.umask(0)
        os.umask(umask)
        os.chmod(tmp, 0o666 & ~umask)
        os.replace(tmp, path)
    except BaseException:
        if os.path.exists(tmp):
            os.unlink(tmp)
        raise
    return path


def write_bytes_atomic(path: str | os.PathLike, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    def write(tmp: str) -> None:
        with open(tmp, "wb") as fh:
            fh.write(data)

    return write_atomic(path, write)


def write_text_atomic(path: str | os.PathLike, text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically."""
    return write_bytes_atomic(path, text.encode("utf-8"))


def write_figure_atomic(path: str | os.PathLike, fig, **savefig) -> Path:
    """Save the matplotlib figure ``fig`` as a PNG at ``path`` atomically, then close it (also on
    error); ``savefig``: further ``Figure.savefig`` arguments (``dpi``)."""
    import matplotlib.pyplot as plt

    try:
        return write_atomic(path, lambda tmp: fig.savefig(tmp, format="png", **savefig))
    finally:
        plt.close(fig)


def write_npz_atomic(path: str | os.PathLike, arrays: dict[str, np.ndarray]) -> Path:
    """Save ``arrays`` as an uncompressed .npz at ``path`` atomically (``path`` must end in .npz)."""
    path = Path(path)
    if path.suffix != ".npz":
        raise ValueError(f"{path}: expected a .npz file name")
    return write_atomic(path, lambda tmp: np.savez(tmp, **arrays))


@contextmanager
def open_versioned_npz(path: str | os.PathLike, *, what: str, required, version: int, error: type[Exception]):
    """Yield the open ``np.load`` of ``path`` after checking it is readable, complete and of ``version``.

    ``what`` names the reader in the missing-file message; ``error`` is raised (naming ``path``)
    for an empty, truncated or non-.npz file (a bare ``.npy`` included), missing ``required``
    keys, a ``format_version`` that is not one integer, or another version. A member that turns
    out corrupt while the caller reads it inside the ``with`` block raises ``error`` too.
    """
    path = Path(path)
    if not path.is_file():
        raise FileNotFoundError(f"{what}.load: no file {path}")
    if path.stat().st_size == 0:
        raise error(f"{path}: the file is empty (0 bytes), not a .npz file")
    with open(path, "rb") as fh:
        head = fh.read(6)
    if not head.startswith((b"PK", b"\x93NUMPY")):  # a zip archive (.npz) or a bare .npy
        raise error(f"{path}: not a readable .npz file (it starts with {head!r}, not a zip archive's header)")
    try:
        data = np.load(path, allow_pickle=False)
    except (OSError, ValueError, EOFError, zipfile.BadZipFile) as err:
        raise error(f"{path}: not a readable .npz file ({err})") from None
    if not isinstance(data, np.lib.npyio.NpzFile):
        raise error(f"{path}: a single .npy array, not a .npz file of named arrays")
    with data:
        missing = [k for k in required if k not in data.files]
        if missing:
            raise error(f"{path}: missing keys {missing} (has {sorted(data.files)})")
        try:
            raw = data["format_version"]
        except (OSError, ValueError, EOFError, zipfile.BadZipFile, zlib.error) as err:
            raise error(f"{path}: format_version could not be read ({err})") from None
        if raw.shape != () or raw.dtype.kind not in "iu":
            raise error(f"{path}: format_version must be one integer, got {raw.dtype} of shape {raw.shape}")
        found = int(raw)
        if found != version:
            raise error(f"{path}: format_version {found}, this physflow reads {version}")
        try:
            yield data
        except (EOFError, zipfile.BadZipFile, zlib.error) as err:
            raise error(f"{path}: corrupt or truncated .npz member ({type(err).__name__}: {err})") from None
