"""The sonar simulator: geometry of echoes, eq. 6 amplitudes, occlusion, noise, bad input."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import exact_sonar_config

from factors import predict_lines, wrap_angle
from graphloc.config import SonarConfig
from graphloc.config_loader import section_from_table
from graphloc.errors import FieldError, GraphlocError
from graphloc.measurements import FeatureKind
from graphloc.sensing.features import extract_features
from graphloc.sensing.scan import SOURCE_CORNER, SOURCE_WALL, Scan
from graphloc.sensing.sonar import simulate_scan
from graphloc.world.linemap import LineMap

# Nearly noise-free sensor: the geometry alone.
EXACT = exact_sonar_config()


def long_wall(y: float = 0.0) -> LineMap:
    """One 40 m wall along the x axis at height ``y`` (free space above it)."""
    return LineMap.from_segments("wall", [[[-20.0, y], [20.0, y]]])


def wall_features(scan: Scan, config: SonarConfig) -> list:
    return [f for f in extract_features(scan, config).features if f.kind == FeatureKind.WALL]


def test_wall_feature_matches_the_predicted_line_within_the_noise() -> None:
    world = long_wall()
    config = SonarConfig(miss_rate=0.0, spurious_rate=0.0)
    pose = np.array([1.3, 2.0, math.radians(-127.0)])  # wall normal at bearing 37° ... -143°
    h, _, _ = predict_lines(*pose, world.lines)
    rng = np.random.default_rng(7)
    errors = []
    for _ in range(300):
        # Any class: the classifier's rare mistakes are not this test's business.
        feats = extract_features(simulate_scan(world, pose, config, rng), config).features
        assert len(feats) == 1
        errors.append([wrap_angle(feats[0].bearing_rad - h[0, 0]), feats[0].range_m - h[0, 1]])
    e = np.array(errors)
    assert np.all(np.abs(e[:, 0]) < 5 * config.sigma_bearing_rad)
    assert np.all(np.abs(e[:, 1]) < 5 * config.sigma_range_m)
    # 300 draws: the sample std is within ~8 % of σ with 95 % probability.
    assert e[:, 0].std() == pytest.approx(config.sigma_bearing_rad, rel=0.12)
    assert e[:, 1].std() == pytest.approx(config.sigma_range_m, rel=0.12)
    assert abs(e[:, 0].mean()) < 4 * config.sigma_bearing_rad / math.sqrt(300)
    assert abs(e[:, 1].mean()) < 4 * config.sigma_range_m / math.sqrt(300)


def test_noiseless_wall_feature_is_exact_below_the_bearing_step() -> None:
    world = long_wall()
    # Normal halfway between two bearings: the peak sample is 0.9° off.
    pose = np.array([0.0, 2.5, -math.pi / 2 - 0.5 * EXACT.bearing_step_rad + math.pi / 2])
    h, _, _ = predict_lines(*pose, world.lines)
    feats = wall_features(simulate_scan(world, pose, EXACT, np.random.default_rng(0)), EXACT)
    assert len(feats) == 1
    assert abs(wrap_angle(feats[0].z[0] - h[0, 0])) < math.radians(0.01)
    assert feats[0].z[1] == pytest.approx(h[0, 1], abs=1e-5)


def test_peak_amplitude_follows_eq6() -> None:
    world = LineMap.from_segments("wall", [[[-20.0, 0.0], [20.0, 0.0]]], reflectivity=[0.7])
    pose = np.array([0.0, 3.0, 0.0])  # normal straight down: bearing 270°, a grid bearing
    scan = simulate_scan(world, pose, EXACT, np.random.default_rng(0))
    k = int(np.argmax(scan.amplitude))
    assert scan.bearings_rad[k] == pytest.approx(1.5 * math.pi)
    c = EXACT
    expected = c.a0 * 0.7 * math.exp(-2 * c.attenuation_per_m * 3.0) / (2 * 3.0)
    assert scan.amplitude[k] == pytest.approx(expected, rel=1e-5)
    # One step off the axis: the beam pattern exp(−(4θ/θ0)²).
    pattern = math.exp(-((4 * c.bearing_step_rad / c.beam_width_rad) ** 2))
    assert scan.amplitude[k + 1] == pytest.approx(expected * pattern, rel=1e-5)
    assert np.all(scan.source_kind[np.isfinite(scan.range_m)] == SOURCE_WALL)


def test_concave_corner_echoes_at_its_distance_with_cr_squared() -> None:
    # Two walls meeting at the origin, free space in the first quadrant.
    world = LineMap.from_segments("corner", [[[0.0, 10.0], [0.0, 0.0]], [[0.0, 0.0], [10.0, 0.0]]])
    assert world.corner_concave.tolist() == [True]
    pose = np.array([2.0, 2.0, 0.0])
    scan = simulate_scan(world, pose, EXACT, np.random.default_rng(0))
    corner = scan.source_kind == SOURCE_CORNER
    assert np.any(corner)
    assert np.allclose(scan.range_m[corner], math.hypot(2.0, 2.0), atol=1e-9)
    k = int(np.argmax(np.where(corner, scan.amplitude, 0.0)))
    assert scan.bearings_rad[k] == pytest.approx(1.25 * math.pi)  # 225°: a grid bearing
    c, r = EXACT, math.hypot(2.0, 2.0)
    expected = c.a0 * c.reflectivity**2 * math.exp(-2 * c.attenuation_per_m * r) / (2 * r)
    assert scan.amplitude[k] == pytest.approx(expected, rel=1e-5)


def test_nearer_wall_occludes_the_wall_behind_it() -> None:
    far = [[-20.0, 0.0], [20.0, 0.0]]
    near = [[-1.0, 1.0], [1.0, 1.0]]  # between the robot and the far wall's foot
    pose = np.array([0.0, 3.0, 0.0])
    alone = simulate_scan(
        LineMap.from_segments("far", [far]), pose, EXACT, np.random.default_rng(0)
    )
    assert np.any(alone.source_index == 0)
    both = LineMap.from_segments("both", [far, near])
    scan = simulate_scan(both, pose, EXACT, np.random.default_rng(0))
    assert not np.any((scan.source_kind == SOURCE_WALL) & (scan.source_index == 0))
    assert np.any(scan.source_index == 1)
    assert np.all(scan.range_m[np.isfinite(scan.range_m)] == pytest.approx(2.0))


def test_nothing_beyond_max_range() -> None:
    config = SonarConfig(max_range_m=5.0, spurious_rate=0.0)
    scan = simulate_scan(long_wall(), np.array([0.0, 6.0, 0.3]), config, np.random.default_rng(1))
    assert np.all(np.isnan(scan.range_m)) and np.all(scan.amplitude == 0.0)
    scan = simulate_scan(long_wall(), np.array([0.0, 4.0, 0.3]), config, np.random.default_rng(1))
    assert np.nanmax(scan.range_m) <= 5.0 and np.any(np.isfinite(scan.range_m))


def test_same_seed_same_scan_different_seed_different_scan() -> None:
    world = LineMap.from_segments(
        "room", [[[0, 0], [6, 0]], [[6, 0], [6, 4]], [[6, 4], [0, 4]], [[0, 4], [0, 0]]]
    )
    config = SonarConfig(spurious_rate=0.05, miss_rate=0.05)
    pose = np.array([2.0, 1.5, 0.4])
    a = simulate_scan(world, pose, config, np.random.default_rng(42))
    b = simulate_scan(world, pose, config, np.random.default_rng(42))
    c = simulate_scan(world, pose, config, np.random.default_rng(43))
    for name in ("bearings_rad", "range_m", "amplitude", "source_kind", "source_index"):
        np.testing.assert_array_equal(getattr(a, name), getattr(b, name))
    assert not np.array_equal(a.amplitude, c.amplitude)


def test_miss_and_spurious_rates() -> None:
    world = long_wall()
    config = SonarConfig(miss_rate=0.3, spurious_rate=0.2)
    rng = np.random.default_rng(3)
    scans = [simulate_scan(world, np.array([0.0, 1.0, 0.0]), config, rng) for _ in range(50)]
    kinds = np.concatenate([s.source_kind for s in scans])
    # Spurious echoes land on 20 % of bearings, minus the few that are farther than the wall.
    assert np.mean(kinds == 3) == pytest.approx(0.2, abs=0.03)
    exact = [simulate_scan(world, np.array([0.0, 1.0, 0.0]), EXACT, rng) for _ in range(50)]
    n_wall_exact = np.mean([np.count_nonzero(s.source_kind == 1) for s in exact])
    n_wall = np.mean([np.count_nonzero(s.source_kind == 1) for s in scans])
    # Echoes survive a miss (70 %) and a nearer spurious echo (≈ 1 − 0.2 · 1/7.85).
    assert n_wall / n_wall_exact == pytest.approx(0.7 * (1 - 0.2 * 0.85 / 7.85), abs=0.05)


def test_from_arrays_accepts_a_valid_scan() -> None:
    b = np.linspace(0, 2 * math.pi, 8, endpoint=False)
    scan = Scan.from_arrays(b, [1.0, np.nan, 2.0, 2.0, 2.0, np.nan, 1, 1], [5, 0, 3, 4, 3, 0, 1, 1])
    assert scan.n_bearings == 8 and scan.source_kind.tolist() == [0] * 8


@pytest.mark.parametrize(
    ("ranges", "amps", "field"),
    [
        ([1.0, -1.0, 1.0], [1, 1, 1], "range_m[1]"),
        ([1.0, 1.0, math.inf], [1, 1, 1], "range_m[2]"),
        ([0.0, 1.0, 1.0], [1, 1, 1], "range_m[0]"),
        ([1.0, np.nan, 1.0], [1, 2, 1], "range_m[1]"),
        ([1.0, 1.0, 1.0], [1, np.nan, 1], "amplitude[1]"),
        ([1.0, 1.0, 1.0], [1, 1, -3], "amplitude[2]"),
        ([1.0, 1.0], [1, 1, 1], "range_m"),
        ([1.0, 1.0, 1.0], [1, 1], "amplitude"),
    ],
)
def test_from_arrays_names_the_bad_field(ranges: list, amps: list, field: str) -> None:
    with pytest.raises(GraphlocError) as err:
        Scan.from_arrays([0.0, 1.0, 2.0], ranges, amps)
    assert err.value.field == field


def test_from_arrays_rejects_bad_bearings() -> None:
    with pytest.raises(GraphlocError) as err:
        Scan.from_arrays([0.0, np.nan], [1.0, 1.0], [1.0, 1.0])
    assert err.value.field == "bearings_rad[1]"


@pytest.mark.parametrize(
    ("key", "value"),
    [
        ("beam_width_deg", 0.0),
        ("beam_width_deg", -5.0),
        ("reflectivity", 0.0),
        ("reflectivity", 1.2),
        ("reflectivity", 1.0),
        ("n_bearings", 0),
        ("amplitude_noise_rel", -0.1),
        ("amplitude_noise_abs", -1.0),
        ("range_noise_m", -0.01),
        ("miss_rate", 1.5),
        ("spurious_rate", -0.1),
        ("detection_threshold", 0.0),
        ("a0", -1.0),
        ("min_range_m", 9.0),
        ("valley_ratio", 1.0),
        ("n_pulses", 0),
        ("classifier", "neural"),
    ],
)
def test_impossible_sonar_settings_name_the_field(key: str, value: object) -> None:
    with pytest.raises(FieldError) as err:
        SonarConfig(**{key: value})
    assert err.value.field == key
    with pytest.raises(GraphlocError) as err2:
        section_from_table(SonarConfig, {key: value}, path="s.toml", section="sonar")
    assert err2.value.field == f"sonar.{key}"
    assert "s.toml" in str(err2.value)


def test_config_exposes_radians() -> None:
    c = SonarConfig(beam_width_deg=30.0, sigma_bearing_deg=2.0, n_bearings=180)
    assert c.beam_width_rad == pytest.approx(math.radians(30.0))
    assert c.sigma_bearing_rad == pytest.approx(math.radians(2.0))
    assert c.bearing_step_rad == pytest.approx(math.radians(2.0))
    assert c.amplitude_noise_rel_mean == pytest.approx(c.amplitude_noise_rel / 4.0)
    np.testing.assert_allclose(c.noise_covariance, np.diag([math.radians(2.0) ** 2, 0.03**2]))
