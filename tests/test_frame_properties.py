"""Frame changes compose to the identity: lines, corners, covariances, reclassified features.

World → robot is the measurement model (``predict_line``, ``predict_corner``); robot →
world is written here from its definition: a robot-frame line ``[φ, r]`` is the set of
robot-frame points ``q`` with ``q · n(φ) = r``; a world point is ``p = R(θ) q + t``, so

    α_W = φ + θ,    ρ_W = r + x cos α_W + y sin α_W   (then normalized),

and a robot-frame point maps to the world by ``Pose2.transformFrom``. A line is compared
as the set of points it is, ``[α, ρ] ≡ [α + π, −ρ]``: the two forms differ only in how
the normal is oriented when ρ is near 0.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from factors import (
    normalize_line,
    pose_covariance_to_body,
    pose_covariance_to_world,
    predict_corner,
    predict_line,
    wrap_angle,
)
from graphloc.config import FaultsConfig
from graphloc.measurements import Feature, FeatureKind, StepData
from graphloc.sensing.faults import apply_faults

REPRODUCIBLE = settings(derandomize=True, max_examples=200, deadline=None)

seams = st.sampled_from(
    [math.pi, -math.pi, math.nextafter(math.pi, 0.0), math.nextafter(-math.pi, 0.0), 0.0, -0.0]
)
angles = st.one_of(st.floats(min_value=-20.0, max_value=20.0, allow_nan=False), seams)
coords = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
rhos = st.one_of(
    st.floats(min_value=0.0, max_value=50.0, allow_nan=False), st.sampled_from([0.0, 1e-12])
)
poses = st.builds(lambda x, y, t: gtsam.Pose2(x, y, t), coords, coords, angles)


def line_to_world(pose: gtsam.Pose2, z: np.ndarray) -> np.ndarray:
    """Robot-frame line ``[φ, r]`` seen from ``pose`` as a normalized world line."""
    alpha = z[0] + pose.theta()
    rho = z[1] + pose.x() * math.cos(alpha) + pose.y() * math.sin(alpha)
    return normalize_line(np.array([alpha, rho]))


def line_distance(a: np.ndarray, b: np.ndarray) -> float:
    """How far apart two lines are as point sets (0 for ``[α, ρ]`` and ``[α + π, −ρ]``)."""
    na = np.array([math.cos(a[0]), math.sin(a[0]), a[1]])
    nb = np.array([math.cos(b[0]), math.sin(b[0]), b[1]])
    return float(min(np.abs(na - nb).max(), np.abs(na + nb).max()))


def _scale(pose: gtsam.Pose2, *values: float) -> float:
    return 1e-9 * (1.0 + abs(pose.x()) + abs(pose.y()) + sum(abs(v) for v in values))


@REPRODUCIBLE
@given(poses, angles, rhos)
def test_world_to_robot_then_back_is_the_identity(pose, alpha, rho):
    line_w = normalize_line(np.array([alpha, rho]))
    z, _, _ = predict_line(pose, line_w)
    back = line_to_world(pose, z)
    assert back[1] >= 0.0 and -math.pi < back[0] <= math.pi
    assert line_distance(back, line_w) < _scale(pose, rho)
    if z[1] > 1e-6 and rho > 1e-6:  # away from ρ = 0 the normalized forms agree exactly
        assert abs(wrap_angle(back[0] - line_w[0])) < _scale(pose, rho)
        assert abs(back[1] - line_w[1]) < _scale(pose, rho)


@REPRODUCIBLE
@given(poses, angles, rhos)
def test_robot_to_world_then_back_is_the_identity(pose, phi, r):
    z = normalize_line(np.array([phi, r]))
    z_again, _, _ = predict_line(pose, line_to_world(pose, z))
    assert line_distance(z_again, z) < _scale(pose, r)


@REPRODUCIBLE
@given(poses, angles, rhos, coords)
def test_robot_to_world_moves_the_lines_points_onto_the_world_line(pose, phi, r, t):
    z = np.array([phi, r])
    q = r * np.array([math.cos(phi), math.sin(phi)]) + t * np.array([-math.sin(phi), math.cos(phi)])
    p = pose.transformFrom(q)
    line_w = line_to_world(pose, z)
    residual = p[0] * math.cos(line_w[0]) + p[1] * math.sin(line_w[0]) - line_w[1]
    assert abs(residual) < _scale(pose, r, t)


@REPRODUCIBLE
@given(poses, coords, coords)
def test_corner_world_to_robot_and_back(pose, u, v):
    p_w = np.array([u, v])
    z, _, _ = predict_corner(pose, p_w)
    np.testing.assert_allclose(pose.transformFrom(z), p_w, rtol=0, atol=_scale(pose, u, v))
    # and from the robot frame first
    z_again, _, _ = predict_corner(pose, pose.transformFrom(p_w))
    np.testing.assert_allclose(z_again, p_w, rtol=0, atol=_scale(pose, u, v))
    assert math.isclose(math.hypot(*z), math.hypot(u - pose.x(), v - pose.y()),
                        rel_tol=0, abs_tol=_scale(pose, u, v))  # fmt: skip


@REPRODUCIBLE
@given(poses, angles, st.floats(min_value=0.05, max_value=50.0))
def test_a_walls_foot_point_is_the_closest_point_of_its_world_line(pose, alpha, rho):
    # The point a misclassified wall becomes ([r cos φ, r sin φ], robot frame) is the foot
    # of the perpendicular from the robot onto the world line.
    line_w = normalize_line(np.array([alpha, rho]))
    z, _, _ = predict_line(pose, line_w)
    foot_w = pose.transformFrom(z[1] * np.array([math.cos(z[0]), math.sin(z[0])]))
    n = np.array([math.cos(line_w[0]), math.sin(line_w[0])])
    assert abs(foot_w @ n - line_w[1]) < _scale(pose, rho)
    to_robot = np.array([pose.x(), pose.y()]) - foot_w
    assert abs(to_robot @ np.array([-n[1], n[0]])) < _scale(pose, rho)  # along the normal


@REPRODUCIBLE
@given(angles, st.floats(min_value=0.05, max_value=50.0))
def test_misclassifying_twice_gives_back_the_wall(phi, r):
    z = np.array([wrap_angle(phi), r])
    wall = Feature(FeatureKind.WALL, z, np.diag([0.05**2, 0.03**2]), true_kind=FeatureKind.WALL)
    steps = (StepData(0, None, ()), StepData(1, None, (wall,)))
    flip = FaultsConfig(misclassification_rate=1.0)
    kw = {"sigma_bearing_rad": 0.05, "sigma_range_m": 0.03}
    once, _ = apply_faults(steps, flip, np.random.default_rng(0), **kw)
    twice, _ = apply_faults(once, flip, np.random.default_rng(0), **kw)
    corner, back = once[1].features[0], twice[1].features[0]
    assert corner.kind is FeatureKind.CORNER and back.kind is FeatureKind.WALL
    assert math.isclose(math.hypot(*corner.z), r, rel_tol=1e-12)
    assert abs(wrap_angle(back.z[0] - z[0])) < 1e-12 and math.isclose(back.z[1], r, rel_tol=1e-12)
    np.testing.assert_allclose(back.covariance, wall.covariance)
    # The corner's covariance is the polar one carried through the same map.
    assert np.all(np.linalg.eigvalsh(corner.covariance) > 0)


@REPRODUCIBLE
@given(angles, angles)
def test_wrapped_sum_is_the_composed_rotation(a, b):
    composed = gtsam.Rot2(a).compose(gtsam.Rot2(b)).theta()
    assert abs(wrap_angle(wrap_angle(a) + wrap_angle(b) - composed)) < 1e-12
    assert -math.pi < wrap_angle(wrap_angle(a) + wrap_angle(b)) <= math.pi


@REPRODUCIBLE
@given(angles, st.lists(st.floats(min_value=-1.0, max_value=1.0), min_size=9, max_size=9))
def test_covariance_body_to_world_and_back(theta, entries):
    L = np.array(entries).reshape(3, 3)
    P = L @ L.T + 1e-6 * np.eye(3)
    world = pose_covariance_to_world(theta, P)
    np.testing.assert_allclose(pose_covariance_to_body(theta, world), P, atol=1e-12)
    np.testing.assert_allclose(np.linalg.eigvalsh(world), np.linalg.eigvalsh(P), atol=1e-12)
    assert world[2, 2] == P[2, 2]  # heading variance is frame-free
