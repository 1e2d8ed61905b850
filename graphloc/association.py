r"""Data association: which map line (or corner) explains each sonar feature.

For a predicted pose ``x̂`` with covariance ``P`` (GTSAM Pose2 body tangent) and a wall
feature ``z = [φ, r]`` with covariance ``R``, each candidate map line ``z_W`` gives the
predicted feature and Jacobians ``h, J_z_pose, J_z_line = predict_line(x̂, z_W)``, the
innovation ``ν = wrap(z − h)``, its covariance (the source paper's eq. 5 plus the sensor
noise)

.. math::

    S = J_{z,pose} P J_{z,pose}ᵀ + J_{z,line} C_W J_{z,line}ᵀ + R,

and the squared Mahalanobis distance ``d² = νᵀ S⁻¹ ν``. A candidate is inside the
validation gate when ``d² < γ``, ``γ`` the χ²₂ quantile of the gate probability
(``γ = −2 ln(1 − p)``: 9.21 for 0.99). The feature goes to its nearest neighbour (smallest
``d²``) unless a second, different map line is also inside the gate with a ``d²`` within
the ambiguity margin of the best: then the two explain it about equally well and the
feature is rejected rather than guessed. Corner features (robot-frame points) are matched
the same way against the map's concave corners with ``predict_corner``; walls match lines
and corners match corners, never across.

Candidates are the walls a sonar can see specularly from the predicted position
(``LineMap.visible_walls``, within the sonar's range plus a margin) and the near misses
whose perpendicular foot falls off the segment by less than the margin, so that pose
uncertainty does not hide the right wall.
Collinear segments share one infinite line; they are one candidate, not an ambiguity.

Everything here is pure: features, a pose and a map in, a frozen :class:`Association` out.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass
from typing import NamedTuple

import gtsam
import numpy as np

from factors.corners import predict_corners
from factors.lines import predict_lines, wrap_angle
from graphloc.measurements import Feature, FeatureKind

__all__ = [
    "Association",
    "Match",
    "MatchStatus",
    "associate",
    "associate_candidates",
    "candidate_corners",
    "candidate_walls",
    "gate_threshold",
]


class MatchStatus:
    """Per-feature outcome codes in :attr:`Association.status`."""

    ACCEPTED = 0
    GATED = 1  # no candidate inside the gate (or no candidate at all)
    AMBIGUOUS = 2  # two different map entries inside the gate, about equally close
    INVALID = 3  # non-finite measurement; covariance not finite symmetric positive definite


class Match(NamedTuple):
    """One accepted pairing of a feature with a map entry (immutable; a tuple for speed).

    Attributes
    ----------
    feature_index
        Index of the feature in the step's feature tuple.
    map_index
        Wall index (``kind`` wall) or corner index (``kind`` corner) in the map.
    kind
        Wall or corner.
    d2
        Squared Mahalanobis distance of the innovation (the match's NIS).
    """

    feature_index: int
    map_index: int
    kind: FeatureKind
    d2: float


@dataclass(frozen=True)
class Association:
    """The outcome of associating one step's features.

    Attributes
    ----------
    matches
        Accepted pairings, walls first then corners, each in feature order.
    status
        ``(n_features,)`` :class:`MatchStatus` code of each feature.
    nearest_d2
        ``(n_features,)`` smallest ``d²`` over the feature's candidates, gate or not
        (``inf`` without any candidate): the statistic behind kidnap detection.
    """

    matches: tuple[Match, ...]
    status: np.ndarray
    nearest_d2: np.ndarray

    @property
    def n_features(self) -> int:
        """Number of features offered."""
        return int(self.status.shape[0])

    @property
    def n_accepted(self) -> int:
        """Features matched."""
        return len(self.matches)

    @property
    def n_gated(self) -> int:
        """Features outside every gate (including those with no candidate or invalid)."""
        return int(np.count_nonzero(self.status == MatchStatus.GATED)) + int(
            np.count_nonzero(self.status == MatchStatus.INVALID)
        )

    @property
    def n_ambiguous(self) -> int:
        """Features rejected as ambiguous."""
        return int(np.count_nonzero(self.status == MatchStatus.AMBIGUOUS))

    @property
    def nis(self) -> np.ndarray:
        """``(n_accepted,)`` squared Mahalanobis distances of the matches."""
        return np.array([m.d2 for m in self.matches], dtype=float)

    def of_kind(self, kind: FeatureKind) -> tuple[Match, ...]:
        """The matches of one kind."""
        return tuple(m for m in self.matches if m.kind is kind)


def gate_threshold(probability: float) -> float:
    """χ²₂ quantile: ``−2 ln(1 − p)`` (closed form for two degrees of freedom).

    Parameters
    ----------
    probability
        Gate probability in ``(0, 1)``.

    Returns
    -------
    float
        The squared-Mahalanobis gate (9.21 for 0.99).
    """
    return -2.0 * math.log1p(-probability)


_GEOMETRY: dict[int, tuple[object, np.ndarray, np.ndarray, np.ndarray | None]] = {}


def _wall_geometry(world_map) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Per-map constants, computed once: wall vectors, lengths, and line representatives.

    ``rep[i]`` is the lowest wall index on the same infinite line as wall ``i`` (``None``
    when no two walls share a line).
    """
    hit = _GEOMETRY.get(id(world_map))
    if hit is not None and hit[0] is world_map:
        return hit[1], hit[2], hit[3]
    e = np.asarray(world_map.ends, dtype=float) - np.asarray(world_map.starts, dtype=float)
    length = np.hypot(e[:, 0], e[:, 1])
    lines = np.asarray(world_map.lines, dtype=float).reshape(-1, 2)
    rep = np.arange(len(lines))
    for i in range(len(lines)):
        d_alpha = np.abs(wrap_angle(lines[:i, 0] - lines[i, 0]))
        same = np.nonzero((d_alpha < 1e-9) & (np.abs(lines[:i, 1] - lines[i, 1]) < 1e-9))[0]
        if same.size:
            rep[i] = rep[same[0]]
    if len(_GEOMETRY) > 16:  # a few maps per process; keep the cache small
        _GEOMETRY.clear()
    rep = None if np.array_equal(rep, np.arange(len(rep))) else rep  # no collinear walls
    _GEOMETRY[id(world_map)] = (world_map, e, length, rep)
    return e, length, rep


def candidate_walls(
    world_map, position_xy: np.ndarray, max_range_m: float, margin_m: float
) -> np.ndarray:
    """Walls visible from the position, plus near misses within a margin.

    A near miss is a wall whose perpendicular foot falls off its segment by at most
    ``margin_m`` (the pose uncertainty could put it on); occlusion is not tested for those,
    the gate decides. Of collinear walls (one infinite line) only the lowest-index
    candidate is kept.

    Parameters
    ----------
    world_map
        A ``graphloc.linemap.LineMap``.
    position_xy
        Predicted robot position, world frame, metres.
    max_range_m
        Sonar range; the margin is added to it.
    margin_m
        Position uncertainty allowance, metres (0: ``visible_walls`` alone).

    Returns
    -------
    numpy.ndarray
        Sorted unique wall indices, one per infinite line.
    """
    p = np.asarray(position_xy, dtype=float)
    reach = max_range_m + margin_m
    cand = np.asarray(world_map.visible_walls(p, reach), dtype=int)
    if len(world_map.walls) == 0:
        return cand
    e, length, rep = _wall_geometry(world_map)
    if margin_m > 0.0:
        rel = p - world_map.starts
        along = (rel[:, 0] * e[:, 0] + rel[:, 1] * e[:, 1]) / length
        dist = np.abs(rel[:, 0] * e[:, 1] - rel[:, 1] * e[:, 0]) / length
        off = np.maximum(-along, along - length)
        near = np.nonzero((off > 0.0) & (off <= margin_m) & (dist > 0.0) & (dist <= reach))[0]
        if near.size:
            cand = np.union1d(cand, near)
    if cand.size > 1 and rep is not None:
        _, first = np.unique(rep[cand], return_index=True)
        if first.size < cand.size:
            cand = np.sort(cand[first])
    return cand


def candidate_corners(
    world_map, position_xy: np.ndarray, max_range_m: float, margin_m: float
) -> np.ndarray:
    """Concave corners visible from the position within the range plus the margin.

    Parameters are those of :func:`candidate_walls`.
    """
    if len(world_map.corners) == 0:
        return np.zeros(0, dtype=int)
    p = np.asarray(position_xy, dtype=float)
    return np.asarray(world_map.visible_corners(p, max_range_m + margin_m), dtype=int)


def _mahalanobis(
    z_meas: np.ndarray,
    R: np.ndarray,
    z_pred: np.ndarray,
    C_pred: np.ndarray,
    n_wall_rows: int,
    n_wall_cols: int,
) -> np.ndarray:
    """``(n_features, n_candidates)`` ``d²`` with ``S = C_pred[c] + R[f]`` (2x2, closed form).

    The first ``n_wall_rows`` features and ``n_wall_cols`` candidates are walls (angle row
    wrapped); wall-corner pairs get ``+inf``.
    """
    nu = z_meas[:, None, :] - z_pred[None, :, :]
    if n_wall_rows and n_wall_cols:
        block = nu[:n_wall_rows, :n_wall_cols, 0]
        nu[:n_wall_rows, :n_wall_cols, 0] = wrap_angle(block)
    # S = R[f] + C_pred[c], entry by entry; a covariance is symmetric, so one off-diagonal
    # term (the mean of the two, should rounding have split them).
    a = R[:, 0, 0][:, None] + C_pred[:, 0, 0][None, :]
    b = 0.5 * ((R[:, 0, 1] + R[:, 1, 0])[:, None] + (C_pred[:, 0, 1] + C_pred[:, 1, 0])[None, :])
    d = R[:, 1, 1][:, None] + C_pred[:, 1, 1][None, :]
    det = a * d - b * b
    n0, n1 = nu[..., 0], nu[..., 1]
    q = d * n0 * n0 - 2.0 * b * n0 * n1 + a * n1 * n1
    d2 = np.full(q.shape, np.inf)
    np.divide(q, det, out=d2, where=det > 0)  # a singular S explains nothing
    d2[:n_wall_rows, n_wall_cols:] = np.inf
    d2[n_wall_rows:, :n_wall_cols] = np.inf
    return d2


def _assign(
    d2: np.ndarray,
    cand: np.ndarray,
    cand_is_wall: np.ndarray,
    gate_d2: float,
    margin: float,
    status: np.ndarray,
    nearest: np.ndarray,
    feat_idx: np.ndarray,
) -> list[Match]:
    valid = status[feat_idx] != MatchStatus.INVALID
    if cand.size == 0:
        status[feat_idx[valid]] = MatchStatus.GATED
        return []
    best_col = np.argmin(d2, axis=1)
    best = d2[np.arange(d2.shape[0]), best_col]
    nearest[feat_idx[valid]] = best[valid]
    inside = valid & (best < gate_d2)
    if cand.size > 1:
        second = np.partition(d2, 1, axis=1)[:, 1]
        ambiguous = inside & (second < gate_d2)
        # Only where both are inside the gate (finite): no inf - inf.
        ambiguous[ambiguous] = second[ambiguous] - best[ambiguous] < margin
    else:
        ambiguous = np.zeros_like(inside)
    status[feat_idx[valid & ~inside]] = MatchStatus.GATED
    status[feat_idx[ambiguous]] = MatchStatus.AMBIGUOUS
    accepted = inside & ~ambiguous
    status[feat_idx[accepted]] = MatchStatus.ACCEPTED
    wall, corner = FeatureKind.WALL, FeatureKind.CORNER
    return [
        Match(
            int(feat_idx[r]),
            int(cand[best_col[r]]),
            wall if cand_is_wall[best_col[r]] else corner,
            float(best[r]),
        )
        for r in np.nonzero(accepted)[0]
    ]


def _stack_measurements(
    features: Sequence[Feature], f_idx: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(n, 2)`` measurements, ``(n, 2, 2)`` covariances and the ``(n,)`` invalid mask.

    Invalid: a measurement that is not a finite 2-vector, or a covariance that is not a
    finite, symmetric, positive-definite 2x2 matrix (a zero or negative variance would
    give the feature infinite weight in the estimators' updates).
    """
    try:
        z = np.array([features[i].z for i in f_idx], dtype=float).reshape(-1, 2)
        R = np.array([features[i].covariance for i in f_idx], dtype=float).reshape(-1, 2, 2)
        shape_ok = True
        if z.shape[0] != len(f_idx) or R.shape[0] != len(f_idx):
            raise ValueError("a measurement or covariance of the wrong size")
    except ValueError:  # rare: some feature has the wrong shape; sort them one by one
        zs = [np.asarray(features[i].z, dtype=float) for i in f_idx]
        Rs = [np.asarray(features[i].covariance, dtype=float) for i in f_idx]
        shape_ok = np.array(
            [a.shape == (2,) and c.shape == (2, 2) for a, c in zip(zs, Rs, strict=True)], bool
        )
        z = np.array([a if ok else np.zeros(2) for a, ok in zip(zs, shape_ok, strict=True)])
        R = np.array([c if ok else np.eye(2) for c, ok in zip(Rs, shape_ok, strict=True)])
        z, R = z.reshape(-1, 2), R.reshape(-1, 2, 2)
    R4 = R.reshape(-1, 4)
    a, b, c, d = R4.T
    with np.errstate(invalid="ignore", over="ignore"):  # such rows fail the finite test
        # Positive definite (for a 2x2: a > 0 and det > 0), symmetric up to rounding.
        ok = (a > 0.0) & (a * d - b * c > 0.0) & (np.abs(b - c) <= 1e-9 * (a + d))
    ok &= np.isfinite(z).all(axis=1) & np.isfinite(R4).all(axis=1) & shape_ok
    return z, R, ~ok


def associate_candidates(
    features: Sequence[Feature],
    pose: gtsam.Pose2,
    P_pose: np.ndarray,
    lines_world: np.ndarray,
    wall_candidates: np.ndarray,
    corners_world: np.ndarray,
    corner_candidates: np.ndarray,
    *,
    gate_d2: float,
    ambiguity_margin: float,
    C_line: np.ndarray | None = None,
) -> Association:
    """Associate features with given candidate walls and corners (the pure core).

    Parameters
    ----------
    features
        The step's features (sensor frame).
    pose
        Predicted robot pose, world frame.
    P_pose
        ``(3, 3)`` its covariance, GTSAM Pose2 body tangent.
    lines_world
        ``(n, 2)`` all map lines ``[α_W, ρ_W]``.
    wall_candidates
        Indices into ``lines_world`` that may be seen, one per infinite line
        (:func:`candidate_walls`); two entries for one line would make it ambiguous.
    corners_world
        ``(m, 2)`` all map corners, world frame.
    corner_candidates
        Indices into ``corners_world`` that may be seen.
    gate_d2
        Validation gate on ``d²`` (see :func:`gate_threshold`).
    ambiguity_margin
        Reject when the second-best candidate is inside the gate and within this of the best.
    C_line
        ``(2, 2)`` covariance of every map line, or ``None`` for an exact map.

    Returns
    -------
    Association
    """
    n = len(features)
    status = np.full(n, MatchStatus.GATED, dtype=np.int8)
    nearest = np.full(n, np.inf)
    if n == 0:
        return Association((), status, nearest)
    # One pass over both kinds: rows are features (walls first), columns candidates (walls
    # first); a wall never matches a corner, so the cross blocks are +inf.
    is_wall = [f.kind is FeatureKind.WALL for f in features]
    f_idx = np.array(
        [i for i in range(n) if is_wall[i]] + [i for i in range(n) if not is_wall[i]], dtype=int
    )
    n_fw = sum(is_wall)
    z, R, bad = _stack_measurements(features, f_idx)
    if bad.any():
        status[f_idx[bad]] = MatchStatus.INVALID
        z[bad], R[bad] = 0.0, np.eye(2)  # placeholders; these rows are never assigned
    wall_cand = np.asarray(wall_candidates, dtype=int) if n_fw else np.zeros(0, dtype=int)
    corner_cand = np.asarray(corner_candidates, dtype=int) if n_fw < n else np.zeros(0, dtype=int)
    x, y, th = pose.x(), pose.y(), pose.theta()
    z_parts, J_parts = [], []
    if wall_cand.size:
        zl, Jl, Jm = predict_lines(x, y, th, np.asarray(lines_world, dtype=float)[wall_cand])
        z_parts.append(zl)
        J_parts.append(Jl)
    if corner_cand.size:
        pts = np.asarray(corners_world, dtype=float)[corner_cand]
        zc, Jc, _ = predict_corners(x, y, th, pts)
        z_parts.append(zc)
        J_parts.append(Jc)
    cand = np.concatenate([wall_cand, corner_cand])
    cand_is_wall = np.arange(cand.size) < wall_cand.size
    if cand.size:
        z_pred = z_parts[0] if len(z_parts) == 1 else np.concatenate(z_parts)
        J = J_parts[0] if len(J_parts) == 1 else np.concatenate(J_parts)
        C_pred = J @ np.asarray(P_pose, dtype=float) @ J.transpose(0, 2, 1)
        if C_line is not None and wall_cand.size:
            C_pred[: wall_cand.size] += Jm @ C_line @ Jm.transpose(0, 2, 1)
        d2 = _mahalanobis(z, R, z_pred, C_pred, n_fw, wall_cand.size)
    else:
        d2 = np.zeros((n, 0))
    matches = _assign(d2, cand, cand_is_wall, gate_d2, ambiguity_margin, status, nearest, f_idx)
    return Association(tuple(matches), status, nearest)


def associate(
    features: Sequence[Feature],
    pose: gtsam.Pose2,
    P_pose: np.ndarray,
    world_map,
    *,
    gate_d2: float,
    ambiguity_margin: float,
    max_range_m: float,
    visibility_margin_m: float,
    C_line: np.ndarray | None = None,
) -> Association:
    """Associate a step's features with the map seen from a predicted pose.

    Parameters
    ----------
    features, pose, P_pose, gate_d2, ambiguity_margin, C_line
        As in :func:`associate_candidates`.
    world_map
        A ``graphloc.linemap.LineMap``.
    max_range_m
        Sonar range, metres.
    visibility_margin_m
        Position allowance for visibility (see :func:`candidate_walls`).

    Returns
    -------
    Association
    """
    xy = np.array([pose.x(), pose.y()])
    has_walls = any(f.kind is FeatureKind.WALL for f in features)
    has_corners = any(f.kind is FeatureKind.CORNER for f in features)
    walls = (
        candidate_walls(world_map, xy, max_range_m, visibility_margin_m)
        if has_walls
        else np.zeros(0, dtype=int)
    )
    corners = (
        candidate_corners(world_map, xy, max_range_m, visibility_margin_m)
        if has_corners
        else np.zeros(0, dtype=int)
    )
    corner_points = (
        np.asarray(world_map.corner_points, dtype=float).reshape(-1, 2)
        if has_corners
        else np.zeros((0, 2))
    )
    return associate_candidates(
        features,
        pose,
        P_pose,
        world_map.lines,
        walls,
        corner_points,
        corners,
        gate_d2=gate_d2,
        ambiguity_margin=ambiguity_margin,
        C_line=C_line,
    )
