"""Estimators under bad data: no features, outliers, NaN, broken covariances, kidnapping;
and their settings' validation."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import pytest

from graphloc import estimators
from graphloc.association.gate import Association, MatchStatus
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.config_loader import section_from_table
from graphloc.errors import GraphlocError
from graphloc.estimators.kidnap import KidnapMonitor
from graphloc.estimators.prediction import predict_pose
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement, StepData
from graphloc.sensing.synthetic import model_features, room_map, synthetic_run
from graphloc.world.scenario import default_scenario_path, load_scenario

NAMES = estimators.ESTIMATOR_NAMES
R_WALL = SonarConfig().noise_covariance


@pytest.mark.parametrize("name", NAMES)
def test_step_without_features_or_with_all_gated_predicts_only(name):
    steps, _, pose0, cov0 = synthetic_run(12, np.random.default_rng(1))
    est = estimators.create(name, room_map(), EstimatorsConfig())
    est.initialize(pose0, cov0)
    for s in steps[:6]:
        last = est.step(s)
    garbage = Feature(FeatureKind.WALL, np.array([0.3, 25.0]), R_WALL.copy())
    for k, feats in ((6, ()), (7, (garbage,))):
        s = dataclasses.replace(steps[k], features=feats)
        pose_pred, P_pred = predict_pose(gtsam.Pose2(*last.pose), last.covariance, s.odometry)
        last = est.step(s)
        assert last.n_accepted == 0
        assert last.n_gated == (0 if name == "odometry" else len(feats))
        d = np.abs(pose_pred.localCoordinates(gtsam.Pose2(*last.pose)))
        if name in ("ekf", "odometry"):
            assert np.max(d) < 1e-12
            np.testing.assert_allclose(last.covariance, P_pred, rtol=1e-12)
        else:  # smoothers may also relinearize the earlier poses in this update
            assert np.max(d) < 1e-3
    for s in steps[8:]:
        assert np.isfinite(est.step(s).pose).all()
    assert np.isfinite(est.finish().poses).all()


@pytest.mark.parametrize("name", NAMES)
def test_non_finite_features_never_enter_the_state(name):
    steps, _, pose0, cov0 = synthetic_run(10, np.random.default_rng(2))
    bad = (
        Feature(FeatureKind.WALL, np.array([np.nan, 2.0]), R_WALL.copy()),
        Feature(FeatureKind.CORNER, np.array([1.0, np.inf]), R_WALL.copy()),
        Feature(FeatureKind.WALL, np.array([0.1, 2.0]), np.full((2, 2), np.nan)),
    )
    est = estimators.create(name, room_map(), EstimatorsConfig())
    est.initialize(pose0, cov0)
    for s in steps:
        out = est.step(dataclasses.replace(s, features=s.features + bad))
        assert np.isfinite(out.pose).all() and np.isfinite(out.covariance).all()
        if name != "odometry":
            assert out.n_gated >= 3
    assert np.isfinite(est.finish().poses).all()


@pytest.mark.parametrize("name", NAMES)
def test_features_with_invalid_covariances_are_skipped_and_counted(name):
    # Finite but not a covariance: zero, negative, indefinite, asymmetric, wrong shape.
    broken = (
        np.zeros((2, 2)),
        -R_WALL,
        np.array([[1e-4, 1e-3], [1e-3, 1e-4]]),
        np.array([[1e-4, 5e-5], [-5e-5, 1e-4]]),
        np.eye(3),
    )
    steps, _, pose0, cov0 = synthetic_run(8, np.random.default_rng(4))
    clean = estimators.create(name, room_map(), EstimatorsConfig())
    dirty = estimators.create(name, room_map(), EstimatorsConfig())
    clean.initialize(pose0, cov0)
    dirty.initialize(pose0, cov0)
    for s in steps:
        # Copies of the step's own features (they would be matched) with broken covariances.
        extra = tuple(dataclasses.replace(s.features[0], covariance=c) for c in broken)
        ref = clean.step(s)
        out = dirty.step(dataclasses.replace(s, features=s.features + extra))
        assert np.isfinite(out.pose).all() and np.isfinite(out.covariance).all()
        assert out.n_accepted == ref.n_accepted
        if name != "odometry":
            assert out.n_gated == ref.n_gated + len(broken)
        np.testing.assert_array_equal(out.pose, ref.pose)
    np.testing.assert_array_equal(dirty.finish().poses, clean.finish().poses)


@pytest.mark.parametrize("name", NAMES)
def test_broken_covariances_stop_the_run_with_a_clear_error(name):
    steps, _, pose0, cov0 = synthetic_run(4, np.random.default_rng(3))
    est = estimators.create(name, room_map(), EstimatorsConfig())
    with pytest.raises(GraphlocError, match="positive definite"):
        est.initialize(pose0, -cov0)
    est.initialize(pose0, cov0)
    est.step(steps[0])
    odo = steps[1].odometry
    singular = OdometryIncrement(odo.delta, np.diag([1e-4, -1e-4, 1e-4]), odo.distance_m)
    with pytest.raises(GraphlocError, match=r"odometry\.covariance"):
        est.step(dataclasses.replace(steps[1], odometry=singular))
    nan_odo = OdometryIncrement(np.array([np.nan, 0.0, 0.0]), odo.covariance, 0.0)
    with pytest.raises(GraphlocError, match="not finite"):
        est.step(dataclasses.replace(steps[1], odometry=nan_odo))


def kidnapped_run(k_kidnap, n_steps, rng, spurious=False):
    steps, truth, pose0, cov0 = synthetic_run(n_steps, rng)
    world = room_map()
    jump = gtsam.Pose2(1.5, -0.8, math.radians(25.0))
    out = []
    for k, s in enumerate(steps):
        feats = s.features
        if k >= k_kidnap:  # the robot was carried away; odometry never knew
            moved = gtsam.Pose2(*truth[k]).compose(jump)
            feats = model_features(world, np.array([moved.x(), moved.y(), moved.theta()]), rng)
        if spurious:
            ghost = rng.uniform([-math.pi, 0.5], [math.pi, 6.0])
            feats = (*feats, Feature(FeatureKind.WALL, ghost, R_WALL.copy()))
        out.append(dataclasses.replace(s, features=feats))
    return out, pose0, cov0


@pytest.mark.parametrize("name", ["ekf", "isam2", "fixed_lag", "batch"])
def test_kidnapping_is_detected_after_the_configured_run_of_steps(name):
    cfg = EstimatorsConfig(kidnap_steps=3)
    steps, pose0, cov0 = kidnapped_run(20, 30, np.random.default_rng(8), spurious=True)
    est = estimators.create(name, room_map(), cfg)
    est.initialize(pose0, cov0)
    flags = [est.step(s).kidnap_detected for s in steps]
    assert [k for k, f in enumerate(flags) if f] == [22]
    assert est.finish().kidnap_steps == (22,)


@pytest.mark.parametrize("name", ["ekf", "isam2"])
def test_spurious_echoes_are_gated_and_raise_no_alarm(name):
    steps, truth, pose0, cov0 = synthetic_run(30, np.random.default_rng(9))
    rng = np.random.default_rng(10)
    dirty = [
        dataclasses.replace(
            s,
            features=(
                *s.features,
                Feature(FeatureKind.WALL, rng.uniform([-3, 0.5], [3, 6]), R_WALL.copy()),
            ),
        )
        for s in steps
    ]
    est = estimators.create(name, room_map(), EstimatorsConfig(robust_kernel="huber"))
    est.initialize(pose0, cov0)
    outs = [est.step(s) for s in dirty]
    assert not any(o.kidnap_detected for o in outs)
    assert sum(o.n_gated for o in outs) >= 25
    err = np.hypot(*(np.array([o.pose[:2] for o in outs]) - truth[:, :2]).T)
    assert err.max() < 0.1


def test_unknown_estimator_name_is_a_field_error():
    with pytest.raises(GraphlocError) as info:
        estimators.create("kalman", room_map(), EstimatorsConfig())
    assert info.value.field == "estimators.name"
    assert "ekf" in str(info.value)


def test_create_takes_map_config_and_sonar_in_that_order_with_defaults():
    world = room_map()
    sonar = SonarConfig(max_range_m=5.0)
    est = estimators.create("fixed_lag", world, EstimatorsConfig(fixed_lag_steps=7), sonar)
    assert (est.lag, est.sonar, est.world_map) == (7.0, sonar, world)
    default = estimators.create("ekf", world)
    assert (default.config, default.sonar) == (EstimatorsConfig(), SonarConfig())
    assert set(NAMES) == {"odometry", "ekf", "isam2", "batch", "fixed_lag"} | {
        f"{n}_refine" for n in ("ekf", "isam2", "batch", "fixed_lag")
    }


def test_create_refuses_arguments_of_the_wrong_type_naming_them():
    world, cfg = room_map(), EstimatorsConfig()
    with pytest.raises(
        GraphlocError, match="world_map must be LineMap, got EstimatorsConfig"
    ) as info:
        estimators.create("ekf", cfg, world)  # swapped
    assert info.value.field == "map"
    with pytest.raises(
        GraphlocError, match="config must be EstimatorsConfig, got SonarConfig"
    ) as info:
        estimators.create("ekf", world, SonarConfig())
    assert info.value.field == "estimators"
    with pytest.raises(GraphlocError, match="sonar must be SonarConfig") as info:
        estimators.create("ekf", world, cfg, cfg)
    assert info.value.field == "sonar"
    scenario = load_scenario(default_scenario_path())
    with pytest.raises(GraphlocError, match=r"scenario: create\(name, sc.world_map"):
        estimators.create("ekf", scenario)


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"fixed_lag_steps": -1}, "estimators.fixed_lag_steps"),
        ({"fixed_lag_steps": 0}, "estimators.fixed_lag_steps"),
        ({"gate_probability": 1.0}, "estimators.gate_probability"),
        ({"gate_probability": 0.0}, "estimators.gate_probability"),
        ({"gate_probability": -0.5}, "estimators.gate_probability"),
        ({"robust_kernel": "tukey"}, "estimators.robust_kernel"),
        ({"robust_kernel_param": 0.0}, "estimators.robust_kernel_param"),
        ({"ambiguity_margin": -1.0}, "estimators.ambiguity_margin"),
        ({"visibility_margin_m": -0.1}, "estimators.visibility_margin_m"),
        ({"map_sigma_rho_m": 0.05}, "estimators.map_sigma_alpha_deg"),
        ({"map_sigma_alpha_deg": -1.0}, "estimators.map_sigma_alpha_deg"),
        ({"initial_sigma_xy_m": 0.0}, "estimators.initial_sigma_xy_m"),
        ({"relinearize_threshold": 0.0}, "estimators.relinearize_threshold"),
        ({"relinearize_skip": 0}, "estimators.relinearize_skip"),
        ({"kidnap_nis_threshold": -2.0}, "estimators.kidnap_nis_threshold"),
        ({"kidnap_steps": 0}, "estimators.kidnap_steps"),
        ({"fixed_lag_steps": 2.5}, "estimators.fixed_lag_steps"),
        ({"gate_probabilty": 0.9}, "estimators.gate_probabilty"),
        ({"recovery_sigma_xy_m": -0.1}, "estimators.recovery_sigma_xy_m"),
        ({"recovery_sigma_xy_m": 0.0}, "estimators.recovery_sigma_xy_m"),
        ({"line_factor_form": "unary"}, "estimators.line_factor_form"),
    ],
)
def test_bad_estimator_settings_name_the_field(table, field):
    with pytest.raises(GraphlocError) as info:
        section_from_table(EstimatorsConfig, table, path="s.toml", section="estimators")
    assert info.value.field == field
    assert "s.toml" in str(info.value)


def test_unknown_key_suggests_the_closest():
    with pytest.raises(GraphlocError, match="gate_probability"):
        section_from_table(
            EstimatorsConfig, {"gate_probabilty": 0.9}, path="s.toml", section="estimators"
        )


def test_step_before_initialize_and_misplaced_first_step_are_refused():
    steps, _, pose0, cov0 = synthetic_run(3, None)
    est = estimators.create("ekf", room_map())
    with pytest.raises(RuntimeError):
        est.step(steps[0])
    est.initialize(pose0, cov0)
    with pytest.raises(ValueError):
        est.step(steps[1])  # the first step carries no odometry
    est.step(steps[0])
    with pytest.raises(ValueError):
        est.step(StepData(1, None, ()))


@pytest.mark.parametrize("name", NAMES)
def test_poses_go_in_and_come_out_as_arrays_and_a_pose2_is_refused(name):
    steps, _, pose0, cov0 = synthetic_run(6, np.random.default_rng(5), corners=True)
    est = estimators.create(name, room_map())
    with pytest.raises(TypeError, match=r"\[x_m, y_m, θ_rad\].*not Pose2"):
        est.initialize(gtsam.Pose2(*pose0), cov0)
    with pytest.raises(TypeError, match="not list"):
        est.initialize([1.0, 2.0], cov0)
    with pytest.raises(ValueError, match=r"\(9,\), not \(3, 3\)"):
        est.initialize(pose0, cov0.ravel())
    est.initialize(pose0.tolist(), cov0)  # any array-like of three numbers
    outs = [est.step(s) for s in steps]
    final = est.finish()
    assert all(o.pose.shape == (3,) and o.covariance.shape == (3, 3) for o in outs)
    assert final.poses.shape == (6, 3) and final.covariances.shape == (6, 3, 3)
    values = [v for o in outs for v in vars(o).values()] + list(vars(final).values())
    assert not [v for v in values if type(v).__module__.startswith("gtsam")]


SLIP = (0.25, 0.0, math.radians(8.0))


def slipped_run(k_slip, n_steps, rng, slip=SLIP):
    """The odometry of step ``k_slip`` misses a forward and heading slip of the wheels."""
    steps, truth, pose0, cov0 = synthetic_run(n_steps, rng)
    out = []
    for k, s in enumerate(steps):
        if k == k_slip:
            u = s.odometry.pose.compose(gtsam.Pose2(*slip).inverse())
            odo = OdometryIncrement(np.array([u.x(), u.y(), u.theta()]), s.odometry.covariance)
            s = dataclasses.replace(s, odometry=odo)
        out.append(s)
    return out, truth, pose0, cov0


@pytest.mark.parametrize("name", ["ekf", "isam2", "fixed_lag", "batch"])
def test_wheel_slip_is_recovered_without_a_kidnap_alarm(name):
    steps, truth, pose0, cov0 = slipped_run(15, 30, np.random.default_rng(12))
    est = estimators.create(name, room_map(), EstimatorsConfig())
    est.initialize(pose0, cov0)
    outs = [est.step(s) for s in steps]
    assert outs[15].recovered and not any(o.recovered for o in outs[:15])
    assert not any(o.kidnap_detected for o in outs)
    err = np.hypot(*(np.array([o.pose[:2] for o in outs]) - truth[:, :2]).T)
    assert err[16:].max() < 0.1
    # Off, the same slip gates the step's features out and leaves the error in place
    off = estimators.create(
        name, room_map(), EstimatorsConfig(recovery_sigma_xy_m=0.0, recovery_sigma_theta_deg=0.0)
    )
    off.initialize(pose0, cov0)
    lost = [off.step(s) for s in steps]
    assert lost[15].n_accepted < outs[15].n_accepted
    err_off = np.hypot(*(np.array([o.pose[:2] for o in lost]) - truth[:, :2]).T)
    assert err_off[16:].max() > 2 * err[16:].max()


def test_isam2_and_batch_take_the_same_recovery_and_agree():
    steps, _, pose0, cov0 = slipped_run(10, 25, np.random.default_rng(13))
    res = {}
    for name in ("isam2", "batch"):
        est = estimators.create(name, room_map(), EstimatorsConfig())
        est.initialize(pose0, cov0)
        res[name] = ([est.step(s).recovered for s in steps], est.finish())
    assert res["isam2"][0] == res["batch"][0] and res["isam2"][0][10]
    d = res["isam2"][1].poses - res["batch"][1].poses
    assert np.abs(d).max() < 1e-6


def test_kidnap_statistic_leaves_out_features_without_a_candidate():
    monitor = KidnapMonitor(threshold=20.0, steps=1)
    codes = [MatchStatus.ACCEPTED, MatchStatus.ACCEPTED, MatchStatus.INVALID, MatchStatus.GATED]
    status = np.array(codes, dtype=np.int8)
    assoc = Association(status, np.array([1.0, 3.0, np.inf, np.inf]))
    assert monitor.statistic(assoc) == 2.0
    assert not monitor.suspicious(assoc)
    one_left = Association(status, np.array([1.0, np.inf, np.inf, np.inf]))
    assert math.isnan(monitor.statistic(one_left))


@pytest.mark.parametrize("name", ["ekf", "isam2"])
def test_bad_echoes_in_half_the_features_raise_no_kidnap_alarm(name):
    steps, _, pose0, cov0 = synthetic_run(12, np.random.default_rng(11))
    nan_echo = Feature(FeatureKind.WALL, np.array([np.nan, 2.0]), R_WALL.copy())
    est = estimators.create(name, room_map(), EstimatorsConfig(kidnap_steps=2))
    est.initialize(pose0, cov0)
    for s in steps:
        good = s.features[:2]
        out = est.step(dataclasses.replace(s, features=(*good, nan_echo, nan_echo)))
        assert not out.kidnap_detected
        if len(good) == 2:
            assert out.innovation_stat < est.config.kidnap_nis_threshold
    assert est.finish().kidnap_steps == ()


@pytest.mark.parametrize("name", ["ekf", "isam2", "batch", "fixed_lag"])
def test_a_recovered_step_reports_the_association_its_kidnap_test_saw(name):
    steps, _, pose0, cov0 = slipped_run(15, 20, np.random.default_rng(12))
    est = estimators.create(name, room_map(), EstimatorsConfig())
    est.initialize(pose0, cov0)
    outs = [est.step(s) for s in steps]
    boost = est.recovery_boost
    for o, s in zip(outs[1:], steps[1:], strict=True):
        if o.recovered:  # the kidnap test saw the un-inflated prediction's association
            assert o.raw_association is not o.associations
            assert o.raw_association.n_accepted < o.associations.n_accepted
        else:
            assert o.raw_association is o.associations
        # The step fused with the odometry covariance it reports: Q, or Q' = Q + boost.
        Q = s.odometry.covariance
        np.testing.assert_array_equal(o.odometry_covariance, Q + boost if o.recovered else Q)
        np.testing.assert_equal(o.innovation_stat, est.kidnap.statistic(o.raw_association))
    assert outs[15].recovered
