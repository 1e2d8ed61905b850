"""Feature extraction: regions of constant depth, sub-step peaks, covariances, bad echoes."""

from __future__ import annotations

import math
import operator

import numpy as np
import pytest
from conftest import exact_sonar_config, recess_room_map

from factors import corner_covariance_from_polar, predict_corners, predict_lines, wrap_angle
from graphloc.config import SonarConfig
from graphloc.measurements import FeatureKind
from graphloc.sensing.features import extract_features
from graphloc.sensing.scan import Scan
from graphloc.sensing.sonar import simulate_scan
from graphloc.world.linemap import LineMap

EXACT = exact_sonar_config()
N = EXACT.n_bearings
BEARINGS = np.arange(N) * EXACT.bearing_step_rad


def echo(centre_rad: float, range_m: float, peak: float, config: SonarConfig = EXACT):
    """A noise-free echo profile of the beam pattern around ``centre_rad``."""
    theta = wrap_angle(BEARINGS - centre_rad)
    amp = peak * np.exp(-((4 * theta / config.beam_width_rad) ** 2))
    hit = amp >= config.detection_threshold
    r = np.where(hit, range_m, np.nan)
    return r, np.where(hit, amp, 0.0)


def test_region_wrapping_through_zero_gives_one_feature() -> None:
    r, a = echo(0.3 * EXACT.bearing_step_rad, 2.0, 400.0)
    assert np.isfinite(r[0]) and np.isfinite(r[-1])  # the region spans 0°
    ex = extract_features(Scan.from_arrays(BEARINGS, r, a), EXACT)
    assert len(ex.features) == 1
    assert ex.features[0].bearing_rad == pytest.approx(0.3 * EXACT.bearing_step_rad, abs=1e-9)


def test_sub_step_refinement_recovers_the_bearing() -> None:
    for frac in (-0.5, -0.23, 0.0, 0.41):
        centre = 1.0 + frac * EXACT.bearing_step_rad
        r, a = echo(centre, 3.0, 200.0)
        (f,) = extract_features(Scan.from_arrays(BEARINGS, r, a), EXACT).features
        assert f.bearing_rad == pytest.approx(centre, abs=1e-9)
        assert f.range_m == pytest.approx(3.0)


def test_bad_echoes_are_skipped_and_counted() -> None:
    r, a = echo(1.0, 2.0, 300.0)
    r2, a2 = echo(4.0, 3.5, 100.0)
    r = np.where(np.isfinite(r2), r2, r)
    a = np.maximum(a, a2)
    clean = extract_features(Scan.from_arrays(BEARINGS, r, a), EXACT)
    assert clean.n_bad_echoes == 0 and len(clean.features) == 2
    r, a = r.copy(), a.copy()
    r[100], a[100] = np.inf, 5.0  # infinite range
    r[101], a[101] = -1.0, 5.0  # negative range
    r[102], a[102] = np.nan, 7.0  # an amplitude without a range
    r[103], a[103] = 2.0, np.nan  # a range without a usable amplitude
    raw = Scan(BEARINGS, r, a, np.zeros(N, np.int8), np.full(N, -1, np.int32))
    ex = extract_features(raw, EXACT)
    assert ex.n_bad_echoes == 4
    assert len(ex.features) == 2
    for f, g in zip(ex.features, clean.features, strict=True):
        np.testing.assert_allclose(f.z, g.z)


def test_isolated_echoes_make_no_feature_and_a_spurious_echo_inside_a_region_is_ignored() -> None:
    r, a = echo(2.0, 2.0, 300.0)
    k = round(2.0 / EXACT.bearing_step_rad)
    reference = extract_features(Scan.from_arrays(BEARINGS, r, a), EXACT).features[0]
    r[k + 2], a[k + 2] = 0.7, 3.0  # a spurious echo inside the wall's region
    r[150], a[150] = 5.0, 4.0  # an isolated one elsewhere
    ex = extract_features(Scan.from_arrays(BEARINGS, r, a), EXACT)
    assert len(ex.features) == 1
    assert ex.features[0].bearing_rad == pytest.approx(reference.bearing_rad, abs=1e-3)
    assert ex.n_dropped_regions == 1


def test_two_reflectors_at_the_same_range_are_split_at_the_valley() -> None:
    r1, a1 = echo(1.0, 2.0, 300.0)
    r2, a2 = echo(1.0 + math.radians(20.0), 2.02, 250.0)
    r = np.where(a1 >= a2, r1, r2)
    a = np.maximum(a1, a2)
    ex = extract_features(Scan.from_arrays(BEARINGS, r, a), EXACT)
    assert len(ex.features) == 2
    assert ex.features[0].bearing_rad == pytest.approx(1.0, abs=math.radians(0.3))
    assert ex.features[1].bearing_rad == pytest.approx(
        1.0 + math.radians(20), abs=math.radians(0.3)
    )


def test_truncated_echo_with_its_peak_hidden_is_dropped() -> None:
    r, a = echo(1.0, 4.0, 100.0)
    k = round(1.0 / EXACT.bearing_step_rad)
    r[: k + 1], a[: k + 1] = np.nan, 0.0  # everything up to the peak lost
    ex = extract_features(Scan.from_arrays(BEARINGS, r, a), EXACT)
    assert ex.features == () and ex.n_dropped_regions == 1


def test_corner_feature_position_and_covariance() -> None:
    world = LineMap.from_segments("corner", [[[0.0, 8.0], [0.0, 0.0]], [[0.0, 0.0], [8.0, 0.0]]])
    config = SonarConfig(miss_rate=0.0, spurious_rate=0.0, amplitude_noise_rel=0.0)
    pose = np.array([2.5, 1.5, 0.7])
    scan = simulate_scan(world, pose, config, np.random.default_rng(5))
    ex = extract_features(scan, config)
    corners = [f for f in ex.features if f.kind == FeatureKind.CORNER]
    assert len(corners) == 1
    f = corners[0]
    assert f.true_kind == FeatureKind.CORNER
    truth, _, _ = predict_corners(*pose, world.corner_points)
    assert (
        np.linalg.norm(f.z - truth[0])
        < 5 * config.sigma_range_m + 5 * math.hypot(2.5, 1.5) * config.sigma_bearing_rad
    )
    np.testing.assert_allclose(
        f.z, f.range_m * np.array([math.cos(f.bearing_rad), math.sin(f.bearing_rad)])
    )
    expected = corner_covariance_from_polar(
        f.bearing_rad, f.range_m, config.sigma_bearing_rad, config.sigma_range_m
    )
    np.testing.assert_allclose(f.covariance, expected, rtol=1e-12, atol=1e-15)


def test_wall_features_carry_r_and_truth() -> None:
    world = LineMap.from_segments("wall", [[[-20.0, 0.0], [20.0, 0.0]]])
    config = SonarConfig(spurious_rate=0.0)
    pose = np.array([0.0, 1.5, 2.0])
    ex = extract_features(simulate_scan(world, pose, config, np.random.default_rng(2)), config)
    (f,) = ex.features
    assert f.kind == FeatureKind.WALL and f.true_kind == FeatureKind.WALL
    np.testing.assert_array_equal(f.covariance, config.noise_covariance)
    h, _, _ = predict_lines(*pose, world.lines)
    assert -math.pi < f.z[0] <= math.pi
    assert abs(wrap_angle(f.z[0] - h[0, 0])) < 5 * config.sigma_bearing_rad
    assert f.n_reflections == pytest.approx(ex.eq7_n[0])


def test_empty_and_all_bad_scans() -> None:
    empty = Scan.from_arrays(BEARINGS, np.full(N, np.nan), np.zeros(N))
    ex = extract_features(empty, EXACT)
    assert ex.features == () and ex.n_bad_echoes == 0 and ex.n_echoes == 0
    raw = Scan(BEARINGS, np.full(N, -1.0), np.ones(N), np.zeros(N, np.int8), np.full(N, -1))
    ex = extract_features(raw, EXACT)
    assert ex.features == () and ex.n_bad_echoes == N


@pytest.mark.parametrize("steps", [1, 37, 100, 199])
def test_turning_by_whole_steps_rotates_every_feature(steps: int) -> None:
    # Same seed, heading turned by whole bearing steps: the same echoes land on other
    # bearings (the regions wrap through 0° differently), so every feature turns by the
    # opposite angle with the same range and class.
    world = recess_room_map()
    config = SonarConfig(miss_rate=0.0, spurious_rate=0.0)
    pose = np.array([2.2, 1.3, 0.4])
    turned = pose + np.array([0.0, 0.0, steps * config.bearing_step_rad])
    a = extract_features(simulate_scan(world, pose, config, np.random.default_rng(3)), config)
    b = extract_features(simulate_scan(world, turned, config, np.random.default_rng(3)), config)
    by_range = operator.attrgetter("range_m")  # the bearings differ, the ranges do not
    fa, fb = sorted(a.features, key=by_range), sorted(b.features, key=by_range)
    assert len(fa) == len(fb) > 3
    for f, g in zip(fa, fb, strict=True):
        assert g.range_m == pytest.approx(f.range_m, abs=1e-9)
        assert g.kind == f.kind
        turn = wrap_angle(f.bearing_rad - g.bearing_rad - steps * config.bearing_step_rad)
        assert abs(turn) < 1e-9
