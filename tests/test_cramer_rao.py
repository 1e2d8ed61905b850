"""The Cramér–Rao bound of batch smoothing: the inverse of the information at the truth."""

from __future__ import annotations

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
from graphloc.measurements import FeatureKind
from graphloc.outputs.report import markdown_report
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
