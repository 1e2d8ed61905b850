r"""The Rerun recording of a run: a logger, its colours, and the default blueprint.

The runner owns the logger and calls it with data; simulators and estimators never
touch Rerun. :class:`NullLogger` has the same methods and does nothing, so a run without
a recording takes the same code path. Where each thing is logged (the entity paths and
the timeline) is :mod:`graphloc.outputs.entities`; the geometry of what is drawn (the
robot frame, the exaggerated ellipses, the features and their associations) is
:mod:`graphloc.outputs.scene`.

The blueprint has two 2-D views side by side. The **map view** shows the whole map, the
true and estimated paths up to the step, each estimator's pose and its 3σ ellipse
(× :data:`~graphloc.outputs.scene.ELLIPSE_SCALE`, dead reckoning's at true size,
labelled so); on a map much larger than
the sonar's range it opens zoomed on the robot and follows it (its frame, ``world/follow``,
is moved to the estimate each step, axes fixed). The **robot view**'s
origin is the robot frame, placed each step at the primary estimator's pose, so it follows
the robot by itself: the sweep's echoes coloured by amplitude, the extracted walls and
corners by class, the map walls and corners predicted from the estimate, each association,
the rejected features, and the pose's 3σ ellipse. Rerun's 2-D views draw y downwards, so
each view draws in a fixed child frame (``world/view``, ``world/robot/view``) turned so that
the world's y, and the robot's forward direction, point up the screen and left stays left.

The **featured step** (``run/featured_step``) is the first step showing the most kinds of
things at once (echoes, extracted walls and corners, predicted walls and corners,
associations, rejected features), then the most associations; ``graphloc replay`` opens on it.

The paths up to the step are logged each step as one line strip; past
:data:`TRACK_POINTS` poses its older part is thinned to every k-th pose (the newest half
stays whole), so a long run's recording grows linearly, not quadratically.
"""

from __future__ import annotations

import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np

from graphloc.outputs.entities import (
    ASSOCIATIONS,
    EVENTS,
    FEATURE_CORNERS,
    FEATURE_WALLS,
    FEATURED_STEP,
    FOLLOW,
    FOLLOW_VIEW_FRAME,
    MAP_CORNERS,
    MAP_VIEW_FRAME,
    MAP_WALLS,
    METRICS,
    PREDICTED_CORNERS,
    PREDICTED_WALLS,
    REJECTED,
    ROBOT,
    ROBOT_ELLIPSE,
    ROBOT_VIEW_FRAME,
    SCAN,
    TIMELINE,
    TRUE_POSE,
    TRUE_TRACK,
    TRUTH_NAME,
    estimator_ellipse,
    estimator_path,
    estimator_pose,
    estimator_track,
    series_path,
)
from graphloc.outputs.scene import (
    RobotScene,
    covariance_ellipse_world,
    ellipse_label,
    ellipse_scale,
    robot_scene,
)

__all__ = [
    "MAP_VIEW_TO_WORLD",
    "ROBOT_VIEW_TO_ROBOT",
    "TRACK_POINTS",
    "NullLogger",
    "RerunLogger",
    "default_blueprint",
    "follows_robot",
    "map_bounds",
    "track_points",
]

_PALETTE = {
    TRUTH_NAME: (40, 170, 60),
    "odometry": (220, 60, 50),
    "ekf": (240, 160, 30),
    "isam2": (40, 110, 230),
    "batch": (150, 70, 200),
    "fixed_lag": (20, 180, 190),
}
_WALL_COLOR = (150, 150, 150)
_PREDICTED_COLOR = (235, 235, 235)
_FEATURE_COLORS = {"wall": (30, 140, 255), "corner": (255, 130, 0)}
_ASSOC_COLOR = (250, 220, 40)
_REJECTED_COLOR = (255, 40, 40)
_ARROW_M = 0.6
#: Poses a path up to the step keeps whole; beyond, its older half is thinned.
TRACK_POINTS = 400
# A map this many times longer than the sonar's range opens zoomed on the robot.
_ZOOM_RATIO = 4.0
# Negative radii are screen points: lines stay visible at any zoom.
_PT = -1.0

#: ``p_world = M p_view`` for the map view's frame: y up the screen.
MAP_VIEW_TO_WORLD = np.diag([1.0, -1.0, -1.0])
#: ``p_robot = M p_view`` for the robot view's frame: forward up the screen, left on the left.
ROBOT_VIEW_TO_ROBOT = np.array([[0.0, -1.0, 0.0], [-1.0, 0.0, 0.0], [0.0, 0.0, -1.0]])


def _color(name: str) -> tuple[int, int, int]:
    if name in _PALETTE:
        return _PALETTE[name]
    h = sum(ord(c) for c in name)  # stable across processes, unlike hash()
    return (60 + h * 37 % 180, 60 + h * 71 % 180, 60 + h * 113 % 180)


def map_bounds(world_map: Any, margin_m: float = 1.0) -> tuple[tuple[float, float], ...]:
    """``((x_min, x_max), (y_min, y_max))`` of a map's walls plus a margin, metres."""
    pts = np.vstack([np.asarray(world_map.starts, float), np.asarray(world_map.ends, float)])
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def follows_robot(world_map: Any, range_m: float) -> bool:
    """Whether the map view follows the robot: the map's larger side exceeds
    ``_ZOOM_RATIO`` sonar ranges (the whole map would leave the sonar's picture too small)."""
    (x0, x1), (y0, y1) = map_bounds(world_map)
    return max(x1 - x0, y1 - y0) > _ZOOM_RATIO * range_m


def track_points(points: np.ndarray, limit: int = TRACK_POINTS) -> np.ndarray:
    """A path up to the step as drawn: whole up to ``limit`` points, else thinned.

    The newest ``limit // 2`` points stay whole; the older ones are taken at a stride
    that leaves about ``limit // 2`` of them, always keeping the first.
    """
    p = np.asarray(points, dtype=float)
    if len(p) <= limit:
        return p
    keep = limit // 2
    old = p[: len(p) - keep]
    stride = -(-len(old) // keep)  # ceiling division
    return np.concatenate([old[::stride], p[len(p) - keep :]])


def default_blueprint(
    bounds: tuple[tuple[float, float], ...] | None = None,
    range_m: float = 8.0,
    *,
    follow: bool = False,
) -> Any:
    """The default layout: the map view, the robot view, the time series and the text log.

    Parameters
    ----------
    bounds
        ``((x_min, x_max), (y_min, y_max))`` world frame, what the map view opens on
        (default: fit everything, which a diverging dead-reckoning path can make huge).
    range_m
        The sonar's range: the robot view shows a square of ``2 (range + 0.5 m)``.
    follow
        The map view draws in ``world/follow/view`` and opens on ``2 (range + 2 m)``
        about the robot (``bounds`` is then unused).
    """
    import rerun.blueprint as rrb

    visual = None
    if follow:
        f = range_m + 2.0
        visual = rrb.VisualBounds2D(x_range=[-f, f], y_range=[-f, f])
    elif bounds is not None:
        # The map view's frame has y negated (MAP_VIEW_TO_WORLD).
        (x0, x1), (y0, y1) = bounds
        visual = rrb.VisualBounds2D(x_range=[x0, x1], y_range=[-y1, -y0])
    h = range_m + 0.5
    map_view = rrb.Spatial2DView(
        origin=f"/{FOLLOW_VIEW_FRAME if follow else MAP_VIEW_FRAME}",
        contents=[
            "+ /world/**",
            "- /world/paths/**",
            "- /world/robot/predicted/**",
            f"- /{ROBOT_ELLIPSE}",
            f"- /{ASSOCIATIONS}",
        ],
        name="map",
        visual_bounds=visual,
    )
    robot_view = rrb.Spatial2DView(
        origin=f"/{ROBOT_VIEW_FRAME}",
        contents=[f"+ /{ROBOT}/**", "+ /world/map/**"],
        name="robot (estimated frame)",
        visual_bounds=rrb.VisualBounds2D(x_range=[-h, h], y_range=[-h, h]),
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            map_view,
            robot_view,
            rrb.Vertical(
                rrb.Tabs(
                    rrb.TimeSeriesView(
                        origin=f"/{METRICS}/position_error_m", name="position error"
                    ),
                    rrb.TimeSeriesView(
                        origin=f"/{METRICS}/heading_error_rad", name="heading error"
                    ),
                    rrb.TimeSeriesView(origin=f"/{METRICS}/nees", name="NEES"),
                    rrb.TimeSeriesView(origin=f"/{METRICS}/nis", name="NIS"),
                    rrb.TimeSeriesView(origin=f"/{METRICS}/step_ms", name="step time"),
                ),
                rrb.TextLogView(origin=f"/{EVENTS}", name="events"),
                row_shares=[3, 2],
            ),
            column_shares=[2, 3, 2],
        ),
        collapse_panels=True,
    )


class NullLogger:
    """A logger that records nothing; the same methods as :class:`RerunLogger`."""

    def log_map(self, world_map: Any) -> None:
        """Log the static map."""

    def set_step(self, index: int) -> None:
        """Set the ``step`` timeline for the following calls."""

    def log_truth(self, pose_world: np.ndarray) -> None:
        """Log the true pose and the true path up to the current step."""

    def log_estimate(self, name: str, pose_world: np.ndarray, covariance_body: np.ndarray) -> None:
        """Log an estimator's pose, 3σ ellipse (exaggerated) and path up to the current step."""

    def log_robot(
        self,
        name: str,
        pose_world: np.ndarray,
        covariance_body: np.ndarray,
        scan: Any,
        features: Sequence[Any],
        associations: Any = None,
    ) -> None:
        """Log the robot frame at estimator ``name``'s pose and the step's sonar picture in it."""

    def log_event(self, text: str, level: str = "INFO") -> None:
        """Add a line to the text log at the current step."""

    def log_series(self, name: str, steps: np.ndarray, **series: np.ndarray) -> None:
        """Send whole scalar series of one estimator (keys from :data:`SERIES`)."""

    def log_path(self, name: str, poses_world: np.ndarray) -> None:
        """Log a whole trajectory (static)."""

    @property
    def featured_step(self) -> int | None:
        """The step the replay opens on; ``None``: nothing was recorded."""
        return None

    def close(self) -> bytes | None:
        """Flush and close the recording; its bytes (``None``: nothing was recorded)."""
        return None


class RerunLogger(NullLogger):
    """Log a run into a Rerun recording held in memory; :meth:`close` returns its bytes.

    Computing a run writes no file: the caller decides where the recording goes (the run
    folder writes it as ``run.rrd``, whole or not at all).

    Parameters
    ----------
    world_map
        The map (a ``LineMap``): the robot view draws the walls and corners predicted from
        the estimate, and the map view opens on its extent.
    recording_name
        Shown in the viewer.
    range_m
        The sonar's range, metres: the robot view's extent and what may be seen.
    visibility_margin_m
        The association's visibility margin, metres (which map walls are candidates).
    """

    def __init__(
        self,
        world_map: Any = None,
        recording_name: str = "",
        *,
        range_m: float = 8.0,
        visibility_margin_m: float = 0.0,
    ):
        import rerun as rr

        self._rr = rr
        self._map = world_map
        self._range_m = float(range_m)
        self._margin_m = float(visibility_margin_m)
        self._rec = rr.RecordingStream("graphloc", recording_id=uuid.uuid4())
        self._rec.set_log_time_enabled(False)
        self._stream = self._rec.binary_stream()
        if recording_name:
            self._rec.send_recording_name(recording_name)
        self._step = 0
        self._tracks: dict[str, list[np.ndarray]] = {}
        # (kinds shown, associations, -step) of the best step so far.
        self._featured: tuple[int, int, int] | None = None
        self._data: bytes | None = None
        self._log_view_frames()

    def _log_view_frames(self) -> None:
        rr = self._rr
        for entity, mat in (
            (MAP_VIEW_FRAME, MAP_VIEW_TO_WORLD),
            (FOLLOW_VIEW_FRAME, MAP_VIEW_TO_WORLD),
            (ROBOT_VIEW_FRAME, ROBOT_VIEW_TO_ROBOT),
        ):
            self._rec.log(entity, rr.Transform3D(mat3x3=mat), static=True)

    # -- static ---------------------------------------------------------------------------
    def log_map(self, world_map: Any) -> None:
        rr = self._rr
        self._map = world_map
        starts = np.asarray(world_map.starts, dtype=float).reshape(-1, 2)
        ends = np.asarray(world_map.ends, dtype=float).reshape(-1, 2)
        strips = np.stack([starts, ends], axis=1)
        self._rec.log(
            MAP_WALLS,
            rr.LineStrips2D(strips, colors=_WALL_COLOR, radii=1.5 * _PT, draw_order=10.0),
            static=True,
        )
        corners = np.asarray(getattr(world_map, "corner_points", np.zeros((0, 2))), float)
        self._rec.log(
            MAP_CORNERS,
            rr.Points2D(
                corners.reshape(-1, 2), colors=_WALL_COLOR, radii=2.5 * _PT, draw_order=11.0
            ),
            static=True,
        )

    def log_path(self, name: str, poses_world: np.ndarray) -> None:
        p = np.asarray(poses_world, dtype=float).reshape(-1, 3)
        self._rec.log(
            estimator_path(name),
            self._rr.LineStrips2D([p[:, :2]], colors=_color(name), radii=_PT),
            static=True,
        )

    # -- per step -------------------------------------------------------------------------
    def set_step(self, index: int) -> None:
        self._step = int(index)
        self._rec.set_time(TIMELINE, sequence=self._step)

    def _arrow(self, entity: str, pose_world: np.ndarray, name: str) -> None:
        x, y, theta = (float(v) for v in np.asarray(pose_world, dtype=float)[:3])
        vec = [[_ARROW_M * np.cos(theta), _ARROW_M * np.sin(theta)]]
        self._rec.log(
            entity,
            self._rr.Arrows2D(
                origins=[[x, y]],
                vectors=vec,
                colors=_color(name),
                radii=2.0 * _PT,
                labels=[name],
                show_labels=False,
                draw_order=70.0,
            ),
        )

    def _track(self, entity: str, name: str, pose_world: np.ndarray) -> None:
        track = self._tracks.setdefault(entity, [])
        track.append(np.asarray(pose_world, dtype=float)[:2])
        self._rec.log(
            entity,
            self._rr.LineStrips2D(
                [track_points(np.asarray(track))],
                colors=_color(name),
                radii=_PT,
                draw_order=20.0,
            ),
        )

    def log_truth(self, pose_world: np.ndarray) -> None:
        self._arrow(TRUE_POSE, pose_world, TRUTH_NAME)
        self._track(TRUE_TRACK, TRUTH_NAME, pose_world)

    def log_estimate(self, name: str, pose_world: np.ndarray, covariance_body: np.ndarray) -> None:
        self._arrow(estimator_pose(name), pose_world, name)
        self._track(estimator_track(name), name, pose_world)
        outline = covariance_ellipse_world(pose_world, covariance_body, scale=ellipse_scale(name))
        self._rec.log(
            estimator_ellipse(name),
            self._rr.LineStrips2D(
                [outline],
                colors=_color(name),
                radii=_PT,
                labels=[f"{name} {ellipse_label(name)}"],
                draw_order=60.0,
            ),
        )

    def log_robot(
        self,
        name: str,
        pose_world: np.ndarray,
        covariance_body: np.ndarray,
        scan: Any,
        features: Sequence[Any],
        associations: Any = None,
    ) -> None:
        rr = self._rr
        pose = np.asarray(pose_world, dtype=float)[:3]
        self._rec.log(FOLLOW, rr.Transform3D(translation=[pose[0], pose[1], 0.0]))
        self._rec.log(
            ROBOT,
            rr.Transform3D(
                translation=[pose[0], pose[1], 0.0],
                rotation_axis_angle=rr.RotationAxisAngle(axis=[0.0, 0.0, 1.0], radians=pose[2]),
            ),
        )
        if self._map is None:
            raise ValueError("log_robot needs the map: pass it to RerunLogger or log_map first")
        scene = robot_scene(
            pose,
            covariance_body,
            scan,
            features,
            associations,
            self._map,
            range_m=self._range_m,
            margin_m=self._margin_m,
            ellipse_scale=ellipse_scale(name),
        )
        self._log_scene(scene, name)
        rank = (*scene.richness, -self._step)
        if self._featured is None or rank > self._featured:
            self._featured = rank

    def _log_scene(self, scene: RobotScene, name: str) -> None:
        rr, log = self._rr, self._rec.log
        log(
            ROBOT_ELLIPSE,
            rr.LineStrips2D(
                [scene.ellipse],
                colors=_color(name),
                radii=1.5 * _PT,
                labels=[f"{name} {ellipse_label(name)}"],
                draw_order=55.0,
            ),
        )
        log(
            SCAN,
            rr.Points2D(
                scene.scan_points, colors=scene.scan_colors, radii=2.5 * _PT, draw_order=30.0
            ),
        )
        log(
            PREDICTED_WALLS,
            rr.LineStrips2D(
                scene.predicted_walls, colors=_PREDICTED_COLOR, radii=2.5 * _PT, draw_order=15.0
            ),
        )
        log(
            PREDICTED_CORNERS,
            rr.Points2D(
                scene.predicted_corners, colors=_PREDICTED_COLOR, radii=6.0 * _PT, draw_order=16.0
            ),
        )
        log(
            FEATURE_WALLS,
            rr.LineStrips2D(
                scene.wall_segments,
                colors=_FEATURE_COLORS["wall"],
                radii=3.0 * _PT,
                draw_order=40.0,
            ),
        )
        log(
            FEATURE_CORNERS,
            rr.Points2D(
                scene.corner_points,
                colors=_FEATURE_COLORS["corner"],
                radii=5.0 * _PT,
                draw_order=41.0,
            ),
        )
        log(
            ASSOCIATIONS,
            rr.LineStrips2D(
                scene.associations, colors=_ASSOC_COLOR, radii=1.5 * _PT, draw_order=50.0
            ),
        )
        log(
            REJECTED,
            rr.Points2D(
                scene.rejected_points,
                colors=_REJECTED_COLOR,
                radii=7.0 * _PT,
                labels=list(scene.rejected_labels),
                draw_order=45.0,
            ),
        )

    def log_event(self, text: str, level: str = "INFO") -> None:
        self._rec.log(EVENTS, self._rr.TextLog(text, level=level))

    # -- bulk -----------------------------------------------------------------------------
    def log_series(self, name: str, steps: np.ndarray, **series: np.ndarray) -> None:
        rr = self._rr
        idx = np.asarray(steps, dtype=np.int64)
        for key, values in series.items():
            entity = series_path(key, name)
            v = np.asarray(values, dtype=float).reshape(-1)
            if len(v) != len(idx):
                raise ValueError(f"{key}: {len(v)} values for {len(idx)} steps")
            self._rec.log(entity, rr.SeriesLines(colors=_color(name), names=name), static=True)
            self._rec.send_columns(
                entity,
                indexes=[rr.TimeColumn(TIMELINE, sequence=idx)],
                columns=rr.Scalars.columns(scalars=v),
            )

    @property
    def featured_step(self) -> int | None:
        """The step the replay opens on (see the module notes), ``None`` before any step."""
        return None if self._featured is None else -self._featured[2]

    def close(self) -> bytes:
        """Send the blueprint, flush and close the recording; its bytes (an ``.rrd`` file)."""
        if self._data is None:
            if self._featured is not None:
                self._rec.log(
                    FEATURED_STEP, self._rr.AnyValues(step_index=self.featured_step), static=True
                )
            bounds, follow = None, False
            if self._map is not None:
                bounds = map_bounds(self._map)
                follow = self._featured is not None and follows_robot(self._map, self._range_m)
            blueprint = default_blueprint(bounds, self._range_m, follow=follow)
            self._rec.send_blueprint(blueprint, make_active=True, make_default=True)
            self._rec.flush()
            self._data = bytes(self._stream.read(flush=True) or b"")
            self._rec.disconnect()
        return self._data
