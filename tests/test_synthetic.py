"""Synthetic runs are the model plus noise of exactly the covariance they report."""

from __future__ import annotations

import itertools
import math

import gtsam
import numpy as np
import pytest

from factors import predict_corners, predict_lines, wrap_angle
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.measurements import FeatureKind
from graphloc.sensing import synthetic


def _whitened(residuals: np.ndarray, covariances: np.ndarray) -> np.ndarray:
    """``L⁻¹ r`` per row, ``L Lᵀ`` the row's covariance: ``N(0, I)`` if the claim holds."""
    chol = np.linalg.cholesky(covariances)
    return np.linalg.solve(chol, residuals[..., None])[..., 0]


def test_every_wall_of_the_octagon_is_visible_from_every_stop():
    world = synthetic.octagon_map()
    truth = synthetic.octagon_loop_poses(np.arange(200))
    for p in truth:
        assert len(world.visible_walls(p[:2], synthetic.OCTAGON_SONAR.max_range_m)) == 8
    # Consecutive stops are LOOP_STEP_M apart along the circle, heading along it.
    chord = np.hypot(*(truth[1, :2] - truth[0, :2]))
    assert chord == pytest.approx(2 * synthetic.LOOP_RADIUS_M * math.sin(0.1), rel=1e-12)
    assert truth[0, 2] == pytest.approx(math.pi / 2)


def test_octagon_steps_are_the_model_plus_noise_of_the_config_defaults():
    world = synthetic.octagon_map()
    steps = list(synthetic.octagon_loop_steps(400, seed=3))
    assert steps[0].odometry is None and all(s.odometry is not None for s in steps[1:])
    res, odo = [], []
    for prev, s in itertools.pairwise(steps):
        t = s.pose_true
        z, _, _ = predict_lines(t[0], t[1], t[2], world.lines, line_jacobian=False)
        r = np.array([f.z for f in s.features]) - z
        r[:, 0] = wrap_angle(r[:, 0])
        res.append(r)
        u_true = gtsam.Pose2(*prev.pose_true).between(gtsam.Pose2(*t))
        odo.append(s.odometry.pose.localCoordinates(u_true))
    res = np.concatenate(res)
    defaults = SonarConfig()
    np.testing.assert_allclose(
        res.std(axis=0), [defaults.sigma_bearing_rad, defaults.sigma_range_m], rtol=0.05
    )
    np.testing.assert_allclose(
        np.std(odo, axis=0), np.sqrt(np.diag(synthetic.ODOMETRY_COVARIANCE)), rtol=0.1
    )
    # Every feature reports the covariance its noise was drawn with.
    for s in steps:
        for f in s.features:
            np.testing.assert_array_equal(f.covariance, defaults.noise_covariance)


def test_room_run_measures_the_visible_walls_and_corners_with_their_stated_noise():
    world = synthetic.room_map()
    run = synthetic.synthetic_run(300, np.random.default_rng(5), corners=True)
    wall_r, wall_c, corner_r, corner_c = [], [], [], []
    for s, t in zip(run.steps, run.poses_true, strict=True):
        walls = world.visible_walls(t[:2], SonarConfig().max_range_m)
        corners = world.visible_corners(t[:2], SonarConfig().max_range_m)
        kinds = [f.kind for f in s.features]
        assert kinds == [FeatureKind.WALL] * len(walls) + [FeatureKind.CORNER] * len(corners)
        z, _, _ = predict_lines(t[0], t[1], t[2], world.lines[walls], line_jacobian=False)
        zc, _, _ = predict_corners(t[0], t[1], t[2], world.corner_points[corners])
        r = np.array([f.z for f in s.features[: len(walls)]]) - z
        r[:, 0] = wrap_angle(r[:, 0])
        wall_r.append(r)
        wall_c += [f.covariance for f in s.features[: len(walls)]]
        if len(corners):
            corner_r.append(np.array([f.z for f in s.features[len(walls) :]]) - zc)
            corner_c += [f.covariance for f in s.features[len(walls) :]]
    for r, c in ((wall_r, wall_c), (corner_r, corner_c)):
        w = _whitened(np.concatenate(r), np.array(c))
        assert len(w) > 200
        np.testing.assert_allclose(np.cov(w.T), np.eye(2), atol=0.15)
    assert run.initial_covariance.tolist() == EstimatorsConfig().initial_covariance.tolist()


def test_noiseless_runs_are_the_model_exactly_and_a_seed_repeats_a_run():
    exact = synthetic.synthetic_run(20, None, corners=True)
    np.testing.assert_array_equal(exact.pose0, exact.poses_true[0])
    for prev, s in itertools.pairwise(exact.steps):
        u_true = gtsam.Pose2(*prev.pose_true).between(gtsam.Pose2(*s.pose_true))
        assert s.odometry.pose.equals(u_true, 1e-12)
    t = exact.poses_true[0]
    features = synthetic.model_features(synthetic.room_map(), t, None, corners=True)
    assert [f.z.tolist() for f in features] == [f.z.tolist() for f in exact.steps[0].features]
    walls = [f.z for f in features if f.kind == FeatureKind.WALL]
    seen = synthetic.room_map().visible_walls(t[:2], SonarConfig().max_range_m)
    z, _, _ = predict_lines(t[0], t[1], t[2], synthetic.room_map().lines[seen])
    np.testing.assert_array_equal(np.array(walls), z)
    a = synthetic.synthetic_run(20, np.random.default_rng(9), corners=True)
    b = synthetic.synthetic_run(20, np.random.default_rng(9), corners=True)
    np.testing.assert_array_equal(a.pose0, b.pose0)
    for sa, sb in zip(a.steps, b.steps, strict=True):
        assert [f.z.tolist() for f in sa.features] == [f.z.tolist() for f in sb.features]
