r"""The Rerun recording of a run: a logger, its colours and geometry, and the default blueprint.

The runner owns the logger and calls it with data; simulators and estimators never
touch Rerun. :class:`NullLogger` has the same methods and does nothing, so a run without
a recording takes the same code path. Where each thing is logged (the entity paths and
the timeline) is :mod:`graphloc.outputs.entities`; its names are re-exported here.

An estimator's covariance is in the Pose2 *body* tangent, so its position block is
rotated to the world before its 3σ ellipse is drawn: ``Σ_W = R(θ) Σ_B R(θ)ᵀ``.

Scan and features are drawn from the primary estimator's pose, not the true one: what
the user sees is how well the estimate makes the sonar agree with the map.
"""

from __future__ import annotations

import math
import uuid
from collections.abc import Sequence
from typing import Any

import numpy as np

from graphloc.outputs.entities import (
    ASSOCIATIONS,
    EVENTS,
    FEATURE_CORNERS,
    FEATURE_WALLS,
    MAP_CORNERS,
    MAP_WALLS,
    METRICS,
    SCAN,
    TIMELINE,
    TRUE_POSE,
    TRUTH_NAME,
    WORLD,
    estimator_ellipse,
    estimator_path,
    estimator_pose,
    series_path,
)

__all__ = [
    "NullLogger",
    "RerunLogger",
    "covariance_ellipse_world",
    "default_blueprint",
    "map_bounds",
]

_PALETTE = {
    TRUTH_NAME: (40, 170, 60),
    "odometry": (220, 60, 50),
    "ekf": (240, 160, 30),
    "isam2": (40, 110, 230),
    "batch": (150, 70, 200),
    "fixed_lag": (20, 180, 190),
}
_WALL_COLOR = (90, 90, 90)
_FEATURE_COLORS = {"wall": (30, 120, 255), "corner": (255, 120, 0)}
_ASSOC_COLOR = (250, 220, 40)
# A few samples of the viridis map, interpolated: amplitude colours without matplotlib.
_VIRIDIS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float
)
_ARROW_M = 0.6
_ELLIPSE_POINTS = 48


def _color(name: str) -> tuple[int, int, int]:
    if name in _PALETTE:
        return _PALETTE[name]
    h = sum(ord(c) for c in name)  # stable across processes, unlike hash()
    return (60 + h * 37 % 180, 60 + h * 71 % 180, 60 + h * 113 % 180)


def amplitude_colors(amplitude: np.ndarray) -> np.ndarray:
    """``(n, 3)`` uint8 colours for echo amplitudes, viridis over the log amplitude."""
    a = np.asarray(amplitude, dtype=float)
    out = np.zeros((len(a), 3), dtype=np.uint8)
    ok = np.isfinite(a) & (a > 0)
    if not np.any(ok):
        return out
    la = np.log(a[ok])
    lo, hi = float(la.min()), float(la.max())
    u = (la - lo) / (hi - lo) if hi > lo else np.ones_like(la)
    pos = u * (len(_VIRIDIS) - 1)
    i = np.minimum(pos.astype(int), len(_VIRIDIS) - 2)
    f = (pos - i)[:, None]
    out[ok] = np.round(_VIRIDIS[i] * (1 - f) + _VIRIDIS[i + 1] * f).astype(np.uint8)
    return out


def covariance_ellipse_world(
    pose_world: np.ndarray, covariance_body: np.ndarray, n_sigma: float = 3.0
) -> np.ndarray:
    """Outline of the ``n_sigma`` position ellipse, ``(k, 2)`` world points, closed.

    Parameters
    ----------
    pose_world
        ``[x_m, y_m, theta_rad]``.
    covariance_body
        3x3 pose covariance in the Pose2 body tangent; its position block is rotated by
        ``R(θ)`` into the world frame.
    """
    x, y, theta = (float(v) for v in np.asarray(pose_world, dtype=float)[:3])
    c, s = math.cos(theta), math.sin(theta)
    rot = np.array([[c, -s], [s, c]])
    sigma_w = rot @ np.asarray(covariance_body, dtype=float)[:2, :2] @ rot.T
    sigma_w = 0.5 * (sigma_w + sigma_w.T)
    vals, vecs = np.linalg.eigh(sigma_w)
    radii = n_sigma * np.sqrt(np.clip(vals, 0.0, None))
    t = np.linspace(0.0, 2.0 * math.pi, _ELLIPSE_POINTS)
    unit = np.stack([np.cos(t), np.sin(t)], axis=1)
    return np.array([x, y]) + (unit * radii) @ vecs.T


def _to_world(pose_world: np.ndarray, points_robot: np.ndarray) -> np.ndarray:
    x, y, theta = (float(v) for v in pose_world[:3])
    c, s = math.cos(theta), math.sin(theta)
    p = np.asarray(points_robot, dtype=float).reshape(-1, 2)
    return np.stack([x + c * p[:, 0] - s * p[:, 1], y + s * p[:, 0] + c * p[:, 1]], axis=1)


def _closest_on_segment(point: np.ndarray, start: np.ndarray, end: np.ndarray) -> np.ndarray:
    d = end - start
    den = float(d @ d)
    u = 0.0 if den == 0 else float(np.clip((point - start) @ d / den, 0.0, 1.0))
    return start + u * d


def _feature_kind(feature: Any) -> str:
    kind = getattr(feature, "kind", "wall")
    return str(getattr(kind, "value", kind))


def _association_pairs(associations: Any) -> list[tuple[int, str, int]]:
    """Normalize an estimator's associations to ``(feature_index, kind, map_index)``.

    Accepts an ``Association`` (its ``matches``), pairs ``(feature_index, map_index)``
    (a wall), triples
    ``(feature_index, kind, map_index)``, or objects with ``feature_index`` and
    ``map_index`` (and optional ``kind``) attributes.
    """
    out: list[tuple[int, str, int]] = []
    if associations is None:
        return out
    # graphloc.association.gate.Association keeps its accepted pairings in ``matches``.
    items = getattr(associations, "matches", associations)
    for a in items:
        if hasattr(a, "feature_index"):
            kind = getattr(a, "kind", "wall")
            out.append((int(a.feature_index), str(getattr(kind, "value", kind)), int(a.map_index)))
        elif len(a) == 3:
            kind = a[1]
            out.append((int(a[0]), str(getattr(kind, "value", kind)), int(a[2])))
        else:
            out.append((int(a[0]), "wall", int(a[1])))
    return out


def map_bounds(world_map: Any, margin_m: float = 1.0) -> tuple[tuple[float, float], ...]:
    """``((x_min, x_max), (y_min, y_max))`` of a map's walls plus a margin, metres."""
    pts = np.vstack([np.asarray(world_map.starts, float), np.asarray(world_map.ends, float)])
    lo, hi = pts.min(axis=0) - margin_m, pts.max(axis=0) + margin_m
    return (float(lo[0]), float(hi[0])), (float(lo[1]), float(hi[1]))


def default_blueprint(bounds: tuple[tuple[float, float], ...] | None = None) -> Any:
    """The default layout: the 2D map, the error / NEES time series, the text log.

    Parameters
    ----------
    bounds
        ``((x_min, x_max), (y_min, y_max))`` the map view opens on (default: fit
        everything, which a diverging dead-reckoning path can make huge).
    """
    import rerun.blueprint as rrb

    visual = (
        None
        if bounds is None
        else rrb.VisualBounds2D(x_range=list(bounds[0]), y_range=list(bounds[1]))
    )
    return rrb.Blueprint(
        rrb.Horizontal(
            rrb.Spatial2DView(origin=f"/{WORLD}", name="map", visual_bounds=visual),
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
            column_shares=[3, 2],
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
        """Log the true pose at the current step."""

    def log_estimate(self, name: str, pose_world: np.ndarray, covariance_body: np.ndarray) -> None:
        """Log an estimator's pose and 3σ ellipse at the current step."""

    def log_scan(self, pose_world: np.ndarray, scan: Any) -> None:
        """Log the sonar sweep, echoes placed from ``pose_world``."""

    def log_features(
        self,
        pose_world: np.ndarray,
        features: Sequence[Any],
        associations: Any = (),
        world_map: Any = None,
    ) -> None:
        """Log extracted features and their associations, placed from ``pose_world``."""

    def log_event(self, text: str, level: str = "INFO") -> None:
        """Add a line to the text log at the current step."""

    def log_series(self, name: str, steps: np.ndarray, **series: np.ndarray) -> None:
        """Send whole scalar series of one estimator (keys from :data:`SERIES`)."""

    def log_path(self, name: str, poses_world: np.ndarray) -> None:
        """Log a whole trajectory (static)."""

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
        The map, if known now: the map view opens on its extent.
    recording_name
        Shown in the viewer.
    """

    def __init__(self, world_map: Any = None, recording_name: str = ""):
        import rerun as rr

        self._rr = rr
        self._rec = rr.RecordingStream("graphloc", recording_id=uuid.uuid4())
        self._rec.set_log_time_enabled(False)
        self._stream = self._rec.binary_stream()
        bounds = None if world_map is None else map_bounds(world_map)
        self._rec.send_blueprint(default_blueprint(bounds), make_active=True, make_default=True)
        if recording_name:
            self._rec.send_recording_name(recording_name)
        self._data: bytes | None = None

    # -- static ---------------------------------------------------------------------------
    def log_map(self, world_map: Any) -> None:
        rr = self._rr
        starts = np.asarray(world_map.starts, dtype=float).reshape(-1, 2)
        ends = np.asarray(world_map.ends, dtype=float).reshape(-1, 2)
        strips = np.stack([starts, ends], axis=1)
        self._rec.log(
            MAP_WALLS, rr.LineStrips2D(strips, colors=_WALL_COLOR, radii=0.04), static=True
        )
        corners = np.asarray(getattr(world_map, "corner_points", np.zeros((0, 2))), float)
        self._rec.log(
            MAP_CORNERS,
            rr.Points2D(corners.reshape(-1, 2), colors=(60, 60, 60), radii=0.08),
            static=True,
        )

    def log_path(self, name: str, poses_world: np.ndarray) -> None:
        p = np.asarray(poses_world, dtype=float).reshape(-1, 3)
        self._rec.log(
            estimator_path(name),
            self._rr.LineStrips2D([p[:, :2]], colors=_color(name), radii=0.02),
            static=True,
        )

    # -- per step -------------------------------------------------------------------------
    def set_step(self, index: int) -> None:
        self._rec.set_time(TIMELINE, sequence=int(index))

    def _arrow(self, entity: str, pose_world: np.ndarray, color: tuple[int, int, int]) -> None:
        x, y, theta = (float(v) for v in np.asarray(pose_world, dtype=float)[:3])
        vec = [[_ARROW_M * math.cos(theta), _ARROW_M * math.sin(theta)]]
        self._rec.log(
            entity, self._rr.Arrows2D(origins=[[x, y]], vectors=vec, colors=color, radii=0.03)
        )

    def log_truth(self, pose_world: np.ndarray) -> None:
        self._arrow(TRUE_POSE, pose_world, _color(TRUTH_NAME))

    def log_estimate(self, name: str, pose_world: np.ndarray, covariance_body: np.ndarray) -> None:
        color = _color(name)
        self._arrow(estimator_pose(name), pose_world, color)
        outline = covariance_ellipse_world(pose_world, covariance_body)
        self._rec.log(
            estimator_ellipse(name), self._rr.LineStrips2D([outline], colors=color, radii=0.01)
        )

    def log_scan(self, pose_world: np.ndarray, scan: Any) -> None:
        rr = self._rr
        if scan is None:
            self._rec.log(SCAN, rr.Points2D(np.zeros((0, 2))))
            return
        r = np.asarray(scan.range_m, dtype=float)
        b = np.asarray(scan.bearings_rad, dtype=float)
        ok = np.isfinite(r)
        pts = _to_world(np.asarray(pose_world, float), np.stack([r * np.cos(b), r * np.sin(b)], 1))
        colors = amplitude_colors(np.asarray(scan.amplitude, dtype=float))
        self._rec.log(SCAN, rr.Points2D(pts[ok], colors=colors[ok], radii=0.04))

    def log_features(
        self,
        pose_world: np.ndarray,
        features: Sequence[Any],
        associations: Any = (),
        world_map: Any = None,
    ) -> None:
        rr = self._rr
        pose = np.asarray(pose_world, dtype=float)
        wall_strips, wall_colors, corner_pts, corner_colors = [], [], [], []
        anchors: dict[int, np.ndarray] = {}
        for i, f in enumerate(features):
            kind = _feature_kind(f)
            z = np.asarray(f.z, dtype=float)
            if kind == "corner":
                p = _to_world(pose, z)[0]
                corner_pts.append(p)
                corner_colors.append(_FEATURE_COLORS["corner"])
            else:
                phi, rng = float(z[0]), float(z[1])
                foot = np.array([rng * math.cos(phi), rng * math.sin(phi)])
                along = 0.5 * np.array([-math.sin(phi), math.cos(phi)])
                seg = _to_world(pose, np.stack([foot - along, foot + along]))
                wall_strips.append(seg)
                wall_colors.append(_FEATURE_COLORS["wall"])
                p = seg.mean(axis=0)
            anchors[i] = p
        self._rec.log(
            FEATURE_WALLS,
            rr.LineStrips2D(wall_strips, colors=wall_colors or None, radii=0.05),
        )
        self._rec.log(
            FEATURE_CORNERS,
            rr.Points2D(
                np.asarray(corner_pts).reshape(-1, 2), colors=corner_colors or None, radii=0.12
            ),
        )
        links = []
        if world_map is not None:
            starts = np.asarray(world_map.starts, dtype=float)
            ends = np.asarray(world_map.ends, dtype=float)
            corners = np.asarray(getattr(world_map, "corner_points", np.zeros((0, 2))), float)
            for fi, kind, mi in _association_pairs(associations):
                if fi not in anchors:
                    continue
                a = anchors[fi]
                if kind == "corner":
                    if 0 <= mi < len(corners):
                        links.append(np.stack([a, corners[mi]]))
                elif 0 <= mi < len(starts):
                    links.append(np.stack([a, _closest_on_segment(a, starts[mi], ends[mi])]))
        self._rec.log(ASSOCIATIONS, rr.LineStrips2D(links, colors=_ASSOC_COLOR, radii=0.02))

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

    def close(self) -> bytes:
        """Flush and close the recording; its bytes (an ``.rrd`` file's content)."""
        if self._data is None:
            self._rec.flush()
            self._data = bytes(self._stream.read(flush=True) or b"")
            self._rec.disconnect()
        return self._data
