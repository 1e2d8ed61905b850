"""The settings' documented ranges: the bounds they share and the two checks."""

from __future__ import annotations

from graphloc.errors import FieldError, shown

__all__ = [
    "MAX_BEARINGS",
    "MAX_COORD_M",
    "MAX_GHOST_RATE",
    "MAX_STOPS",
    "check_in",
    "check_off_or_in",
]

#: Most bearings a sweep may have (0.01° steps).
MAX_BEARINGS = 36_000

#: Largest coordinate of a waypoint (and of a map's wall), metres.
MAX_COORD_M = 1e6

#: Most stops a scenario's path may make; also the bound of every step-count setting.
MAX_STOPS = 1_000_000

#: Most multipath ghosts a sweep may receive on average.
MAX_GHOST_RATE = 100.0


def check_in(
    name: str, value: float, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False
) -> None:
    """Refuse ``value`` outside ``[lo, hi]`` (``(`` / ``)`` where open): the documented range."""
    ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise FieldError(name, f"must lie in {interval}, got {shown(value)}")


def check_off_or_in(name: str, value: float, lo: float, hi: float) -> None:
    """Refuse ``value`` unless it is 0 (off) or in ``[lo, hi]``."""
    if value != 0 and not lo <= value <= hi:
        raise FieldError(name, f"must be 0 or lie in [{lo:g}, {hi:g}], got {shown(value)}")
