"""The EKF is one Gauss–Newton step of the factor graph, marginalized (to rounding)."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.line_factors import stacked_line_factor
from graphloc.config import EstimatorsConfig
from graphloc.estimators.ekf import EkfEstimator, ekf_predict, ekf_update_stacked
from graphloc.estimators.matched import measurement_arrays
from graphloc.estimators.prediction import odometry_covariance
from graphloc.sensing.synthetic import room_map, synthetic_run

X0, X1 = gtsam.symbol("x", 0), gtsam.symbol("x", 1)


def graph_filter_step(pose_prev, P_prev, odometry, arrays, kernel="none", param=None):
    """Prior from the last marginal + odometry + the step's factor, one GN step, marginalize."""
    _, lines, z, cov, pts, zc, covc = arrays
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose2(X0, pose_prev, gtsam.noiseModel.Gaussian.Covariance(P_prev)))
    Q = odometry_covariance(odometry)
    g.add(gtsam.BetweenFactorPose2(X0, X1, odometry.pose, gtsam.noiseModel.Gaussian.Covariance(Q)))
    g.add(stacked_line_factor(X1, lines, z, cov, pts, zc, covc, kernel, param))
    v = gtsam.Values()
    v.insert(X0, pose_prev)
    v.insert(X1, pose_prev.compose(odometry.pose))
    delta = g.linearize(v).optimize()
    pose = v.retract(delta).atPose2(X1)
    P = gtsam.Marginals(g, v).marginalCovariance(X1)  # at the linearization point
    return pose, P


def assert_same_state(pose_a, P_a, pose_b, P_b):
    d = pose_a.localCoordinates(pose_b)
    assert np.max(np.abs(d)) < 1e-9
    np.testing.assert_allclose(P_a, P_b, rtol=1e-9, atol=1e-15)


@pytest.mark.parametrize(
    ("kernel", "corners"), [("none", False), ("none", True), ("huber", True), ("cauchy", False)]
)
def test_ekf_update_equals_one_gauss_newton_step_marginalized(kernel, corners):
    world = room_map()
    cfg = EstimatorsConfig(robust_kernel=kernel)
    steps, _, pose0, cov0 = synthetic_run(25, np.random.default_rng(7), world, corners=corners)
    ekf = EkfEstimator(world, cfg)
    ekf.initialize(pose0, cov0)
    ekf.step(steps[0])
    n_checked = 0
    for data in steps[1:]:
        pose_prev, P_prev = ekf.pose, ekf.P
        pose_pred, P_pred = ekf_predict(pose_prev, P_prev, data.odometry)
        assoc = ekf._associate(data, pose_pred, P_pred)
        assert assoc.n_accepted >= 3
        arrays = measurement_arrays(assoc, data.features, world)
        pose_e, P_e = ekf_update_stacked(
            pose_pred, P_pred, *arrays[1:], kernel, cfg.robust_kernel_param
        )
        pose_g, P_g = graph_filter_step(
            pose_prev, P_prev, data.odometry, arrays, kernel, cfg.robust_kernel_param
        )
        assert_same_state(pose_e, P_e, pose_g, P_g)
        est = ekf.step(data)  # the stateful wrapper does the same
        np.testing.assert_allclose(est.pose[:2], [pose_e.x(), pose_e.y()], atol=1e-12)
        n_checked += 1
    assert n_checked == 24


def test_ekf_prediction_is_the_marginal_of_prior_and_odometry():
    world = room_map()
    steps, _, xyt0, cov0 = synthetic_run(3, np.random.default_rng(3), world)
    pose0 = gtsam.Pose2(*xyt0)
    odo = steps[1].odometry
    pose_pred, P_pred = ekf_predict(pose0, cov0, odo)
    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.PriorFactorPose2(X0, pose0, gtsam.noiseModel.Gaussian.Covariance(cov0)))
    g.add(
        gtsam.BetweenFactorPose2(
            X0, X1, odo.pose, gtsam.noiseModel.Gaussian.Covariance(odo.covariance)
        )
    )
    v = gtsam.Values()
    v.insert(X0, pose0)
    v.insert(X1, pose0.compose(odo.pose))
    np.testing.assert_allclose(
        gtsam.Marginals(g, v).marginalCovariance(X1), P_pred, rtol=1e-10, atol=1e-16
    )
    assert pose_pred.equals(v.atPose2(X1), 1e-12)


def test_ekf_agrees_with_gtsam_extended_kalman_filter():
    """Each correction equals ``gtsam.ExtendedKalmanFilterPose2.update`` with the same factor.

    The filters are compared per update, from the same predicted state: GTSAM's ``predict``
    linearizes the motion factor with the new pose initialized at the old one, so its
    predicted mean is only first-order ``x · u`` and the runs would drift apart by that
    approximation, not by the measurement update under test.
    """
    world = room_map()
    cfg = EstimatorsConfig(robust_kernel="huber")
    steps, _, pose0, cov0 = synthetic_run(30, np.random.default_rng(11), world, corners=True)
    ekf = EkfEstimator(world, cfg)
    ekf.initialize(pose0, cov0)
    ekf.step(steps[0])
    for n, data in enumerate(steps[1:], start=1):
        key = gtsam.symbol("x", n)
        pose_pred, P_pred = ekf_predict(ekf.pose, ekf.P, data.odometry)
        ref = gtsam.ExtendedKalmanFilterPose2(
            key, pose_pred, gtsam.noiseModel.Gaussian.Covariance(P_pred)
        )
        est = ekf.step(data)
        assert est.n_accepted > 0
        _, lines, z, cov, pts, zc, covc = measurement_arrays(est.associations, data.features, world)
        factor = stacked_line_factor(
            key, lines, z, cov, pts, zc, covc, "huber", cfg.robust_kernel_param
        )
        x_ref = ref.update(factor)
        assert np.max(np.abs(x_ref.localCoordinates(ekf.pose))) < 1e-9
