"""The built-in line priors linearize exactly like the stacked custom line factor."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from factors import (
    line_prior_factors,
    predict_lines,
    separable_covariances,
    side_normalized_lines,
    stacked_line_factor,
)

X = gtsam.symbol("x", 0)
SIGMA_PHI, SIGMA_R = math.radians(3.0), 0.03


def information(factors, pose):
    """``(AᵀA, Aᵀb, error)`` of the factors linearized at ``pose`` (body tangent)."""
    g = gtsam.NonlinearFactorGraph()
    for f in factors:
        g.add(f)
    v = gtsam.Values()
    v.insert(X, pose)
    lin = g.linearize(v)
    H, grad = np.zeros((3, 3)), np.zeros(3)
    for i in range(lin.size()):
        jf = lin.at(i)  # getA/getb are views into jf: keep it alive while reading them
        A, b = np.array(jf.getA(), copy=True), np.array(jf.getb(), copy=True)
        H += A.T @ A
        grad += A.T @ b
    return H, grad, g.error(v)


def scene(rng, k, theta=None, parallel=False):
    """A true pose, ``k`` lines at least 0.4 m from it, noisy measurements, covariances."""
    th = rng.uniform(-math.pi, math.pi) if theta is None else theta
    true = gtsam.Pose2(rng.uniform(-3, 3), rng.uniform(-3, 3), th)
    alpha = rng.uniform(-math.pi, math.pi, 60)
    if parallel:
        alpha = np.where(rng.random(60) < 0.5, 0.3, 0.3 + math.pi)
    lines = np.column_stack([alpha, rng.uniform(0, 6, 60)])
    d = lines[:, 1] - true.x() * np.cos(alpha) - true.y() * np.sin(alpha)
    lines = lines[np.abs(d) > 0.4][:k]
    assert len(lines) == k
    sig = np.column_stack([rng.uniform(0.5, 2.0, k) * SIGMA_PHI, rng.uniform(0.5, 2, k) * SIGMA_R])
    z, _, _ = predict_lines(true.x(), true.y(), true.theta(), lines, line_jacobian=False)
    z = z + rng.normal(size=(k, 2)) * sig
    covs = np.zeros((k, 2, 2))
    covs[:, 0, 0], covs[:, 1, 1] = sig[:, 0] ** 2, sig[:, 1] ** 2
    return true, lines, z, covs


def near(pose, rng, scale=(0.05, 0.05, 0.03)):
    return pose.compose(gtsam.Pose2(*rng.normal(0.0, scale)))


THETAS = [None, math.pi - 1e-4, -math.pi + 1e-4, math.pi, 0.0]


@pytest.mark.parametrize("collapse", [True, False])
@pytest.mark.parametrize("theta", THETAS)
def test_linearization_equals_the_stacked_custom_factor(collapse, theta):
    rng = np.random.default_rng(hash((collapse, theta)) % 2**32)
    for _ in range(20):
        k = int(rng.integers(1, 10))
        true, lines, z, covs = scene(rng, k, theta)
        custom = [stacked_line_factor(X, lines, z, covs)]
        priors = line_prior_factors(X, lines, z, covs, true, collapse=collapse)
        assert len(priors) == (2 if collapse else 2 * k)
        for pose in (true, near(true, rng)):
            H_c, g_c, e_c = information(custom, pose)
            H_p, g_p, e_p = information(priors, pose)
            np.testing.assert_allclose(H_p, H_c, rtol=0, atol=1e-10 * np.abs(H_c).max())
            np.testing.assert_allclose(g_p, g_c, rtol=0, atol=1e-10 * np.abs(H_c).max())
            if not collapse:  # per line, the errors are the same, not only up to a constant
                assert e_p == pytest.approx(e_c, rel=1e-10, abs=1e-12)


def test_collapsed_error_differs_by_a_constant():
    rng = np.random.default_rng(5)
    true, lines, z, covs = scene(rng, 6)
    custom = [stacked_line_factor(X, lines, z, covs)]
    priors = line_prior_factors(X, lines, z, covs, true)
    offsets = [
        information(custom, p)[2] - information(priors, p)[2]
        for p in (true, near(true, rng), near(true, rng))
    ]
    assert offsets[0] > 0  # noisy lines: the collapsed form drops their residual spread
    np.testing.assert_allclose(offsets, offsets[0], rtol=1e-9)


@pytest.mark.parametrize("collapse", [True, False])
def test_zero_error_at_the_true_pose_with_noiseless_data(collapse):
    rng = np.random.default_rng(9)
    for theta in THETAS:
        true, lines, _, covs = scene(rng, 7, theta)
        z, _, _ = predict_lines(true.x(), true.y(), true.theta(), lines, line_jacobian=False)
        for f in line_prior_factors(X, lines, z, covs, true, collapse=collapse):
            v = gtsam.Values()
            v.insert(X, true)
            assert f.error(v) == pytest.approx(0.0, abs=1e-20)


def test_the_far_side_of_a_line_flips_it_like_the_model():
    # The robot at y = 2 sees the line y = 1 (α = π/2, ρ = 1) from above: [−π/2, −1].
    pose = gtsam.Pose2(0.5, 2.0, 0.2)
    lines = np.array([[math.pi / 2, 1.0], [-math.pi / 2, 0.5], [0.0, 3.0]])
    side = side_normalized_lines(lines, pose)
    np.testing.assert_allclose(side[0], [3 * math.pi / 2, -1.0])
    np.testing.assert_allclose(side[1:], lines[1:])  # already facing the robot
    z, _, _ = predict_lines(pose.x(), pose.y(), pose.theta(), lines, line_jacobian=False)
    n = np.column_stack([np.cos(side[:, 0]), np.sin(side[:, 0])])
    np.testing.assert_allclose(z[:, 1], side[:, 1] - n @ [pose.x(), pose.y()], atol=1e-15)
    covs = np.repeat(np.diag([SIGMA_PHI**2, SIGMA_R**2])[None], 3, axis=0)
    H_c, g_c, _ = information([stacked_line_factor(X, lines, z + 0.01, covs)], pose)
    H_p, g_p, _ = information(line_prior_factors(X, lines, z + 0.01, covs, pose), pose)
    np.testing.assert_allclose(H_p, H_c, atol=1e-10 * np.abs(H_c).max())
    np.testing.assert_allclose(g_p, g_c, atol=1e-10 * np.abs(H_c).max())


def test_parallel_lines_leave_the_along_track_direction_free():
    rng = np.random.default_rng(3)
    true, lines, z, covs = scene(rng, 5, parallel=True)
    priors = line_prior_factors(X, lines, z, covs, true)
    for pose in (true, near(true, rng)):
        H_p, g_p, _ = information(priors, pose)
        H_c, g_c, _ = information([stacked_line_factor(X, lines, z, covs)], pose)
        np.testing.assert_allclose(H_p, H_c, atol=1e-10 * np.abs(H_c).max())
        np.testing.assert_allclose(g_p, g_c, atol=1e-10 * np.abs(H_c).max())
        # Rank 2 (one position direction and the heading): the along-track direction is free.
        assert np.linalg.matrix_rank(H_p, tol=1e-9 * np.abs(H_p).max()) == 2
        along = np.array([-math.sin(0.3), math.cos(0.3)])  # world direction of the lines
        c, s = math.cos(pose.theta()), math.sin(pose.theta())
        body_along = np.r_[np.array([[c, s], [-s, c]]) @ along, 0.0]  # R(θ)ᵀ · along
        assert np.linalg.norm(H_p @ body_along) < 1e-9 * np.abs(H_p).max()


def test_a_single_line_and_bad_inputs():
    rng = np.random.default_rng(8)
    true, lines, z, covs = scene(rng, 1)
    H_c, g_c, _ = information([stacked_line_factor(X, lines, z, covs)], true)
    H_p, g_p, _ = information(line_prior_factors(X, lines, z, covs, true), true)
    np.testing.assert_allclose(H_p, H_c, atol=1e-10 * np.abs(H_c).max())
    np.testing.assert_allclose(g_p, g_c, atol=1e-10 * np.abs(H_c).max())
    assert (
        line_prior_factors(X, np.zeros((0, 2)), np.zeros((0, 2)), np.zeros((0, 2, 2)), true) == []
    )
    correlated = covs.copy()
    correlated[0, 0, 1] = correlated[0, 1, 0] = 1e-6
    assert separable_covariances(covs) and not separable_covariances(correlated)
    with pytest.raises(ValueError, match="diagonal"):
        line_prior_factors(X, lines, z, correlated, true)
    with pytest.raises(ValueError, match="measurements"):
        line_prior_factors(X, lines, z[:0], covs, true)


def test_a_graph_filter_step_with_the_priors_is_the_ekf_update():
    """Prior from the marginal + odometry + the step's line priors, one Gauss–Newton step,
    marginalized: the EKF's correction to rounding, as with the stacked factor."""
    from graphloc.estimators.ekf import ekf_predict, ekf_update_stacked
    from graphloc.estimators.prediction import odometry_covariance
    from graphloc.measurements import OdometryIncrement

    rng = np.random.default_rng(12)
    X0 = gtsam.symbol("x", 100)
    odo_cov = np.diag([0.02**2, 0.01**2, math.radians(1.0) ** 2])
    for theta in THETAS:
        true, lines, z, covs = scene(rng, 6, theta)
        pose_prev = near(true, rng).compose(gtsam.Pose2(-0.4, 0.1, -0.05))
        P_prev = np.diag([0.05**2, 0.04**2, math.radians(2.0) ** 2])
        u = pose_prev.between(true).compose(gtsam.Pose2(*rng.normal(0.0, [0.01, 0.01, 0.01])))
        odo = OdometryIncrement(np.array([u.x(), u.y(), u.theta()]), odo_cov)
        pose_pred, P_pred = ekf_predict(pose_prev, P_prev, odo)
        pose_e, P_e = ekf_update_stacked(pose_pred, P_pred, lines, z, covs)
        g = gtsam.NonlinearFactorGraph()
        g.add(gtsam.PriorFactorPose2(X0, pose_prev, gtsam.noiseModel.Gaussian.Covariance(P_prev)))
        Q = gtsam.noiseModel.Gaussian.Covariance(odometry_covariance(odo))
        g.add(gtsam.BetweenFactorPose2(X0, X, u, Q))
        for f in line_prior_factors(X, lines, z, covs, pose_pred):
            g.add(f)
        v = gtsam.Values()
        v.insert(X0, pose_prev)
        v.insert(X, pose_prev.compose(u))
        pose_g = v.retract(g.linearize(v).optimize()).atPose2(X)
        P_g = gtsam.Marginals(g, v).marginalCovariance(X)
        assert np.max(np.abs(pose_e.localCoordinates(pose_g))) < 1e-9
        np.testing.assert_allclose(P_g, P_e, rtol=1e-9, atol=1e-15)
