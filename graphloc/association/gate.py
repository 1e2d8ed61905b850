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
and corners match corners, never across. Which walls and corners are candidates from
``x̂`` is :mod:`graphloc.association.candidates`'s step.

Everything here is pure: features, a pose and a map in, a frozen :class:`Association` out.

Two implementations of :func:`associate` compute the same thing: a compiled one
(``graphloc.native``, one call per step) and the NumPy reference here
(:func:`associate_candidates`, fed by :mod:`graphloc.association.candidates`).
``backend="auto"`` takes the compiled one when it was built; the tests hold the two to
the same statuses, matches and ``d²``.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field
from functools import cached_property
from typing import NamedTuple

import gtsam
import numpy as np

from factors.corners import predict_corners
from factors.lines import predict_lines, wrap_angle
from graphloc.association.candidates import (
    candidate_corners,
    candidate_walls,
    line_representatives,
    local_kernel_map,
)
from graphloc.measurements import Feature, FeatureKind, FeatureStack, as_stack
from graphloc.native import COMPILED
from graphloc.world.linemap import LineMap, per_map

__all__ = [
    "Association",
    "Match",
    "MatchStatus",
    "associate",
    "associate_candidates",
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


def _empty(dtype: type) -> np.ndarray:
    return np.zeros(0, dtype=dtype)


@dataclass(frozen=True)
class Association:
    """The outcome of associating one step's features.

    Attributes
    ----------
    status
        ``(n_features,)`` :class:`MatchStatus` code of each feature.
    nearest_d2
        ``(n_features,)`` smallest ``d²`` over the feature's candidates, gate or not
        (``inf`` without any candidate): the statistic behind kidnap detection.
    feature_index, map_index, is_wall, d2
        ``(n_accepted,)`` each: the accepted pairings as arrays, walls first then corners,
        each in feature order — the feature, the wall or corner index in the map, its
        kind, and the match's ``d²``.
    stack_rows
        ``(n_accepted,)`` the rows of the matched features in the step's
        :class:`~graphloc.measurements.FeatureStack`.
    """

    status: np.ndarray
    nearest_d2: np.ndarray
    feature_index: np.ndarray = field(default_factory=lambda: _empty(int))
    map_index: np.ndarray = field(default_factory=lambda: _empty(int))
    is_wall: np.ndarray = field(default_factory=lambda: _empty(bool))
    d2: np.ndarray = field(default_factory=lambda: _empty(float))
    stack_rows: np.ndarray = field(default_factory=lambda: _empty(int))

    @cached_property
    def matches(self) -> tuple[Match, ...]:
        """The accepted pairings as :class:`Match` tuples (same order as the arrays)."""
        wall, corner = FeatureKind.WALL, FeatureKind.CORNER
        return tuple(
            Match(f, j, wall if w else corner, d)
            for f, j, w, d in zip(
                self.feature_index.tolist(),
                self.map_index.tolist(),
                self.is_wall.tolist(),
                self.d2.tolist(),
                strict=True,
            )
        )

    @property
    def n_features(self) -> int:
        """Number of features offered."""
        return int(self.status.shape[0])

    @property
    def n_accepted(self) -> int:
        """Features matched."""
        return int(self.feature_index.shape[0])

    @cached_property
    def _status_counts(self) -> list[int]:
        # One pass over the statuses serves both counts (read every step).
        return np.bincount(self.status, minlength=4).tolist()

    @property
    def n_gated(self) -> int:
        """Features outside every gate (including those with no candidate or invalid)."""
        c = self._status_counts
        return c[MatchStatus.GATED] + c[MatchStatus.INVALID]

    @property
    def n_ambiguous(self) -> int:
        """Features rejected as ambiguous."""
        return self._status_counts[MatchStatus.AMBIGUOUS]

    @property
    def nis(self) -> np.ndarray:
        """``(n_accepted,)`` squared Mahalanobis distances of the matches (a copy)."""
        return self.d2.copy()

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


def _mahalanobis(
    z_meas: np.ndarray, R: np.ndarray, z_pred: np.ndarray, C_pred: np.ndarray, wrap: bool
) -> np.ndarray:
    """``(n_rows, n_candidates)`` ``d²`` with ``S = C_pred[c] + R[f]`` (2x2, closed form).

    ``wrap``: the first coordinate is an angle (walls), its innovation is wrapped.
    """
    nu = z_meas[:, None, :] - z_pred[None, :, :]
    n0, n1 = (wrap_angle(nu[..., 0]) if wrap else nu[..., 0]), nu[..., 1]
    # S = R[f] + C_pred[c], entry by entry; a covariance is symmetric, so one off-diagonal
    # term (the mean of the two, should rounding have split them).
    a = R[:, 0, 0][:, None] + C_pred[:, 0, 0][None, :]
    b = 0.5 * ((R[:, 0, 1] + R[:, 1, 0])[:, None] + (C_pred[:, 0, 1] + C_pred[:, 1, 0])[None, :])
    d = R[:, 1, 1][:, None] + C_pred[:, 1, 1][None, :]
    det = a * d - b * b
    q = d * n0 * n0 - 2.0 * b * n0 * n1 + a * n1 * n1
    d2 = np.full(q.shape, np.inf)
    np.divide(q, det, out=d2, where=det > 0)  # a singular S explains nothing
    d2[np.isnan(d2)] = np.inf  # nor does a NaN
    return d2


def _assign(
    d2: np.ndarray, gate_d2: float, margin: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per row: status code, nearest ``d²`` (``inf`` without candidates), nearest column."""
    n_rows, n_cand = d2.shape
    if n_cand == 0:
        return (
            np.full(n_rows, MatchStatus.GATED, dtype=np.int8),
            np.full(n_rows, np.inf),
            np.zeros(n_rows, dtype=int),
        )
    col = np.argmin(d2, axis=1)
    best = d2[np.arange(n_rows), col]
    inside = best < gate_d2
    status = np.where(inside, MatchStatus.ACCEPTED, MatchStatus.GATED).astype(np.int8)
    if n_cand > 1:
        second = np.partition(d2, 1, axis=1)[:, 1]
        ambiguous = inside & (second < gate_d2)
        # Only where both are inside the gate (finite): no inf - inf.
        ambiguous[ambiguous] = second[ambiguous] - best[ambiguous] < margin
        status[ambiguous] = MatchStatus.AMBIGUOUS
    return status, best, col


def _result(
    stack: FeatureStack,
    row_status: np.ndarray,
    row_nearest: np.ndarray,
    rows: np.ndarray,
    map_index: np.ndarray,
    d2: np.ndarray,
) -> Association:
    """Per-row outcomes (stack order) to an :class:`Association` (feature order)."""
    n = len(stack)
    status = np.empty(n, dtype=np.int8)
    nearest = np.empty(n)
    status[stack.order] = row_status
    nearest[stack.order] = row_nearest
    return Association(
        status, nearest, stack.order[rows], map_index, rows < stack.n_walls, d2, rows
    )


def associate_candidates(
    features: Sequence[Feature] | FeatureStack,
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
    """Associate features with given candidate walls and corners (the NumPy reference core).

    Parameters
    ----------
    features
        The step's features (sensor frame), or their :class:`FeatureStack`.
    pose
        Predicted robot pose, world frame.
    P_pose
        ``(3, 3)`` its covariance, GTSAM Pose2 body tangent.
    lines_world
        ``(n, 2)`` all map lines ``[α_W, ρ_W]``.
    wall_candidates
        Indices into ``lines_world`` that may be seen, one per infinite line
        (:func:`~graphloc.association.candidates.candidate_walls`); two entries for one line would
        make it ambiguous.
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
    stack = as_stack(features)
    n, n_fw = len(stack), stack.n_walls
    x, y, th = pose.x(), pose.y(), pose.theta()
    P = np.asarray(P_pose, dtype=float)
    parts = []  # per kind: status, nearest, column of the nearest, the candidates
    if n_fw:
        cand = np.asarray(wall_candidates, dtype=int)
        d2 = np.zeros((n_fw, 0))
        if cand.size:
            lines = np.asarray(lines_world, dtype=float)[cand]
            zl, Jl, Jm = predict_lines(x, y, th, lines, line_jacobian=C_line is not None)
            C_pred = Jl @ P @ Jl.transpose(0, 2, 1)
            if C_line is not None:
                C_pred += Jm @ C_line @ Jm.transpose(0, 2, 1)
            d2 = _mahalanobis(stack.z[:n_fw], stack.covariance[:n_fw], zl, C_pred, True)
        parts.append((*_assign(d2, gate_d2, ambiguity_margin), cand))
    if n_fw < n:
        cand = np.asarray(corner_candidates, dtype=int)
        d2 = np.zeros((n - n_fw, 0))
        if cand.size:
            pts = np.asarray(corners_world, dtype=float)[cand]
            zc, Jc, _ = predict_corners(x, y, th, pts)
            C_pred = Jc @ P @ Jc.transpose(0, 2, 1)
            d2 = _mahalanobis(stack.z[n_fw:], stack.covariance[n_fw:], zc, C_pred, False)
        parts.append((*_assign(d2, gate_d2, ambiguity_margin), cand))
    if not parts:
        return Association(np.zeros(0, dtype=np.int8), np.zeros(0))
    status = np.concatenate([p[0] for p in parts])
    nearest = np.concatenate([p[1] for p in parts])
    status[stack.invalid] = MatchStatus.INVALID
    nearest[stack.invalid] = np.inf
    map_of_row = np.concatenate(
        [p[3][p[2]] if p[3].size else np.zeros(len(p[2]), dtype=int) for p in parts]
    )
    rows = np.nonzero(status == MatchStatus.ACCEPTED)[0]
    return _result(stack, status, nearest, rows, map_of_row[rows], nearest[rows])


class _KernelMap(NamedTuple):
    """A map's arrays as the compiled kernel reads them (contiguous float64 / int64)."""

    starts: np.ndarray
    edges: np.ndarray
    len2: np.ndarray
    lines: np.ndarray
    rep: np.ndarray
    corners: np.ndarray
    corner_dirs: np.ndarray
    corner_walls: np.ndarray


@per_map
def _kernel_map(world_map: LineMap) -> _KernelMap:
    starts = np.ascontiguousarray(world_map.starts, dtype=float).reshape(-1, 2)
    edges = np.ascontiguousarray(np.asarray(world_map.ends, dtype=float) - starts)
    rep = line_representatives(world_map)
    km = _KernelMap(
        starts,
        edges,
        np.ascontiguousarray(np.einsum("ij,ij->i", edges, edges)),
        np.ascontiguousarray(world_map.lines, dtype=float).reshape(-1, 2),
        np.ascontiguousarray(np.arange(len(starts)) if rep is None else rep, dtype=np.int64),
        np.ascontiguousarray(world_map.corner_points, dtype=float).reshape(-1, 2),
        np.ascontiguousarray(world_map.corner_dirs, dtype=float).reshape(-1, 2, 2),
        np.ascontiguousarray(world_map.corner_walls, dtype=np.int64).reshape(-1, 2),
    )
    return km


def _associate_kernel(
    stack: FeatureStack,
    pose: gtsam.Pose2,
    P_pose: np.ndarray,
    world_map,
    gate_d2: float,
    ambiguity_margin: float,
    reach_m: float,
    margin_m: float,
    C_line: np.ndarray | None,
) -> Association:
    km = _kernel_map(world_map)
    # A large map: only what lies within reach of the pose's grid cell (same candidates).
    local = local_kernel_map(world_map, (pose.x(), pose.y()), reach_m + margin_m, km)
    if local is not None:
        km = local.arrays
    n = len(stack)
    status, nearest = np.empty(n, dtype=np.int8), np.empty(n)
    rows, map_index, d2 = np.empty(n, dtype=np.int64), np.empty(n, dtype=np.int64), np.empty(n)
    k = COMPILED.associate(
        pose.x(),
        pose.y(),
        pose.theta(),
        np.ascontiguousarray(P_pose, dtype=float),
        stack.z,
        stack.covariance,
        stack.invalid,
        stack.n_walls,
        *km,
        reach_m,
        margin_m,
        gate_d2,
        ambiguity_margin,
        None if C_line is None else np.ascontiguousarray(C_line, dtype=float),
        status,
        nearest,
        rows,
        map_index,
        d2,
    )
    rows, map_index = rows[:k], map_index[:k]
    if local is not None:
        map_index = local.map_index(rows, map_index, stack.n_walls)
    return _result(stack, status, nearest, rows, map_index, d2[:k])


def _use_kernel(backend: str) -> bool:
    """Whether ``backend`` selects the compiled kernel (``"auto"``: when it was built).

    Raises
    ------
    ValueError
        For an unknown backend, or ``"c"`` when the kernel was not built.
    """
    if backend not in ("auto", "c", "numpy"):
        raise ValueError(f"backend must be 'auto', 'c' or 'numpy', got {backend!r}")
    if backend == "c" and COMPILED is None:
        raise ValueError("the compiled association kernel is not built in this install")
    return backend != "numpy" and COMPILED is not None


def _associate_numpy(
    stack: FeatureStack,
    pose: gtsam.Pose2,
    P_pose: np.ndarray,
    world_map: LineMap,
    gate_d2: float,
    ambiguity_margin: float,
    max_range_m: float,
    visibility_margin_m: float,
    C_line: np.ndarray | None,
) -> Association:
    """The NumPy reference: candidates from the predicted position, then the gate.

    Parameters are those of :func:`associate`; walls and corners are looked up only
    when the step has features of that kind.
    """
    xy = np.array([pose.x(), pose.y()])
    has_walls, has_corners = stack.n_walls > 0, stack.n_walls < len(stack)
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
        stack,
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


def associate(
    features: Sequence[Feature] | FeatureStack,
    pose: gtsam.Pose2,
    P_pose: np.ndarray,
    world_map: LineMap,
    *,
    gate_d2: float,
    ambiguity_margin: float,
    max_range_m: float,
    visibility_margin_m: float,
    C_line: np.ndarray | None = None,
    backend: str = "auto",
) -> Association:
    """Associate a step's features with the map seen from a predicted pose.

    Parameters
    ----------
    features, pose, P_pose, gate_d2, ambiguity_margin, C_line
        As in :func:`associate_candidates`.
    world_map
        A ``graphloc.world.linemap.LineMap``.
    max_range_m
        Sonar range, metres.
    visibility_margin_m
        Position allowance for visibility
        (see :func:`~graphloc.association.candidates.candidate_walls`).
    backend
        ``"auto"`` (the compiled kernel if built, else NumPy), ``"c"`` or ``"numpy"``.

    Returns
    -------
    Association

    Raises
    ------
    ValueError
        For an unknown backend, or ``"c"`` when the kernel was not built.
    """
    stack = as_stack(features)
    args = (stack, pose, P_pose, world_map, gate_d2, ambiguity_margin)
    if _use_kernel(backend):
        reach = max_range_m + visibility_margin_m
        return _associate_kernel(*args, reach, visibility_margin_m, C_line)
    return _associate_numpy(*args, max_range_m, visibility_margin_m, C_line)
