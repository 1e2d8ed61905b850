"""ML calibration of σφ, σr from logged features against the true poses."""

from __future__ import annotations

import math

import numpy as np
import pytest
from conftest import recess_room_map

from graphloc.config import SonarConfig
from graphloc.errors import GraphlocError
from graphloc.measurements import StepData
from graphloc.sensing.calibration import fit_wall_noise, wall_residuals
from graphloc.sensing.features import extract_features
from graphloc.sensing.sonar import simulate_scan

ROOM = recess_room_map()


def simulated_log(config: SonarConfig, n_steps: int, seed: int) -> list[StepData]:
    rng = np.random.default_rng(seed)
    steps = []
    for i in range(n_steps):
        pose = np.array([rng.uniform(0.5, 5.5), rng.uniform(0.5, 3.5), rng.uniform(-3, 3)])
        ex = extract_features(simulate_scan(ROOM, pose, config, rng), config)
        steps.append(StepData(i, None, ex.features, pose))
    return steps


@pytest.mark.parametrize(("sigma_deg", "sigma_m"), [(3.0, 0.03), (1.5, 0.06)])
def test_ml_fit_recovers_the_configured_sigmas(sigma_deg: float, sigma_m: float) -> None:
    config = SonarConfig(sigma_bearing_deg=sigma_deg, sigma_range_m=sigma_m)
    steps = simulated_log(config, 400, seed=3)
    res = wall_residuals(steps, ROOM, config.max_range_m)
    assert res.shape[0] > 800
    fit = fit_wall_noise(res)
    assert fit.sigma_bearing_deg == pytest.approx(sigma_deg, rel=0.10)
    assert fit.sigma_range_m == pytest.approx(sigma_m, rel=0.10)
    assert fit.outlier_fraction < 0.05


def test_fit_is_plain_ml_without_outliers_and_robust_with_them() -> None:
    rng = np.random.default_rng(0)
    s = np.array([math.radians(3.0), 0.03])
    e = rng.standard_normal((5000, 2)) * s
    fit = fit_wall_noise(e)
    # The ML σ² of zero-mean Gaussian data is mean(e²): EM with ε → 0 lands there.
    assert fit.sigma_bearing_rad == pytest.approx(math.sqrt(np.mean(e[:, 0] ** 2)), rel=0.01)
    assert fit.sigma_range_m == pytest.approx(math.sqrt(np.mean(e[:, 1] ** 2)), rel=0.01)
    window = np.array([math.radians(20.0), 0.3])
    outliers = rng.uniform(-1, 1, (500, 2)) * window
    fit = fit_wall_noise(np.concatenate((e, outliers)))
    assert fit.sigma_bearing_rad == pytest.approx(s[0], rel=0.05)
    assert fit.sigma_range_m == pytest.approx(s[1], rel=0.05)
    assert fit.outlier_fraction == pytest.approx(500 / 5500, abs=0.02)
    assert np.std(np.concatenate((e, outliers))[:, 1]) > 1.8 * s[1]  # plain std is ruined


def test_too_few_features_is_an_error() -> None:
    with pytest.raises(GraphlocError) as err:
        fit_wall_noise(np.zeros((3, 2)))
    assert err.value.field == "features"


def test_evaluation_counts_and_fits_the_same_sweeps() -> None:
    from graphloc.evaluation.sonar_eval import evaluate_sonar

    config = SonarConfig()
    rng = np.random.default_rng(4)
    poses = np.column_stack(
        (rng.uniform(0.5, 5.5, 40), rng.uniform(0.5, 3.5, 40), rng.uniform(-3, 3, 40))
    )
    ev = evaluate_sonar(ROOM, poses, config, np.random.default_rng(5), repeats=3)
    assert ev.n_sweeps == 120
    cm = ev.confusion["profile"]
    assert cm["n_walls"] + cm["n_corners"] <= ev.n_features
    assert ev.fit.sigma_bearing_deg == pytest.approx(3.0, rel=0.2)
    assert ev.std_range_m == pytest.approx(0.03, rel=0.25)


def test_feature_log_round_trip_gives_the_same_fit(tmp_path) -> None:
    from graphloc.sensing.calibration import load_feature_log, save_feature_log

    config = SonarConfig()
    steps = simulated_log(config, 60, seed=9) + simulated_log(config, 60, seed=10)
    path = save_feature_log(tmp_path / "log.npz", steps)
    back = load_feature_log(path)
    assert sum(len(s.features) for s in back) == sum(len(s.features) for s in steps)
    assert len(back) == sum(1 for s in steps if s.features)
    a = wall_residuals(steps, ROOM, config.max_range_m)
    b = wall_residuals(back, ROOM, config.max_range_m)
    np.testing.assert_array_equal(a, b)


@pytest.mark.parametrize(
    ("arrays", "field"),
    [
        ({"pose": np.zeros((2, 3))}, "step"),
        ({"step": [0, 1], "pose": np.zeros((2, 2))}, "pose"),
        ({"step": [0, 1], "pose": [[0, 0, 0], [0, np.nan, 0]]}, "pose[1]"),
        ({"step": [0, 1], "pose": np.zeros((2, 3)), "kind": [0, 2]}, "kind[1]"),
    ],
)
def test_bad_feature_logs_name_the_field(tmp_path, arrays: dict, field: str) -> None:
    from graphloc.sensing.calibration import load_feature_log

    full = {
        "step": [0, 1],
        "pose": np.zeros((2, 3)),
        "kind": [0, 0],
        "z": np.ones((2, 2)),
        "covariance": np.tile(np.eye(2), (2, 1, 1)),
    }
    full.update(arrays)
    if "step" not in arrays and field == "step":
        del full["step"]
    np.savez(tmp_path / "bad.npz", **full)
    with pytest.raises(GraphlocError) as err:
        load_feature_log(tmp_path / "bad.npz")
    assert err.value.field == field
    assert "bad.npz" in str(err.value)


def test_unreadable_feature_logs(tmp_path) -> None:
    from graphloc.sensing.calibration import load_feature_log

    with pytest.raises(GraphlocError, match="no such file"):
        load_feature_log(tmp_path / "missing.npz")
    (tmp_path / "junk.npz").write_text("not a zip")
    with pytest.raises(GraphlocError) as err:
        load_feature_log(tmp_path / "junk.npz")
    assert "junk.npz" in str(err.value)
