"""The filter bank steps many EKFs at once exactly as one EKF per hypothesis steps."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from graphloc.config import EstimatorsConfig
from graphloc.errors import GraphlocError
from graphloc.estimators.ekf import EkfEstimator
from graphloc.estimators.filter_bank import FilterBank, bank_supported, compose, retract
from graphloc.estimators.kidnap import KidnapMonitor
from graphloc.runner import simulate


@pytest.fixture(scope="module")
def office():
    return simulate("office", 3)


def _hypotheses(run, k: int, n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    """``n`` poses about the true pose of step ``k`` (some far off), and covariances."""
    rng = np.random.default_rng(seed)
    truth = run.poses_true[k]
    spread = np.where(rng.random((n, 1)) < 0.3, [3.0, 3.0, 1.0], [0.2, 0.2, 0.05])
    poses = truth + spread * rng.standard_normal((n, 3))
    poses[:, 2] = np.arctan2(np.sin(poses[:, 2]), np.cos(poses[:, 2]))
    a = rng.standard_normal((n, 3, 3)) * [0.1, 0.1, 0.03]
    covs = np.einsum("kij,klj->kil", a, a) + np.diag([1e-3, 1e-3, 1e-4])
    return poses, covs


def _reference(run, config, data, poses, covs):
    out = []
    for p, c in zip(poses, covs, strict=True):
        ekf = EkfEstimator(run.scenario.world_map, config, run.scenario.sonar)
        ekf.initialize(p, c)
        if data.odometry is not None:  # a filter's later step: its first one made already
            ekf._n = 1
        out.append(ekf.step(data))
    return out


CONFIGS = {
    "default": EstimatorsConfig(),
    "cauchy": EstimatorsConfig(robust_kernel="cauchy"),
    "walls only": EstimatorsConfig(use_corners=False),
    "no recovery": EstimatorsConfig(recovery_sigma_xy_m=0.0, recovery_sigma_theta_deg=0.0),
}


@pytest.mark.parametrize("name", sorted(CONFIGS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_bank_step_equals_one_ekf_per_hypothesis(office, name: str, seed: int) -> None:
    config = CONFIGS[name]
    bank = FilterBank(office.scenario.world_map, config, office.scenario.sonar)
    for k in (5 + seed, 40 + seed):
        data = office.steps[k]
        poses, covs = _hypotheses(office, k - 1, 25, seed)
        for step in (data, dataclasses.replace(data, odometry=None)):
            got = bank.step(step, poses, covs)
            ref = _reference(office, config, step, poses, covs)
            for i, r in enumerate(ref):
                np.testing.assert_allclose(got.poses[i], r.pose, rtol=0, atol=1e-9)
                np.testing.assert_allclose(got.covariances[i], r.covariance, rtol=1e-9, atol=1e-15)
                a = got.associations[i]
                assert (a.n_accepted, a.n_gated, a.n_ambiguous) == (
                    r.n_accepted,
                    r.n_gated,
                    r.n_ambiguous,
                )
                np.testing.assert_allclose(a.nis, r.nis, rtol=1e-9, atol=1e-12)


def test_widened_associations_are_the_ekfs_too(office) -> None:
    # Hypotheses off the truth make suspicious steps, re-associated with the recovery boost.
    config = EstimatorsConfig()
    bank = FilterBank(office.scenario.world_map, config, office.scenario.sonar)
    n = 0
    for k in range(5, 40, 5):
        poses, covs = _hypotheses(office, k - 1, 25, k)
        got = bank.step(office.steps[k], poses, covs)
        for i, r in enumerate(_reference(office, config, office.steps[k], poses, covs)):
            n += r.recovered
            np.testing.assert_allclose(got.poses[i], r.pose, rtol=0, atol=1e-9)
            np.testing.assert_allclose(got.covariances[i], r.covariance, rtol=1e-9, atol=1e-15)
    assert n > 0


def test_the_suspicion_statistics_are_the_kidnap_monitors(office) -> None:
    config = EstimatorsConfig()
    bank = FilterBank(office.scenario.world_map, config, office.scenario.sonar)
    monitor = KidnapMonitor(config.kidnap_nis_threshold, config.kidnap_steps)
    stats = []
    for k in range(1, 60, 3):
        data = office.steps[k]
        poses, covs = _hypotheses(office, k, 12, k)
        assoc = [bank._associate(data, p, c) for p, c in zip(poses, covs, strict=True)]
        ref = [monitor.statistic(a, data.feature_stack) for a in assoc]
        np.testing.assert_array_equal(bank._statistics(assoc, data.feature_stack), ref)
        stats += ref
    stats = np.asarray(stats)
    assert (stats > monitor.threshold).any() and (stats < monitor.threshold).any()


def test_compose_and_retract_are_gtsams() -> None:
    rng = np.random.default_rng(7)
    poses = rng.uniform([-5, -5, -np.pi], [5, 5, np.pi], size=(200, 3))
    delta = rng.standard_normal((200, 3)) * [0.5, 0.5, 0.8]
    delta[:20, 2] = 0.0  # the exponential map's straight-line branch
    got_c, got_r = compose(poses, delta), retract(poses, delta)
    for i in range(200):
        p = gtsam.Pose2(*poses[i])
        c, r = p.compose(gtsam.Pose2(*delta[i])), p.retract(delta[i])
        np.testing.assert_allclose(got_c[i], [c.x(), c.y(), c.theta()], rtol=0, atol=1e-12)
        np.testing.assert_allclose(got_r[i], [r.x(), r.y(), r.theta()], rtol=0, atol=1e-12)


def test_a_broken_state_is_refused_naming_the_step(office) -> None:
    bank = FilterBank(office.scenario.world_map, EstimatorsConfig(), office.scenario.sonar)
    poses, covs = _hypotheses(office, 4, 3, 0)
    covs[1] = -covs[1]  # not positive definite
    with pytest.raises(GraphlocError, match="step 5"):
        bank.step(office.steps[5], poses, covs)


def test_the_settings_the_bank_covers() -> None:
    assert bank_supported(EstimatorsConfig())
    assert not bank_supported(EstimatorsConfig(ekf_frame="world"))
    assert not bank_supported(EstimatorsConfig(calibrate_odometry=True))


def _by_pose(poses: np.ndarray) -> np.ndarray:
    return np.lexsort(np.round(poses, 6).T[::-1])


def test_the_tracker_with_the_bank_tracks_as_with_one_ekf_each() -> None:
    from graphloc.config import StartConfig
    from graphloc.estimators.multi_hypothesis import HypothesisTracker
    from graphloc.runner import resolve_scenario

    sc = resolve_scenario("office").with_overrides(start=StartConfig(known=False))
    run = simulate(sc, 4)
    banked = HypothesisTracker(sc.world_map, sc.estimators, sc.sonar, sc.start)
    single = HypothesisTracker(sc.world_map, sc.estimators, sc.sonar, sc.start)
    single.bank = None  # one EkfEstimator per hypothesis
    for data in run.steps[:8]:
        a, b = banked.step(data), single.step(data)
        assert (a is None) == (b is None)
        if a is None:
            continue
        # Places alike in the map may swap places in the order: compare as sets.
        ia, ib = _by_pose(a.poses), _by_pose(b.poses)
        np.testing.assert_allclose(a.poses[ia], b.poses[ib], rtol=0, atol=1e-9)
        np.testing.assert_allclose(a.weights[ia], b.weights[ib], rtol=0, atol=1e-9)
        assert a.declared == b.declared
    assert len(banked.hyps) > 1 and all(h.ekf is None for h in banked.hyps)
    assert all(h.ekf is not None for h in single.hyps)
