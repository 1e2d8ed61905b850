"""The run log's ``[sweep]`` table: sweeps taken while driving.

A log whose sweeps were taken while the robot drove (``[path] continuous`` of a scenario)
says so in ``log.toml``, from ``format_version = 2``::

    [sweep]
    continuous = true
    speed_mps = 0.3      # the wheels' rolling speed during a sweep
    wheelbase_m = 0.4    # the nominal wheelbase (the wheels form's own by default)

and its pings' ``offset_s`` column (optional) gives each ping's time from its sweep's
middle, the instant the step refers to. A replay then corrects every feature for the
motion from the odometry at each ping's time, as the simulator does
(:func:`graphloc.sensing.moving.correct_sweep`).
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from graphloc.config import OdometryConfig
from graphloc.errors import GraphlocError

__all__ = ["ROLL_COLUMNS", "SweepMotion", "read_sweep"]

#: Wheel-roll columns of ``odometry.csv``, row-major over ``rolls_m[portion, wheel]``.
ROLL_COLUMNS = tuple(
    f"{portion}_{wheel}"
    for portion in ("turn1", "straight", "turn2")
    for wheel in ("right", "left")
)


@dataclass(frozen=True)
class SweepMotion:
    """How the sweeps were taken while driving (``[sweep]`` of the manifest).

    Attributes
    ----------
    speed_mps
        The wheels' rolling speed during a sweep, m/s.
    wheelbase_m
        The nominal wheelbase the wheel rolls are integrated with, metres.
    """

    speed_mps: float
    wheelbase_m: float


def _positive(table: dict[str, Any], key: str, path: Path, what: str) -> float:
    value = table.get(key)
    if value is None:
        raise GraphlocError(f"missing: {what}", path=path, field=f"sweep.{key}")
    if isinstance(value, bool) or not isinstance(value, int | float) or not 0 < value < math.inf:
        raise GraphlocError(
            f"must be a positive number, got {value!r}", path=path, field=f"sweep.{key}"
        )
    return float(value)


def read_sweep(
    doc: dict[str, Any], wheels: OdometryConfig | None, path: Path
) -> SweepMotion | None:
    """The manifest's ``[sweep]``: ``None`` unless ``continuous``; then its speed and
    wheelbase (default: the wheels form's ``odometry.wheelbase_m``).

    Raises
    ------
    GraphlocError
        An unknown key, a value of the wrong type, or, for continuous sweeps, a missing
        ``speed_mps`` or ``wheelbase_m`` (naming ``sweep.<key>`` in ``path``).
    """
    table = doc.get("sweep", {})
    if not isinstance(table, dict):
        raise GraphlocError("must be a table", path=path, field="sweep")
    for key in table:
        if key not in ("continuous", "speed_mps", "wheelbase_m"):
            raise GraphlocError(
                "unknown key (known: continuous, speed_mps, wheelbase_m)",
                path=path,
                field=f"sweep.{key}",
            )
    continuous = table.get("continuous", False)
    if not isinstance(continuous, bool):
        raise GraphlocError(
            f"must be true or false, got {continuous!r}", path=path, field="sweep.continuous"
        )
    if not continuous:
        return None
    speed = _positive(table, "speed_mps", path, "the wheels' speed during a sweep, m/s")
    if "wheelbase_m" not in table and wheels is not None:
        return SweepMotion(speed, wheels.wheelbase_m)
    base = _positive(table, "wheelbase_m", path, "the wheelbase the odometry is driven with, m")
    return SweepMotion(speed, base)
