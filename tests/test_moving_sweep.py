"""Sweeping while moving: ping poses, the motion correction, and stop-and-go left unchanged."""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np
import pytest
from conftest import exact_sonar_config
from gtsam.utils.numerical_derivative import numericalDerivative11

import graphloc
from factors import wrap_angle
from graphloc.config import PathConfig
from graphloc.errors import GraphlocError
from graphloc.measurements import Feature, FeatureKind
from graphloc.runner import resolve_scenario
from graphloc.sensing.features import extract_features
from graphloc.sensing.moving import (
    StepDrive,
    _compose,
    deskew_features,
    deskew_jacobian,
    deskew_z,
    drive_along,
    motion_covariance,
    ping_times,
    simulate_moving_scan,
    split_step,
    sweep_motion,
    true_drive,
)
from graphloc.sensing.scan import SOURCE_WALL
from graphloc.world.motion import plan_stops

SHORT = "corridor_short"
ODOMETRY = resolve_scenario(SHORT).odometry


def test_ping_times_are_centred_on_the_middle():
    t = ping_times(200, 2.0)
    assert t[0] == pytest.approx(-1.0 + 0.005) and t[-1] == pytest.approx(1.0 - 0.005)
    assert np.diff(t) == pytest.approx(np.full(199, 0.01))


def _straight(length_m: float) -> StepDrive:
    return StepDrive(
        split_step(np.array([length_m, 0.0, 0.0]), 0.4), 0.4, np.array([length_m, 0.0, 0.0])
    )


def test_sweep_motion_drives_at_the_speed_along_a_straight_step():
    t = ping_times(200, 2.0)
    motion = sweep_motion(_straight(1.5), _straight(1.5), t, 0.3)
    assert motion[:, 0] == pytest.approx(0.3 * t)
    assert motion[:, 1:] == pytest.approx(np.zeros((200, 2)))
    # No neighbour (the first stop, before the middle): the robot stands.
    first = sweep_motion(None, _straight(1.5), t, 0.3)
    assert np.all(first[t < 0] == 0.0)


def test_sweep_motion_turns_in_place_at_a_waypoint_the_way_the_wheels_did():
    """After a waypoint the robot first turns in place, at 2v/b, in the direction its
    wheels rolled; a turn of −(π − ε) and one of π − ε end alike, not on the way."""
    t = ping_times(200, 2.0)
    wheelbase_m, speed = 0.4, 0.3
    for phi in (-(math.pi - 0.01), math.pi - 0.01):
        delta = np.array([1.45 * math.cos(phi), 1.45 * math.sin(phi), phi])
        drive = StepDrive(split_step(delta, wheelbase_m), wheelbase_m, delta)
        after = sweep_motion(None, drive, t, speed)[t > 0]
        turn_s = abs(phi) * wheelbase_m / 2 / speed
        assert turn_s > 1.0  # the half sweep is all turn
        assert after[:, :2] == pytest.approx(np.zeros((100, 2)), abs=1e-12)
        expected = np.sign(phi) * 2 * speed / wheelbase_m * t[t > 0]
        assert after[:, 2] == pytest.approx(expected)
    # Along the whole step the pose ends at the increment, skid included.
    delta = np.array([1.2, 0.3, 0.4])
    rolls = split_step(delta, wheelbase_m) * 1.01
    drive = StepDrive(rolls, wheelbase_m, delta)
    end = drive_along(drive, np.array([1e3]))[0]
    assert end == pytest.approx(delta)


def test_path_checks_its_new_fields():
    with pytest.raises(ValueError, match="sweeps would overlap"):
        PathConfig(waypoints=((0, 0), (1, 0)), step_m=0.5, continuous=True)
    with pytest.raises(ValueError, match=r"speed_mps: must lie in \(0, 5\]"):
        PathConfig(waypoints=((0, 0), (1, 0)), speed_mps=0.0)
    with pytest.raises(GraphlocError, match=r"path\.sweep_s"):
        resolve_scenario(SHORT).with_overrides(path={"continuous": True, "sweep_s": 60.0})


def test_stop_and_go_draws_are_unchanged():
    """The new fields at their defaults: the same run as before they existed."""
    scenario = resolve_scenario(SHORT)
    a = graphloc.simulate(scenario, seed=3)
    b = graphloc.simulate(scenario.with_overrides(path={"speed_mps": 1.0, "sweep_s": 0.5}), seed=3)
    assert all(s.scan.time_s is None for s in a.steps)
    for sa, sb in zip(a.steps, b.steps, strict=True):
        assert np.array_equal(sa.scan.range_m, sb.scan.range_m, equal_nan=True)
        assert [f.z.tolist() for f in sa.features] == [f.z.tolist() for f in sb.features]


def _corner_errors(run) -> np.ndarray:
    """Distance of each corner feature from the nearest map corner seen from the stop
    (the sweep's middle), metres; sweeps around a turn at a waypoint are left out."""
    points = run.scenario.world_map.corner_points
    headings = run.poses_true[:, 2]
    errs = []
    for i, step in enumerate(run.steps):
        near = headings[max(i - 1, 0) : i + 2]
        if np.abs([wrap_angle(h - headings[i]) for h in near]).max() > 1e-6:
            continue
        x, y, th = step.pose_true
        c, s = math.cos(th), math.sin(th)
        local = (points - [x, y]) @ np.array([[c, -s], [s, c]])
        for f in step.features:
            if f.kind.value == "corner":
                errs.append(float(np.hypot(*(local - f.z).T).min()))
    return np.array(errs)


def test_correction_puts_corners_where_the_middle_pose_sees_them():
    """A noise-free sonar and odometry: corrected corners are where the middle pose sees
    them, as at a stop; uncorrected, they are off by the distance driven since."""
    exact_odometry = {
        "k_right_m2_per_m": 1e-12,
        "k_left_m2_per_m": 1e-12,
        "k_slip_m2_per_m": 1e-12,
        "radius_error_right": 0.0,
        "radius_error_left": 0.0,
        "wheelbase_error": 0.0,
    }
    base = resolve_scenario(SHORT).with_overrides(
        sonar=exact_sonar_config(), odometry=exact_odometry
    )
    moving = {"continuous": True, "speed_mps": 0.3, "sweep_s": 2.0}
    corrected = _corner_errors(graphloc.simulate(base.with_overrides(path=moving), seed=1))
    raw = _corner_errors(
        graphloc.simulate(base.with_overrides(path={**moving, "deskew": False}), seed=1)
    )
    still = _corner_errors(graphloc.simulate(base, seed=1))
    sweep_m = 0.3 * 2.0
    assert np.median(raw) > 0.1 * sweep_m  # a corner at the side: a quarter sweep away
    assert np.median(corrected) < 0.1 * np.median(raw)
    assert np.median(still) < 0.1 * np.median(raw)


def _true_motion(poses: np.ndarray, i: int, times: np.ndarray, speed_mps: float) -> np.ndarray:
    """Each ping's true pose in the middle frame around interior stop ``i``."""
    before, after = true_drive(poses, i - 1, ODOMETRY), true_drive(poses, i, ODOMETRY)
    return sweep_motion(before, after, times, speed_mps)


def test_moving_profiles_are_classified_with_the_reflector_drift():
    """A noise-free sweep while driving: a corner's direction drifts across the pings, which
    stretches or squeezes its amplitude profile; fitted against the beam's angle off the
    drifting reflector every corner is a corner, fitted as if the robot stood some are not."""
    config = exact_sonar_config()
    scenario = resolve_scenario(SHORT)
    poses = plan_stops(scenario.path.waypoints, scenario.path.step_m)
    times = ping_times(config.n_bearings, 2.0)
    rng = np.random.default_rng(0)
    wrong_fixed, wrong_drift, n_corners = 0, 0, 0
    for i in range(1, len(poses) - 1):
        motion = _true_motion(poses, i, times, 0.3)
        pings = _compose(poses[i], motion)
        scan = simulate_moving_scan(scenario.world_map, pings, config.n_bearings // 2, config, rng)
        fixed = extract_features(scan, config).features
        drift = extract_features(scan, config, ping_poses=motion).features
        n_corners += sum(f.true_kind == FeatureKind.CORNER for f in drift)
        wrong_fixed += sum(f.true_kind is not None and f.kind != f.true_kind for f in fixed)
        wrong_drift += sum(f.true_kind is not None and f.kind != f.true_kind for f in drift)
    assert n_corners > 20
    assert wrong_drift == 0
    assert wrong_fixed > 0


def test_moving_sweeps_sense_the_true_world():
    """With ``[world]`` on, every ping's wall echo is at the true (moved) wall's distance
    from the ping's true pose, and the unmapped clutter is sensed too."""
    scenario = resolve_scenario(SHORT).with_overrides(
        sonar=exact_sonar_config(),
        path={"continuous": True, "speed_mps": 0.3, "sweep_s": 2.0},
        world={"wall_sigma_rho_m": 0.05, "clutter": 10},
    )
    run = graphloc.simulate(scenario, seed=5)
    true_lines = np.asarray(run.world_true.lines, dtype=float)
    map_wall = run.as_built.map_wall
    times = ping_times(scenario.sonar.n_bearings, 2.0)
    n_wall, n_clutter, max_err, max_map_err = 0, 0, 0.0, 0.0
    map_lines = np.asarray(scenario.world_map.lines, dtype=float)
    for i in range(1, len(run.steps) - 1):
        scan = run.steps[i].scan
        pings = _compose(run.poses_true[i], _true_motion(run.poses_true, i, times, 0.3))
        hit = scan.source_kind == SOURCE_WALL
        idx = scan.source_index[hit]
        p = pings[hit, :2]
        line = true_lines[idx]
        d_true = np.abs(line[:, 1] - p[:, 0] * np.cos(line[:, 0]) - p[:, 1] * np.sin(line[:, 0]))
        max_err = max(max_err, float(np.max(np.abs(scan.range_m[hit] - d_true), initial=0.0)))
        mapped = map_wall[idx] >= 0
        ml = map_lines[map_wall[idx][mapped]]
        pm = p[mapped]
        d_map = np.abs(ml[:, 1] - pm[:, 0] * np.cos(ml[:, 0]) - pm[:, 1] * np.sin(ml[:, 0]))
        diff = np.abs(scan.range_m[hit][mapped] - d_map)
        max_map_err = max(max_map_err, float(np.max(diff, initial=0.0)))
        n_wall += int(mapped.sum())
        n_clutter += int((~mapped).sum())
    assert n_wall > 100 and n_clutter > 0
    assert max_err < 1e-5  # the exact sonar's σr is 1e-6 m
    assert max_map_err > 0.01  # the map's walls are not where the echoes came from


@pytest.mark.parametrize(
    ("kind", "z"),
    [
        (FeatureKind.WALL, np.array([0.4, 1.2])),
        (FeatureKind.WALL, np.array([math.pi - 1e-3, 0.05])),  # near the ρ < 0 flip
        (FeatureKind.CORNER, np.array([1.1, -0.7])),
    ],
)
@pytest.mark.parametrize("dth", [0.0, 0.3, -(math.pi - 1e-3)])
def test_deskew_jacobian_matches_the_numerical_derivative(kind, z, dth):
    delta = np.array([0.12, -0.04, dth])
    ping = gtsam.Pose2(*delta)

    def moved(xi: np.ndarray) -> np.ndarray:
        p = ping.compose(gtsam.Pose2.Expmap(xi))
        out = deskew_z(kind, z, np.array([p.x(), p.y(), p.theta()]))
        if kind == FeatureKind.WALL:  # the residual convention: wrapped angle differences
            out[0] = wrap_angle(out[0] - deskew_z(kind, z, delta)[0])
        return out

    numeric = numericalDerivative11(moved, np.zeros(3))
    np.testing.assert_allclose(deskew_jacobian(kind, z, delta), numeric, atol=1e-7)


def test_deskewed_covariance_adds_the_odometry_error_of_the_ping():
    """``J Σ Jᵀ`` on top of the sonar's covariance, with ``Σ`` the ping's share."""
    times = ping_times(200, 2.0)
    drive = _straight(1.5)
    sigma = np.diag([1e-4, 4e-4, 1e-5])
    motion = sweep_motion(drive, drive, times, 0.3)
    cov = motion_covariance((drive, sigma), (drive, sigma), motion, times, 0.3)
    k = 180  # after the middle: 0.3 m/s × 0.805 s of a 1.5 m step
    assert cov[k] == pytest.approx(0.3 * times[k] / 1.5 * sigma)
    assert np.all(cov[100:] >= 0) and np.all(np.diagonal(cov, axis1=1, axis2=2) > 0)
    wall = Feature(kind=FeatureKind.WALL, z=np.array([0.5, 1.0]), covariance=np.eye(2) * 1e-3)
    wall = dataclasses.replace(wall, bearing_rad=k * 2 * math.pi / 200 - 2 * math.pi)
    (out,) = deskew_features((wall,), motion, 2 * math.pi / 200, cov)
    J = deskew_jacobian(FeatureKind.WALL, wall.z, motion[k])
    np.testing.assert_allclose(out.covariance, wall.covariance + J @ cov[k] @ J.T)


def _misclassified(scenario, seeds) -> int:
    runs = (graphloc.simulate(scenario, seed=s) for s in seeds)
    return sum(
        f.true_kind is not None and f.kind != f.true_kind
        for run in runs
        for step in run.steps
        for f in step.features
    )


def test_sweeping_while_moving_classifies_as_well_as_a_stop():
    """The default (noisy) sonar: with the drift-aware fit a moving sweep mistakes walls
    and corners about as rarely as a sweep at a stop; fitted as if standing, it takes
    many corners whose profile the motion stretched for walls."""
    base = resolve_scenario(SHORT)
    moving = {"continuous": True, "speed_mps": 0.3, "sweep_s": 2.0}
    seeds = range(4)
    still = _misclassified(base, seeds)
    drift = _misclassified(base.with_overrides(path=moving), seeds)
    standing = _misclassified(base.with_overrides(path={**moving, "deskew": False}), seeds)
    assert drift <= 2 * still + 2
    assert standing > 5 * drift
