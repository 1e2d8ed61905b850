"""Metrics against hand-computed values."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from graphloc.evaluation import metrics


def test_end_error_is_absolute_and_wraps_heading():
    est = np.array([[0.0, 0.0, 0.0], [10.5, -0.2, math.pi - 0.01]])
    true = np.array([[0.0, 0.0, 0.0], [10.0, 0.1, -math.pi + 0.02]])
    e = metrics.end_error(est, true)
    assert e.x_m == pytest.approx(0.5)
    assert e.y_m == pytest.approx(0.3)
    # π − 0.01 and −π + 0.02 are 0.03 rad apart across the cut, not 2π − 0.03.
    assert e.theta_rad == pytest.approx(0.03)


def test_ate_is_rmse_of_position_without_alignment():
    true = np.zeros((4, 3))
    est = np.array([[3.0, 4.0, 0.0], [0.0, 0.0, 1.0], [1.0, 0.0, 0.0], [0.0, -1.0, 0.0]])
    # squared errors 25, 0, 1, 1 -> mean 6.75
    assert metrics.ate_rmse(est, true) == pytest.approx(math.sqrt(6.75))
    # A constant offset is an error, not something to align away.
    shifted = true + np.array([0.2, 0.0, 0.0])
    assert metrics.ate_rmse(shifted, true) == pytest.approx(0.2)


def test_per_step_errors():
    true = np.array([[0.0, 0.0, 3.0], [1.0, 1.0, -3.0]])
    est = np.array([[0.3, 0.4, -3.0], [1.0, 1.0, 3.0]])
    np.testing.assert_allclose(metrics.position_errors(est, true), [0.5, 0.0])
    np.testing.assert_allclose(metrics.heading_errors(est, true), [2 * math.pi - 6.0] * 2)


def test_nees_hand_computed_identity_heading():
    # Estimate at the origin facing +x: the body tangent is the world frame.
    est = np.array([[0.0, 0.0, 0.0]])
    true = np.array([[0.2, -0.1, 0.0]])
    cov = np.diag([0.04, 0.01, 0.01])[None]
    # e = [0.2, -0.1, 0]: 0.2²/0.04 + 0.1²/0.01 = 1 + 1 = 2
    assert metrics.nees(est, cov, true)[0] == pytest.approx(2.0)


def test_nees_error_is_in_the_body_tangent():
    # Facing +y, a true pose 0.3 m further along world +y is 0.3 m ahead in the body frame.
    est = np.array([[1.0, 1.0, math.pi / 2]])
    true = np.array([[1.0, 1.3, math.pi / 2]])
    cov = np.diag([0.01, 1.0, 1.0])[None]  # tight along the body x axis only
    np.testing.assert_allclose(
        metrics.pose_errors_tangent(est, true)[0], [0.3, 0.0, 0.0], atol=1e-12
    )
    assert metrics.nees(est, cov, true)[0] == pytest.approx(0.09 / 0.01)


def test_nees_matches_gtsam_local_coordinates_near_pi():
    rng = np.random.default_rng(3)
    est = np.column_stack([rng.normal(size=20), rng.normal(size=20), np.full(20, math.pi - 1e-3)])
    true = est + rng.normal(scale=[0.05, 0.05, 0.01], size=(20, 3))
    a = rng.normal(size=(20, 3, 3))
    cov = a @ a.transpose(0, 2, 1) + 0.1 * np.eye(3)
    got = metrics.nees(est, cov, true)
    for k in range(20):
        e = gtsam.Pose2(*est[k]).localCoordinates(gtsam.Pose2(*true[k]))
        assert got[k] == pytest.approx(float(e @ np.linalg.solve(cov[k], e)), rel=1e-10)


def test_nis():
    assert metrics.nis(np.array([0.1, 0.3]), np.diag([0.01, 0.09])) == pytest.approx(2.0)


def test_chi2_band_matches_tables():
    lo, hi = metrics.chi2_band(3, 100)
    assert lo == pytest.approx(2.54, abs=0.005)
    assert hi == pytest.approx(3.50, abs=0.005)
    lo1, hi1 = metrics.chi2_band(2, 1)
    assert lo1 == pytest.approx(0.0506, abs=1e-4)
    assert hi1 == pytest.approx(7.378, abs=1e-3)


def test_timing_stats_in_ms():
    s = metrics.timing_stats(np.arange(1, 101) * 1e-3)
    assert s.median_ms == pytest.approx(50.5)
    assert s.p99_ms == pytest.approx(99.01)
    assert s.max_ms == pytest.approx(100.0)


def test_shape_mismatch_is_rejected():
    with pytest.raises(ValueError, match="differ"):
        metrics.ate_rmse(np.zeros((3, 3)), np.zeros((2, 3)))
