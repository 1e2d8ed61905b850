r"""The NEES consistency verdict of an estimator over Monte Carlo trials.

The trials are independent, the steps of one trial are not: treating the ``N·K`` values
as independent (a χ² band of ``3NK`` degrees of freedom for their mean) is wrong. Both
tests below use the trials as the independent units, and the verdict passes iff both do
(each fails a consistent estimator with probability about ``α = 1 %``).

- Per step: the mean over the trials, ``ANEES_k = (1/N) Σ_i ε_ik``, of a consistent
  estimator is distributed as ``χ²_{3N} / N`` and lies in the two-sided 95 % band
  ``[χ²_{3N}(0.025), χ²_{3N}(0.975)] / N`` with probability 0.95 at every step. The
  fraction of the ``K`` steps in band must reach the lower ``α`` quantile of
  ``Binomial(K_eff, 0.95) / K_eff``.
- Run average: the mean of all ``ε_ik`` has variance ``6 / (N·K_eff)`` (a χ²_3 value has
  variance 6), so it must lie in the two-sided ``1 − α`` band of a mean of ``N·K_eff``
  independent χ²_3 values. This catches a bias that moves every step a little.

``K_eff = K / (1 + 2 Σ_l (1 − l/K) ρ_l)`` is the effective number of independent steps,
``ρ_l`` the correlation of ``ε_{i,k}`` and ``ε_{i,k+l}`` across the trials (each step
centred on its own mean, so that a trend is not taken for correlation), averaged over ``k``
and summed over the initial run of positive lags. For jointly Gaussian values the in-band
indicators correlate no more than the values themselves, so ``K_eff`` does not make the
per-step allowance too tight. A NEES 15 % too large everywhere (a covariance 1/1.15 of
the true one) fails with 100 trials of 103 steps, unless the steps are so correlated that they
are worth only a couple of independent ones (then the data cannot tell).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

__all__ = ["NEES_ALPHA", "NeesVerdict", "nees_verdict"]

#: Probability that a consistent estimator fails the NEES verdict.
NEES_ALPHA = 0.01


@dataclass(frozen=True)
class NeesVerdict:
    """The per-step NEES test of an estimator over the trials (see the module docstring)."""

    in_band: float
    """Fraction of the steps whose mean over the trials lies in the 95 % band."""
    in_band_min: float
    """The fraction a consistent estimator reaches with probability ``1 − alpha``."""
    mean: float
    """Mean NEES over all trials and steps."""
    mean_band: tuple[float, float]
    """Two-sided ``1 − alpha`` band of ``mean`` for a consistent estimator."""
    effective_steps: float
    """``K_eff``, the number of independent steps the ``K`` correlated ones are worth."""
    passed: bool


def _effective_steps(nees_trials: np.ndarray) -> float:
    """``K_eff`` from the across-trial correlation of steps ``l`` apart, ``(N, K)`` input."""
    n, k = nees_trials.shape
    if n < 3 or k < 2:
        return float(k)  # no correlation to estimate from so few trials: steps as independent
    sd = nees_trials.std(axis=0)
    z = (nees_trials - nees_trials.mean(axis=0)) / np.where(sd > 0, sd, np.inf)
    inflation = 1.0
    for lag in range(1, k):
        rho = float(np.mean(z[:, lag:] * z[:, :-lag]))  # Pearson, step by step
        if rho <= 0.0:
            break
        inflation += 2.0 * (1.0 - lag / k) * rho
    return float(min(k, max(1.0, k / inflation)))


def nees_verdict(
    nees_trials: np.ndarray, band: tuple[float, float], alpha: float = NEES_ALPHA
) -> NeesVerdict:
    """Judge per-step NEES values ``(N trials, K steps)`` against the ``N``-trial band.

    Parameters
    ----------
    nees_trials
        Pose NEES of each trial (rows) at each step (columns), dimensionless; steps with a
        missing value in any trial are left out.
    band
        The two-sided 95 % band of a mean of ``N`` χ²_3 values
        (:func:`graphloc.evaluation.metrics.chi2_band`).
    alpha
        Probability that a consistent estimator fails.
    """
    from scipy import stats

    x = np.asarray(nees_trials, dtype=float)
    x = x[:, np.all(np.isfinite(x), axis=0)]
    if x.shape[1] == 0:
        return NeesVerdict(math.nan, math.nan, math.nan, (math.nan, math.nan), 0.0, False)
    anees = x.mean(axis=0)
    in_band = float(np.mean((anees >= band[0]) & (anees <= band[1])))
    k_eff = _effective_steps(x)
    m = max(1, round(k_eff))
    in_band_min = float(stats.binom.ppf(alpha, m, 0.95)) / m
    dof = 3.0 * len(x) * k_eff  # N·K_eff independent χ²_3 values
    lo, hi = (float(stats.chi2.ppf(q, dof) / (dof / 3.0)) for q in (alpha / 2, 1 - alpha / 2))
    mean = float(np.mean(x))
    passed = in_band >= in_band_min and lo <= mean <= hi
    return NeesVerdict(in_band, in_band_min, mean, (lo, hi), k_eff, passed)
