"""Wall / corner classification: eq. 7 inverts eq. 6; the profile classifier beats it."""

from __future__ import annotations

import dataclasses
import math

import numpy as np
import pytest
from conftest import exact_sonar_config, recess_room_map

from graphloc.config import SonarConfig
from graphloc.evaluation.sonar_eval import confusion_matrices
from graphloc.measurements import FeatureKind
from graphloc.sensing.classify import (
    eq7_is_corner,
    eq7_reflections,
    model_log_peak,
    profile_is_corner,
    profile_log_likelihood_ratio,
)
from graphloc.sensing.features import extract_features
from graphloc.sensing.sonar import simulate_scan
from graphloc.world.linemap import LineMap

EXACT = exact_sonar_config()

# A room with a door recess: two walls, two concave corners at the recess bottom.
ROOM = recess_room_map()


@pytest.mark.parametrize("range_m", [0.3, 1.0, 4.0, 7.5])
@pytest.mark.parametrize("n", [1, 2])
def test_eq7_inverts_eq6_at_the_peak(range_m: float, n: int) -> None:
    c = SonarConfig()
    amp = c.a0 * c.reflectivity**n * math.exp(-2 * c.attenuation_per_m * range_m) / (2 * range_m)
    assert float(eq7_reflections(amp, range_m, c)) == pytest.approx(n, abs=1e-12)
    assert math.log(amp) == pytest.approx(float(model_log_peak(range_m, n, c)))


@pytest.mark.parametrize("classifier", ["eq7", "profile"])
def test_a_map_wall_of_reflectivity_one_is_classified_a_wall(classifier: str) -> None:
    # Cr = 1 is a valid wall (a perfect reflector); only the nominal Cr must be below 1.
    world = LineMap.from_segments("wall", [[[-20.0, 0.0], [20.0, 0.0]]], reflectivity=[1.0])
    config = dataclasses.replace(EXACT, classifier=classifier)
    scan = simulate_scan(world, np.array([0.0, 3.0, 0.0]), config, np.random.default_rng(0))
    feats = extract_features(scan, config).features
    assert len(feats) == 1
    assert feats[0].kind is FeatureKind.WALL
    assert math.isfinite(feats[0].n_reflections)
    assert np.isfinite(feats[0].z).all()


def test_likelihood_ratio_sign_and_symmetry() -> None:
    c = SonarConfig(reflectivity_jitter=0.0)
    r = np.array([1.0, 3.0])
    mid = 0.5 * (model_log_peak(r, 1, c) + model_log_peak(r, 2, c))
    np.testing.assert_allclose(profile_log_likelihood_ratio(mid, 1e-4, r, c), 0.0, atol=1e-9)
    assert np.all(
        profile_is_corner(profile_log_likelihood_ratio(model_log_peak(r, 2, c), 1e-4, r, c))
    )
    assert not np.any(
        profile_is_corner(profile_log_likelihood_ratio(model_log_peak(r, 1, c), 1e-4, r, c))
    )
    assert eq7_is_corner([0.2, 1.49, 1.51, 3.7]).tolist() == [False, False, True, True]


@pytest.mark.parametrize("classifier", ["eq7", "profile"])
def test_noiseless_wall_is_n1_and_noiseless_corner_is_n2(classifier: str) -> None:
    config = SonarConfig(**{**EXACT.__dict__, "classifier": classifier})
    pose = np.array([4.0, 2.5, 0.3])
    ex = extract_features(simulate_scan(ROOM, pose, config, np.random.default_rng(0)), config)
    kinds = {f.true_kind for f in ex.features}
    assert kinds == {FeatureKind.WALL, FeatureKind.CORNER}
    for f, n in zip(ex.features, ex.eq7_n, strict=True):
        assert f.kind == f.true_kind
        expected = 1 if f.true_kind == FeatureKind.WALL else 2
        # The peak sample lies up to half a step off the beam axis, where the beam pattern
        # has lost (4 · 0.9° / θ0)² in ln A: N is that / |ln Cr| above its true value.
        c = config
        bias = (4 * 0.5 * c.bearing_step_rad / c.beam_width_rad) ** 2 / -math.log(c.reflectivity)
        assert expected - 1e-6 <= n <= expected + bias + 1e-6


def random_extractions(config: SonarConfig, n_scans: int, seed: int) -> list:
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n_scans):
        pose = np.array([rng.uniform(0.5, 5.5), rng.uniform(0.5, 3.5), rng.uniform(-3, 3)])
        out.append(extract_features(simulate_scan(ROOM, pose, config, rng), config))
    return out


def test_confusion_matrices_count_both_classifiers_on_the_same_features() -> None:
    config = SonarConfig()
    exs = random_extractions(config, 150, seed=11)
    cm = confusion_matrices(exs)
    truth = [f.true_kind for ex in exs for f in ex.features if f.true_kind is not None]
    n_w = sum(t == FeatureKind.WALL for t in truth)
    for name in ("eq7", "profile"):
        m = np.array(cm[name]["matrix"])
        assert m.sum() == len(truth) and m[0].sum() == n_w == cm[name]["n_walls"]
        assert cm[name]["wall_correct"] == pytest.approx(m[0, 0] / m[0].sum())
    # The extractor's own choice (profile, the default) is the profile column.
    assigned = [
        f.kind == FeatureKind.CORNER for ex in exs for f in ex.features if f.true_kind is not None
    ]
    assert sum(assigned) == np.array(cm["profile"]["matrix"])[:, 1].sum()
    # With C_r = 0.9 and 6 % amplitude noise eq. 7 errs often; the whole profile rarely.
    assert cm["profile"]["wall_correct"] >= 0.95 and cm["profile"]["corner_correct"] >= 0.95
    assert cm["eq7"]["wall_correct"] < cm["profile"]["wall_correct"]
    assert cm["eq7"]["corner_correct"] < cm["profile"]["corner_correct"]


def test_confusion_matrices_from_scans_equal_those_from_extractions() -> None:
    config = SonarConfig()
    rng = np.random.default_rng(8)
    scans = [simulate_scan(ROOM, np.array([x, 2.0, 0.1 * x]), config, rng) for x in (1.0, 2.5, 4.0)]
    exs = [extract_features(s, config) for s in scans]
    assert confusion_matrices(scans, config) == confusion_matrices(exs)
    with pytest.raises(TypeError):
        confusion_matrices(scans)


def test_confusion_matrices_of_nothing() -> None:
    cm = confusion_matrices([])
    assert cm["eq7"]["matrix"] == [[0, 0], [0, 0]] and math.isnan(cm["eq7"]["wall_correct"])
