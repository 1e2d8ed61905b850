"""The Cramér–Rao bound of batch smoothing: the inverse of the information at the truth."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import pytest

from factors.corners import predict_corner
from factors.lines import predict_line
from graphloc.comparison import run_trial
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.estimators.batch import cramer_rao_bound
from graphloc.evaluation.aggregation import aggregate
from graphloc.evaluation.run_summary import calibration_truth
from graphloc.measurements import FeatureKind
from graphloc.outputs.report import markdown_report
from graphloc.runner import simulate
from graphloc.sensing.synthetic import room_map, synthetic_run
from graphloc.world.scenario import bundled_datasets_dir, load_scenario


def _adjoint(p: gtsam.Pose2) -> np.ndarray:
    c, s = math.cos(p.theta()), math.sin(p.theta())
    return np.array([[c, -s, p.y()], [s, c, -p.x()], [0.0, 0.0, 1.0]])


def _information_by_hand(world_map, steps, truth, cov0) -> np.ndarray:
    """``Σ Jᵀ Σ⁻¹ J`` over the prior, the odometry and every feature, at the true poses."""
    n = len(truth)
    H = np.zeros((3 * n, 3 * n))
    poses = [gtsam.Pose2(*p) for p in truth]
    H[:3, :3] += np.linalg.inv(cov0)
    for k in range(1, n):
        # Between error Log(u⁻¹ x_{k-1}⁻¹ x_k) at the truth (u exact): J_k = I,
        # J_{k-1} = −Ad(x_k⁻¹ x_{k-1}).
        J = np.hstack([-_adjoint(poses[k].between(poses[k - 1])), np.eye(3)])
        W = np.linalg.inv(steps[k].odometry.covariance)
        sl = slice(3 * (k - 1), 3 * (k + 1))
        H[sl, sl] += J.T @ W @ J
    for k, data in enumerate(steps):
        walls = [f for f in data.features if f.kind is FeatureKind.WALL]
        corners = [f for f in data.features if f.kind is FeatureKind.CORNER]
        # Noiseless features: each is its map entry's exact prediction.
        for f in walls:
            j = int(
                np.argmin(
                    [np.abs(predict_line(poses[k], ln)[0] - f.z).sum() for ln in world_map.lines]
                )
            )
            _, J, _ = predict_line(poses[k], world_map.lines[j])
            H[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] += J.T @ np.linalg.solve(f.covariance, J)
        for f in corners:
            pts = world_map.corner_points
            j = int(np.argmin([np.abs(predict_corner(poses[k], p)[0] - f.z).sum() for p in pts]))
            _, J, _ = predict_corner(poses[k], pts[j])
            H[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] += J.T @ np.linalg.solve(f.covariance, J)
    return H


def test_bound_is_the_inverse_of_the_information_at_the_truth():
    world = room_map()
    steps, truth, _, cov0 = synthetic_run(12, None, world, corners=True)
    P = cramer_rao_bound(world, EstimatorsConfig(), steps, truth, cov0, SonarConfig())
    cov = np.linalg.inv(_information_by_hand(world, steps, truth, cov0))
    blocks = np.array([cov[3 * k : 3 * k + 3, 3 * k : 3 * k + 3] for k in range(len(truth))])
    np.testing.assert_allclose(P, blocks, rtol=1e-7, atol=1e-14)


def test_bound_ignores_the_robust_kernel_and_the_data_noise():
    """The kernel only lowers the information; the bound is the Gaussian model's."""
    world = room_map()
    steps, truth, _, cov0 = synthetic_run(12, np.random.default_rng(3), world, corners=True)
    plain = cramer_rao_bound(world, EstimatorsConfig(), steps, truth, cov0)
    huber = cramer_rao_bound(world, EstimatorsConfig(robust_kernel="huber"), steps, truth, cov0)
    np.testing.assert_allclose(huber, plain, rtol=1e-12)
    exact, _, _, _ = synthetic_run(12, None, world, corners=True)
    # Same associations, Jacobians at the same (true) poses: only the odometry factors'
    # error enters the linearization, to second order.
    noiseless = cramer_rao_bound(world, EstimatorsConfig(), exact, truth, cov0)

    def rms(P):
        return np.sqrt(np.trace(P[:, :2, :2], axis1=1, axis2=2))

    np.testing.assert_allclose(rms(plain), rms(noiseless), rtol=0.01)
    np.testing.assert_allclose(plain, noiseless, atol=0.05 * np.abs(noiseless).max())


def test_compare_reports_the_bound_beside_batch():
    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor_short.toml")
    trials = [run_trial(sc, i, sc.seed + i, names=("odometry", "batch")) for i in range(2)]
    results = aggregate(trials, sc.name, 2)
    crb = results.cramer_rao_batch.ate_rmse_m
    batch = results.estimators["batch"].ate_rmse_m
    # The bound is of the RMS error; two runs scatter around it, not far from it.
    assert 0.0 < crb.median < 0.05
    assert 0.3 * crb.median < batch.median < 3.0 * crb.median
    assert "| Cramér–Rao bound (batch) |" in markdown_report(results)


def _bounds_with_and_without_c(odometry: dict) -> tuple[np.ndarray, np.ndarray]:
    """The bound of a calibrating smoother on a seeded corridor_short run, and the bound of
    the same graph without ``c`` (odometry factors on the poses, the random error's
    covariance): ``(with_c, without_c)``, each ``(n, 3, 3)``."""
    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor_short.toml")
    sc = sc.with_overrides(odometry=odometry, estimators={"calibrate_odometry": True})
    run = simulate(sc, sc.seed)
    truth = np.asarray(run.poses_true)
    cov0 = sc.estimators.initial_covariance
    c_true = calibration_truth(sc.odometry)
    with_c = cramer_rao_bound(
        sc.world_map, sc.estimators, run.steps, truth, cov0, sc.sonar, calibration_true=c_true
    )
    random_only = [
        s
        if s.odometry is None
        else dataclasses.replace(
            s, odometry=dataclasses.replace(s.odometry, covariance=s.odometry.random_covariance)
        )
        for s in run.steps
    ]
    plain = dataclasses.replace(sc.estimators, calibrate_odometry=False)
    without_c = cramer_rao_bound(sc.world_map, plain, random_only, truth, cov0, sc.sonar)
    return with_c, without_c


def _position_variance(P: np.ndarray) -> np.ndarray:
    return np.trace(P[:, :2, :2], axis1=1, axis2=2)


def test_bound_with_calibration_has_more_unknowns():
    """With c a variable every pose's bound is at least the bound without it."""
    odometry = {
        "radius_error_right": 1e-4,
        "radius_error_left": -1e-4,
        "wheelbase_error": 3e-4,
        "calibration_sigma_radius": 1e-4,
        "calibration_sigma_wheelbase": 1e-3,
    }
    with_c, without_c = _bounds_with_and_without_c(odometry)
    assert np.all(_position_variance(with_c) >= _position_variance(without_c))
    assert _position_variance(with_c).mean() > _position_variance(without_c).mean()


def test_bound_with_calibration_tends_to_the_bound_without_it():
    r"""Marginalizing ``c`` (prior ``σ² S``) out of ``[[A, B], [Bᵀ, D + S⁻¹/σ²]]`` adds
    ``σ² G (I + σ² K S)⁻¹ S Gᵀ`` to the poses' bound without ``c`` (``G = A⁻¹B``,
    ``K = D − BᵀA⁻¹B``): the excess ratio ``r(σ) − 1`` of the mean position variance is
    ``σ² g (1 + O(σ²‖KS‖))``. ``‖KS‖`` is ``1/σ_post²``, ``σ_post`` what the run itself tells
    of ``c`` (order 1e-4 on this path), so at ``σ ≤ 1e-6`` the correction is below 1e-3:
    ``(r(σ) − 1)/σ²`` at ``σ`` and ``σ/10`` agree to 1 %, and the bound tends to the
    bound without ``c`` as ``σ²``. True c = 0: both graphs are linearized at the same point.
    """
    excess = []
    for sigma in (1e-6, 1e-7):
        with_c, without_c = _bounds_with_and_without_c(
            {"calibration_sigma_radius": sigma, "calibration_sigma_wheelbase": 10 * sigma}
        )
        r = _position_variance(with_c).mean() / _position_variance(without_c).mean()
        assert r >= 1.0
        excess.append((r - 1.0) / sigma**2)
    np.testing.assert_allclose(excess[1], excess[0], rtol=0.01)


def _trial_record(trial: int, ate_m: dict[str, float], bound_refine_m: float) -> dict:
    """A trial's record with the figures aggregation reads, the given ATE per estimator."""

    def block(ate: float) -> dict:
        return {
            "end_error": {"x_m": ate, "y_m": 0.0, "theta_rad": 0.0},
            "ate_rmse_m": ate,
            "nees": [3.0, 3.0],
            "step_ms": {"median": 1.0, "p99": 2.0},
            "finish_ms": 1.0,
        }

    classification = {"true_walls": 1, "true_corners": 1, "wall_rate": 1.0, "corner_rate": 1.0}
    return {
        "trial": trial,
        "seed": trial,
        "steps": 2,
        "distance_m": 1.0,
        "estimators": {name: block(a) for name, a in ate_m.items()},
        "cramer_rao_batch_refine": {"ate_rmse_m": bound_refine_m, "end_m": bound_refine_m},
        "features": {
            "extracted": 2,
            "associated": 2,
            "gated_out": 0,
            "classification": classification,
        },
    }


def test_compare_reports_the_floor_the_bound_sets_on_the_gain_of_refining_the_map(tmp_path):
    # Three runs: batch's ATE median 0.020 m, batch_refine's 0.015 m, its bound's 0.012 m.
    ates = [(0.018, 0.014, 0.011), (0.020, 0.015, 0.012), (0.025, 0.017, 0.013)]
    trials = [
        _trial_record(i, {"batch": b, "batch_refine": r}, crb) for i, (b, r, crb) in enumerate(ates)
    ]
    results = aggregate(trials, "synthetic", 3)
    g = results.refine_gain
    assert g.ate_ratio == pytest.approx(0.015 / 0.020, rel=1e-7)
    assert g.bound_ratio == pytest.approx(0.012 / 0.020, rel=1e-7)
    assert g.ate_over_bound == pytest.approx(0.015 / 0.012, rel=1e-7)
    doc = results.to_dict()
    assert doc["refine_gain"] == g.to_dict()
    assert type(results).from_dict(doc).refine_gain == g
    report = markdown_report(results)
    assert "batch_refine's ATE median is 0.75 × known-map batch's" in report
    assert "is 0.60 × batch's ATE median, the floor of that ratio" in report
    # Without the known-map smoother there is no ratio to state.
    alone = aggregate([_trial_record(0, {"batch_refine": 0.015}, 0.012)], "synthetic", 1)
    assert alone.refine_gain is None and "refine_gain" not in alone.to_dict()
