"""The odometry's calibration as a state: the factor, the EKF-6 step, the graph estimators."""

from __future__ import annotations

import dataclasses
import json

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import (
    numericalDerivative31,
    numericalDerivative32,
    numericalDerivative33,
)

from factors.line_factors import stacked_line_factor
from factors.odometry_factors import (
    calibrated_odometry_error,
    calibrated_odometry_factor,
    corrected_increment,
)
from graphloc import runner
from graphloc.config import EstimatorsConfig, OdometryConfig
from graphloc.errors import GraphlocError
from graphloc.estimators import create
from graphloc.estimators.ekf import EkfEstimator, ekf_update_joint, stacked_error
from graphloc.estimators.graph import CALIBRATION_KEY
from graphloc.estimators.matched import measurement_arrays
from graphloc.estimators.prediction import odometry_covariance, predict_calibrated
from graphloc.evaluation.aggregation import aggregate
from graphloc.evaluation.run_summary import OdometryCalibration, calibration_truth
from graphloc.world.motion import DiffDriveOdometry, simulate_odometry

X0, X1 = gtsam.symbol("x", 0), gtsam.symbol("x", 1)
SIGMAS = {"calibration_sigma_radius": 1e-3, "calibration_sigma_wheelbase": 2e-3}


def calibrated_scenario(**odometry):
    """The short corridor with the calibration on and the given odometry settings."""
    sc = runner.resolve_scenario("corridor_short")
    return sc.with_overrides(
        odometry={**SIGMAS, **odometry}, estimators={"calibrate_odometry": True}
    )


@pytest.mark.parametrize("theta", [0.3, np.pi - 1e-4, -np.pi + 1e-4])
def test_factor_jacobians_match_numerical_derivatives(theta):
    rng = np.random.default_rng(5)
    xi = gtsam.Pose2(1.0, -2.0, theta)
    xj = xi.compose(gtsam.Pose2(0.7, 0.1, 0.6))  # xj's heading wraps past ±π
    c = rng.normal(size=3) * 1e-2
    delta = gtsam.Pose2(0.65, 0.12, 0.55)
    J_e = rng.normal(size=(3, 3))

    def f(a, b, cc):
        return calibrated_odometry_error(a, b, cc, delta, J_e)[0]

    _, H_i, H_j, H_c = calibrated_odometry_error(xi, xj, c, delta, J_e)
    np.testing.assert_allclose(H_i, numericalDerivative31(f, xi, xj, c), atol=1e-8)
    np.testing.assert_allclose(H_j, numericalDerivative32(f, xi, xj, c), atol=1e-8)
    np.testing.assert_allclose(H_c, numericalDerivative33(f, xi, xj, c), atol=1e-8)


def test_factor_with_zero_calibration_is_the_between_factor():
    xi, xj = gtsam.Pose2(0.2, 0.3, 3.0), gtsam.Pose2(1.1, 0.5, -3.0)
    delta = gtsam.Pose2(0.9, 0.1, 0.3)
    noise = gtsam.noiseModel.Gaussian.Covariance(np.diag([1e-4, 2e-4, 3e-5]))
    ours = calibrated_odometry_factor(X0, X1, CALIBRATION_KEY, delta, np.ones((3, 3)), noise)
    ref = gtsam.BetweenFactorPose2(X0, X1, delta, noise)
    v = gtsam.Values()
    v.insert(X0, xi)
    v.insert(X1, xj)
    v.insert(CALIBRATION_KEY, np.zeros(3))
    assert ours.error(v) == pytest.approx(ref.error(v), rel=1e-12)
    np.testing.assert_allclose(ours.whitenedError(v), ref.whitenedError(v), rtol=1e-12, atol=1e-15)


def test_corrected_increment_zeroes_the_error():
    delta = gtsam.Pose2(1.4, 0.02, 0.1)
    J_e = np.arange(9.0).reshape(3, 3) * 0.1
    c = np.array([1e-3, -2e-3, 5e-3])
    xi = gtsam.Pose2(3.0, 1.0, 2.9)
    xj = xi.compose(corrected_increment(delta, J_e, c))
    e, *_ = calibrated_odometry_error(xi, xj, c, delta, J_e)
    np.testing.assert_allclose(e, 0.0, atol=1e-14)


@pytest.mark.parametrize(
    "delta_true", [[1.45, 0.0, 0.0], [0.0, 0.0, 3.1], [1.0, 0.2, 0.5], [-0.8, 0.3, -2.0]]
)
def test_the_truth_of_c_explains_the_systematic_error_to_first_order(delta_true):
    """Without random error the factor's error at the true poses is O(|c|²) at the true c."""
    xi, xj = gtsam.Pose2(), gtsam.Pose2(*delta_true)

    def error_at_truth(scale):
        cfg = OdometryConfig(
            radius_error_right=2e-3 * scale,
            radius_error_left=-1e-3 * scale,
            wheelbase_error=3e-3 * scale,
        )
        inc = DiffDriveOdometry(cfg).measure(np.array(delta_true))
        c = calibration_truth(cfg)
        e_true, *_ = calibrated_odometry_error(xi, xj, c, inc.pose, inc.calibration_jacobian)
        e_zero, *_ = calibrated_odometry_error(xi, xj, 0 * c, inc.pose, inc.calibration_jacobian)
        return np.linalg.norm(e_true), np.linalg.norm(e_zero)

    big, big_uncorrected = error_at_truth(1.0)
    small, small_uncorrected = error_at_truth(0.5)
    # Halving c halves the uncorrected error (first order) and quarters the corrected one.
    assert small_uncorrected / big_uncorrected == pytest.approx(0.5, rel=1e-2)
    assert small / big == pytest.approx(0.25, rel=2e-2)


def test_increments_carry_the_jacobian_and_the_covariance_without_the_calibration_term():
    cfg = OdometryConfig(**SIGMAS)
    poses = np.array([[0.0, 0.0, 0.0], [1.0, 0.1, 0.4], [1.0, 0.1, 2.5]])
    incs = simulate_odometry(poses, cfg, np.random.default_rng(1))
    exact = dataclasses.replace(cfg, calibration_sigma_radius=0.0, calibration_sigma_wheelbase=0.0)
    plain = simulate_odometry(poses, exact, np.random.default_rng(1))
    prior = np.diag([1e-6, 1e-6, 4e-6])
    for inc, ref in zip(incs, plain, strict=True):
        J = inc.calibration_jacobian
        np.testing.assert_array_equal(inc.random_covariance, ref.covariance)
        np.testing.assert_allclose(inc.calibration_covariance, prior, rtol=1e-15)
        np.testing.assert_allclose(
            inc.covariance, ref.covariance + J @ prior @ J.T, rtol=1e-12, atol=1e-20
        )
        np.testing.assert_array_equal(odometry_covariance(inc, random_only=True), ref.covariance)


def graph_filter_step_calibrated(pose, c, P6, odometry, arrays):
    """Joint prior on (x, c) + the calibrated odometry factor + the sonar; one GN step."""
    _, lines, z, cov, pts, zc, covc = arrays
    Q = odometry_covariance(odometry, random_only=True)
    g = gtsam.NonlinearFactorGraph()
    J_e = odometry.calibration_jacobian
    noise = gtsam.noiseModel.Gaussian.Covariance(Q)
    g.add(calibrated_odometry_factor(X0, X1, CALIBRATION_KEY, odometry.pose, J_e, noise))
    g.add(stacked_line_factor(X1, lines, z, cov, pts, zc, covc, "none", None))
    v = gtsam.Values()
    v.insert(X0, pose)
    v.insert(X1, pose.compose(corrected_increment(odometry.pose, J_e, c)))
    v.insert(CALIBRATION_KEY, c)
    ordering = gtsam.Ordering()
    for k in (X0, CALIBRATION_KEY, X1):
        ordering.push_back(k)
    A, b = g.linearize(v).jacobian(ordering)
    # The joint prior on [δx₀, δc] (at the linearization point: zero mean), whitened.
    W = np.linalg.cholesky(np.linalg.inv(P6)).T
    A = np.vstack([A, np.hstack([W, np.zeros((6, 3))])])
    b = np.concatenate([b, np.zeros(6)])
    info = A.T @ A
    delta = np.linalg.solve(info, A.T @ b)
    cov = np.linalg.inv(info)
    keep = [6, 7, 8, 3, 4, 5]  # [δx₁, δc]
    return (
        v.atPose2(X1).retract(delta[6:]),
        c + delta[3:6],
        cov[np.ix_(keep, keep)],
    )


def test_ekf6_step_equals_one_gauss_newton_step_of_the_graph_marginalized():
    sc = calibrated_scenario(radius_error_right=2e-3, wheelbase_error=-3e-3)
    run = runner.simulate(sc, seed=4)
    world = sc.world_map
    ekf = EkfEstimator(world, sc.estimators, sc.sonar)
    ekf.initialize(run.initial_pose, run.initial_covariance)
    ekf.step(run.steps[0])
    checked = 0
    for data in run.steps[1:]:
        if ekf.calibration is None:  # the first increment: c joins the state
            ekf.step(data)
            continue
        pose, c, P6 = ekf.pose, ekf.calibration.copy(), ekf.joint_P.copy()
        Q = odometry_covariance(data.odometry, random_only=True)
        pose_pred, P6_pred = predict_calibrated(pose, c, P6, data.odometry, Q)
        assoc = ekf._associate(data, pose_pred, P6_pred[:3, :3])
        if assoc.n_accepted == 0:
            ekf.step(data)
            continue
        arrays = measurement_arrays(assoc, data.feature_stack, world)
        e, H = stacked_error(pose_pred, *arrays[1:])
        pose_e, c_e, P_e = ekf_update_joint(pose_pred, c, P6_pred, e, H)
        pose_g, c_g, P_g = graph_filter_step_calibrated(pose, c, P6, data.odometry, arrays)
        assert np.max(np.abs(pose_e.localCoordinates(pose_g))) < 1e-9
        np.testing.assert_allclose(c_e, c_g, rtol=0, atol=1e-12)
        np.testing.assert_allclose(P_e, P_g, rtol=1e-8, atol=1e-18)
        est = ekf.step(data)  # the estimator makes the same step
        np.testing.assert_allclose(est.pose[:2], [pose_e.x(), pose_e.y()], atol=1e-12)
        np.testing.assert_allclose(ekf.calibration, c_e, atol=1e-15)
        checked += 1
    assert checked >= 10


def test_the_calibration_prediction_without_c_is_the_plain_prediction():
    sc = calibrated_scenario()
    run = runner.simulate(sc, seed=1)
    odo = run.steps[3].odometry
    pose, P = gtsam.Pose2(1.0, 2.0, 3.0), np.diag([1e-4, 2e-4, 1e-5])
    P6 = np.zeros((6, 6))
    P6[:3, :3], P6[3:, 3:] = P, np.eye(3) * 1e-6
    Q = odometry_covariance(odo, random_only=True)
    pose_pred, P6_pred = predict_calibrated(pose, np.zeros(3), P6, odo, Q)
    F = odo.pose.inverse().AdjointMap()
    J_c = -odo.calibration_jacobian  # to first order at c = 0
    np.testing.assert_allclose(
        P6_pred[:3, :3], F @ P @ F.T + Q + J_c @ (np.eye(3) * 1e-6) @ J_c.T, rtol=1e-10
    )
    assert pose_pred.equals(pose.compose(odo.pose), 1e-14)


def test_isam2_final_equals_batch_and_the_online_is_the_ekfs_to_first_order():
    sc = calibrated_scenario(radius_error_left=1e-3, wheelbase_error=4e-3)
    run = runner.simulate(sc, seed=8)
    locs = runner.localize_many(run, ["ekf", "isam2", "batch"])
    np.testing.assert_allclose(locs["isam2"].poses, locs["batch"].poses, atol=1e-6)
    np.testing.assert_allclose(locs["isam2"].calibration, locs["batch"].calibration, atol=1e-8)
    np.testing.assert_allclose(
        locs["isam2"].calibration_covariance, locs["batch"].calibration_covariance, rtol=1e-4
    )
    # iSAM2's online estimate is the EKF's up to the relinearization of earlier poses.
    d = locs["isam2"].online_poses[:, :2] - locs["ekf"].online_poses[:, :2]
    sigma = np.sqrt(locs["ekf"].online_covariances[:, 0, 0].min())
    assert np.max(np.abs(d)) < 0.1 * sigma


def test_fixed_lag_keeps_the_calibration_in_a_short_window():
    sc = calibrated_scenario(wheelbase_error=5e-3)
    sc = sc.with_overrides(estimators={"fixed_lag_steps": 2, "calibrate_odometry": True})
    run = runner.simulate(sc, seed=2)
    loc = runner.localize(run, "fixed_lag")
    # A variable that left the window could not be linked again: the run would stop.
    assert loc.calibration is not None and len(loc.poses) == len(run.steps)
    # The heading fixes pin the radii's difference; a straight run never sees e_b.
    var = np.diag(loc.calibration_covariance)
    assert np.all(var[:2] < 0.5e-6) and var[2] <= 4e-6 * (1 + 1e-9)


def test_a_large_wheelbase_error_is_learned_from_the_turns():
    e_b = 5e-3
    sc = runner.resolve_scenario("corridor").with_overrides(
        odometry={**SIGMAS, "wheelbase_error": e_b}, estimators={"calibrate_odometry": True}
    )
    run = runner.simulate(sc, seed=3)
    for name in ("ekf", "isam2", "batch", "fixed_lag"):
        loc = runner.localize(run, name)
        sigma_b = float(np.sqrt(loc.calibration_covariance[2, 2]))
        assert sigma_b < 0.5 * SIGMAS["calibration_sigma_wheelbase"], name
        assert abs(loc.calibration[2] - e_b) < 3 * sigma_b, name


def test_with_calibration_off_the_increments_new_fields_change_nothing():
    sc = runner.resolve_scenario("corridor_short")
    run = runner.simulate(sc, seed=5)
    bare = [
        dataclasses.replace(
            s,
            odometry=None
            if s.odometry is None
            else dataclasses.replace(
                s.odometry,
                calibration_jacobian=None,
                calibration_covariance=None,
                random_covariance=None,
            ),
        )
        for s in run.steps
    ]
    for name in ("ekf", "isam2", "fixed_lag"):
        outs = []
        for steps in (run.steps, bare):
            est = create(name, sc.world_map, sc.estimators, sc.sonar)
            est.initialize(run.initial_pose, run.initial_covariance)
            outs.append(np.array([est.step(s).pose for s in steps]))
            assert est.finish().calibration is None
        np.testing.assert_array_equal(outs[0], outs[1])


def test_summary_json_holds_the_calibration_and_the_truth(tmp_path):
    sc = calibrated_scenario(wheelbase_error=2e-3)
    result = runner.run(sc, "isam2", seed=3, record=False)
    result.write(tmp_path / "run", timing=False)
    doc = json.loads((tmp_path / "run" / "summary.json").read_text())
    block = doc["estimators"]["isam2"]["odometry_calibration"]
    assert block["truth"] == [0.0, 0.0, 2e-3]  # corridor_short: the radii exact
    assert "odometry_calibration" not in doc["estimators"]["odometry"]
    s = result.summary.estimators["isam2"].odometry_calibration
    assert block == s.to_dict()
    assert all(v > 0 for v in block["sigma"])


def test_coverage_is_the_fraction_of_trials_whose_interval_holds_the_truth():
    from graphloc.comparison import run_trial

    record = run_trial(calibrated_scenario(), 0, 11, names=("ekf",))

    def trial(i, estimate):
        rec = json.loads(json.dumps(record))
        rec["trial"], rec["seed"] = i, 11 + i
        rec["estimators"]["ekf"]["odometry_calibration"] = OdometryCalibration(
            estimate, (1.0, 1.0, 1.0), (0.0, 0.0, 0.0)
        ).to_dict()
        return rec

    trials = [trial(0, (0.5, 2.5, -1.9)), trial(1, (-2.1, 0.0, 3.0)), trial(2, (1.0, 1.0, 1.0))]
    summary = aggregate(trials, "x", 3)
    cov = summary.estimators["ekf"].odometry_calibration
    assert cov.trials == 3
    assert cov.coverage_2sigma == pytest.approx((2 / 3, 2 / 3, 2 / 3))
    d = summary.to_dict()["estimators"]["ekf"]["odometry_calibration"]
    assert d["coverage_2sigma"] == list(cov.coverage_2sigma)


def test_compare_records_the_calibration_per_trial():
    from graphloc.comparison import run_trial

    rec = run_trial(calibrated_scenario(), 0, 11, names=("odometry", "ekf", "isam2"))
    assert "odometry_calibration" in rec["estimators"]["ekf"]
    assert "odometry_calibration" in rec["estimators"]["isam2"]
    assert "odometry_calibration" not in rec["estimators"].get("isam2_online", {})
    assert "odometry_calibration" not in rec["estimators"]["odometry"]


def test_calibration_with_a_zero_sigma_is_refused_naming_the_setting():
    sc = runner.resolve_scenario("corridor_short")
    with pytest.raises(GraphlocError, match=r"calibration_sigma_radius.*must be > 0"):
        sc.with_overrides(estimators={"calibrate_odometry": True})
    # Through the API, past the scenario's check: the estimator refuses the prior.
    run = runner.simulate(sc, seed=1)
    est = create("ekf", sc.world_map, EstimatorsConfig(calibrate_odometry=True))
    est.initialize(run.initial_pose, run.initial_covariance)
    est.step(run.steps[0])
    with pytest.raises(GraphlocError, match=r"odometry\.calibration_sigma_radius"):
        est.step(run.steps[1])


def test_calibrate_odometry_must_be_a_bool():
    with pytest.raises(GraphlocError, match=r"calibrate_odometry.*true or false"):
        runner.resolve_scenario("corridor_short").with_overrides(
            estimators={"calibrate_odometry": "yes"}
        )
