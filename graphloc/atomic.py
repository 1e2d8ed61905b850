"""Atomic file output: a file is either absent, the old version, or complete.

Every output graphloc writes (TUM trajectories, JSON summaries, reports, figures, the
Rerun recording) goes through this module. The data is written to a temporary name in
the destination's own folder (so the final rename never crosses a file system), flushed
and fsynced, then moved over the destination with :func:`os.replace`, which is atomic on
POSIX and Windows. An interrupted or failed write leaves no half-written file behind.
"""

from __future__ import annotations

import contextlib
import os
import tempfile
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from graphloc.errors import GraphlocError

__all__ = ["atomic_path", "ensure_writable_dir", "write_bytes", "write_text"]


def ensure_writable_dir(path: str | Path, field: str | None = None) -> Path:
    """Create ``path`` (and parents) if needed and check that files can be written in it.

    Parameters
    ----------
    path
        The output folder.
    field
        The setting that named the folder (``--out``), for the error message.

    Raises
    ------
    GraphlocError
        Naming the folder (and ``field``) when it cannot be created or written.
    """
    folder = Path(path)
    if folder.exists() and not folder.is_dir():
        raise GraphlocError("the output path is a file, not a folder", path=folder, field=field)
    try:
        folder.mkdir(parents=True, exist_ok=True)
    except OSError as err:
        raise GraphlocError(
            f"cannot create the output folder ({err.strerror or err})", path=folder, field=field
        ) from None
    if not folder.is_dir():
        raise GraphlocError("the output path is not a folder", path=folder, field=field)
    try:
        # A real probe: os.access ignores read-only mounts and some ACLs.
        with tempfile.TemporaryFile(dir=folder):
            pass
    except OSError as err:
        raise GraphlocError(
            f"cannot write in the output folder ({err.strerror or err})", path=folder, field=field
        ) from None
    return folder


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success, rename it onto ``path``.

    For writers that insist on a file name of their own (matplotlib, the Rerun SDK).
    On an exception the temporary file is removed and ``path`` is left untouched.
    """
    target = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException:
        with contextlib.suppress(OSError):
            tmp.unlink()
        raise


def _write(path: str | Path, mode: str, data: str | bytes, encoding: str | None) -> Path:
    target = Path(path)
    fd, tmp_name = tempfile.mkstemp(prefix=f".{target.name}.", suffix=".part", dir=target.parent)
    try:
        f: IO
        with os.fdopen(fd, mode, encoding=encoding, newline="" if encoding else None) as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600 files; outputs are ordinary files.
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, target)
    except BaseException:
        with contextlib.suppress(OSError):
            os.unlink(tmp_name)
        raise
    return target


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically."""
    return _write(path, "w", text, "utf-8")


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return _write(path, "wb", data, None)
