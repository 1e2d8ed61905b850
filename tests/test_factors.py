"""The CustomFactors linearize to the pure models, vanish at the truth, and stack exactly."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest

from factors import (
    corner_covariance_from_polar,
    corner_factor,
    kernel_weights,
    line_factor,
    line_residual,
    pose_line_factor,
    predict_corner,
    predict_line,
    sqrt_information,
    stacked_error_and_jacobian,
    stacked_line_factor,
)

X = gtsam.symbol("x", 0)
L = gtsam.symbol("l", 0)

LINES = np.array(
    [[0.0, 2.0], [math.pi / 2, 3.0], [math.pi, 4.0], [-math.pi / 2, 1.5], [0.7, 6.0], [2.4, 0.5]]
)
CORNERS = np.array([[2.0, 3.0], [-4.0, 3.0], [0.5, -1.5]])
POSES = [
    gtsam.Pose2(0.3, -0.2, 0.1),
    gtsam.Pose2(-1.0, 1.0, math.pi - 1e-9),
    gtsam.Pose2(0.5, 0.4, -math.pi + 1e-9),
    gtsam.Pose2(1.1, -0.7, -2.0),
]


def _cov(i: int) -> np.ndarray:
    return np.array([[(0.05 + 0.01 * i) ** 2, 1e-5], [1e-5, (0.03 + 0.005 * i) ** 2]])


def _values(pose: gtsam.Pose2, line: np.ndarray | None = None) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(X, pose)
    if line is not None:
        v.insert(L, line)
    return v


def _measure(pose: gtsam.Pose2, rng: np.random.Generator | None):
    z = np.array([predict_line(pose, ln)[0] for ln in LINES])
    zc = np.array([predict_corner(pose, c)[0] for c in CORNERS])
    if rng is not None:
        z = z + rng.normal(scale=[0.05, 0.04], size=z.shape)
        zc = zc + rng.normal(scale=0.05, size=zc.shape)
    return z, zc


COVS = np.array([_cov(i) for i in range(len(LINES))])
CCOVS = np.array([corner_covariance_from_polar(0.4 * i, 2.0 + i, 0.05, 0.03) for i in range(3)])


@pytest.mark.parametrize("pose", POSES)
def test_line_factor_linearizes_to_whitened_model(pose: gtsam.Pose2) -> None:
    rng = np.random.default_rng(1)
    z, _ = _measure(pose, rng)
    v = _values(pose)
    for i, line in enumerate(LINES):
        nm = gtsam.noiseModel.Gaussian.Covariance(COVS[i])
        jf = line_factor(X, line, z[i], nm).linearize(v)
        z_pred, J_pose, _ = predict_line(pose, line)
        r = line_residual(z_pred, z[i])
        R = nm.R()
        np.testing.assert_allclose(jf.getA(), R @ J_pose, atol=1e-10)
        np.testing.assert_allclose(jf.getb(), -R @ r, atol=1e-10)


@pytest.mark.parametrize("pose", POSES)
def test_pose_line_factor_linearizes_to_whitened_model(pose: gtsam.Pose2) -> None:
    rng = np.random.default_rng(2)
    z, _ = _measure(pose, rng)
    for i, line in enumerate(LINES):
        nm = gtsam.noiseModel.Gaussian.Covariance(COVS[i])
        line_var = line + np.array([0.01, -0.02])
        v = _values(pose, line_var)
        f = pose_line_factor(X, L, z[i], nm)
        jf = f.linearize(v)
        z_pred, J_pose, J_line = predict_line(pose, line_var)
        R = nm.R()
        # Keys in factor order: pose block then line block.
        np.testing.assert_allclose(jf.getA(), np.hstack([R @ J_pose, R @ J_line]), atol=1e-10)
        np.testing.assert_allclose(jf.getb(), -R @ line_residual(z_pred, z[i]), atol=1e-10)


@pytest.mark.parametrize("pose", POSES)
def test_corner_factor_matches_transform_to_and_linearizes_to_model(pose: gtsam.Pose2) -> None:
    rng = np.random.default_rng(3)
    _, zc = _measure(pose, rng)
    v = _values(pose)
    for i, c in enumerate(CORNERS):
        nm = gtsam.noiseModel.Gaussian.Covariance(CCOVS[i])
        f = corner_factor(X, c, zc[i], nm)
        H1 = np.zeros((2, 3), order="F")
        ref = pose.transformTo(c, H1, np.zeros((2, 2), order="F"))
        np.testing.assert_allclose(f.unwhitenedError(v), ref - zc[i], atol=1e-12)
        jf = f.linearize(v)
        R = nm.R()
        np.testing.assert_allclose(jf.getA(), R @ H1, atol=1e-10)
        np.testing.assert_allclose(jf.getb(), -R @ (ref - zc[i]), atol=1e-10)


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy"])
@pytest.mark.parametrize("pose", POSES)
def test_stacked_factor_linearizes_to_pure_function(pose: gtsam.Pose2, kernel: str) -> None:
    rng = np.random.default_rng(4)
    z, zc = _measure(pose, rng)
    f = stacked_line_factor(X, LINES, z, COVS, CORNERS, zc, CCOVS, kernel=kernel, kernel_param=1.0)
    assert f.dim() == 2 * (len(LINES) + len(CORNERS))
    jf = f.linearize(_values(pose))
    e, H = stacked_error_and_jacobian(
        pose, LINES, z, sqrt_information(COVS), CORNERS, zc, sqrt_information(CCOVS), kernel, 1.0
    )
    np.testing.assert_allclose(jf.getA(), H, atol=1e-12)
    np.testing.assert_allclose(jf.getb(), -e, atol=1e-12)
    # error() is the kernel's loss of each whitened block's norm (½ n² without a kernel).
    e0, _ = stacked_error_and_jacobian(
        pose, LINES, z, sqrt_information(COVS), CORNERS, zc, sqrt_information(CCOVS)
    )
    n = np.linalg.norm(e0.reshape(-1, 2), axis=1)
    est = {
        "none": None,
        "huber": gtsam.noiseModel.mEstimator.Huber.Create(1.0),
        "cauchy": gtsam.noiseModel.mEstimator.Cauchy.Create(1.0),
    }[kernel]
    loss = 0.5 * n @ n if est is None else sum(est.loss(float(x)) for x in n)
    np.testing.assert_allclose(f.error(_values(pose)), loss, rtol=1e-12)


@pytest.mark.parametrize("pose", POSES)
def test_every_factor_error_is_zero_at_truth_with_noiseless_measurements(pose: gtsam.Pose2) -> None:
    z, zc = _measure(pose, None)
    nm = gtsam.noiseModel.Gaussian.Covariance(_cov(0))
    robust = gtsam.noiseModel.Robust.Create(gtsam.noiseModel.mEstimator.Huber.Create(1.0), nm)
    for i, line in enumerate(LINES):
        assert line_factor(X, line, z[i], nm).error(_values(pose)) < 1e-20
        assert line_factor(X, line, z[i], robust).error(_values(pose)) < 1e-20
        assert pose_line_factor(X, L, z[i], nm).error(_values(pose, line)) < 1e-20
    for i, c in enumerate(CORNERS):
        assert corner_factor(X, c, zc[i], nm).error(_values(pose)) < 1e-20
    for kernel in ("none", "huber", "cauchy"):
        f = stacked_line_factor(X, LINES, z, COVS, CORNERS, zc, CCOVS, kernel=kernel)
        assert f.error(_values(pose)) < 1e-20


def _sum_augmented_information(factors, v: gtsam.Values) -> np.ndarray:
    return sum(f.linearize(v).augmentedInformation() for f in factors)


@pytest.mark.parametrize("pose", POSES)
def test_stacked_equals_sum_of_unary_factors_without_kernel(pose: gtsam.Pose2) -> None:
    rng = np.random.default_rng(5)
    z, zc = _measure(pose, rng)
    v = _values(gtsam.Pose2(pose.x() + 0.05, pose.y() - 0.03, pose.theta() + 0.02))
    unary = [
        line_factor(X, ln, z[i], gtsam.noiseModel.Gaussian.Covariance(COVS[i]))
        for i, ln in enumerate(LINES)
    ] + [
        corner_factor(X, c, zc[i], gtsam.noiseModel.Gaussian.Covariance(CCOVS[i]))
        for i, c in enumerate(CORNERS)
    ]
    stacked = stacked_line_factor(X, LINES, z, COVS, CORNERS, zc, CCOVS)
    assert stacked.error(v) == pytest.approx(sum(f.error(v) for f in unary), rel=1e-12)
    np.testing.assert_allclose(
        stacked.linearize(v).augmentedInformation(),
        _sum_augmented_information(unary, v),
        rtol=1e-10,
        atol=1e-8,
    )


@pytest.mark.parametrize(
    ("kernel", "make"),
    [
        ("huber", gtsam.noiseModel.mEstimator.Huber.Create),
        ("cauchy", gtsam.noiseModel.mEstimator.Cauchy.Create),
    ],
)
def test_stacked_kernel_linearizes_like_gtsam_robust_noise_per_measurement(kernel, make) -> None:
    rng = np.random.default_rng(6)
    pose = POSES[1]
    z, _ = _measure(pose, rng)
    z[2] += np.array([0.5, 0.8])  # an outlier
    v = _values(pose)
    robust = [
        gtsam.noiseModel.Robust.Create(make(1.0), gtsam.noiseModel.Gaussian.Covariance(C))
        for C in COVS
    ]
    unary = [line_factor(X, ln, z[i], robust[i]) for i, ln in enumerate(LINES)]
    stacked = stacked_line_factor(X, LINES, z, COVS, kernel=kernel, kernel_param=1.0)
    jf = stacked.linearize(v)
    # Keep the JacobianFactors alive: getA()/getb() are views into them.
    jfs = [f.linearize(v) for f in unary]
    np.testing.assert_allclose(jf.getA(), np.vstack([j.getA() for j in jfs]), atol=1e-12)
    np.testing.assert_allclose(jf.getb(), np.concatenate([j.getb() for j in jfs]), atol=1e-12)
    # error() is the robust loss Σ ρ(n_i) a Robust model reports, not the linearization's
    # reweighted ½ Σ w_i ‖e_i‖² (which the outlier makes differ from it).
    assert stacked.error(v) == pytest.approx(sum(f.error(v) for f in unary), rel=1e-12)
    e0, _ = stacked_error_and_jacobian(pose, LINES, z, sqrt_information(COVS), kernel="none")
    n = np.linalg.norm(e0.reshape(-1, 2), axis=1)
    w = kernel_weights(n, kernel, 1.0)
    assert stacked.error(v) > 0.5 * np.sum(w * n**2) * 1.01
    np.testing.assert_allclose(0.5 * jf.getb() @ jf.getb(), 0.5 * np.sum(w * n**2), rtol=1e-12)
    assert w[2] < 0.5


def test_gauss_newton_on_stacked_factor_recovers_the_true_pose() -> None:
    truth = gtsam.Pose2(0.4, -0.3, math.pi - 0.05)
    z, zc = _measure(truth, None)
    graph = gtsam.NonlinearFactorGraph()
    graph.add(stacked_line_factor(X, LINES, z, COVS, CORNERS, zc, CCOVS, kernel="huber"))
    init = _values(gtsam.Pose2(0.6, -0.1, -math.pi + 0.1))  # across the ±π seam
    result = gtsam.GaussNewtonOptimizer(graph, init).optimize()
    np.testing.assert_allclose(truth.localCoordinates(result.atPose2(X)), 0.0, atol=1e-9)


def test_stacked_factor_with_only_corners_or_only_lines() -> None:
    pose = POSES[0]
    z, zc = _measure(pose, None)
    assert stacked_line_factor(X, None, None, None, CORNERS, zc, CCOVS).dim() == 6
    assert stacked_line_factor(X, LINES[:2], z[:2], COVS[:2]).dim() == 4


@pytest.mark.parametrize(
    ("kwargs", "match"),
    [
        ({"lines_world": None, "z_meas": None, "covariances": None}, "at least one"),
        ({"kernel": "tukey"}, "unknown robust kernel"),
        ({"covariances": -COVS[:2]}, "positive definite"),
        ({"z_meas": np.zeros((3, 2))}, "2 map entries but 3"),
        ({"covariances": COVS[:1]}, "covariances"),
    ],
)
def test_stacked_factor_rejects_bad_input(kwargs: dict, match: str) -> None:
    args = {"lines_world": LINES[:2], "z_meas": np.zeros((2, 2)), "covariances": COVS[:2]}
    args.update(kwargs)
    with pytest.raises(ValueError, match=match):
        stacked_line_factor(X, **args)
