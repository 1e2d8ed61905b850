r"""Wall / corner classification of sonar echoes, and the classifiers' confusion matrices.

Both classifiers read the echo amplitude model of the source paper (eq. 6),

.. math::

    \ln A(θ) = \ln A_0 + N \ln C_r − 2 α_1 r − \ln(2r) − (4θ/θ_0)^2,

``N = 1`` for a wall (one specular bounce), ``N = 2`` for a concave corner (a bounce on
each wall).

**eq7** (the paper's eq. 7). At the amplitude peak θ ≈ 0, so

.. math::

    N = \frac{\ln(2 A r / A_0) + 2 α_1 r}{\ln C_r},

from the single strongest sample of the echo; ``N ≤ 1.5`` is a wall, above a corner
(rounding, with 0 counted as a wall and 3 or more as a corner). With ``C_r`` near 1 the
two classes differ by only ``|ln C_r|`` in log-amplitude (0.105 for ``C_r = 0.9``), so a
few percent of amplitude noise in that one sample, and the peak sample lying up to half a
bearing step off the beam axis, decide the class: the paper's 80–90 % rates.

**profile** (the default). For one co-located transducer a wall and a corner give the
*same* echo shape: the beam pattern around the reflector's direction, at a constant range
across the bearings (a wall's specular echo always comes from the perpendicular foot; a
corner's from its apex). So the information that separates them is the log-amplitude
level, and what a better classifier adds is *all* of the region's bearings instead of one:
``ln A_k`` is fitted by a parabola of the beam's known curvature ``(4/θ0)²`` (weighted
least squares, the extractor's fit), giving the peak log-amplitude ``ĉ`` with variance
``v``, not biased by the step offset and with the noise of 10–20 samples averaged. Under
hypothesis ``N`` the peak is ``μ_N = ln A_0 + N ln C_r − 2 α_1 r − ln(2r)``, with the
per-sweep reflectivity spread ``N σ_j²`` added to the variance; the log-likelihood ratio

.. math::

    Λ = \ln \mathcal N(ĉ; μ_2, v + 2σ_j^2) − \ln \mathcal N(ĉ; μ_1, v + σ_j^2)

classifies a corner when ``Λ > 0`` (equal priors).

Both classifiers assume the configured nominal ``C_r`` (``SonarConfig.reflectivity``): the
class is decided before the feature is associated with a map wall, so a wall's own
coefficient is unknown. Walls much more or less reflective than the nominal bias both.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from graphloc.config import SonarConfig

__all__ = [
    "CLASSIFIERS",
    "eq7_is_corner",
    "eq7_reflections",
    "model_log_peak",
    "profile_is_corner",
    "profile_log_likelihood_ratio",
]

CLASSIFIERS = ("eq7", "profile")


def eq7_reflections(amplitude: Any, range_m: Any, config: SonarConfig) -> np.ndarray:
    """The paper's eq. 7: number of reflections ``N`` from a peak amplitude and range.

    Parameters
    ----------
    amplitude
        Peak echo amplitude(s), receiver units (> 0).
    range_m
        Echo range(s), metres (> 0).
    config
        Uses ``a0``, ``attenuation_per_m`` and the nominal ``reflectivity``.

    Returns
    -------
    numpy.ndarray
        ``N`` before rounding, the shape of the broadcast inputs.
    """
    a = np.asarray(amplitude, dtype=float)
    r = np.asarray(range_m, dtype=float)
    return (np.log(2.0 * a * r / config.a0) + 2.0 * config.attenuation_per_m * r) / math.log(
        config.reflectivity
    )


def eq7_is_corner(n_reflections: Any) -> np.ndarray:
    """``N`` rounded to 2 or more → corner; rounded to 1 or less → wall."""
    return np.asarray(n_reflections, dtype=float) > 1.5


def model_log_peak(range_m: Any, n_reflections: int, config: SonarConfig) -> np.ndarray:
    """``ln A`` of eq. 6 at θ = 0 for ``N`` reflections at the nominal ``C_r``."""
    r = np.asarray(range_m, dtype=float)
    return (
        math.log(config.a0)
        + n_reflections * math.log(config.reflectivity)
        - 2.0 * config.attenuation_per_m * r
        - np.log(2.0 * r)
    )


def profile_log_likelihood_ratio(
    log_peak: Any,
    log_peak_var: Any,
    range_m: Any,
    config: SonarConfig,
    corner_fit: tuple[Any, Any, Any] | None = None,
) -> np.ndarray:
    """Log-likelihood ratio of corner (N = 2) against wall (N = 1) for fitted echo peaks.

    Parameters
    ----------
    log_peak
        Fitted peak log-amplitude ``ĉ`` of each echo region (from the whole profile).
    log_peak_var
        Its variance ``v``.
    range_m
        Range of each region, metres.
    config
        Uses ``a0``, ``attenuation_per_m``, ``reflectivity`` and ``reflectivity_jitter``.
    corner_fit
        ``(ĉ, v, s)`` when the profile is fitted under each class's geometry (a sweep taken
        while moving: the two reflectors drift differently across the bearings): the
        corner fit's peak and variance, and ``s = (RSS_wall − RSS_corner) / 2``, the
        log-likelihood ratio of the profile's shape, added to ``Λ``; ``None``: one fit
        serves both (the shapes then fit alike).

    Returns
    -------
    numpy.ndarray
        ``Λ``; > 0 favours a corner.
    """
    c = np.asarray(log_peak, dtype=float)
    v = np.asarray(log_peak_var, dtype=float)
    if corner_fit is None:
        c2, v2, shape = c, v, 0.0
    else:
        c2, v2, shape = (np.asarray(x, dtype=float) for x in corner_fit)
    sj2 = config.reflectivity_jitter**2
    ln_cr = math.log(config.reflectivity)
    base = model_log_peak(range_m, 0, config)
    var1, var2 = v + sj2, v2 + 2.0 * sj2
    d1, d2 = c - (base + ln_cr), c2 - (base + 2.0 * ln_cr)
    return 0.5 * (d1 * d1 / var1 - d2 * d2 / var2) + 0.5 * np.log(var1 / var2) + shape


def profile_is_corner(llr: Any) -> np.ndarray:
    """Corner where the log-likelihood ratio favours two reflections."""
    return np.asarray(llr, dtype=float) > 0.0
