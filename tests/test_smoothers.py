"""iSAM2, batch and fixed-lag smoothing over the same factors agree; exact data, exact answer."""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from factors.lines import wrap_angle
from graphloc import estimators
from graphloc.config import EstimatorsConfig
from graphloc.estimators.graph import StepGraphBuilder, X
from graphloc.sensing.synthetic import room_map, synthetic_run
from graphloc.world.linemap import LineMap


def run(name, steps, pose0, cov0, cfg, world=None):
    est = estimators.create(name, world or room_map(), cfg)
    est.initialize(pose0, cov0)
    online = [est.step(s) for s in steps]
    return est, online, est.finish()


def pose_diff(a, b):
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[..., 2] = wrap_angle(d[..., 2])
    return np.abs(d).max()


def same_matches(a, b):
    return all(
        [(m.feature_index, m.map_index) for m in x.associations.matches]
        == [(m.feature_index, m.map_index) for m in y.associations.matches]
        for x, y in zip(a, b, strict=True)
    )


_CAUCHY = EstimatorsConfig(robust_kernel="cauchy", relinearize_threshold=0.1, relinearize_skip=10)


@pytest.mark.parametrize(
    ("cfg", "seed", "pose_atol", "cov_atol"),
    [
        (EstimatorsConfig(), 21, 1e-6, 1e-7),
        (_CAUCHY, 21, 1e-5, 1e-4),
        (_CAUCHY, 3, 1e-5, 1e-4),
        (_CAUCHY, 8, 1e-5, 1e-4),
        (EstimatorsConfig(map_sigma_alpha_deg=1.0, map_sigma_rho_m=0.05), 21, 1e-6, 1e-7),
    ],
    ids=[
        "default",
        "cauchy-loose-relinearization",
        "cauchy-seed-3",
        "cauchy-seed-8",
        "map-lines-as-variables",
    ],
)
def test_isam2_final_trajectory_equals_batch(cfg, seed, pose_atol, cov_atol):
    steps, _, pose0, cov0 = synthetic_run(60, np.random.default_rng(seed), corners=True)
    _, on_i, tr_i = run("isam2", steps, pose0, cov0, cfg)
    _, on_b, tr_b = run("batch", steps, pose0, cov0, cfg)
    assert same_matches(on_i, on_b)  # same factors: batch reuses the causal associations
    # With Cauchy batch iterates reweighted least squares to the minimum of the robust loss
    # (within 1e-7); iSAM2 relinearizes only variables that moved more than 0.1, so its
    # weights stay where they were computed: 3e-6 to 8e-6 apart (seeds 21, 3, 8 measured).
    # Judged by the reweighted ½‖b‖² instead of the loss, batch stopped 4 mm off on 3 and 8.
    assert pose_diff(tr_i.poses, tr_b.poses) < pose_atol
    # Covariances: both at the optimum; iSAM2's come from its last linearization point
    # (within 1e-6 of batch's): a few 1e-8 of the largest entry apart without a robust
    # kernel (2e-8 measured), up to 5e-5 with Cauchy, whose weights move with that point.
    scale = np.max(np.abs(tr_b.covariances))
    np.testing.assert_allclose(tr_i.covariances, tr_b.covariances, rtol=0, atol=cov_atol * scale)
    assert tr_i.poses.shape == (60, 3) and tr_i.indices.tolist() == list(range(60))


def _room_as_built() -> LineMap:
    """The room with its walls a few centimetres off and two unmapped boxes echoing inside."""
    c = [(1.0, 1.06), (13.05, 0.97), (12.96, 9.0), (1.0, 9.04)]
    walls = [[c[i], c[(i + 1) % 4]] for i in range(4)]
    walls += [[(4.0, 3.0), (6.0, 3.2)], [(9.0, 6.5), (10.5, 7.5)]]
    return LineMap.from_segments("room_as_built", walls)


@pytest.mark.parametrize("seed", [5, 7])
def test_batch_with_cauchy_reaches_the_minimum_of_the_robust_loss(seed):
    # Walls as variables and clutter echoes reweighted by the kernel: the reweighted
    # Gauss-Newton steps must be judged by the robust loss, which Levenberg-Marquardt on
    # the same graph minimizes (GTSAM's Robust noise models report that loss).
    steps, _, pose0, cov0 = synthetic_run(
        60, np.random.default_rng(seed), _room_as_built(), corners=True
    )
    cfg = EstimatorsConfig(map_sigma_alpha_deg=1.0, map_sigma_rho_m=0.05, robust_kernel="cauchy")
    batch, _, tr = run("batch_refine", steps, pose0, cov0, cfg)
    params = gtsam.LevenbergMarquardtParams()
    params.setRelativeErrorTol(1e-15)
    params.setAbsoluteErrorTol(1e-15)
    params.setMaxIterations(300)
    ref = gtsam.LevenbergMarquardtOptimizer(batch.graph, batch.values, params).optimize()
    poses_ref = np.array(
        [
            [ref.atPose2(X(k)).x(), ref.atPose2(X(k)).y(), ref.atPose2(X(k)).theta()]
            for k in range(len(steps))
        ]
    )
    # Cauchy's reweighted steps converge linearly, and batch stops once a step's decrease
    # is rounding-sized: short of the minimum by far less than the millimetres that steps
    # judged by the reweighted ½‖b‖² instead of the loss had stopped short. Measured at
    # seed 7 with Cauchy's own threshold: 2.3e-10 of the loss, 2.3e-9 in pose.
    assert batch.graph.error(batch.values) <= batch.graph.error(ref) * (1.0 + 1e-8)
    assert pose_diff(tr.poses, poses_ref) < 1e-6


@pytest.mark.parametrize(
    "cfg",
    [
        EstimatorsConfig(isam2_segment_steps=0),
        EstimatorsConfig(map_sigma_alpha_deg=1.0, map_sigma_rho_m=0.05),
    ],
    ids=["known-map", "map-lines-as-variables"],
)
def test_batch_solves_the_graph_isam2_holds_factor_for_factor(cfg):
    steps, _, pose0, cov0 = synthetic_run(40, np.random.default_rng(5), corners=True)
    isam2, _, _ = run("isam2", steps, pose0, cov0, cfg)
    batch, _, _ = run("batch", steps, pose0, cov0, cfg)
    held = isam2.isam.getFactorsUnsafe()  # one tree: every factor of the run
    assert batch.graph.size() == held.size() > 3 * len(steps)
    assert batch.graph.equals(held, 0.0)


def test_fixed_lag_with_a_long_lag_is_isam2_and_a_short_lag_stays_close():
    steps, _, pose0, cov0 = synthetic_run(50, np.random.default_rng(4), corners=True)
    _, on_i, _ = run("isam2", steps, pose0, cov0, EstimatorsConfig())
    _, on_f, tr_f = run("fixed_lag", steps, pose0, cov0, EstimatorsConfig(fixed_lag_steps=100))
    for a, b in zip(on_i, on_f, strict=True):
        assert pose_diff(a.pose, b.pose) < 1e-9
        np.testing.assert_allclose(a.covariance, b.covariance, rtol=1e-9, atol=1e-15)
    _, on_s, _ = run("fixed_lag", steps, pose0, cov0, EstimatorsConfig(fixed_lag_steps=5))
    for a, b in zip(on_i, on_s, strict=True):
        # Marginalization freezes old linearization points: small, not zero, differences.
        sigma = np.sqrt(np.diag(a.covariance))
        assert np.all(
            np.abs(np.r_[a.pose[:2] - b.pose[:2], wrap_angle(a.pose[2] - b.pose[2])]) < 0.1 * sigma
        )
    assert tr_f.poses.shape == (50, 3)


@pytest.mark.parametrize("known_map", [True, False])
def test_every_factor_is_zero_at_the_true_poses_with_noiseless_data(known_map):
    world = room_map()
    cfg = (
        EstimatorsConfig()
        if known_map
        else EstimatorsConfig(map_sigma_alpha_deg=1.0, map_sigma_rho_m=0.05)
    )
    steps, truth, pose0, cov0 = synthetic_run(30, None, world, corners=True)
    ekf = estimators.create("ekf", world, cfg)
    ekf.initialize(pose0, cov0)
    builder = StepGraphBuilder(world, cfg)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for n, data in enumerate(steps):
        est = ekf.step(data)
        prior = (gtsam.Pose2(*pose0), cov0)
        sf = builder.build(n, data, est.associations, gtsam.Pose2(*truth[n]), prior)
        assert est.n_accepted == len(data.features) > 0
        graph.push_back(sf.graph)
        values.insert(sf.values)
    for i in range(graph.size()):
        assert graph.at(i).error(values) == pytest.approx(0.0, abs=1e-20)


@pytest.mark.parametrize("name", estimators.ESTIMATOR_NAMES)
@pytest.mark.parametrize("map_sigma", [0.0, 0.05])
def test_noiseless_data_gives_the_true_trajectory(name, map_sigma):
    cfg = EstimatorsConfig(map_sigma_alpha_deg=20 * map_sigma, map_sigma_rho_m=map_sigma)
    steps, truth, pose0, cov0 = synthetic_run(30, None, corners=True)
    _, online, tr = run(name, steps, pose0, cov0, cfg)
    assert pose_diff(np.array([o.pose for o in online]), truth) < 1e-9
    assert pose_diff(tr.poses, truth) < 1e-9
    assert np.isfinite(tr.covariances).all()
    assert all(np.all(np.linalg.eigvalsh(c) > 0) for c in tr.covariances)


@pytest.mark.parametrize("name", ["isam2", "batch", "fixed_lag"])
def test_built_in_line_priors_give_the_stacked_factor_solution(name):
    steps, _, pose0, cov0 = synthetic_run(40, np.random.default_rng(31), corners=True)
    _, on_a, tr_a = run(name, steps, pose0, cov0, EstimatorsConfig(line_factor_form="auto"))
    _, on_s, tr_s = run(name, steps, pose0, cov0, EstimatorsConfig(line_factor_form="stacked"))
    assert same_matches(on_a, on_s)
    assert pose_diff(np.array([o.pose for o in on_a]), np.array([o.pose for o in on_s])) < 1e-9
    # fixed_lag's trajectory is not re-converged at the end: rounding may flip a
    # relinearization decision, which moves it by far less than its threshold. Batch stops
    # once its update is rounding (below 1e-6, the error no longer decreasing), a few 1e-9
    # from the optimum, and the two forms round differently on the way.
    assert pose_diff(tr_a.poses, tr_s.poses) < (1e-9 if name == "isam2" else 1e-7)
    scale = np.max(np.abs(tr_s.covariances))
    np.testing.assert_allclose(tr_a.covariances, tr_s.covariances, rtol=0, atol=1e-6 * scale)


@pytest.mark.parametrize("name", ["isam2", "batch"])
def test_an_imprecise_map_is_refined_when_its_lines_are_variables(name):
    """Data from the true room, estimation on a map whose walls are shifted by a few cm."""
    rng = np.random.default_rng(41)
    true_map = room_map()
    shift = rng.normal(0.0, 0.05, size=len(true_map.walls))
    segs = []
    for w, d in zip(true_map.walls, shift, strict=True):
        e = (w.end - w.start) / np.hypot(*(w.end - w.start))
        normal = np.array([-e[1], e[0]])  # into the room (walls counter-clockwise)
        segs.append([w.start + d * normal, w.end + d * normal])
    from graphloc.world.linemap import LineMap

    bad_map = LineMap.from_segments("shifted", segs)
    steps, _, pose0, cov0 = synthetic_run(40, rng, true_map, corners=False)
    cfg = EstimatorsConfig(map_sigma_alpha_deg=1.0, map_sigma_rho_m=0.05)
    _, _, tr = run(name, steps, pose0, cov0, cfg, world=bad_map)

    # The room's size is what the data fixes (its placement is tied to the first pose's
    # prior): the distances between opposite walls y = 1, 9 and x = 13, 1.
    def size(lines):
        return np.array([lines[2, 1] - lines[0, 1], lines[1, 1] - lines[3, 1]])

    err_before = np.abs(size(bad_map.lines) - size(true_map.lines))
    err_after = np.abs(size(tr.map_lines) - size(true_map.lines))
    # y = 1 and y = 9 are seen together at every stop, x = 1 and x = 13 never together (the
    # far one is out of range): the first is fixed by the sonar, the second only via odometry.
    assert err_after[0] < 0.5 * err_before[0]
    assert err_after.sum() < err_before.sum()
    known = run(name, steps, pose0, cov0, EstimatorsConfig(), world=bad_map)[2]
    assert known.map_lines is None


def test_fixed_lag_block_reading_matches_reading_each_pose_at_its_departure(monkeypatch):
    # Departing poses are read DEPARTURE_BLOCK at a time; a pose read up to block − 1
    # updates early has lost little smoothing at lag 20: the trajectories agree far inside
    # one standard deviation. With the block at 1, each pose is read at its departure.
    from graphloc.estimators import fixed_lag

    steps, _, pose0, cov0 = synthetic_run(78, np.random.default_rng(8), corners=True)
    cfg = EstimatorsConfig(fixed_lag_steps=20)
    est_b, _, blocks = run("fixed_lag", steps, pose0, cov0, cfg)
    monkeypatch.setattr(fixed_lag, "DEPARTURE_BLOCK", 1)
    est_e, _, each = run("fixed_lag", steps, pose0, cov0, cfg)
    sigma = np.sqrt(np.einsum("nii->ni", each.covariances))
    d = blocks.poses - each.poses
    d[:, 2] = wrap_angle(d[:, 2])
    assert np.all(np.abs(d) < 1e-3 * sigma)
    np.testing.assert_allclose(blocks.covariances, each.covariances, rtol=1e-3, atol=0)
    # 78 steps: the last block, poses 55-59, is read at step 75, poses 58 and 59 ahead of
    # their departure; read each at its departure, the last is pose 57 at step 77. The
    # rest come from the final window, the same in both.
    assert (len(est_b._smoothed), len(est_e._smoothed)) == (60, 58)
    final = len(est_b._smoothed)
    np.testing.assert_array_equal(blocks.poses[final:], each.poses[final:])
    np.testing.assert_array_equal(blocks.covariances[final:], each.covariances[final:])
