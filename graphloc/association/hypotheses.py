r"""Pose hypotheses from one sweep's features against the map (global localization).

A wall feature ``z = [φ, r]`` (sensor frame) matched to the map line ``(α, ρ)`` fixes the
heading and one linear constraint on the position ``t``. With the measurement model
``h = [α − θ, ρ − n·t]`` normalized to a non-negative range, the two sides of the line give

.. math::

    s = +1:\ θ = α − φ,\quad n·t = ρ − r; \qquad s = −1:\ θ = α − φ + π,\quad n·t = ρ + r,

``n = [cos α, sin α]``. Three kinds of pairs of features fix the whole pose:

* two walls on non-parallel lines: the two headings must agree; ``t = A⁻¹ c`` with the
  rows of ``A`` the two normals and ``c`` the two right-hand sides above;
* a wall and a corner: the wall gives ``θ``, the corner measured at ``q`` and matched to the
  map corner ``p`` gives ``t = p − R(θ) q``, which must satisfy the wall's constraint;
* two corners: ``‖q₁ − q₂‖`` must equal ``‖p₁ − p₂‖``; the heading is the angle between
  ``q₂ − q₁`` and ``p₂ − p₁``, ``t = p₁ − R(θ) q₁``.

The pairwise constraints (equal headings, a corner on the wall's line, equal distances)
prune the interpretation tree at its second level; the map's lines, concave corners and
corner-pair distances are tabled once per map (:mod:`graphloc.association.sweep_tables`).
Every surviving candidate is scored by how many of the sweep's features it explains against
the infinite lines and the corners (vectorised over all candidates: each feature meets
only the lines whose range is within the tolerance, and the corners in its grid cell and
the cells around), near duplicates are merged, and the best are verified
against the whole sweep: the features are associated from the candidate pose with a small
covariance (the χ² gate, visibility and occlusion of :mod:`graphloc.association.gate`) and
the candidate's log-likelihood is

.. math::

    \ln L = −½ Σ_{matched} d² + n_{unexplained} \ln p_c + n_{missing} \ln p_m,

``n_missing`` the walls and concave corners visible from the pose that no feature matched,
``p_c`` and ``p_m`` the clutter and miss penalties of :class:`HypothesisSettings`. The
candidates are ranked by the first two terms (one association each, kept for the third);
the visible walls and corners behind ``n_missing`` are counted for the best of them at once
(:func:`~graphloc.association.sweep_tables.visible_counts`).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass, field

import gtsam
import numpy as np
from scipy.spatial import cKDTree

from factors.lines import wrap_angle
from graphloc.association.candidates import line_representatives
from graphloc.association.gate import Association, associate, gate_threshold
from graphloc.association.sweep_tables import (
    MapTables,
    map_tables,
    near_any,
    slice_pairs,
    visible_counts,
)
from graphloc.measurements import Feature, FeatureStack, as_stack
from graphloc.world.linemap import LineMap

__all__ = [
    "HypothesisSettings",
    "PoseHypothesis",
    "SweepHypotheses",
    "pose_log_likelihood",
    "sweep_hypotheses",
]

_MIN_SIN_WALLS = math.sin(math.radians(20.0))  # two walls closer to parallel fix no point
_MIN_CORNER_BASE_M = 1.0  # two corners closer together give a poor heading


@dataclass(frozen=True)
class HypothesisSettings:
    """Tolerances and limits of hypothesis generation and verification.

    Attributes
    ----------
    heading_tol_rad
        Largest disagreement of two walls' headings, radians (> 0).
    position_tol_m
        Largest misfit of a corner to a wall's line, or of two corner distances, metres.
    explain_tol_rad, explain_tol_m
        How close a transformed feature must come to a map line or corner to count as
        explained in the pre-score (radians, metres).
    verify_sigma_xy_m, verify_sigma_theta_rad
        The covariance a candidate is verified with (its own uncertainty), metres, radians.
    clutter_log_penalty, miss_log_penalty
        ``ln p_c`` and ``ln p_m`` (≤ 0): a feature nothing explains, a visible map feature
        nothing measured.
    keep_log_ratio
        Hypotheses whose log-likelihood falls more than this below the best are dropped.
    max_hypotheses
        At most this many hypotheses are returned.
    max_verified
        At most this many merged candidates are verified (best pre-score first).
    merge_xy_m, merge_theta_rad
        Two candidates closer than both are one.
    """

    heading_tol_rad: float = math.radians(8.0)
    position_tol_m: float = 0.5
    explain_tol_rad: float = math.radians(8.0)
    explain_tol_m: float = 0.4
    verify_sigma_xy_m: float = 0.15
    verify_sigma_theta_rad: float = math.radians(4.0)
    clutter_log_penalty: float = -3.0
    miss_log_penalty: float = -1.5
    keep_log_ratio: float = 12.0
    max_hypotheses: int = 20
    max_verified: int = 200
    merge_xy_m: float = 0.3
    merge_theta_rad: float = math.radians(6.0)


@dataclass(frozen=True)
class PoseHypothesis:
    """One verified candidate pose.

    Attributes
    ----------
    pose_world
        ``(3,)`` ``[x_m, y_m, θ_rad]``, world frame.
    log_likelihood
        ``ln L`` of the sweep from this pose (see the module notes), nats.
    n_matched, n_unexplained, n_missing
        Features matched, features nothing explains, visible map features not measured.
    """

    pose_world: np.ndarray
    log_likelihood: float
    n_matched: int
    n_unexplained: int
    n_missing: int


@dataclass(frozen=True)
class SweepHypotheses:
    """The hypotheses of one sweep, best first.

    Attributes
    ----------
    hypotheses
        Verified hypotheses, by decreasing log-likelihood.
    n_candidates
        Candidate poses the pairwise constraints let through (before merging).
    n_verified
        Merged candidates verified against the whole sweep.
    """

    hypotheses: tuple[PoseHypothesis, ...]
    n_candidates: int = 0
    n_verified: int = 0
    weights: np.ndarray = field(default_factory=lambda: np.zeros(0))


def _wall_options(z: np.ndarray, lines: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Heading and right-hand side ``n·t`` of every (feature, line, side): ``(k, L, 2)``."""
    phi, r = z[:, 0][:, None, None], z[:, 1][:, None, None]
    alpha, rho = lines[:, 0][None, :, None], lines[:, 1][None, :, None]
    side = np.array([1.0, -1.0])[None, None, :]
    theta = wrap_angle(alpha - phi + np.where(side > 0, 0.0, np.pi))
    rhs = rho - side * r
    return np.broadcast_to(theta, rhs.shape), rhs


def _wall_wall(zw: np.ndarray, tab: MapTables, s: HypothesisSettings) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    theta, rhs = _wall_options(zw, tab.lines)
    n = tab.normals
    for i in range(zw.shape[0]):
        for k in range(i + 1, zw.shape[0]):
            t1 = theta[i].reshape(-1)  # (L*2,)
            t2 = theta[k].reshape(-1)
            d = np.abs(wrap_angle(t1[:, None] - t2[None, :]))
            a, b = np.nonzero(d < s.heading_tol_rad)
            la, lb = a // 2, b // 2
            det = n[la, 0] * n[lb, 1] - n[la, 1] * n[lb, 0]
            ok = (la != lb) & (np.abs(det) > _MIN_SIN_WALLS)
            a, b, la, lb, det = a[ok], b[ok], la[ok], lb[ok], det[ok]
            if a.size == 0:
                continue
            c1, c2 = rhs[i].reshape(-1)[a], rhs[k].reshape(-1)[b]
            x = (c1 * n[lb, 1] - c2 * n[la, 1]) / det
            y = (n[la, 0] * c2 - n[lb, 0] * c1) / det
            th = t1[a] + 0.5 * wrap_angle(t2[b] - t1[a])
            out.append(np.stack([x, y, wrap_angle(th)], axis=1))
    return out


def _wall_corner(
    zw: np.ndarray, zc: np.ndarray, tab: MapTables, s: HypothesisSettings
) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    corners = tab.corners
    if zw.size == 0 or zc.size == 0 or corners.size == 0:
        return out
    theta, rhs = _wall_options(zw, tab.lines)
    n_all = tab.normals
    for i in range(zw.shape[0]):
        th = theta[i].reshape(-1)  # (L*2,)
        c = rhs[i].reshape(-1)
        n = np.repeat(n_all, 2, axis=0)
        ct, st = np.cos(th), np.sin(th)
        for q in zc:
            rq = np.stack([ct * q[0] - st * q[1], st * q[0] + ct * q[1]], axis=1)  # (L*2, 2)
            t = corners[None, :, :] - rq[:, None, :]  # (L*2, C, 2)
            misfit = np.abs(np.einsum("lk,lck->lc", n, t) - c[:, None])
            a, m = np.nonzero(misfit < s.position_tol_m)
            if a.size:
                out.append(np.column_stack([t[a, m], th[a]]))
    return out


def _corner_corner(zc: np.ndarray, tab: MapTables, s: HypothesisSettings) -> list[np.ndarray]:
    out: list[np.ndarray] = []
    corners = tab.corners
    if zc.shape[0] < 2 or corners.shape[0] < 2:
        return out
    dist_p, ang_p = tab.pair_dist_m, tab.pair_angle_rad
    for i in range(zc.shape[0]):
        for k in range(i + 1, zc.shape[0]):
            dq = zc[k] - zc[i]
            base = math.hypot(dq[0], dq[1])
            if base < _MIN_CORNER_BASE_M:
                continue
            m1, m2 = np.nonzero(np.abs(dist_p - base) < s.position_tol_m)
            keep = m1 != m2
            m1, m2 = m1[keep], m2[keep]
            th = wrap_angle(ang_p[m1, m2] - math.atan2(dq[1], dq[0]))
            ct, st = np.cos(th), np.sin(th)
            q = zc[i]
            t = corners[m1] - np.stack([ct * q[0] - st * q[1], st * q[0] + ct * q[1]], axis=1)
            out.append(np.column_stack([t, th]))
    return out


def _prescore_reference(
    cand: np.ndarray,
    zw: np.ndarray,
    zc: np.ndarray,
    lines: np.ndarray,
    tree: cKDTree | None,
    s: HypothesisSettings,
) -> np.ndarray:
    """How many features each candidate explains: every candidate against every line.

    The definition :func:`_prescore` computes faster (the tests hold the two equal).
    """
    score = np.zeros(cand.shape[0], dtype=int)
    x, y, th = cand[:, 0:1], cand[:, 1:2], cand[:, 2:3]
    for phi, r in zw:
        a_w, rho_w = _wall_in_world(x, y, th, phi, r)
        da = np.abs(wrap_angle(a_w - lines[None, :, 0]))
        dr = np.abs(rho_w - lines[None, :, 1])
        score += np.any((da < s.explain_tol_rad) & (dr < s.explain_tol_m), axis=1)
    if tree is not None:
        ct, st = np.cos(cand[:, 2]), np.sin(cand[:, 2])
        for q in zc:
            p = cand[:, :2] + np.stack([ct * q[0] - st * q[1], st * q[0] + ct * q[1]], axis=1)
            d, _ = tree.query(p, distance_upper_bound=2.0 * s.explain_tol_m)
            score += d < 2.0 * s.explain_tol_m
    return score


def _wall_in_world(
    x: np.ndarray, y: np.ndarray, th: np.ndarray, phi: float, r: float
) -> tuple[np.ndarray, np.ndarray]:
    """The wall feature ``[φ, r]`` seen from each candidate as a world line ``(α, ρ ≥ 0)``."""
    a_w = wrap_angle(th + phi)  # the wall's normal in the world
    rho_w = r + x * np.cos(a_w) + y * np.sin(a_w)
    flip = rho_w < 0.0
    a_w = np.where(flip, wrap_angle(a_w + np.pi), a_w)
    return a_w, np.abs(rho_w)


#: Widening of the window of the search on the lines' ranges, metres: the exact test decides.
_SEARCH_SLACK_M = 1e-9


def _prescore(
    cand: np.ndarray, zw: np.ndarray, zc: np.ndarray, tab: MapTables, s: HypothesisSettings
) -> np.ndarray:
    """How many features each candidate explains against infinite lines and corners.

    A wall feature is explained when some line lies within ``explain_tol_rad`` in heading
    and ``explain_tol_m`` in range of the feature seen from the candidate. The lines whose
    range can pass (a window a hair wider than the tolerance, on the sorted ranges) are
    found by a binary search; only those pairs get the exact test of
    :func:`_prescore_reference`, with the same expressions. Every corner feature of every
    candidate is tested at once against the map's concave corners near it
    (:func:`~graphloc.association.sweep_tables.near_any`).
    """
    n = cand.shape[0]
    score = np.zeros(n, dtype=int)
    x, y, th = cand[:, 0], cand[:, 1], cand[:, 2]
    lines, tol = tab.lines, s.explain_tol_m + _SEARCH_SLACK_M
    for phi, r in zw:
        a_w, rho_w = _wall_in_world(x, y, th, phi, r)
        lo = np.searchsorted(tab.rho_sorted, rho_w - tol, side="left")
        hi = np.searchsorted(tab.rho_sorted, rho_w + tol, side="right")
        who, slot = slice_pairs(lo, hi - lo)
        line = tab.rho_line[slot]
        da = np.abs(wrap_angle(a_w[who] - lines[line, 0]))
        dr = np.abs(rho_w[who] - lines[line, 1])
        explained = np.zeros(n, dtype=bool)
        explained[who[(da < s.explain_tol_rad) & (dr < s.explain_tol_m)]] = True
        score += explained
    if tab.corners.shape[0] and zc.shape[0]:
        ct, st = np.cos(th), np.sin(th)
        px = x[:, None] + (ct[:, None] * zc[None, :, 0] - st[:, None] * zc[None, :, 1])
        py = y[:, None] + (st[:, None] * zc[None, :, 0] + ct[:, None] * zc[None, :, 1])
        p = np.stack([px.ravel(), py.ravel()], axis=1)
        near = near_any(p, tab.corners, 2.0 * s.explain_tol_m)
        score += near.reshape(n, -1).sum(axis=1)
    return score


def _merge(cand: np.ndarray, score: np.ndarray, s: HypothesisSettings, limit: int) -> np.ndarray:
    """Up to ``limit`` candidates, best pre-score first, one per merge cell.

    The cells are ``merge_xy_m`` by ``merge_xy_m`` by ``merge_theta_rad``; of the
    candidates in one cell the one with the best pre-score (the first, on ties) is kept.
    """
    order = np.lexsort((np.arange(score.size), -score))
    cell = np.column_stack(
        [
            np.floor(cand[order, 0] / s.merge_xy_m),
            np.floor(cand[order, 1] / s.merge_xy_m),
            np.floor((cand[order, 2] + np.pi) / s.merge_theta_rad),
        ]
    ).astype(np.int64)
    _, first = np.unique(cell, axis=0, return_index=True)
    return order[np.sort(first)][:limit]


def _verify_covariance(s: HypothesisSettings) -> np.ndarray:
    return np.diag([s.verify_sigma_xy_m**2, s.verify_sigma_xy_m**2, s.verify_sigma_theta_rad**2])


def _associate_at(
    stack: FeatureStack,
    p: np.ndarray,
    world_map: LineMap,
    max_range_m: float,
    covariance: np.ndarray,
    gate_probability: float,
):
    return associate(
        stack,
        gtsam.Pose2(float(p[0]), float(p[1]), float(p[2])),
        covariance,
        world_map,
        gate_d2=gate_threshold(gate_probability),
        ambiguity_margin=1.0,
        max_range_m=max_range_m,
        visibility_margin_m=0.0,
    )


def _match_score(n_features: int, assoc: Association, s: HypothesisSettings) -> float:
    """``ln L`` without the missing-feature term (an upper bound of it)."""
    n_unexplained = n_features - assoc.n_accepted
    return -0.5 * float(assoc.d2.sum()) + n_unexplained * s.clutter_log_penalty


def _hypothesis(
    stack: FeatureStack,
    p: np.ndarray,
    assoc: Association,
    n_lines: int,
    n_corners: int,
    s: HypothesisSettings,
) -> PoseHypothesis:
    """The hypothesis at ``p`` from its association and the lines and corners seen there."""
    matched_walls = int(np.count_nonzero(assoc.is_wall))
    matched_corners = int(assoc.n_accepted - matched_walls)
    n_missing = max(0, n_lines - matched_walls) + max(0, n_corners - matched_corners)
    n_unexplained = len(stack) - assoc.n_accepted
    ll = (
        -0.5 * float(np.sum(assoc.d2))
        + n_unexplained * s.clutter_log_penalty
        + n_missing * s.miss_log_penalty
    )
    return PoseHypothesis(p.copy(), ll, int(assoc.n_accepted), n_unexplained, n_missing)


def pose_log_likelihood(
    features: Sequence[Feature] | FeatureStack,
    pose_world: np.ndarray,
    world_map: LineMap,
    *,
    max_range_m: float,
    settings: HypothesisSettings | None = None,
    covariance: np.ndarray | None = None,
    gate_probability: float = 0.99,
) -> PoseHypothesis:
    """The sweep's log-likelihood from a pose (see the module notes).

    Parameters
    ----------
    features
        The sweep's features.
    pose_world
        ``[x_m, y_m, θ_rad]``, world frame.
    world_map
        The map.
    max_range_m
        Sonar range, metres.
    settings
        Penalties and the verification covariance (defaults of :class:`HypothesisSettings`).
    covariance
        ``(3, 3)`` pose covariance in the Pose2 body tangent; default: the settings'
        verification sigmas.
    gate_probability
        χ² gate probability of the association.

    Returns
    -------
    PoseHypothesis
    """
    s = settings or HypothesisSettings()
    stack = as_stack(features)
    p = np.asarray(pose_world, dtype=float)
    if covariance is None:
        covariance = _verify_covariance(s)
    assoc = _associate_at(stack, p, world_map, max_range_m, covariance, gate_probability)
    rep = line_representatives(world_map)
    walls = world_map.visible_walls(p[:2], max_range_m)
    if rep is not None and walls.size:
        walls = np.unique(rep[walls])
    corners = world_map.visible_corners(p[:2], max_range_m)
    return _hypothesis(stack, p, assoc, walls.size, corners.size, s)


def sweep_hypotheses(
    features: Sequence[Feature] | FeatureStack,
    world_map: LineMap,
    *,
    max_range_m: float,
    settings: HypothesisSettings | None = None,
    prior: tuple[np.ndarray, np.ndarray, float] | None = None,
) -> SweepHypotheses:
    """Pose hypotheses that explain one sweep, verified against the whole sweep.

    Parameters
    ----------
    features
        The sweep's features (sensor frame).
    world_map
        The map.
    max_range_m
        Sonar range, metres.
    settings
        Tolerances and limits (defaults of :class:`HypothesisSettings`).
    prior
        ``(mean, covariance, d2_max)``: keep only candidates whose squared Mahalanobis
        distance from the prior mean (world-frame ``[x, y, θ]``, θ wrapped) is below
        ``d2_max``; ``None`` searches the whole map.

    Returns
    -------
    SweepHypotheses
        Best first; empty when no pair of features fixes a pose.
    """
    s = settings or HypothesisSettings()
    stack = as_stack(features)
    valid = ~stack.invalid
    is_wall = np.arange(len(stack)) < stack.n_walls
    zw = stack.z[valid & is_wall]
    zc = stack.z[valid & ~is_wall]
    tab = map_tables(world_map)
    parts = _wall_wall(zw, tab, s) + _wall_corner(zw, zc, tab, s) + _corner_corner(zc, tab, s)
    parts = [p for p in parts if p.size]
    if not parts:
        return SweepHypotheses(())
    cand = np.concatenate(parts)
    x0, y0, x1, y1 = world_map.bounds
    inside = (cand[:, 0] > x0) & (cand[:, 0] < x1) & (cand[:, 1] > y0) & (cand[:, 1] < y1)
    cand = cand[inside]
    if prior is not None and cand.size:
        mean, cov, d2_max = prior
        d = cand - np.asarray(mean, dtype=float)
        d[:, 2] = wrap_angle(d[:, 2])
        d2 = np.einsum("ni,ij,nj->n", d, np.linalg.inv(cov), d)
        cand = cand[d2 < d2_max]
    n_candidates = int(cand.shape[0])
    if n_candidates == 0:
        return SweepHypotheses((), 0)
    score = _prescore(cand, zw, zc, tab, s)
    good = score >= max(2, int(score.max()) - 1)
    if not good.any():  # no candidate explains two of the sweep's features
        return SweepHypotheses((), n_candidates)
    cand, score = cand[good], score[good]
    kept = cand[_merge(cand, score, s, s.max_verified)]
    # The association alone is cheap; the visibility test behind the missing count is not,
    # so it is computed for the candidates the matches alone leave in contention (at once).
    cov = _verify_covariance(s)
    assoc = [_associate_at(stack, p, world_map, max_range_m, cov, 0.99) for p in kept]
    quick = [_match_score(len(stack), a, s) for a in assoc]
    top = np.argsort(-np.asarray(quick), kind="stable")[: s.max_hypotheses]
    n_lines, n_corners = visible_counts(world_map, kept[top, :2], max_range_m)
    verified = [
        _hypothesis(stack, kept[j], assoc[j], int(nl), int(nc), s)
        for j, nl, nc in zip(top.tolist(), n_lines, n_corners, strict=True)
    ]
    verified.sort(key=lambda h: -h.log_likelihood)
    best = verified[0].log_likelihood
    out = tuple(h for h in verified if h.log_likelihood >= best - s.keep_log_ratio)
    out = out[: s.max_hypotheses]
    ll = np.array([h.log_likelihood for h in out])
    w = np.exp(ll - ll.max())
    return SweepHypotheses(out, n_candidates, len(verified), w / w.sum())
