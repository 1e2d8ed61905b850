r"""The weighted least-squares fits of a region's peak (step 3 of :mod:`graphloc.sensing.features`).

With ``Δ`` the bearing offset from the peak sample, ``y = ln A + kΔ²`` is fitted per region
by the line ``a + b Δ`` from the weighted sums ``Σw, ΣwΔ, ΣwΔ², Σwy, ΣwΔy``; the parabola's
vertex is ``δ = b / 2k`` and the peak log-amplitude ``c = a + kδ²``, with its first-order
variance. Every array is ``(g,)``, one entry per region.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["fit_vertex", "line_fit", "weighted_rss"]

_TWO_PI = 2.0 * math.pi


def line_fit(
    sums: tuple[np.ndarray, ...],
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """``(g,)`` each region's weighted least-squares line ``a + b Δ`` from its sums.

    Returns ``a``, ``b``, ``ok`` (the fit is well posed; else ``a`` is the mean, ``b`` 0)
    and the determinant ``Σw ΣwΔ² − (ΣwΔ)²`` where ``ok``, 1 elsewhere (safe to divide by).
    """
    s0, s1, s2, sy, s1y = sums
    det = s0 * s2 - s1 * s1
    ok = det > 1e-12 * np.maximum(s0 * s0, 1e-300)
    safe = np.where(ok, det, 1.0)
    a = np.where(ok, (s2 * sy - s1 * s1y) / safe, sy / s0)
    return a, np.where(ok, (s0 * s1y - s1 * sy) / safe, 0.0), ok, safe


def fit_vertex(
    sums: tuple[np.ndarray, ...], k2: float, n: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Solve each region's weighted line fit of ``ln A + kΔ²`` for the parabola's vertex.

    Parameters
    ----------
    sums
        ``(g,)`` each: the weighted sums ``Σw, ΣwΔ, ΣwΔ², Σwy, ΣwΔy`` over the fit window.
    k2
        The beam's curvature ``k = (4/θ0)²``, per radian squared.
    n
        Bearings per sweep (the clip is three steps).

    Returns
    -------
    shift_rad, log_peak, log_peak_var
        ``(g,)`` each: bearing offset of the vertex from the peak sample (clipped), peak
        log-amplitude ``c`` and its first-order variance.
    """
    s0, s1, s2 = sums[:3]
    intercept, slope, ok, safe = line_fit(sums)
    vertex = slope / (2.0 * k2)
    log_peak = intercept + k2 * vertex * vertex
    # The peak sample is within a step or two of the true peak (noise on a flat top);
    # a vertex further out is a poor fit, not information.
    max_shift = 3.0 * _TWO_PI / n
    shift_rad = np.minimum(np.maximum(vertex, -max_shift), max_shift)
    # Variance of c = a + s²/(4k) by first-order propagation of the fit's covariance.
    gs = np.where(ok, slope / (2.0 * k2), 0.0)
    var_a = np.where(ok, s2 / safe, 1.0 / s0)
    var_s = np.where(ok, s0 / safe, 0.0)
    cov_as = np.where(ok, -s1 / safe, 0.0)
    log_peak_var = var_a + gs * gs * var_s + 2.0 * gs * cov_as
    return shift_rad, log_peak, log_peak_var


def weighted_rss(
    sums: tuple[np.ndarray, ...], lw: np.ndarray, w: np.ndarray, y: np.ndarray, g: int
) -> np.ndarray:
    """``(g,)`` each region's weighted residual sum of squares of the line fit of ``y``.

    ``RSS = Σw y² − a Σw y − b Σw Δ y`` for the weighted least-squares line ``a + b Δ``.
    """
    sy, s1y = sums[3:]
    a, b, _, _ = line_fit(sums)
    syy = np.bincount(lw, weights=w * y * y, minlength=g)
    return np.maximum(syy - a * sy - b * s1y, 0.0)
