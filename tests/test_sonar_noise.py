"""The sonar's error physics, the noise calibration and the paper's model.

Each test holds an equation: the ML fit recovers the simulated σ within its own standard
error, the calibration file round-trips into the features' covariances without touching
the simulated sweeps, the incidence bias is the quadratic it is defined as, the AR(1) has
its coefficient, the Student-t draws keep the variance, and the paper's world-frame EKF
equals the body-frame one exactly in covariance and to second order in the mean.
"""

from __future__ import annotations

import json
import math

import gtsam
import numpy as np
import pytest

import graphloc
from factors.line_factors import sqrt_information, stacked_error_and_jacobian
from graphloc.config import SonarConfig
from graphloc.errors import GraphlocError
from graphloc.estimators.ekf import (
    ekf_predict,
    ekf_predict_world,
    ekf_update,
    ekf_update_world,
    world_rotation,
)
from graphloc.measurements import FeatureKind, OdometryIncrement
from graphloc.runner import resolve_scenario
from graphloc.sensing.calibration import calibrate
from graphloc.sensing.simulation import SurfaceErrors, simulate_run
from graphloc.sensing.sonar import _standard_errors, simulate_scan
from graphloc.world.scenario import bundled_datasets_dir, load_scenario, paper_model
from graphloc.world.sonar_noise import load_sonar_noise


def test_the_fit_recovers_the_simulated_noise_of_walls_and_corners():
    sc = resolve_scenario("corridor").with_overrides(
        sonar={"sigma_bearing_deg": 2.0, "sigma_range_m": 0.05}
    )
    cal = calibrate(sc, trials=4, first_seed=11)
    for fit in (cal.walls, cal.corners):
        # The ML σ of n Gaussian residuals has a relative standard error of 1/√(2n).
        tol = 5.0 / math.sqrt(2 * fit.n_residuals)
        assert abs(fit.sigma_bearing_deg / 2.0 - 1.0) < tol
        assert abs(fit.sigma_range_m / 0.05 - 1.0) < tol


def test_a_calibration_file_sets_the_features_covariances_not_the_sweeps(tmp_path):
    sc = resolve_scenario("corridor")
    cal = calibrate(sc.with_overrides(sonar={"sigma_bearing_deg": 5.0}), trials=1)
    cal.write(tmp_path / "noise.toml")
    noise = load_sonar_noise(tmp_path / "noise.toml")
    assert noise.walls.n == cal.walls.n_residuals
    told = sc.with_overrides(sonar_noise=noise)
    a, b = simulate_run(sc, 5), simulate_run(told, 5)
    w, c = noise.walls, noise.corners
    for sa, sb in zip(a.steps, b.steps, strict=True):
        np.testing.assert_array_equal(sa.scan.range_m, sb.scan.range_m)  # same physics
        for fa, fb in zip(sa.features, sb.features, strict=True):
            np.testing.assert_array_equal(fa.z, fb.z)
            if fb.kind is FeatureKind.WALL:
                expect = np.diag([w.sigma_phi_rad**2, w.sigma_r_m**2])
            else:
                r, phi = math.hypot(*fb.z), math.atan2(fb.z[1], fb.z[0])
                u, v = (
                    np.array([math.cos(phi), math.sin(phi)]),
                    np.array([-math.sin(phi), math.cos(phi)]),
                )
                expect = c.sigma_r_m**2 * np.outer(u, u) + (r * c.sigma_phi_rad) ** 2 * np.outer(
                    v, v
                )
            np.testing.assert_allclose(fb.covariance, expect, rtol=1e-12, atol=1e-15)


def test_config_json_names_the_noise_the_estimators_used(tmp_path):
    (tmp_path / "noise.toml").write_text(
        "schema_version = 1\n[walls]\nsigma_phi_deg = 2.5\nsigma_r_m = 0.02\nn = 50\n"
        "[corners]\nsigma_phi_deg = 3.5\nsigma_r_m = 0.04\nn = 60\n"
    )
    text = (bundled_datasets_dir() / "scenarios" / "corridor.toml").read_text()
    text = text.replace('"../maps/', f'"{bundled_datasets_dir()}/maps/')
    (tmp_path / "s.toml").write_text(text + '\n[estimators]\nsonar_noise = "noise.toml"\n')
    result = graphloc.run(tmp_path / "s.toml", "ekf", seed=3, record=False)
    result.write(tmp_path / "out", timing=False)
    cfg = json.loads((tmp_path / "out" / "config.json").read_text())
    assert cfg["sonar_noise"]["source"] == str(tmp_path / "noise.toml")
    assert cfg["sonar_noise"]["corners"]["sigma_r_m"] == 0.04
    default = graphloc.run("corridor", "ekf", seed=3, record=False)
    default.write(tmp_path / "d", timing=False)
    cfg = json.loads((tmp_path / "d" / "config.json").read_text())
    assert cfg["sonar_noise"]["source"] == "[sonar]"


def test_the_incidence_bias_is_quadratic_in_the_beam_angle():
    sc = resolve_scenario("corridor")
    b = 0.02
    plain = SonarConfig(miss_rate=0.0, spurious_rate=0.0)
    biased = SonarConfig(miss_rate=0.0, spurious_rate=0.0, incidence_bias_m=b)
    pose = np.array([-1.0, 10.0, 0.3])
    s0 = simulate_scan(sc.world_map, pose, plain, np.random.default_rng(4))
    s1 = simulate_scan(sc.world_map, pose, biased, np.random.default_rng(4))
    d = s1.range_m - s0.range_m
    step, gain = plain.bearing_step_rad, (4.0 / plain.beam_width_rad) ** 2
    checked = 0
    for i in range(1, len(d) - 1):
        same = s0.source_index[i - 1 : i + 2]
        kinds = s0.source_kind[i - 1 : i + 2]
        if np.all(same == same[0]) and np.all(kinds == kinds[0]) and same[0] >= 0:
            # b·gain·(θ − c)² over consecutive bearings: constant second difference.
            assert d[i - 1] - 2 * d[i] + d[i + 1] == pytest.approx(2 * b * gain * step**2, abs=1e-9)
            checked += 1
    assert checked > 20


def test_the_surface_error_is_an_ar1_with_its_coefficient():
    a, n = 0.8, 40_000
    cfg = SonarConfig(surface_ar_sigma_m=0.02, surface_ar_coefficient=a)
    surf = SurfaceErrors(n, cfg, np.random.default_rng(1))
    e0, e1 = surf.next_stop(), surf.next_stop()
    r = float(np.corrcoef(e0, e1)[0, 1])
    assert abs(r - a) < 5 * (1 - a**2) / math.sqrt(n)  # the SE of a correlation coefficient
    assert abs(np.std(e1) / 0.02 - 1) < 5 / math.sqrt(2 * n)


def test_the_student_t_errors_keep_unit_variance():
    cfg = SonarConfig(heavy_tail_dof=10.0)
    x = _standard_errors(200_000, cfg, np.random.default_rng(2))
    # Var(x²) = kurtosis − 1 = 3 + 6/(ν − 4) − 1 = 3 for ν = 10.
    assert abs(np.mean(x * x) - 1.0) < 5 * math.sqrt(3 / x.size)
    assert np.mean(x**4) > 3.5  # heavier tails than a normal's 3


def test_the_world_frame_ekf_is_the_body_frame_one_rotated():
    pose = gtsam.Pose2(1.0, 2.0, 2.9)
    P = np.diag([4e-4, 9e-4, 3e-4]) + 1e-5
    u = gtsam.Pose2(1.4, 0.05, 0.04)
    Q = np.diag([1e-4, 2e-4, 5e-5])
    odo = OdometryIncrement(delta=np.array([u.x(), u.y(), u.theta()]), covariance=Q)
    pred, P_b = ekf_predict(pose, P, odo)
    T0 = world_rotation(pose.theta())
    P_w = ekf_predict_world(pose, T0 @ P @ T0.T, u, Q)
    T = world_rotation(pred.theta())
    np.testing.assert_allclose(P_w, T @ P_b @ T.T, rtol=1e-12, atol=1e-15)
    lines = np.array([[0.0, 5.0], [math.pi / 2, 6.0], [2.5, 1.0]])
    z = np.array(
        [[0.02 - pred.theta(), 3.5], [math.pi / 2 - pred.theta() + 0.01, 3.7], [-0.3, 1.2]]
    )
    z[:, 0] = np.arctan2(np.sin(z[:, 0]), np.cos(z[:, 0]))
    cov = np.repeat(np.diag([0.05**2, 0.03**2])[None], 3, axis=0)
    e, H = stacked_error_and_jacobian(
        pred, lines, z, sqrt_information(cov), None, None, None, "none", None
    )
    # The paper's line Jacobian in world coordinates, whitened: [[0, 0, −1], [−cos α, −sin α, 0]].
    H_w = H @ T.T
    for i, (alpha, _) in enumerate(lines):
        np.testing.assert_allclose(H_w[2 * i] * 0.05, [0, 0, -1], atol=1e-12)
        sign = np.sign(H_w[2 * i + 1, 0] * -math.cos(alpha) + H_w[2 * i + 1, 1] * -math.sin(alpha))
        np.testing.assert_allclose(
            H_w[2 * i + 1] * 0.03 * sign, [-math.cos(alpha), -math.sin(alpha), 0], atol=1e-12
        )
    x_b, P_b1 = ekf_update(pred, P_b, e, H)
    x_w, P_w1 = ekf_update_world(pred, P_w, e, H)
    np.testing.assert_allclose(P_w1, T @ P_b1 @ T.T, rtol=1e-9, atol=1e-15)
    delta = pred.localCoordinates(x_b)
    bound = abs(delta[2]) * np.hypot(delta[0], delta[1]) / 2 + 1e-12
    assert math.hypot(x_w.x() - x_b.x(), x_w.y() - x_b.y()) <= bound
    assert x_w.theta() == pytest.approx(x_b.theta(), abs=1e-12)


def test_the_paper_preset_fuses_walls_only_with_eq7_and_the_world_frame():
    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor_paper.toml")
    assert sc.sonar.classifier == "eq7"
    assert not sc.estimators.use_corners and sc.estimators.ekf_frame == "world"
    assert paper_model(resolve_scenario("corridor")).estimators == sc.estimators
    run = simulate_run(sc, 2007)
    loc = graphloc.localize(run, "ekf")
    for step, n_accepted in zip(run.steps, loc.n_accepted, strict=True):
        assert n_accepted <= sum(f.kind is FeatureKind.WALL for f in step.features)
    assert any(f.kind is FeatureKind.CORNER for s in run.steps for f in s.features)
    with pytest.raises(GraphlocError, match="use_corners"):
        sc.with_overrides(estimators={"use_corners": True})


def test_a_comparison_of_the_paper_preset_scores_both_table_1_rows():
    """A scenario with ``preset = "paper"`` gets graphloc's EKF as ``ekf`` beside its own
    (``ekf_paper``): the same two rows, figure for figure, as its plain scenario's."""
    from graphloc.trial import PAPER_ROW, run_trial
    from graphloc.world.scenario import graphloc_model

    plain = resolve_scenario("corridor_short")
    paper = paper_model(plain)
    assert graphloc_model(paper).estimators == plain.estimators
    assert graphloc_model(paper).sonar == plain.sonar

    def rows(sc):
        record = run_trial(sc, 0, sc.seed, names=("odometry", "ekf"))["estimators"]
        timing = ("step_ms", "finish_ms")
        return {k: {f: v for f, v in b.items() if f not in timing} for k, b in record.items()}

    a, b = rows(plain), rows(paper)
    assert list(b) == ["odometry", "ekf", PAPER_ROW]
    assert a == b
    assert a["ekf"]["ate_rmse_m"] != a[PAPER_ROW]["ate_rmse_m"]
