"""TUM trajectory files, the plain-text format ``evo`` and most SLAM tools read.

One pose a line, ``t x y z qx qy qz qw``, space separated, ``#`` starts a comment. A
planar pose ``[x, y, θ]`` becomes ``z = 0`` and a rotation about the z axis:

    qx = qy = 0,   qz = sin(θ/2),   qw = cos(θ/2)

and reading inverts it with ``θ = wrap(2 atan2(qz, qw))`` (the sign of a quaternion does
not matter). The timestamp ``t`` is the step index in seconds (step k is written as
``k.000000``): graphloc's runs are stop-and-go, so the index is the natural clock, and it
keeps files from different estimators of one run aligned for ``evo``.

Floats are written with a fixed format (9 decimals for positions and quaternions, about
a nanometre), so the same poses always give byte-identical files; writes are atomic.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from factors import wrap_angle
from graphloc.atomic import write_text
from graphloc.errors import GraphlocError
from graphloc.sensing.log_tables import tum_rows

__all__ = ["HEADER", "format_tum", "read_tum", "write_tum"]

HEADER = "# t x y z qx qy qz qw  (graphloc: t = step index, planar pose, z = 0)\n"


def _f(value: float, digits: int) -> str:
    text = f"{float(value):.{digits}f}"
    # A value that rounds to zero prints without a sign (-1e-12 and -0.0 become 0.000...).
    if text.startswith("-") and not text.strip("-0."):
        text = text[1:]
    return text


def format_tum(poses_world: np.ndarray, times_s: np.ndarray | None = None) -> str:
    """The TUM text of ``(n, 3)`` world poses ``[x_m, y_m, theta_rad]``.

    Parameters
    ----------
    poses_world
        ``(n, 3)`` poses.
    times_s
        ``(n,)`` timestamps in seconds; default the step index ``0, 1, 2, ...``.
    """
    poses = np.asarray(poses_world, dtype=float).reshape(-1, 3)
    if not np.all(np.isfinite(poses)):
        raise ValueError("poses contain NaN or infinity")
    times = np.arange(len(poses), dtype=float) if times_s is None else np.asarray(times_s, float)
    if times.shape != (len(poses),):
        raise ValueError(f"times_s must have shape ({len(poses)},), got {times.shape}")
    lines = [HEADER]
    for t, (x, y, theta) in zip(times, poses, strict=True):
        half = 0.5 * float(wrap_angle(theta))
        lines.append(
            " ".join(
                (
                    _f(t, 6),
                    _f(x, 9),
                    _f(y, 9),
                    _f(0.0, 9),
                    _f(0.0, 9),
                    _f(0.0, 9),
                    _f(math.sin(half), 9),
                    _f(math.cos(half), 9),
                )
            )
            + "\n"
        )
    return "".join(lines)


def write_tum(path: str | Path, poses_world: np.ndarray, times_s: np.ndarray | None = None) -> Path:
    """Write poses to a TUM file atomically; see :func:`format_tum`."""
    return write_text(path, format_tum(poses_world, times_s))


def read_tum(path: str | Path) -> tuple[np.ndarray, np.ndarray]:
    """Read a planar TUM trajectory.

    Returns
    -------
    (times_s, poses_world)
        ``(n,)`` timestamps and ``(n, 3)`` poses ``[x_m, y_m, theta_rad]``; the heading is
        the rotation's angle about z (roll and pitch, if any, are ignored).

    Raises
    ------
    GraphlocError
        If the file is missing or a line is not 8 finite numbers (naming the line).
    """
    p = Path(path)
    try:
        text = p.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise GraphlocError(f"cannot read the trajectory ({err})", path=p) from None
    times: list[float] = []
    poses: list[tuple[float, float, float]] = []
    for _, values in tum_rows(text, p, commas=True):
        t, x, y, _z, _qx, _qy, qz, qw = values
        times.append(t)
        poses.append((x, y, float(wrap_angle(2.0 * math.atan2(qz, qw)))))
    return np.asarray(times, dtype=float), np.asarray(poses, dtype=float).reshape(-1, 3)
