"""Where a run's Rerun recording puts things: the entity paths and the timeline.

Every entity path is a constant or a function here, so the logger
(:mod:`graphloc.outputs.recording`), the replay (:mod:`graphloc.outputs.replay`) and the
checks of a written recording agree on one layout.

Layout (all on the sequence timeline ``step``, except the static map, paths and view frames):

- ``world``: the world frame (x, y in metres); ``world/view`` (static) is the frame the map
  view draws in: the world turned so that y points up the screen. On a map much larger
  than the sonar's range the map view draws in ``world/follow/view`` instead: the same
  axes, with its origin moved each step to the primary estimator's position
  (``world/follow``, a translation), so that the view stays on the robot;
- ``world/map/walls`` (static ``LineStrips2D``), ``world/map/corners`` (static ``Points2D``);
- ``world/truth/pose``: the true pose (an arrow along the heading); ``world/truth/track``:
  the true path up to the step;
- ``world/estimators/<name>/pose``, ``.../ellipse`` and ``.../track``: each estimator's
  pose, its 3σ position ellipse (exaggerated, :data:`graphloc.outputs.scene.ELLIPSE_SCALE`)
  and its online path up to the step;
- ``world/paths/<name>``: each whole final trajectory (smoothed for the smoothers), logged
  once at the end (static; not in the map view by default, which shows the paths so far);
- ``world/robot``: the robot frame, a ``Transform3D`` per step placing it at the primary
  estimator's pose; ``world/robot/view`` (static) is the frame the robot view draws in
  (the robot frame turned so that forward points up the screen). Under ``world/robot``,
  in the robot frame: ``ellipse`` (the pose's 3σ ellipse, exaggerated), ``sonar/scan``
  (the sweep's echoes coloured by log amplitude), ``sonar/walls`` and ``sonar/corners``
  (extracted features by class), ``sonar/rejected`` (features the gate did not accept,
  labelled why), ``predicted/walls`` and ``predicted/corners`` (the map walls and corners
  a sonar may see from the estimate), ``associations`` (feature → matched map feature);
- ``metrics/<series>/<name>``: position error, heading error, NEES, NIS and step time
  (and the lost score, for a run that localizes globally), sent in bulk with
  ``send_columns`` at the end;
- ``events``: a text log of gate rejections and run events;
- ``run/featured_step`` (static): the step the replay opens on by default, one where
  every kind of thing above is drawn.
"""

from __future__ import annotations

from collections.abc import Iterable

__all__ = [
    "ASSOCIATIONS",
    "EVENTS",
    "FEATURED_STEP",
    "FEATURE_CORNERS",
    "FEATURE_WALLS",
    "FOLLOW",
    "FOLLOW_VIEW_FRAME",
    "GLOBAL_SERIES",
    "MAP_CORNERS",
    "MAP_VIEW_FRAME",
    "MAP_WALLS",
    "METRICS",
    "PREDICTED_CORNERS",
    "PREDICTED_WALLS",
    "REJECTED",
    "ROBOT",
    "ROBOT_ELLIPSE",
    "ROBOT_VIEW_FRAME",
    "SCAN",
    "SERIES",
    "TIMELINE",
    "TRUE_POSE",
    "TRUE_TRACK",
    "TRUTH_NAME",
    "WORLD",
    "entity_paths",
    "estimator_ellipse",
    "estimator_path",
    "estimator_pose",
    "estimator_track",
    "series_path",
]

TIMELINE = "step"
WORLD = "world"
MAP_VIEW_FRAME = "world/view"
FOLLOW = "world/follow"
FOLLOW_VIEW_FRAME = "world/follow/view"
MAP_WALLS = "world/map/walls"
MAP_CORNERS = "world/map/corners"
TRUE_POSE = "world/truth/pose"
TRUE_TRACK = "world/truth/track"
ROBOT = "world/robot"
ROBOT_VIEW_FRAME = "world/robot/view"
ROBOT_ELLIPSE = "world/robot/ellipse"
SCAN = "world/robot/sonar/scan"
FEATURE_WALLS = "world/robot/sonar/walls"
FEATURE_CORNERS = "world/robot/sonar/corners"
REJECTED = "world/robot/sonar/rejected"
PREDICTED_WALLS = "world/robot/predicted/walls"
PREDICTED_CORNERS = "world/robot/predicted/corners"
ASSOCIATIONS = "world/robot/associations"
EVENTS = "events"
METRICS = "metrics"
FEATURED_STEP = "run/featured_step"
#: Scalar series logged per estimator, ``metrics/<series>/<estimator>``.
SERIES = ("position_error_m", "heading_error_rad", "nees", "nis", "step_ms")
#: Series logged only by runs that localize globally (the per-step lost score).
GLOBAL_SERIES = ("lost_score",)
TRUTH_NAME = "truth"


def estimator_pose(name: str) -> str:
    """Entity of an estimator's pose arrow."""
    return f"world/estimators/{name}/pose"


def estimator_ellipse(name: str) -> str:
    """Entity of an estimator's 3σ position ellipse (exaggerated)."""
    return f"world/estimators/{name}/ellipse"


def estimator_track(name: str) -> str:
    """Entity of an estimator's online path up to the step."""
    return f"world/estimators/{name}/track"


def estimator_path(name: str) -> str:
    """Entity of a whole trajectory (static, logged at the end); ``truth`` for the truth."""
    return f"world/paths/{name}"


def series_path(series: str, name: str) -> str:
    """Entity of one scalar series of one estimator."""
    if series not in SERIES + GLOBAL_SERIES:
        raise ValueError(f"unknown series {series!r}")
    return f"{METRICS}/{series}/{name}"


def entity_paths(estimator_names: Iterable[str]) -> list[str]:
    """Every per-step entity a run with these estimators logs (for checks and tests)."""
    paths = [
        TRUE_POSE,
        TRUE_TRACK,
        FOLLOW,
        ROBOT,
        ROBOT_ELLIPSE,
        SCAN,
        FEATURE_WALLS,
        FEATURE_CORNERS,
    ]
    paths += [REJECTED, PREDICTED_WALLS, PREDICTED_CORNERS, ASSOCIATIONS]
    for n in estimator_names:
        paths += [estimator_pose(n), estimator_ellipse(n), estimator_track(n)]
    return paths
