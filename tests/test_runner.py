"""The run's pieces that are not the command line: start estimate, metric blocks."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from graphloc.evaluation import metrics
from graphloc.evaluation.run_summary import TrajectoryAccuracy
from graphloc.sensing.simulation import initial_estimate


def test_initial_estimate_is_distributed_as_the_prior():
    truth = np.array([3.0, -1.0, math.pi - 0.05])  # near the cut
    cov0 = np.diag([0.02**2, 0.01**2, math.radians(1.0) ** 2])
    x0 = gtsam.Pose2(*truth)
    errors = np.array(
        [
            gtsam.Pose2(*initial_estimate(truth, cov0, seed)).localCoordinates(x0)
            for seed in range(3000)
        ]
    )
    assert np.allclose(errors.mean(axis=0), 0.0, atol=4 * np.sqrt(np.diag(cov0) / 3000))
    # Whitened by the prior, the sample covariance is the identity (sampling error ~0.03).
    w = np.linalg.inv(np.linalg.cholesky(cov0))
    np.testing.assert_allclose(w @ np.cov(errors.T) @ w.T, np.eye(3), atol=0.12)


def test_initial_estimate_depends_on_the_seed_only():
    truth, cov0 = np.zeros(3), np.eye(3) * 1e-4
    np.testing.assert_array_equal(
        initial_estimate(truth, cov0, 4), initial_estimate(truth, cov0, 4)
    )
    assert not np.array_equal(initial_estimate(truth, cov0, 4), initial_estimate(truth, cov0, 5))


def test_metric_block():
    truth = np.zeros((2, 3))
    est = np.array([[0.0, 0.0, 0.0], [0.3, -0.4, 0.1]])
    cov = np.stack([np.eye(3) * 0.01] * 2)
    block = TrajectoryAccuracy.of(est, cov, truth).to_dict()
    assert block["end_error"] == {"x_m": 0.3, "y_m": 0.4, "theta_rad": pytest.approx(0.1)}
    assert block["ate_rmse_m"] == pytest.approx(math.sqrt(0.25 / 2))
    # NEES: step 0 is 0; step 1 is the body-tangent error e = x̂.localCoordinates(x) over 0.01.
    e = gtsam.Pose2(*est[1]).localCoordinates(gtsam.Pose2(*truth[1]))
    assert block["nees_mean"] == pytest.approx((e @ e / 0.01) / 2, rel=1e-9)
    assert block["nees_mean"] == pytest.approx(np.mean(metrics.nees(est, cov, truth)), rel=1e-9)
