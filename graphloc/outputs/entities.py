"""Where a run's Rerun recording puts things: the entity paths and the timeline.

Every entity path is a constant or a function here, so the logger
(:mod:`graphloc.outputs.recording`), the replay (:mod:`graphloc.outputs.replay`) and the checks of a
written recording agree on one layout.

Layout (all on the sequence timeline ``step``, except the static map and paths):

- ``world/map/walls`` (static ``LineStrips2D``), ``world/map/corners`` (static ``Points2D``);
- ``world/robot/true``: the true pose (an arrow along the heading);
- ``world/estimators/<name>/pose`` and ``.../ellipse``: each estimator's pose and the 3σ
  ellipse of its position;
- ``world/paths/<name>``: each whole trajectory, logged once at the end (static);
- ``world/sonar/scan``: the sweep's echoes placed from the primary estimator's pose,
  coloured by log amplitude; ``world/sonar/walls`` / ``world/sonar/corners``: extracted
  features in the world (walls as 1 m segments along the measured line, corners as
  points), coloured by class; ``world/sonar/associations``: feature → map wall segments;
- ``metrics/<series>/<name>``: position error, heading error, NEES, NIS and step time,
  sent in bulk with ``send_columns`` at the end;
- ``events``: a text log of gate rejections and run events.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "ASSOCIATIONS",
    "EVENTS",
    "FEATURE_CORNERS",
    "FEATURE_WALLS",
    "MAP_CORNERS",
    "MAP_WALLS",
    "METRICS",
    "SCAN",
    "SERIES",
    "TIMELINE",
    "TRUE_POSE",
    "TRUTH_NAME",
    "WORLD",
    "entity_paths",
    "estimator_ellipse",
    "estimator_path",
    "estimator_pose",
    "series_path",
]

TIMELINE = "step"
WORLD = "world"
MAP_WALLS = "world/map/walls"
MAP_CORNERS = "world/map/corners"
TRUE_POSE = "world/robot/true"
SCAN = "world/sonar/scan"
FEATURE_WALLS = "world/sonar/walls"
FEATURE_CORNERS = "world/sonar/corners"
ASSOCIATIONS = "world/sonar/associations"
EVENTS = "events"
METRICS = "metrics"
#: Scalar series logged per estimator, ``metrics/<series>/<estimator>``.
SERIES = ("position_error_m", "heading_error_rad", "nees", "nis", "step_ms")
TRUTH_NAME = "truth"


def estimator_pose(name: str) -> str:
    """Entity of an estimator's pose arrow."""
    return f"world/estimators/{name}/pose"


def estimator_ellipse(name: str) -> str:
    """Entity of an estimator's 3σ position ellipse."""
    return f"world/estimators/{name}/ellipse"


def estimator_path(name: str) -> str:
    """Entity of a whole trajectory (static, logged at the end); ``truth`` for the truth."""
    return f"world/paths/{name}"


def series_path(series: str, name: str) -> str:
    """Entity of one scalar series of one estimator."""
    if series not in SERIES:
        raise ValueError(f"unknown series {series!r}")
    return f"{METRICS}/{series}/{name}"


def entity_paths(estimator_names: Iterable[str]) -> list[str]:
    """Every per-step entity a run with these estimators logs (for checks and tests)."""
    paths = [TRUE_POSE, SCAN, FEATURE_WALLS, FEATURE_CORNERS, ASSOCIATIONS]
    for n in estimator_names:
        paths += [estimator_pose(n), estimator_ellipse(n)]
    return paths
