"""The Cramér–Rao bound of batch smoothing: the inverse of the information at the truth."""

from __future__ import annotations

import math

import gtsam
import numpy as np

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
