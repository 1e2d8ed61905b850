"""The NEES verdict of a comparison: per step across independent trials, steps correlated."""

from __future__ import annotations

import numpy as np
import pytest

from graphloc.evaluation import metrics
from graphloc.evaluation.consistency import nees_verdict

TRIALS, STEPS = 100, 103


def _nees(rng: np.random.Generator, rho: float, scale: float) -> np.ndarray:
    """NEES of an estimator whose 3-dof errors follow an AR(1) over the steps of each trial.

    ``scale`` > 1 is an estimator whose covariance is ``1/scale`` of the true one.
    """
    e = np.empty((TRIALS, STEPS, 3))
    e[:, 0] = rng.standard_normal((TRIALS, 3))
    for k in range(1, STEPS):
        e[:, k] = rho * e[:, k - 1] + np.sqrt(1 - rho**2) * rng.standard_normal((TRIALS, 3))
    return scale * np.sum(e**2, axis=2)


@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_consistent_estimator_passes(rho):
    v = nees_verdict(_nees(np.random.default_rng(7), rho, 1.0), metrics.chi2_band(3, TRIALS))
    assert v.passed
    assert v.mean_band[0] <= v.mean <= v.mean_band[1]
    assert v.in_band >= v.in_band_min


@pytest.mark.parametrize("rho", [0.0, 0.9])
def test_estimator_15_percent_overconfident_fails(rho):
    # Its covariance is 1/1.15 of the true one at every step: each NEES 15 % too large, a
    # mean of about 3.45, which the run average judged by one step's band used to pass.
    x = _nees(np.random.default_rng(7), rho, 1.15)
    band = metrics.chi2_band(3, TRIALS)
    assert band[0] <= float(np.mean(x)) <= band[1]  # the lenient test would pass it
    v = nees_verdict(x, band)
    assert not v.passed
    assert v.mean > v.mean_band[1]


def test_effective_steps_count_the_correlation():
    band = metrics.chi2_band(3, TRIALS)
    free = nees_verdict(_nees(np.random.default_rng(3), 0.0, 1.0), band)
    tied = nees_verdict(_nees(np.random.default_rng(3), 0.9, 1.0), band)
    assert free.effective_steps > 0.8 * STEPS
    # AR(1) with ρ = 0.9 in the errors: NEES correlation ρ² per lag, K / (1 + 2ρ²/(1-ρ²)) ≈ 11
    assert 6 < tied.effective_steps < 20
    assert tied.in_band_min < free.in_band_min  # the allowance widens with the correlation


def test_consistent_estimator_fails_rarely():
    band = metrics.chi2_band(3, 40)
    rng = np.random.default_rng(11)
    fails = 0
    for _ in range(100):
        e = rng.standard_normal((40, 30, 3))
        fails += not nees_verdict(np.sum(e**2, axis=2), band).passed
    assert fails <= 8  # α = 1 % per test, two tests: about 2 expected
