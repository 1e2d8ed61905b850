"""Stop-and-go paths and the differential-drive odometry model."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import pytest

from graphloc.config import OdometryConfig
from graphloc.world.motion import (
    DiffDriveOdometry,
    calibration_jacobian,
    compose_increments,
    plan_stops,
    simulate_odometry,
    wheel_arc,
)
from graphloc.world.scenario import bundled_datasets_dir, load_scenario

UNBIASED = OdometryConfig(radius_error_right=0.0, radius_error_left=0.0, wheelbase_error=0.0)
SCENARIOS = sorted((bundled_datasets_dir() / "scenarios").glob("*.toml"))


def _local(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """GTSAM's Pose2 local coordinates of ``b`` at ``a``."""
    return np.asarray(gtsam.Pose2(*a).localCoordinates(gtsam.Pose2(*b)))


def test_plan_stops_corridor_steps_and_waypoints():
    poses = plan_stops([[0.8, 1.0], [74.75, 1.0], [0.8, 1.0]], 1.45, 1)
    assert poses.shape == (103, 3)
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    np.testing.assert_allclose(steps, 1.45, atol=1e-9)
    np.testing.assert_allclose(poses[0], [0.8, 1.0, 0.0])
    np.testing.assert_allclose(poses[51, :2], [74.75, 1.0], atol=1e-12)
    np.testing.assert_allclose(poses[-1, :2], [0.8, 1.0], atol=1e-12)
    assert poses[51, 2] == 0.0 and poses[52, 2] == pytest.approx(math.pi)


def test_plan_stops_equal_steps_no_longer_than_step_m():
    poses = plan_stops([[0, 0], [10, 0], [10, 4]], 3.0, 1)
    steps = np.hypot(*np.diff(poses[:, :2], axis=0).T)
    # 10 m -> 4 steps of 2.5 m; 4 m -> 2 steps of 2 m.
    np.testing.assert_allclose(steps, [2.5] * 4 + [2.0] * 2)
    np.testing.assert_allclose(poses[:, 2], [0.0] * 5 + [math.pi / 2] * 2)


def test_plan_stops_laps_closed_and_open():
    square = [[0, 0], [2, 0], [2, 2], [0, 2], [0, 0]]
    assert len(plan_stops(square, 1.0, 2)) == 1 + 2 * 8
    # An open list is closed by a leg back to its first waypoint between laps.
    open_list = [[0, 0], [2, 0], [2, 2]]
    poses = plan_stops(open_list, 1.0, 2)
    n_closing = math.ceil(math.hypot(2, 2) / 1.0)
    assert len(poses) == 1 + 2 * 4 + n_closing


@pytest.mark.parametrize("path", SCENARIOS, ids=lambda p: p.stem)
def test_noiseless_odometry_composes_back_to_truth(path):
    sc = load_scenario(path)
    poses = plan_stops(sc.path.waypoints, sc.path.step_m, sc.path.laps)
    inc = simulate_odometry(poses, UNBIASED, rng=None)
    est = compose_increments(poses[0], inc)
    np.testing.assert_allclose(est[:, :2], poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(est[:, 2] - poses[:, 2]), 1.0, atol=1e-12)


def test_noiseless_odometry_of_arbitrary_poses():
    rng = np.random.default_rng(5)
    poses = np.column_stack(
        [rng.uniform(-5, 5, 30), rng.uniform(-5, 5, 30), rng.uniform(-math.pi, math.pi, 30)]
    )
    poses[7] = poses[6]  # a standstill
    poses[12, :2] = poses[11, :2]  # a pure rotation
    est = compose_increments(poses[0], simulate_odometry(poses, UNBIASED, rng=None))
    np.testing.assert_allclose(est[:, :2], poses[:, :2], atol=1e-9)
    np.testing.assert_allclose(np.cos(est[:, 2] - poses[:, 2]), 1.0, atol=1e-12)


def test_systematic_errors_by_hand():
    cfg = OdometryConfig(radius_error_right=0.01, radius_error_left=-0.02, wheelbase_error=0.05)
    robot = DiffDriveOdometry(cfg)
    b = cfg.wheelbase_m
    # Straight 2 m: each wheel reads 2 / (1 + e); the arc turns by the difference over b.
    d_r, d_l = 2.0 / 1.01, 2.0 / 0.98
    inc = robot.measure(np.array([2.0, 0.0, 0.0]))
    assert inc.delta[2] == pytest.approx((d_r - d_l) / b, rel=1e-12)
    # In-place turn by pi/2: the real, wider wheelbase rolls more than the nominal one.
    inc = robot.measure(np.array([0.0, 0.0, math.pi / 2]))
    half = 0.5 * b * 1.05 * math.pi / 2
    assert inc.delta[2] == pytest.approx((half / 1.01 + half / 0.98) / b, rel=1e-12)


@pytest.mark.parametrize(
    ("d_right", "d_left"), [(1.45, 1.45), (1.5, 1.4), (0.6, -0.6), (-0.3, 0.9), (1e-7, 0.0)]
)
def test_wheel_arc_jacobian_numerical(d_right, d_left):
    b = 0.4
    delta, J = wheel_arc(d_right, d_left, b)
    h = 1e-6
    num = np.zeros((3, 2))
    for k in range(2):
        u = np.array([d_right, d_left])
        du = np.zeros(2)
        du[k] = h
        plus, _ = wheel_arc(*(u + du), b)
        minus, _ = wheel_arc(*(u - du), b)
        num[:, k] = (_local(delta, plus) - _local(delta, minus)) / (2 * h)
    np.testing.assert_allclose(J, num, atol=1e-7)


@pytest.mark.parametrize(
    "delta_true",
    [
        [1.45, 0.0, 0.0],  # straight
        [-1.45, 0.0, math.pi],  # the far end of the corridor: turn pi, drive back
        [1.0, 1.0, math.pi / 2],  # turn, drive, turn
        [0.0, 0.0, -math.pi / 2],  # pure rotation
    ],
    ids=["straight", "u-turn", "turn-drive-turn", "rotation"],
)
def test_covariance_matches_sampled_increments(delta_true):
    """Without bias, the stated covariance is the spread of the measured increments."""
    cfg = dataclasses.replace(UNBIASED, k_right_m2_per_m=2e-5, k_left_m2_per_m=1e-5)
    robot = DiffDriveOdometry(cfg)
    delta_true = np.asarray(delta_true, dtype=float)
    cov = robot.measure(delta_true).covariance
    rng = np.random.default_rng(1)
    n = 8000
    errs = np.array(
        [
            _local(delta_true, robot.measure(delta_true, rng.standard_normal(8)).delta)
            for _ in range(n)
        ]
    )
    assert np.all(np.abs(errs.mean(axis=0)) <= 4 * np.sqrt(np.diag(cov) / n) + 1e-9)
    # Whitened empirical covariance ≈ identity (entries' sampling std ≈ sqrt(2/n) ≈ 0.016).
    L = np.linalg.cholesky(cov)
    w = np.linalg.solve(L, errs.T)
    np.testing.assert_allclose(np.cov(w), np.eye(3), atol=0.07)


def test_simulate_odometry_is_deterministic_and_draws_once():
    poses = plan_stops([[0, 0], [10, 0]], 1.0, 1)
    a = simulate_odometry(poses, OdometryConfig(), np.random.default_rng(9))
    b = simulate_odometry(poses, OdometryConfig(), np.random.default_rng(9))
    assert all(np.array_equal(x.delta, y.delta) for x, y in zip(a, b, strict=True))
    rng = np.random.default_rng(9)
    rng.standard_normal((len(poses) - 1, 8))
    after = rng.standard_normal()
    rng2 = np.random.default_rng(9)
    simulate_odometry(poses, OdometryConfig(), rng2)
    assert rng2.standard_normal() == after


def test_corridor_drift_matches_paper():
    """Default odometry on the corridor: median |εx| within 2x of the paper's 0.631 m.

    The corridor runs along world y, so εx is the transverse end error (heading drift);
    the along-track scale errors cancel out and back, leaving |εy| far smaller.
    """
    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor.toml")
    poses = plan_stops(sc.path.waypoints, sc.path.step_m, sc.path.laps)
    np.testing.assert_allclose(poses[:, 0], poses[0, 0], atol=1e-9)  # along y
    err = []
    for seed in range(100):
        inc = simulate_odometry(poses, sc.odometry, np.random.default_rng(seed))
        err.append(compose_increments(poses[0], inc)[-1, :2] - poses[-1, :2])
    median_x, median_y = np.median(np.abs(err), axis=0)
    assert 0.631 / 2 <= median_x <= 0.631 * 2
    assert median_y < median_x / 10


@pytest.mark.parametrize(
    "field", ["k_right_m2_per_m", "k_left_m2_per_m", "k_slip_m2_per_m", "wheelbase_m"]
)
@pytest.mark.parametrize("value", [0.0, -1e-5])
def test_non_positive_noise_is_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        OdometryConfig(**{field: value})


CALIBRATION_STEPS = [
    [1.45, 0.0, 0.0],  # straight
    [-1.45, 0.0, math.pi],  # the far end of the corridor: turn pi, drive back
    [1.0, 1.0, math.pi / 2],  # turn, drive, turn
    [0.0, 0.0, -math.pi / 2],  # pure rotation
    [0.3, -0.05, -0.2],  # short, with small turns
]
CALIBRATION_IDS = ["straight", "u-turn", "turn-drive-turn", "rotation", "short"]
SCALE_ERRORS = ("radius_error_right", "radius_error_left", "wheelbase_error")


@pytest.mark.parametrize("delta_true", CALIBRATION_STEPS, ids=CALIBRATION_IDS)
def test_calibration_jacobian_numerical(delta_true):
    """J_e is the derivative of the simulated reported increment w.r.t. each scale error."""
    delta_true = np.asarray(delta_true, dtype=float)
    robot = DiffDriveOdometry(UNBIASED)
    reported = robot.measure(delta_true).delta
    J = calibration_jacobian(robot.wheel_rolls(delta_true), UNBIASED.wheelbase_m)
    h = 1e-6
    num = np.zeros((3, 3))
    for k, name in enumerate(SCALE_ERRORS):
        plus = DiffDriveOdometry(dataclasses.replace(UNBIASED, **{name: h})).measure(delta_true)
        minus = DiffDriveOdometry(dataclasses.replace(UNBIASED, **{name: -h})).measure(delta_true)
        num[:, k] = (_local(reported, plus.delta) - _local(reported, minus.delta)) / (2 * h)
    np.testing.assert_allclose(J, num, atol=1e-8)


def test_zero_calibration_sigmas_leave_the_covariance_unchanged():
    """Both sigmas 0 (default or explicit): exactly the random-error covariance."""
    delta_true = np.array([1.0, 1.0, math.pi / 2])
    normals = np.random.default_rng(3).standard_normal(8)
    default = DiffDriveOdometry(OdometryConfig()).measure(delta_true, normals)
    explicit = DiffDriveOdometry(
        OdometryConfig(calibration_sigma_radius=0.0, calibration_sigma_wheelbase=0.0)
    ).measure(delta_true, normals)
    # The covariance this increment had before the calibration term existed.
    before = [
        [2.06955495916176e-06, 2.9895439790889317e-07, 5.404500112037223e-07],
        [2.9895439790889317e-07, 2.0690827881250607e-06, 5.400237592024351e-07],
        [5.404500112037223e-07, 5.400237592024351e-07, 1.0804012387974084e-06],
    ]
    assert np.array_equal(default.covariance, np.array(before))
    assert np.array_equal(explicit.covariance, default.covariance)
    assert np.array_equal(explicit.delta, default.delta)


@pytest.mark.parametrize(
    ("sigma_r", "sigma_b"), [(2e-5, 0.0), (0.0, 3e-4), (2e-5, 3e-4), (0.05, 0.1)]
)
def test_calibration_term_is_psd_and_keeps_the_covariance_spd(sigma_r, sigma_b):
    calibrated = dataclasses.replace(
        OdometryConfig(), calibration_sigma_radius=sigma_r, calibration_sigma_wheelbase=sigma_b
    )
    rng = np.random.default_rng(11)
    widened = 0.0
    for delta_true in np.asarray(CALIBRATION_STEPS):
        normals = rng.standard_normal(8)
        base = DiffDriveOdometry(OdometryConfig()).measure(delta_true, normals)
        inc = DiffDriveOdometry(calibrated).measure(delta_true, normals)
        assert np.array_equal(inc.delta, base.delta)  # only the covariance changes
        added = inc.covariance - base.covariance
        np.testing.assert_allclose(added, added.T, rtol=0, atol=1e-15 * np.abs(added).max())
        assert added.trace() >= 0.0  # 0 only for σ_r = 0 on a step without turns
        widened += added.trace()
        assert np.linalg.eigvalsh(added).min() >= -1e-9 * np.abs(added).max()
        np.linalg.cholesky(inc.covariance)
        assert np.linalg.eigvalsh(inc.covariance).min() > 0.0
    assert widened > 0.0


@pytest.mark.parametrize("delta_true", CALIBRATION_STEPS, ids=CALIBRATION_IDS)
def test_calibration_term_is_J_sigma_Jt_of_the_measured_readings(delta_true):
    sigma_r, sigma_b = 2e-5, 3e-4
    cfg = OdometryConfig()
    robot = DiffDriveOdometry(cfg)
    calibrated = DiffDriveOdometry(
        dataclasses.replace(
            cfg, calibration_sigma_radius=sigma_r, calibration_sigma_wheelbase=sigma_b
        )
    )
    delta_true = np.asarray(delta_true, dtype=float)
    readings = robot.wheel_rolls(delta_true) / (
        1.0 + np.array([cfg.radius_error_right, cfg.radius_error_left])
    )
    J = calibration_jacobian(readings, cfg.wheelbase_m)
    expected = J @ np.diag([sigma_r**2, sigma_r**2, sigma_b**2]) @ J.T
    added = calibrated.measure(delta_true).covariance - robot.measure(delta_true).covariance
    np.testing.assert_allclose(added, expected, rtol=1e-6, atol=1e-20)


def test_calibration_sigmas_load_from_the_odometry_table(tmp_path):
    corridor = bundled_datasets_dir() / "scenarios" / "corridor.toml"
    text = corridor.read_text().replace(
        '"../maps/corridor.toml"', f'"{(corridor.parent / "../maps/corridor.toml").resolve()}"'
    )
    path = tmp_path / "calibrated.toml"
    path.write_text(
        text + "\n[odometry]\ncalibration_sigma_radius = 2e-5\ncalibration_sigma_wheelbase = 3e-4\n"
    )
    sc, calibrated = load_scenario(corridor), load_scenario(path)
    assert sc.odometry.calibration_sigma_radius == 0.0
    assert sc.odometry.calibration_sigma_wheelbase == 0.0
    assert calibrated.odometry == dataclasses.replace(
        sc.odometry, calibration_sigma_radius=2e-5, calibration_sigma_wheelbase=3e-4
    )
    assert sc.with_overrides(odometry={"calibration_sigma_radius": 2e-5}).odometry == (
        dataclasses.replace(sc.odometry, calibration_sigma_radius=2e-5)
    )


@pytest.mark.parametrize("field", ["calibration_sigma_radius", "calibration_sigma_wheelbase"])
@pytest.mark.parametrize("value", [-1e-5, math.nan])
def test_negative_calibration_sigma_is_rejected(field, value):
    with pytest.raises(ValueError, match=field):
        OdometryConfig(**{field: value})
    OdometryConfig(**{field: 0.0})
