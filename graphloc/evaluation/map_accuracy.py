r"""How good a map is against the as-built world: the ``map`` block of ``summary.json``.

**Error of a wall.** For a wall whose true segment has the ends ``a``, ``b`` and an
estimated line ``[α̂, ρ̂]`` (normal ``n̂ = [cos α̂, sin α̂]``):

    normal error = max(|n̂ · a − ρ̂|, |n̂ · b − ρ̂|)   (metres),
    angle error  = |α̂ − α| modulo 180°, folded into [0°, 90°]   (degrees),

with ``α`` the true line's direction: the larger distance between the two lines at the
true segment's ends, and the difference of their directions. The figures are the median
and the 95th percentile over the walls **seen**: the map walls present in the truth that
the sonar's range and the true walls' occlusion let it see (``LineMap.visible_walls`` at
the true pose) from at least :data:`MIN_STOPS_SEEN` stops. ``given_error`` is the map's,
``refined_error`` each refining estimator's refined lines'.
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.estimators.localization import Localization
from graphloc.sensing.simulation import SimulatedRun

__all__ = [
    "MIN_STOPS_SEEN",
    "ErrorStats",
    "MapSummary",
    "WallErrors",
    "summarize_map",
    "wall_errors",
    "walls_seen",
]

#: A wall counts as seen from this many stops on.
MIN_STOPS_SEEN = 5


def _round(x: float) -> float:
    return float(f"{x:.10g}")


@dataclass(frozen=True)
class ErrorStats:
    """Median and 95th percentile of an error over walls (``nan`` without walls)."""

    median: float
    p95: float

    @classmethod
    def of(cls, values: np.ndarray) -> ErrorStats:
        if len(values) == 0:
            return cls(math.nan, math.nan)
        return cls(_round(np.median(values)), _round(np.percentile(values, 95)))

    def to_dict(self) -> dict[str, float | None]:
        return {
            k: None if math.isnan(v) else v for k, v in (("median", self.median), ("p95", self.p95))
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> ErrorStats:
        return cls(*(math.nan if doc[k] is None else float(doc[k]) for k in ("median", "p95")))


@dataclass(frozen=True)
class WallErrors:
    """The error of a set of wall lines against the truth.

    Attributes
    ----------
    normal_m
        Normal error, metres (see the module notes).
    angle_deg
        Angle error, degrees.
    """

    normal_m: ErrorStats
    angle_deg: ErrorStats

    def to_dict(self) -> dict[str, Any]:
        return {"normal_m": self.normal_m.to_dict(), "angle_deg": self.angle_deg.to_dict()}

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> WallErrors:
        return cls(ErrorStats.from_dict(doc["normal_m"]), ErrorStats.from_dict(doc["angle_deg"]))


@dataclass(frozen=True)
class MapSummary:
    """The ``map`` block of a run whose world differs from its map.

    Attributes
    ----------
    walls
        Number of map walls.
    walls_seen
        Number of map walls seen from at least :data:`MIN_STOPS_SEEN` stops.
    given_error
        The given map's error over those walls.
    refined_error
        Each refining estimator's error over those walls, by name.
    """

    walls: int
    walls_seen: int
    given_error: WallErrors
    refined_error: Mapping[str, WallErrors]

    def to_dict(self) -> dict[str, Any]:
        return {
            "walls": self.walls,
            "walls_seen": self.walls_seen,
            "given_error": self.given_error.to_dict(),
            "refined_error": {n: e.to_dict() for n, e in self.refined_error.items()},
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> MapSummary:
        return cls(
            walls=int(doc["walls"]),
            walls_seen=int(doc["walls_seen"]),
            given_error=WallErrors.from_dict(doc["given_error"]),
            refined_error={n: WallErrors.from_dict(e) for n, e in doc["refined_error"].items()},
        )


def wall_errors(
    lines: np.ndarray, starts_true: np.ndarray, ends_true: np.ndarray, alpha_true: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Normal (metres) and angle (degrees) error of estimated lines ``(k, 2)`` ``[α, ρ]``
    against true segments ``(k, 2)`` ends and true directions ``(k,)`` (module notes)."""
    lines = np.asarray(lines, dtype=float).reshape(-1, 2)
    n = np.stack([np.cos(lines[:, 0]), np.sin(lines[:, 0])], 1)
    d_start = np.abs(np.einsum("ij,ij->i", n, starts_true) - lines[:, 1])
    d_end = np.abs(np.einsum("ij,ij->i", n, ends_true) - lines[:, 1])
    d = np.mod(lines[:, 0] - alpha_true, math.pi)
    angle = np.degrees(np.minimum(d, math.pi - d))
    return np.maximum(d_start, d_end), angle


def walls_seen(run: SimulatedRun, min_stops: int = MIN_STOPS_SEEN) -> np.ndarray:
    """Indices of the map walls seen from at least ``min_stops`` stops of the run."""
    ab = run.as_built
    counts = np.zeros(len(run.scenario.world_map.walls), dtype=int)
    if ab is None:
        return np.flatnonzero(counts)
    range_m = run.scenario.sonar.max_range_m
    for pose in np.asarray(run.poses_true, dtype=float).reshape(-1, 3):
        true_idx = ab.world.visible_walls(pose[:2], range_m)
        j = ab.map_wall[true_idx]
        counts[np.unique(j[j >= 0])] += 1
    return np.flatnonzero(counts >= min_stops)


def summarize_map(
    run: SimulatedRun, localizations: Mapping[str, Localization]
) -> MapSummary | None:
    """The ``map`` block, or ``None`` when the run's world is its map."""
    ab = run.as_built
    if ab is None:
        return None
    seen = walls_seen(run)
    s_true, e_true = ab.moved.starts[seen], ab.moved.ends[seen]
    alpha_true = ab.moved.lines[seen, 0]

    def errors(lines: np.ndarray) -> WallErrors:
        normal, angle = wall_errors(lines[seen], s_true, e_true, alpha_true)
        return WallErrors(ErrorStats.of(normal), ErrorStats.of(angle))

    return MapSummary(
        walls=len(run.scenario.world_map.walls),
        walls_seen=len(seen),
        given_error=errors(np.asarray(run.scenario.world_map.lines)),
        refined_error={
            n: errors(np.asarray(loc.map_lines))
            for n, loc in localizations.items()
            if loc.map_lines is not None
        },
    )
