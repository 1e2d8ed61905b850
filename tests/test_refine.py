"""Estimators that refine the map: the corner factor on two lines, the map prior, the
refined map file and the map block."""

from __future__ import annotations

import dataclasses
import json
import math

import gtsam
import numpy as np
import pytest

from factors.corner_factors import corner_from_lines, corner_on_lines_factor
from graphloc import estimators
from graphloc.comparison import comparison_names
from graphloc.config import EstimatorsConfig
from graphloc.estimators.refine import (
    DEFAULT_MAP_SIGMA_RHO_M,
    cramer_rao_bound_refine,
    map_prior_sigmas,
    midpoint_sigmas,
    prior_covariances,
)
from graphloc.evaluation.map_accuracy import wall_errors
from graphloc.runner import localize_many, run, simulate
from graphloc.world.as_built import WorldConfig
from graphloc.world.map_io import load_map
from graphloc.world.scenario import bundled_datasets_dir, load_scenario

DATA = bundled_datasets_dir()


@pytest.fixture(scope="module")
def office_asbuilt():
    return load_scenario(DATA / "scenarios" / "office_asbuilt.toml")


@pytest.fixture(scope="module")
def asbuilt_run(office_asbuilt):
    return run(office_asbuilt, "batch_refine", record=False)


def test_the_corner_is_the_intersection_of_the_two_lines():
    l1, l2 = np.array([0.3, 2.0]), np.array([1.9, 1.5])
    p, _, _ = corner_from_lines(l1, l2)
    for a, r in (l1, l2):
        assert p @ [math.cos(a), math.sin(a)] == pytest.approx(r, abs=1e-12)
    with pytest.raises(ValueError, match="parallel"):
        corner_from_lines(l1, np.array([0.3 + 1e-3, 3.0]))


def test_the_corner_factor_jacobians_match_finite_differences():
    pk, k1, k2 = gtsam.symbol("x", 0), gtsam.symbol("l", 1), gtsam.symbol("l", 2)
    f = corner_on_lines_factor(pk, k1, k2, np.array([1.0, 0.5]), gtsam.noiseModel.Unit.Create(2))
    values = gtsam.Values()
    values.insert(pk, gtsam.Pose2(0.4, -0.2, 0.3))
    values.insert(k1, np.array([0.3, 2.0]))
    values.insert(k2, np.array([1.9, 1.5]))
    lin = f.linearize(values)
    A, _ = lin.jacobian()
    eps = 1e-6
    numeric = np.zeros((2, 7))
    for col in range(7):
        plus, minus = gtsam.Values(values), gtsam.Values(values)
        if col < 3:
            d = np.zeros(3)
            d[col] = eps
            plus.update(pk, values.atPose2(pk).retract(d))
            minus.update(pk, values.atPose2(pk).retract(-d))
        else:
            key = k1 if col < 5 else k2
            d = np.zeros(2)
            d[(col - 3) % 2] = eps
            plus.update(key, values.atPoint2(key) + d)
            minus.update(key, values.atPoint2(key) - d)
        numeric[:, col] = (f.unwhitenedError(plus) - f.unwhitenedError(minus)) / (2 * eps)
    np.testing.assert_allclose(A, numeric, atol=1e-6)


def test_the_prior_settings_override_the_file_which_overrides_the_default(tmp_path):
    plan = load_map(DATA / "maps" / "office_plan.toml")
    given = load_map(DATA / "maps" / "office.toml")
    known = EstimatorsConfig()
    assert np.allclose(map_prior_sigmas(plan, known), [math.radians(0.5), 0.03])
    assert np.allclose(map_prior_sigmas(given, known)[:, 1], DEFAULT_MAP_SIGMA_RHO_M)
    cfg = EstimatorsConfig(map_sigma_alpha_deg=2.0, map_sigma_rho_m=0.1)
    assert np.allclose(map_prior_sigmas(plan, cfg), [math.radians(2.0), 0.1])
    text = (DATA / "maps" / "office_plan.toml").read_text()
    one = text.replace("end = [6.0, 0.0]", "end = [6.0, 0.0]\nsigma_rho_m = 0.2", 1)
    (tmp_path / "m.toml").write_text(one)
    sig = map_prior_sigmas(load_map(tmp_path / "m.toml"), known)
    assert sig[0, 1] == 0.2 and sig[0, 0] == pytest.approx(math.radians(0.5))
    assert np.allclose(sig[1:, 1], 0.03)


def test_the_known_map_estimators_ignore_the_files_sigma(office_asbuilt):
    """The plan map states its accuracy; batch on it equals batch on the bare map."""
    bare = office_asbuilt.with_overrides(world_map=load_map(DATA / "maps" / "office.toml"))
    sim_plan, sim_bare = simulate(office_asbuilt, seed=3), simulate(bare, seed=3)
    a = localize_many(sim_plan, ["batch"])["batch"]
    b = localize_many(sim_bare, ["batch"])["batch"]
    assert np.array_equal(a.poses, b.poses)
    assert a.map_lines is None


def test_the_refined_map_is_a_map_with_sigmas_and_unseen_walls_marked(asbuilt_run, tmp_path):
    files = asbuilt_run.write(tmp_path, timing=False)
    refined = load_map(files["refined_map.toml"])
    loc = asbuilt_run.localizations["batch_refine"]
    seen = loc.map_sightings > 0
    text = files["refined_map.toml"].read_text()
    assert text.count("seen = false") == int(np.sum(~seen))
    given = asbuilt_run.run.scenario.world_map
    # Unseen walls keep their lines (an end joined to a refined wall moves along them).
    np.testing.assert_allclose(refined.lines[~seen], given.lines[~seen], atol=1e-9)
    # Seen walls: their σ is the marginal, below the prior.
    assert np.all(refined.line_sigma[seen, 1] < 0.03)
    assert len(refined.corners) == len(given.corners)


def test_the_map_block_and_the_refined_walls_beat_the_given_map(asbuilt_run, tmp_path):
    doc = json.loads(asbuilt_run.write(tmp_path, timing=False)["summary.json"].read_text())
    block = doc["map"]
    assert block["walls"] == 88 and 0 < block["walls_seen"] <= 88
    given = block["given_error"]["normal_m"]["median"]
    assert block["refined_error"]["batch_refine"]["normal_m"]["median"] < given


def test_no_map_block_when_the_world_is_the_map(office_asbuilt, tmp_path):
    res = run(office_asbuilt.with_overrides(world=WorldConfig()), "batch_refine", record=False)
    doc = json.loads(res.write(tmp_path, timing=False)["summary.json"].read_text())
    assert "map" not in doc


def test_wall_error_is_the_larger_distance_at_the_true_ends():
    # True wall from (0, 1) to (4, 1): line α = 90°, ρ = 1. Estimate: turned and shifted.
    est = np.array([[math.pi / 2 + 0.01, 1.02]])
    normal, angle = wall_errors(
        est, np.array([[0.0, 1.0]]), np.array([[4.0, 1.0]]), np.array([math.pi / 2])
    )
    n = np.array([math.cos(est[0, 0]), math.sin(est[0, 0])])
    expected = max(abs(n @ [0, 1] - 1.02), abs(n @ [4, 1] - 1.02))
    assert normal[0] == pytest.approx(expected)
    assert angle[0] == pytest.approx(math.degrees(0.01))
    # A line given with the opposite normal is the same direction.
    _, angle_flip = wall_errors(
        np.array([[-math.pi / 2, -1.0]]), np.zeros((1, 2)), np.ones((1, 2)), np.array([math.pi / 2])
    )
    assert angle_flip[0] == pytest.approx(0.0, abs=1e-9)


def test_compare_runs_the_refining_estimators_only_when_the_map_is_uncertain(office_asbuilt):
    corridor = load_scenario(DATA / "scenarios" / "corridor.toml")
    assert not set(comparison_names(corridor)) & set(estimators.REFINING_NAMES)
    assert set(estimators.REFINING_NAMES) <= set(comparison_names(office_asbuilt))


def test_the_refining_bound_counts_the_map_prior(office_asbuilt):
    """With the walls uncertain, the bound on the poses is looser than the known map's."""
    from graphloc.estimators.batch import cramer_rao_bound

    sim = simulate(office_asbuilt, seed=1)
    sc = office_asbuilt
    args = (sim.steps, sim.poses_true, sc.estimators.initial_covariance, sc.sonar)
    known = cramer_rao_bound(sc.world_map, sc.estimators, *args)
    refined = cramer_rao_bound_refine(sc.world_map, sc.estimators, *args)
    tr = lambda P: np.trace(P[:, :2, :2], axis1=1, axis2=2)  # noqa: E731
    assert np.all(tr(refined) >= tr(known) - 1e-12)
    tighter = dataclasses.replace(sc.estimators, map_sigma_alpha_deg=0.05, map_sigma_rho_m=0.003)
    assert np.mean(tr(cramer_rao_bound_refine(sc.world_map, tighter, *args))) < np.mean(tr(refined))


def test_ekf_refine_with_a_map_known_to_a_micrometre_is_the_ekf(office_asbuilt):
    sim = simulate(office_asbuilt.with_overrides(world=WorldConfig()), seed=2)
    tight = EstimatorsConfig(map_sigma_alpha_deg=1e-4, map_sigma_rho_m=1e-6)
    ekf = localize_many(sim, ["ekf"], config=EstimatorsConfig())["ekf"]
    slam = localize_many(sim, ["ekf_refine"], config=tight)["ekf_refine"]
    np.testing.assert_allclose(slam.poses[:, :2], ekf.poses[:, :2], atol=1e-4)


def test_ekf_refine_learns_the_walls_it_sees(office_asbuilt):
    loc = localize_many(simulate(office_asbuilt, seed=4), ["ekf_refine"])["ekf_refine"]
    seen = loc.map_sightings > 0
    assert seen.any() and not seen.all()
    prior = prior_covariances(
        office_asbuilt.world_map, map_prior_sigmas(office_asbuilt.world_map, EstimatorsConfig())
    )
    cov = loc.map_line_covariances
    assert np.all(np.linalg.det(cov[seen]) < np.linalg.det(prior[seen]))
    np.testing.assert_array_equal(cov[~seen], prior[~seen])


def test_the_prior_is_sigma_about_the_midpoint_and_round_trips():
    """A wall turned about its midpoint: ρ of its line moves by (m · midpoint) δα."""
    from graphloc.world.linemap import LineMap

    wall = LineMap.from_segments("w", [[[10.0, 1.0], [14.0, 1.0]]])  # α = 90°, midpoint x = 12
    C = prior_covariances(wall, np.array([[0.01, 0.03]]))[0]
    s = -12.0  # m = [−sin α, cos α] = [−1, 0]
    np.testing.assert_allclose(C, [[1e-4, s * 1e-4], [s * 1e-4, 0.03**2 + s**2 * 1e-4]])
    np.testing.assert_allclose(midpoint_sigmas(wall, C[None]), [[0.01, 0.03]])
