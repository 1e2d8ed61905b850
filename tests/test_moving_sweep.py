"""Sweeping while moving: ping poses, the motion correction, and stop-and-go left unchanged."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import exact_sonar_config

import graphloc
from factors import wrap_angle
from graphloc.config import PathConfig
from graphloc.errors import GraphlocError
from graphloc.measurements import FeatureKind
from graphloc.runner import resolve_scenario
from graphloc.sensing.features import extract_features
from graphloc.sensing.moving import _compose, ping_times, simulate_moving_scan, sweep_motion
from graphloc.sensing.scan import SOURCE_WALL
from graphloc.world.motion import plan_stops

SHORT = "corridor_short"


def test_ping_times_are_centred_on_the_middle():
    t = ping_times(200, 2.0)
    assert t[0] == pytest.approx(-1.0 + 0.005) and t[-1] == pytest.approx(1.0 - 0.005)
    assert np.diff(t) == pytest.approx(np.full(199, 0.01))


def test_sweep_motion_drives_at_the_speed_along_a_straight_step():
    t = ping_times(200, 2.0)
    motion = sweep_motion(np.array([-1.5, 0.0, 0.0]), np.array([1.5, 0.0, 0.0]), t, 0.3)
    assert motion[:, 0] == pytest.approx(0.3 * t)
    assert motion[:, 1:] == pytest.approx(np.zeros((200, 2)))
    # No neighbour (the first stop, before the middle): the robot stands.
    first = sweep_motion(None, np.array([1.5, 0.0, 0.0]), t, 0.3)
    assert np.all(first[t < 0] == 0.0)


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

    def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        c, s = math.cos(a[2]), math.sin(a[2])
        d = b[:2] - a[:2]
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(b[2] - a[2])])

    return sweep_motion(
        between(poses[i], poses[i - 1]), between(poses[i], poses[i + 1]), times, speed_mps
    )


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
