"""Atomic file output: a file is either absent, the old version, or complete.

Every output graphloc writes (TUM trajectories, JSON summaries, reports, figures, the
Rerun recording) goes through this module. The data is written to a temporary name in
the destination's own folder (so the final rename never crosses a file system), flushed
and fsynced, then moved over the destination with :func:`os.replace`, which is atomic on
POSIX and Windows. An interrupted or failed write leaves no half-written file behind, and
its error names the destination, never the temporary name.

A folder written as one whole (a run folder) is built in a temporary folder beside it and
swapped in (:func:`staged_folder`): a reader sees the old folder or the new one, never a
mix. :func:`folder_lock` keeps a second writer out of a folder in use, and
:func:`remove_stale_temporaries` clears what a killed writer left behind. Temporary names
are graphloc's own: ``.<name>.<8 characters>.part`` (``.old`` for a folder being replaced),
:data:`TEMPORARY_NAME`. :func:`deferred_signals` holds an interrupt or a termination signal
back until what is being written is whole.
"""

from __future__ import annotations

import contextlib
import errno
import os
import re
import shutil
import signal
import stat
import tempfile
import threading
from collections.abc import Iterator
from pathlib import Path
from typing import IO

from graphloc.errors import GraphlocError

__all__ = [
    "TEMPORARY_NAME",
    "atomic_path",
    "deferred_signals",
    "ensure_writable_dir",
    "folder_lock",
    "remove_stale_temporaries",
    "staged_folder",
    "write_bytes",
    "write_text",
]

#: The names of graphloc's temporary files and folders (:func:`tempfile.mkstemp` draws the
#: 8 characters from lower-case letters, digits and ``_``).
TEMPORARY_NAME = re.compile(r"^\..+\.[a-z0-9_]{8}\.(part|old)$")

#: The signals that end a write early: Ctrl-C, ``kill``, a closed terminal.
_ENDING_SIGNALS = tuple(
    getattr(signal, name) for name in ("SIGINT", "SIGTERM", "SIGHUP") if hasattr(signal, name)
)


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


def _failed(err: OSError, target: Path) -> OSError:
    """``err`` naming ``target`` (the file the caller asked for), not a temporary name."""
    return OSError(err.errno, err.strerror or str(err), str(target))


@contextlib.contextmanager
def atomic_path(path: str | Path) -> Iterator[Path]:
    """Yield a temporary path beside ``path``; on success, rename it onto ``path``.

    For writers that insist on a file name of their own (matplotlib, the Rerun SDK).
    On an exception the temporary file is removed and ``path`` is left untouched; an
    ``OSError`` then names ``path``.
    """
    target = Path(path)
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=".part", dir=target.parent
        )
    except OSError as err:
        raise _failed(err, target) from None
    os.close(fd)
    tmp = Path(tmp_name)
    try:
        yield tmp
        os.chmod(tmp, 0o644)
        os.replace(tmp, target)
    except BaseException as err:
        with contextlib.suppress(OSError):
            tmp.unlink()
        if isinstance(err, OSError):
            raise _failed(err, target) from None
        raise


def _write(path: str | Path, mode: str, data: str | bytes, encoding: str | None) -> Path:
    target = Path(path)
    tmp_name = None
    try:
        fd, tmp_name = tempfile.mkstemp(
            prefix=f".{target.name}.", suffix=".part", dir=target.parent
        )
        f: IO
        with os.fdopen(fd, mode, encoding=encoding, newline="" if encoding else None) as f:
            f.write(data)
            f.flush()
            os.fsync(f.fileno())
        # mkstemp creates 0600 files; outputs are ordinary files.
        os.chmod(tmp_name, 0o644)
        os.replace(tmp_name, target)
    except BaseException as err:
        if tmp_name is not None:
            with contextlib.suppress(OSError):
                os.unlink(tmp_name)
        if isinstance(err, OSError):
            raise _failed(err, target) from None
        raise
    return target


def write_text(path: str | Path, text: str) -> Path:
    """Write ``text`` (UTF-8, ``\\n`` line ends) to ``path`` atomically."""
    return _write(path, "w", text, "utf-8")


def write_bytes(path: str | Path, data: bytes) -> Path:
    """Write ``data`` to ``path`` atomically."""
    return _write(path, "wb", data, None)


def remove_stale_temporaries(folder: str | Path, prefix: str = "") -> list[Path]:
    """Remove what an interrupted writer left in ``folder``: graphloc's temporary names.

    Only names matching :data:`TEMPORARY_NAME` (and starting with ``.<prefix>`` when a
    prefix is given) are touched; call it while holding the folder's :func:`folder_lock`,
    so that no live writer's temporary file is taken.

    Returns
    -------
    list[Path]
        What was removed.
    """
    removed = []
    with contextlib.suppress(OSError), os.scandir(folder) as entries:
        for entry in entries:
            if not TEMPORARY_NAME.match(entry.name) or not entry.name.startswith(f".{prefix}"):
                continue
            path = Path(entry.path)
            if entry.is_dir(follow_symlinks=False):
                shutil.rmtree(path, ignore_errors=True)
            else:
                with contextlib.suppress(OSError):
                    path.unlink()
            removed.append(path)
    return removed


def _deliver(signum: int, handler: object) -> None:
    """Act on a signal held back, as its handler would have."""
    if callable(handler):
        handler(signum, None)
    elif handler == signal.SIG_DFL:
        os.kill(os.getpid(), signum)


@contextlib.contextmanager
def deferred_signals() -> Iterator[None]:
    """Hold SIGINT, SIGTERM and SIGHUP back inside the block, act on the first one after.

    For the few steps that must not stop half-way (swapping a folder in, writing the
    files that describe finished work). Outside the main thread it does nothing (Python
    handles signals there only).
    """
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    received: list[int] = []
    previous = {}
    for signum in _ENDING_SIGNALS:
        previous[signum] = signal.signal(signum, lambda s, _frame: received.append(s))
    try:
        yield
    finally:
        for signum, handler in previous.items():
            signal.signal(signum, handler)
        if received:
            _deliver(received[0], previous[received[0]])


def _folder_mode(target: Path) -> int:
    if target.is_dir():
        return stat.S_IMODE(target.stat().st_mode)
    umask = os.umask(0)
    os.umask(umask)
    return 0o777 & ~umask


def _staging_error(err: BaseException, stage: Path, target: Path) -> BaseException:
    """A failure inside the staging folder, naming the file under ``target`` instead."""
    if isinstance(err, GraphlocError) and err.path is not None:
        with contextlib.suppress(ValueError):
            err.path = target / err.path.relative_to(stage)
            err.args = (str(err),)
        return err
    if isinstance(err, OSError):
        where = Path(err.filename) if err.filename else stage
        with contextlib.suppress(ValueError):
            where = target / where.relative_to(stage)
        if where == stage:
            where = target
        return GraphlocError(f"cannot write ({err.strerror or err})", path=where)
    return err


@contextlib.contextmanager
def staged_folder(target: str | Path) -> Iterator[Path]:
    """Yield an empty temporary folder beside ``target``; on success, swap it in.

    The folder's files are written into the temporary folder; when the block ends, the
    old ``target`` (if any) is moved aside, the new one renamed onto it, and the old one
    removed, with signals held back (:func:`deferred_signals`). On an exception the
    temporary folder is removed and ``target`` is left as it was; a write that failed is
    reported as a :class:`GraphlocError` naming the file under ``target``.
    """
    dest = Path(target)
    try:
        stage = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".part", dir=dest.parent))
    except OSError as err:
        raise GraphlocError(f"cannot write ({err.strerror or err})", path=dest) from None
    try:
        yield stage
        os.chmod(stage, _folder_mode(dest))
        with deferred_signals():
            _swap_in(stage, dest)
    except BaseException as err:
        shutil.rmtree(stage, ignore_errors=True)
        mapped = _staging_error(err, stage, dest)
        if mapped is err:
            raise
        raise mapped from None


def _swap_in(stage: Path, dest: Path) -> None:
    """Put ``stage`` where ``dest`` is, the old ``dest`` moved aside and removed."""
    old = None
    if dest.exists():
        old = Path(tempfile.mkdtemp(prefix=f".{dest.name}.", suffix=".old", dir=dest.parent))
        os.replace(dest, old)  # onto the empty folder mkdtemp made: atomic
    try:
        os.replace(stage, dest)
    except OSError:
        if old is not None:
            os.replace(old, dest)  # put the old folder back: the target stays whole
        raise
    if old is not None:
        shutil.rmtree(old, ignore_errors=True)


_HELD: dict[Path, int] = {}
_HELD_GUARD = threading.Lock()


def _lock_file(folder: Path) -> Path:
    resolved = folder.resolve()
    return resolved.parent / f".{resolved.name or 'root'}.lock"


@contextlib.contextmanager
def folder_lock(folder: str | Path, field: str | None = None) -> Iterator[None]:
    """Hold ``folder`` for writing; a second writer (another process) is refused.

    The lock is an exclusive ``flock`` on ``.<name>.lock`` beside the folder (so that it
    survives the folder being swapped), removed when released. The same process may take
    it again inside the block.

    Raises
    ------
    GraphlocError
        Naming the folder (and ``field``) when another writer holds it.
    """
    import fcntl

    path = _lock_file(Path(folder))
    with _HELD_GUARD:
        if _HELD.get(path):
            _HELD[path] += 1
            held_here = True
        else:
            held_here = False
    if held_here:
        try:
            yield
        finally:
            with _HELD_GUARD:
                _HELD[path] -= 1
        return
    fd = _acquire(path, Path(folder), field, fcntl)
    with _HELD_GUARD:
        _HELD[path] = 1
    try:
        yield
    finally:
        with _HELD_GUARD:
            del _HELD[path]
        with contextlib.suppress(OSError):
            path.unlink()  # while still holding it: a waiting writer sees the inode change
        os.close(fd)


def _acquire(path: Path, folder: Path, field: str | None, fcntl: object) -> int:
    """Open and lock ``path``, retrying when the file was removed under us."""
    while True:
        try:
            fd = os.open(path, os.O_RDWR | os.O_CREAT, 0o644)
        except OSError as err:
            raise GraphlocError(
                f"cannot lock the output folder ({err.strerror or err})", path=folder, field=field
            ) from None
        try:
            fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)  # type: ignore[attr-defined]
        except OSError as err:
            os.close(fd)
            if err.errno in (errno.EWOULDBLOCK, errno.EAGAIN, errno.EACCES):
                raise GraphlocError(
                    "another graphloc is writing into this folder; wait for it or choose "
                    "another folder",
                    path=folder,
                    field=field,
                ) from None
            raise GraphlocError(
                f"cannot lock the output folder ({err.strerror or err})", path=folder, field=field
            ) from None
        try:
            same = os.fstat(fd).st_ino == os.stat(path).st_ino
        except OSError:
            same = False
        if same:
            return fd
        os.close(fd)  # the holder removed it as we opened it: lock the new one
