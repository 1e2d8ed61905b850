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
from graphloc.runner import resolve_scenario
from graphloc.sensing.moving import ping_times, sweep_motion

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
