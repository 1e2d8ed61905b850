r"""What the recording draws at one step, as plain arrays: the geometry behind the views.

The recording (:mod:`graphloc.outputs.recording`) logs these arrays; nothing here calls
Rerun, so the geometry is tested on its own.

**Robot frame.** The robot view shows everything in the frame of the primary estimator's
pose ``x̂ = [x, y, θ]`` (x forward, y left, metres). A world point ``p`` is at
``R(θ)ᵀ (p − t)`` in it, ``t = [x, y]``. The sonar's echoes and features are measured in
that frame already (sensor frame = robot frame), so they are drawn as measured; the map
is drawn where the estimate puts it. When the estimate is right the two coincide.

**Uncertainty ellipse.** The 3σ position ellipse of a covariance ``P`` in the Pose2 body
tangent is ``{3 k L u : |u| = 1}`` with ``L Lᵀ = P_xy`` (eigen-decomposition), ``k`` the
exaggeration factor (:data:`ELLIPSE_SCALE`; centimetre ellipses on a map of metres are
invisible otherwise); dead reckoning's ellipses, metres wide, are drawn at true size
(:func:`ellipse_scale`). In the robot frame the body covariance is used as it is; on the
map its position block is rotated to the world first, ``Σ_W = R(θ) Σ_B R(θ)ᵀ``.

**Features.** A wall feature ``[φ, r]`` is the line whose foot (its point nearest the
robot) is ``r [cos φ, sin φ]``; it is drawn as a segment of :data:`WALL_FEATURE_M`
centred there. A map wall predicted from the estimate is drawn as its segment in the
robot frame, clipped to the sonar's range; its predicted feature's foot is the nearest
point of its infinite line to the robot. An association joins the feature's foot to the
foot of the map line it was matched with (a corner: the measured point to the map
corner), so its length is the innovation seen in the plane.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.association.candidates import candidate_corners, candidate_walls

__all__ = [
    "ELLIPSE_LABEL",
    "ELLIPSE_SCALE",
    "TRUE_SIZE_ELLIPSES",
    "WALL_FEATURE_M",
    "RobotScene",
    "amplitude_colors",
    "association_pairs",
    "clip_segment_to_disc",
    "covariance_ellipse",
    "covariance_ellipse_world",
    "ellipse_label",
    "ellipse_scale",
    "robot_scene",
    "to_robot",
    "to_world",
]

#: Exaggeration of every uncertainty ellipse drawn on a map (recording and figures).
ELLIPSE_SCALE = 20.0
#: How the legends and labels state it.
ELLIPSE_LABEL = f"3σ × {ELLIPSE_SCALE:g}"
#: Estimators whose ellipses are metres wide and are drawn at true size.
TRUE_SIZE_ELLIPSES = frozenset({"odometry"})
#: Length of the segment that draws an extracted wall, metres.
WALL_FEATURE_M = 1.0

_ELLIPSE_POINTS = 48
# A few samples of the viridis map, interpolated: amplitude colours without matplotlib.
_VIRIDIS = np.array(
    [[68, 1, 84], [59, 82, 139], [33, 145, 140], [94, 201, 98], [253, 231, 37]], dtype=float
)
_ACCEPTED = 0
_STATUS_NAMES = {1: "gated out", 2: "ambiguous", 3: "invalid"}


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


def ellipse_scale(name: str) -> float:
    """The exaggeration of an estimator's ellipses: 1 for dead reckoning, else the factor."""
    return 1.0 if name in TRUE_SIZE_ELLIPSES else ELLIPSE_SCALE


def ellipse_label(name: str) -> str:
    """How a legend states an estimator's ellipses: ``"3σ"`` or ``"3σ × 20"``."""
    k = ellipse_scale(name)
    return "3σ" if k == 1.0 else f"3σ × {k:g}"


def _rotation(theta_rad: float) -> np.ndarray:
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s], [s, c]])


def covariance_ellipse(
    center: np.ndarray, covariance_xy: np.ndarray, n_sigma: float = 3.0, scale: float = 1.0
) -> np.ndarray:
    """Outline of the ``n_sigma`` ellipse of a 2x2 covariance, ``(k, 2)`` points, closed.

    Parameters
    ----------
    center
        ``[x_m, y_m]`` in the frame of ``covariance_xy``.
    covariance_xy
        2x2 position covariance, m².
    n_sigma
        Radius in standard deviations.
    scale
        Exaggeration of the radii (1: true size).
    """
    sigma = np.asarray(covariance_xy, dtype=float)[:2, :2]
    vals, vecs = np.linalg.eigh(0.5 * (sigma + sigma.T))
    radii = scale * n_sigma * np.sqrt(np.clip(vals, 0.0, None))
    t = np.linspace(0.0, 2.0 * math.pi, _ELLIPSE_POINTS)
    unit = np.stack([np.cos(t), np.sin(t)], axis=1)
    return np.asarray(center, dtype=float)[:2] + (unit * radii) @ vecs.T


def covariance_ellipse_world(
    pose_world: np.ndarray,
    covariance_body: np.ndarray,
    n_sigma: float = 3.0,
    scale: float = 1.0,
) -> np.ndarray:
    """Outline of the ``n_sigma`` position ellipse on the map, ``(k, 2)`` world points.

    Parameters
    ----------
    pose_world
        ``[x_m, y_m, theta_rad]``.
    covariance_body
        3x3 pose covariance in the Pose2 body tangent; its position block is rotated by
        ``R(θ)`` into the world frame.
    n_sigma
        Radius in standard deviations.
    scale
        Exaggeration of the radii (1: true size; the views use :data:`ELLIPSE_SCALE`).
    """
    pose = np.asarray(pose_world, dtype=float)
    rot = _rotation(float(pose[2]))
    sigma_w = rot @ np.asarray(covariance_body, dtype=float)[:2, :2] @ rot.T
    return covariance_ellipse(pose[:2], sigma_w, n_sigma, scale)


def to_world(pose_world: np.ndarray, points_robot: np.ndarray) -> np.ndarray:
    """Robot-frame points ``(n, 2)`` to the world: ``t + R(θ) p``."""
    pose = np.asarray(pose_world, dtype=float)
    p = np.asarray(points_robot, dtype=float).reshape(-1, 2)
    return pose[:2] + p @ _rotation(float(pose[2])).T


def to_robot(pose_world: np.ndarray, points_world: np.ndarray) -> np.ndarray:
    """World points ``(n, 2)`` to the robot frame: ``R(θ)ᵀ (p − t)``."""
    pose = np.asarray(pose_world, dtype=float)
    p = np.asarray(points_world, dtype=float).reshape(-1, 2)
    return (p - pose[:2]) @ _rotation(float(pose[2]))


def clip_segment_to_disc(start: np.ndarray, end: np.ndarray, radius_m: float) -> np.ndarray | None:
    """The part of a segment inside the disc of ``radius_m`` about the origin, or ``None``.

    Solves ``|s + u (e − s)|² = radius²`` for ``u`` and keeps ``u ∈ [0, 1]``.
    """
    s, e = np.asarray(start, dtype=float), np.asarray(end, dtype=float)
    d = e - s
    a, b, c = float(d @ d), 2.0 * float(s @ d), float(s @ s) - radius_m**2
    if a == 0.0:
        return np.stack([s, e]) if c <= 0.0 else None
    disc = b * b - 4.0 * a * c
    if disc <= 0.0:
        return None
    root = math.sqrt(disc)
    u0, u1 = max((-b - root) / (2.0 * a), 0.0), min((-b + root) / (2.0 * a), 1.0)
    if u0 >= u1:
        return None
    return np.stack([s + u0 * d, s + u1 * d])


def _line_foot(start: np.ndarray, end: np.ndarray) -> np.ndarray:
    """The point of the infinite line through a segment nearest the origin."""
    d = end - start
    den = float(d @ d)
    return start if den == 0.0 else start - (float(start @ d) / den) * d


@dataclass(frozen=True)
class RobotScene:
    """One step's sonar picture in the robot frame (x forward, y left, metres).

    Attributes
    ----------
    ellipse
        ``(k, 2)`` the pose's 3σ position ellipse, exaggerated by ``ellipse_scale``.
    ellipse_scale
        Its exaggeration factor.
    scan_points, scan_colors
        ``(n, 2)`` the sweep's echoes and their ``(n, 3)`` uint8 amplitude colours.
    wall_segments
        ``(w, 2, 2)`` the extracted walls, :data:`WALL_FEATURE_M` long at their feet.
    corner_points
        ``(c, 2)`` the extracted corners.
    predicted_walls
        ``(pw, 2, 2)`` the map walls a sonar may see from the estimate, clipped to its range.
    predicted_corners
        ``(pc, 2)`` the map corners it may see.
    associations
        ``(a, 2, 2)`` each accepted match: the feature's anchor to the map's.
    association_pairs
        ``(a, 2)`` ``[feature_index, map_index]`` of each segment in ``associations``.
    rejected_points, rejected_labels
        ``(g, 2)`` anchors of the features the gate did not accept, and why
        (``"gated out"``, ``"ambiguous"``, ``"invalid"``).
    """

    ellipse: np.ndarray
    ellipse_scale: float
    scan_points: np.ndarray
    scan_colors: np.ndarray
    wall_segments: np.ndarray
    corner_points: np.ndarray
    predicted_walls: np.ndarray
    predicted_corners: np.ndarray
    associations: np.ndarray
    association_pairs: np.ndarray
    rejected_points: np.ndarray
    rejected_labels: tuple[str, ...]

    @property
    def richness(self) -> tuple[int, int]:
        """How much of the picture this step shows: kinds present, then matches.

        The kinds are the echoes, extracted walls, extracted corners, predicted walls,
        predicted corners, associations and rejected features (7 at most).
        """
        parts = (
            self.scan_points,
            self.wall_segments,
            self.corner_points,
            self.predicted_walls,
            self.predicted_corners,
            self.associations,
            self.rejected_points,
        )
        return sum(len(p) > 0 for p in parts), len(self.associations)


def _feature_kind(feature: Any) -> str:
    kind = getattr(feature, "kind", "wall")
    return str(getattr(kind, "value", kind))


def association_pairs(associations: Any) -> list[tuple[int, str, int]]:
    """Normalize an estimator's associations to ``(feature_index, kind, map_index)``.

    Accepts an ``Association`` (its ``matches``), pairs ``(feature_index, map_index)``
    (a wall), triples ``(feature_index, kind, map_index)``, or objects with
    ``feature_index`` and ``map_index`` (and optional ``kind``) attributes.
    """
    out: list[tuple[int, str, int]] = []
    if associations is None:
        return out
    # graphloc.association.gate.Association keeps its accepted pairings in ``matches``.
    for a in getattr(associations, "matches", associations):
        if hasattr(a, "feature_index"):
            kind = getattr(a, "kind", "wall")
            out.append((int(a.feature_index), str(getattr(kind, "value", kind)), int(a.map_index)))
        elif len(a) == 3:
            out.append((int(a[0]), str(getattr(a[1], "value", a[1])), int(a[2])))
        else:
            out.append((int(a[0]), "wall", int(a[1])))
    return out


def _scan(scan: Any) -> tuple[np.ndarray, np.ndarray]:
    if scan is None:
        return np.zeros((0, 2)), np.zeros((0, 3), dtype=np.uint8)
    r = np.asarray(scan.range_m, dtype=float)
    b = np.asarray(scan.bearings_rad, dtype=float)
    ok = np.isfinite(r)
    pts = np.stack([r * np.cos(b), r * np.sin(b)], axis=1)
    return pts[ok], amplitude_colors(np.asarray(scan.amplitude, dtype=float))[ok]


def _features(features: Sequence[Any]) -> tuple[list, list, dict[int, np.ndarray]]:
    """Extracted walls as segments, corners as points, and each feature's anchor."""
    walls, corners, anchors = [], [], {}
    half = 0.5 * WALL_FEATURE_M
    for i, f in enumerate(features):
        z = np.asarray(f.z, dtype=float)
        if _feature_kind(f) == "corner":
            corners.append(z[:2])
            anchors[i] = z[:2]
        else:
            phi, rng = float(z[0]), float(z[1])
            foot = rng * np.array([math.cos(phi), math.sin(phi)])
            along = half * np.array([-math.sin(phi), math.cos(phi)])
            walls.append(np.stack([foot - along, foot + along]))
            anchors[i] = foot
    return walls, corners, anchors


def _predicted(
    pose: np.ndarray, world_map: Any, range_m: float, margin_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The candidate map walls (clipped to the range) and corners, robot frame."""
    walls: list[np.ndarray] = []
    idx = candidate_walls(world_map, pose[:2], range_m, margin_m)
    starts, ends = to_robot(pose, world_map.starts), to_robot(pose, world_map.ends)
    for j in idx:
        seg = clip_segment_to_disc(starts[j], ends[j], range_m)
        if seg is not None:
            walls.append(seg)
    cidx = candidate_corners(world_map, pose[:2], range_m, margin_m)
    corners = to_robot(pose, np.asarray(world_map.corner_points, float)[cidx])
    return np.asarray(walls).reshape(-1, 2, 2), corners.reshape(-1, 2)


def _links(
    pose: np.ndarray, world_map: Any, associations: Any, anchors: dict[int, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    starts, ends = to_robot(pose, world_map.starts), to_robot(pose, world_map.ends)
    corners = to_robot(pose, np.asarray(world_map.corner_points, float))
    links, pairs = [], []
    for fi, kind, mi in association_pairs(associations):
        if fi not in anchors:
            continue
        if kind == "corner":
            if not 0 <= mi < len(corners):
                continue
            target = corners[mi]
        elif 0 <= mi < len(starts):
            target = _line_foot(starts[mi], ends[mi])
        else:
            continue
        links.append(np.stack([anchors[fi], target]))
        pairs.append((fi, mi))
    return np.asarray(links).reshape(-1, 2, 2), np.asarray(pairs, dtype=int).reshape(-1, 2)


def robot_scene(
    pose_world: np.ndarray,
    covariance_body: np.ndarray,
    scan: Any,
    features: Sequence[Any],
    associations: Any,
    world_map: Any,
    *,
    range_m: float,
    margin_m: float = 0.0,
    ellipse_scale: float = ELLIPSE_SCALE,
) -> RobotScene:
    """Everything the robot view draws at one step, in the robot frame of ``pose_world``.

    Parameters
    ----------
    pose_world
        The estimate ``[x_m, y_m, θ_rad]``: the robot frame.
    covariance_body
        Its 3x3 covariance, Pose2 body tangent (the robot frame's axes).
    scan
        The sweep (``bearings_rad``, ``range_m``, ``amplitude``), or ``None``.
    features
        The step's extracted features (sensor frame).
    associations
        The estimator's ``Association`` (its ``status`` marks the rejected features), a
        sequence of pairs or triples (see :func:`association_pairs`), or ``None``.
    world_map
        The map (a ``LineMap``).
    range_m
        The sonar's range, metres: what it may see.
    margin_m
        The association's visibility margin, metres.
    ellipse_scale
        Exaggeration of the 3σ ellipse.
    """
    pose = np.asarray(pose_world, dtype=float)[:3]
    scan_pts, scan_cols = _scan(scan)
    walls, corners, anchors = _features(features)
    pw, pc = _predicted(pose, world_map, range_m, margin_m)
    links, pairs = _links(pose, world_map, associations, anchors)
    status = getattr(associations, "status", None)
    rejected = [] if status is None else [i for i, s in enumerate(status) if int(s) != _ACCEPTED]
    rejected = [i for i in rejected if i in anchors]
    return RobotScene(
        ellipse=covariance_ellipse(np.zeros(2), covariance_body, scale=ellipse_scale),
        ellipse_scale=float(ellipse_scale),
        scan_points=scan_pts,
        scan_colors=scan_cols,
        wall_segments=np.asarray(walls).reshape(-1, 2, 2),
        corner_points=np.asarray(corners).reshape(-1, 2),
        predicted_walls=pw,
        predicted_corners=pc,
        associations=links,
        association_pairs=pairs,
        rejected_points=np.asarray([anchors[i] for i in rejected]).reshape(-1, 2),
        rejected_labels=tuple(_STATUS_NAMES.get(int(status[i]), "rejected") for i in rejected),
    )
