r"""When a start prior is too wide for nearest-neighbour association: the rule.

Nearest-neighbour association (:mod:`graphloc.association.gate`) from a prior
``x̂, P`` (Pose2 body tangent) matches a feature to the map feature whose prediction
``h_i`` is nearest in ``d² = νᵀ S_i⁻¹ ν``, with the predicted innovation covariance

.. math::

    S_i = J_i P J_iᵀ + R_i ,

``J_i`` the pose Jacobian of ``h_i`` and ``R_i`` the sensor noise (walls
``diag(σ_φ², σ_r²)``; corners ``(σ_r² + r_i² σ_φ²) I`` at the predicted range ``r_i``).
That choice is sound only while each map feature's gate holds no other: when a second
map feature ``k`` of the same kind, visible from ``x̂``, has

.. math::

    (h_k − h_i)ᵀ S_i^{-1} (h_k − h_i) < γ

(``γ`` the gate, 9.21 for 0.99; the angle of a wall wrapped), a feature of ``i`` measured
from anywhere in the prior may lie nearer ``k``'s prediction than its own, and the filter
locks on the wrong match. The prior is then *wide*: the estimators search within it
(the pose hypotheses of :mod:`graphloc.association.hypotheses`, restricted to the prior's
χ²₃ 0.999 region and weighed by it) instead of trusting its mean. The visible features are
those of :func:`graphloc.association.candidates.candidate_walls` and ``candidate_corners``
from ``x̂``, with the prior's 3σ position spread as the margin.

Two walls of one direction ``Δρ`` apart, both seen from the start (the corridor's wall
and a door recess's back wall, 0.25 m deep), are told apart while
``Δρ² > γ (σ_xy² + σ_r²)``: up to ``σ_xy`` = 7.7 cm with ``σ_r`` = 3 cm; two walls at
right angles while ``(π/2)² > γ (σ_θ² + σ_φ²)``: up to ``σ_θ`` = 29.5° with ``σ_φ`` = 3°.
The rule looks at the map from the prior's mean only, as the association does at the
first step: once that step has matched, the filter's covariance is small. The default
prior (2 cm, 1°) is narrow on every bundled scenario's start; 1 m / 30° is wide on the
office and the corridor.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from factors.corners import predict_corners
from factors.lines import predict_lines, wrap_angle
from graphloc.association.candidates import candidate_corners, candidate_walls
from graphloc.world.linemap import LineMap

__all__ = ["PriorWidth", "prior_width"]


@dataclass(frozen=True)
class PriorWidth:
    """How a prior stands against the map's feature spacing.

    Attributes
    ----------
    min_d2
        The smallest ``(h_k − h_i)ᵀ S_i⁻¹ (h_k − h_i)`` over pairs of visible map features
        of one kind (``inf`` with fewer than two).
    gate
        The gate ``γ`` it is compared with.
    """

    min_d2: float
    gate: float

    @property
    def wide(self) -> bool:
        """Whether a map feature's gate holds another: the prior must be searched."""
        return self.min_d2 < self.gate


def _pair_min_d2(h: np.ndarray, S: np.ndarray, wrap: bool) -> float:
    """Smallest ``(h_k − h_i)ᵀ S_i⁻¹ (h_k − h_i)`` over ``i ≠ k``."""
    if len(h) < 2:
        return math.inf
    d = h[None, :, :] - h[:, None, :]  # [i, k] = h_k − h_i
    if wrap:
        d[..., 0] = wrap_angle(d[..., 0])
    S_inv = np.linalg.inv(S)
    q = np.einsum("ika,iab,ikb->ik", d, S_inv, d)
    np.fill_diagonal(q, np.inf)
    return float(q.min())


def prior_width(
    world_map: LineMap,
    pose_world: np.ndarray,
    covariance: np.ndarray,
    *,
    sigma_bearing_rad: float,
    sigma_range_m: float,
    max_range_m: float,
    gate: float,
) -> PriorWidth:
    """Whether a start prior is wider than nearest-neighbour association can bear.

    Parameters
    ----------
    world_map
        The map.
    pose_world
        The prior's mean ``[x_m, y_m, θ_rad]``, world frame.
    covariance
        ``(3, 3)`` its covariance, Pose2 body tangent ``[dx_body, dy_body, dθ]``.
    sigma_bearing_rad, sigma_range_m
        The sensor noise of a feature.
    max_range_m
        The sonar's range, metres.
    gate
        The validation gate ``γ`` (squared Mahalanobis distance).

    Returns
    -------
    PriorWidth
        The smallest pair distance and the gate; ``.wide`` decides.
    """
    x, y, th = (float(v) for v in pose_world)
    P = np.asarray(covariance, dtype=float)
    margin = 3.0 * math.sqrt(max(P[0, 0], P[1, 1], 0.0))
    xy = np.array([x, y])
    best = math.inf
    walls = candidate_walls(world_map, xy, max_range_m, margin)
    if walls.size:
        lines = np.asarray(world_map.lines, dtype=float)[walls]
        h, J, _ = predict_lines(x, y, th, lines, line_jacobian=False)
        R = np.diag([sigma_bearing_rad**2, sigma_range_m**2])
        best = min(best, _pair_min_d2(h, J @ P @ np.swapaxes(J, 1, 2) + R, wrap=True))
    corners = candidate_corners(world_map, xy, max_range_m, margin)
    if corners.size:
        pts = np.asarray(world_map.corner_points, dtype=float)[corners]
        h, J, _ = predict_corners(x, y, th, pts)
        r2 = np.sum(h**2, axis=1)
        R = (sigma_range_m**2 + r2 * sigma_bearing_rad**2)[:, None, None] * np.eye(2)
        best = min(best, _pair_min_d2(h, J @ P @ np.swapaxes(J, 1, 2) + R, wrap=False))
    return PriorWidth(best, gate)
