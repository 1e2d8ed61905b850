"""``[path]``: the stop-and-go path (and the sweep while driving)."""

from __future__ import annotations

import dataclasses
import math

from graphloc.config.ranges import (
    MAX_COORD_M,
    MAX_STOPS,
    check_in,
)
from graphloc.errors import FieldError, shown

__all__ = ["PathConfig"]


@dataclasses.dataclass(frozen=True)
class PathConfig:
    """Stop-and-go path: the robot starts at the first waypoint facing the second.

    Attributes
    ----------
    waypoints
        ``[[x_m, y_m], ...]`` in the world frame, at least two.
    step_m
        Distance driven between two stops (sonar sweeps), metres. ``step_m`` in ``[0.001, 1000]``.
    laps
        How many times the waypoint list is driven from start to end. ``laps`` in ``[1, 1e6]``.
    continuous
        False (default): the robot stops for every sweep. True: it drives on while the
        sonar sweeps, each ping taken at its own pose and time
        (:mod:`graphloc.sensing.moving`); the stops become the sweeps' middles.
    speed_mps
        Driving speed during a sweep when ``continuous``, m/s. ``speed_mps`` in ``(0, 5]``.
    sweep_s
        Duration of one sweep when ``continuous``, seconds. ``sweep_s`` in ``(0, 60]``. One
        sweep's distance, ``speed_mps · sweep_s``, may not exceed ``step_m``.
    deskew
        When ``continuous``, correct every feature for the motion during its sweep
        (default True; False measures what the correction is worth).
    """

    waypoints: tuple[tuple[float, float], ...] = ()
    step_m: float = 1.5
    laps: int = 1
    continuous: bool = False
    speed_mps: float = 0.3
    sweep_s: float = 2.0
    deskew: bool = True

    def __post_init__(self) -> None:
        if len(self.waypoints) < 2:
            raise FieldError("waypoints", "needs at least two [x, y] points")
        for i, w in enumerate(self.waypoints):
            if len(w) != 2:
                raise FieldError(f"waypoints[{i}]", f"must be [x, y], got {shown(list(w))}")
            for k in (0, 1):
                check_in(f"waypoints[{i}][{k}]", w[k], -MAX_COORD_M, MAX_COORD_M)
        for i in range(1, len(self.waypoints)):
            a, b = self.waypoints[i - 1], self.waypoints[i]
            if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-9:
                raise FieldError(f"waypoints[{i}]", "repeats the previous waypoint")
        check_in("step_m", self.step_m, 1e-3, 1e3)
        check_in("laps", self.laps, 1, MAX_STOPS)
        check_in("speed_mps", self.speed_mps, 0.0, 5.0, lo_open=True)
        check_in("sweep_s", self.sweep_s, 0.0, 60.0, lo_open=True)
        if self.continuous and self.speed_mps * self.sweep_s > self.step_m:
            raise FieldError(
                "sweep_s",
                f"a sweep drives {self.speed_mps * self.sweep_s:g} m, more than step_m "
                f"({self.step_m:g} m): sweeps would overlap",
            )
