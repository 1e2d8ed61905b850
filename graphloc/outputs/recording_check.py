"""Checking a Rerun recording file before it is replayed.

A run's ``.rrd`` file is usable when it exists, starts with the magic bytes
:data:`RRD_MAGIC`, ends with the end-of-stream footer :data:`RRD_FOOTER_MAGIC` (a file
cut short, even between two messages, has none), every message in it can be read to the
end (a cut inside a message fails with a "payload exceeds file size" frame error), and
it holds at least one recording (not only blueprints). :func:`check_recording` tests all
of that and raises :class:`~graphloc.errors.GraphlocError` naming the file otherwise;
the replay and the screenshot are :mod:`graphloc.outputs.replay`, the viewer process
:mod:`graphloc.outputs.viewer`.
"""

from __future__ import annotations

import warnings
from pathlib import Path

from graphloc.errors import GraphlocError

__all__ = ["RRD_FOOTER_MAGIC", "RRD_MAGIC", "check_recording"]

RRD_MAGIC = b"RRF2"
"""The first four bytes of every Rerun 0.41 ``.rrd`` file."""
RRD_FOOTER_MAGIC = b"RRF2FOOT"
"""What the last 12 bytes of a whole Rerun 0.41 ``.rrd`` file start with (then a version)."""


def check_recording(rrd_path: str | Path) -> Path:
    """Check that ``rrd_path`` is a complete, readable Rerun recording.

    Reads the magic bytes, then every message with ``rerun.chunk.RrdReader`` (a file
    cut short fails with a "payload exceeds file size" frame error).

    Parameters
    ----------
    rrd_path
        The ``.rrd`` file.

    Returns
    -------
    Path
        The path, resolved.

    Raises
    ------
    GraphlocError
        Naming the file when it is missing, not a Rerun recording, truncated, or holds no
        recording.
    """
    path = Path(rrd_path)
    if not path.exists():
        raise GraphlocError("no such recording", path=path)
    if not path.is_file():
        raise GraphlocError("not a file", path=path)
    try:
        with path.open("rb") as f:
            head = f.read(len(RRD_MAGIC))
            f.seek(0, 2)
            f.seek(max(0, f.tell() - 12))
            tail = f.read(12)
    except OSError as err:
        raise GraphlocError(
            f"cannot read the recording ({err.strerror or err})", path=path
        ) from None
    if not head:
        raise GraphlocError("empty file, not a Rerun recording (.rrd)", path=path)
    if head != RRD_MAGIC:
        raise GraphlocError("not a Rerun recording (.rrd): wrong magic bytes", path=path)
    if not tail.startswith(RRD_FOOTER_MAGIC):
        # graphloc writes every recording whole, so only a cut can lose the footer.
        raise GraphlocError(
            "truncated Rerun recording (no end-of-stream footer: the file was cut short)",
            path=path,
        )

    from rerun.chunk import RrdReader

    try:
        with warnings.catch_warnings():
            warnings.simplefilter("ignore")
            reader = RrdReader(path)
            recordings = reader.recordings()
            if recordings:
                for _chunk in reader.stream():
                    pass
    except (RuntimeError, ValueError, OSError) as err:
        reason = str(err).split(": ", 1)[-1] if str(path) in str(err) else str(err)
        raise GraphlocError(
            f"unreadable or truncated Rerun recording ({reason})", path=path
        ) from None
    if not recordings:
        raise GraphlocError("the file holds no Rerun recording (only blueprints?)", path=path)
    return path.resolve()
