"""Every model Jacobian against GTSAM's numerical derivatives, in GTSAM's Pose2 tangent."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import (
    numericalDerivative11,
    numericalDerivative21,
    numericalDerivative22,
)

from factors import (
    corner_covariance_from_polar,
    corner_covariances_from_polar,
    kernel_weights,
    line_residual,
    pose_covariance_to_body,
    pose_covariance_to_world,
    predict_corner,
    predict_line,
    predict_lines,
    predicted_line_covariance,
    sqrt_information,
    stacked_error_and_jacobian,
    tangent_rotation,
)

ATOL = 1e-7

# Headings at the wrap edges and around zero, plus random ones.
EDGE_THETAS = [0.0, 1e-9, -1e-9, math.pi - 1e-9, -math.pi + 1e-9, math.pi, 0.5 * math.pi]


def _poses(seed: int, n: int = 12) -> list[gtsam.Pose2]:
    rng = np.random.default_rng(seed)
    thetas = EDGE_THETAS + list(rng.uniform(-math.pi, math.pi, n - len(EDGE_THETAS)))
    return [gtsam.Pose2(*rng.uniform(-5.0, 5.0, 2), th) for th in thetas]


def _lines(seed: int) -> list[np.ndarray]:
    """World lines: ordinary ones, one through the origin (ρ_W ≈ 0), α_W at ±π."""
    rng = np.random.default_rng(seed)
    out = [np.array([rng.uniform(-math.pi, math.pi), rng.uniform(0.0, 8.0)]) for _ in range(4)]
    out += [np.array([0.3, 1e-9]), np.array([math.pi, 2.0]), np.array([-math.pi + 1e-9, 0.5])]
    return out


def _pose_near_line(line: np.ndarray, d_m: float, t_m: float, theta: float) -> gtsam.Pose2:
    """A pose at signed distance d from the world line (either side: across the ρ flip)."""
    a, r = line
    n = np.array([math.cos(a), math.sin(a)])
    foot = r * n + t_m * np.array([-n[1], n[0]])
    p = foot - d_m * n
    return gtsam.Pose2(p[0], p[1], theta)


def _line_cases(seed: int) -> list[tuple[gtsam.Pose2, np.ndarray]]:
    cases = []
    for pose in _poses(seed):
        for line in _lines(seed + 1):
            cases.append((pose, line))
    # Robot close to a line (robot-frame ρ near 0) on both sides, at edge headings.
    for line in _lines(seed + 2):
        for d in (1e-3, -1e-3, 0.7, -0.7):
            for th in (0.0, math.pi - 1e-9, -math.pi + 1e-9):
                cases.append((_pose_near_line(line, d, 1.3, th), line))
    return cases


LINE_CASES = _line_cases(11)


def _line_h(z0: np.ndarray):
    # Differentiate the residual against the nominal prediction: continuous across α = ±π.
    return lambda pose, line: line_residual(predict_line(pose, line)[0], z0)


@pytest.mark.parametrize("case", range(len(LINE_CASES)))
def test_predict_line_jacobians_match_numerical(case: int) -> None:
    pose, line = LINE_CASES[case]
    z0, J_pose, J_line = predict_line(pose, line)
    assert z0[1] >= 0.0 and -math.pi < z0[0] <= math.pi
    h = _line_h(z0)
    np.testing.assert_allclose(J_pose, numericalDerivative21(h, pose, line, 1e-6), atol=ATOL)
    np.testing.assert_allclose(J_line, numericalDerivative22(h, pose, line, 1e-6), atol=ATOL)


def test_rho_row_sign_flips_across_the_line() -> None:
    line = np.array([0.4, 2.0])
    near, far = _pose_near_line(line, 0.5, 0.0, 0.1), _pose_near_line(line, -0.5, 0.0, 0.1)
    z_n, Jp_n, Jl_n = predict_line(near, line)
    z_f, Jp_f, Jl_f = predict_line(far, line)
    np.testing.assert_allclose([z_n[1], z_f[1]], [0.5, 0.5], atol=1e-12)
    # The far side sees the line's normal reversed: α differs by π.
    assert abs(abs(line_residual(z_n, z_f)[0]) - math.pi) < 1e-12
    # Same geometry on both sides: α rows equal, ρ rows opposite.
    np.testing.assert_allclose(Jp_n[0], Jp_f[0])
    np.testing.assert_allclose(Jp_n[1], -Jp_f[1], atol=1e-12)
    assert Jl_n[1, 1] == 1.0 and Jl_f[1, 1] == -1.0


def test_world_frame_jacobian_is_body_jacobian_times_rotation() -> None:
    # Additive world perturbation of [x, y, θ] vs the body tangent: J_world = J_body A(θ)ᵀ.
    for pose, line in LINE_CASES[:40]:
        z0, J_pose, _ = predict_line(pose, line)
        xyt = np.array([pose.x(), pose.y(), pose.theta()])
        h = lambda v, ln, z0=z0: line_residual(predict_line(gtsam.Pose2(*v), ln)[0], z0)  # noqa: E731
        J_world = numericalDerivative21(h, xyt, line, 1e-6)
        np.testing.assert_allclose(J_world, J_pose @ tangent_rotation(pose.theta()).T, atol=ATOL)


def test_covariance_tangent_conversion_round_trip_and_eq5_invariance() -> None:
    rng = np.random.default_rng(5)
    for pose, line in LINE_CASES[:20]:
        M = rng.normal(size=(3, 3))
        P_body = M @ M.T + 1e-3 * np.eye(3)
        th = pose.theta()
        P_world = pose_covariance_to_world(th, P_body)
        np.testing.assert_allclose(pose_covariance_to_body(th, P_world), P_body, atol=1e-12)
        _, J_pose, J_line = predict_line(pose, line)
        J_world = J_pose @ tangent_rotation(th).T
        C_line = np.diag([1e-4, 4e-4])
        expected = J_world @ P_world @ J_world.T + J_line @ C_line @ J_line.T
        np.testing.assert_allclose(
            predicted_line_covariance(J_pose, P_body, J_line, C_line), expected, atol=1e-12
        )


def test_predicted_line_covariance_of_a_stack_equals_each_line() -> None:
    pose = gtsam.Pose2(0.4, -1.0, 2.9)
    lines = np.array(_lines(3))
    z, J_pose, J_line = predict_lines(pose.x(), pose.y(), pose.theta(), lines)
    P = np.diag([0.01, 0.02, 0.003]) + 0.001
    C_lines = np.array([np.diag([1e-4, 2e-4]) * (i + 1) for i in range(len(lines))])
    stacked = predicted_line_covariance(J_pose, P, J_line, C_lines)
    for i, line in enumerate(lines):
        z_i, Jp_i, Jl_i = predict_line(pose, line)
        np.testing.assert_array_equal(z[i], z_i)
        np.testing.assert_allclose(
            stacked[i], predicted_line_covariance(Jp_i, P, Jl_i, C_lines[i]), atol=1e-15
        )


def test_predicted_line_covariance_requires_both_line_terms() -> None:
    with pytest.raises(ValueError, match="J_z_line and C_line"):
        predicted_line_covariance(np.zeros((2, 3)), np.eye(3), J_z_line=np.eye(2))


CORNER_CASES = [
    (pose, pt)
    for pose in _poses(21)
    for pt in (np.array([3.0, -1.0]), np.array([-7.5, 4.2]), np.array([1e-3, 2e-3]))
]


@pytest.mark.parametrize("case", range(len(CORNER_CASES)))
def test_predict_corner_jacobians_match_numerical_and_transform_to(case: int) -> None:
    pose, pt = CORNER_CASES[case]
    z, J_pose, J_point = predict_corner(pose, pt)
    h = lambda p, q: predict_corner(p, q)[0]  # noqa: E731
    np.testing.assert_allclose(J_pose, numericalDerivative21(h, pose, pt, 1e-6), atol=ATOL)
    np.testing.assert_allclose(J_point, numericalDerivative22(h, pose, pt, 1e-6), atol=ATOL)
    H1, H2 = np.zeros((2, 3), order="F"), np.zeros((2, 2), order="F")
    ref = pose.transformTo(pt, H1, H2)
    np.testing.assert_allclose(z, ref, atol=1e-12)
    np.testing.assert_allclose(J_pose, H1, atol=1e-12)
    np.testing.assert_allclose(J_point, H2, atol=1e-12)


def test_corner_covariance_from_polar_is_first_order_propagation() -> None:
    for b, r in [(0.0, 1.0), (math.pi - 1e-9, 3.0), (-2.0, 0.4), (1.2, 7.0)]:
        polar = lambda v: v[1] * np.array([math.cos(v[0]), math.sin(v[0])])  # noqa: E731
        G = numericalDerivative11(polar, np.array([b, r]), 1e-6)
        expected = G @ np.diag([0.05**2, 0.03**2]) @ G.T
        np.testing.assert_allclose(
            corner_covariance_from_polar(b, r, 0.05, 0.03), expected, atol=1e-10
        )


def test_corner_covariances_from_polar_stack_the_single_ones_exactly_symmetric() -> None:
    rng = np.random.default_rng(5)
    b = np.concatenate([rng.uniform(-math.pi, math.pi, 20), [math.pi, -math.pi + 1e-12]])
    r = np.concatenate([rng.uniform(0.05, 8.0, 20), [2.0, 1e-6]])
    stack = corner_covariances_from_polar(b, r, 0.05, 0.03)
    assert stack.shape == (22, 2, 2)
    np.testing.assert_array_equal(stack[:, 0, 1], stack[:, 1, 0])
    for k in range(22):
        np.testing.assert_array_equal(
            stack[k], corner_covariance_from_polar(b[k], r[k], 0.05, 0.03)
        )
        G = np.array(
            [[-r[k] * math.sin(b[k]), math.cos(b[k])], [r[k] * math.cos(b[k]), math.sin(b[k])]]
        )
        np.testing.assert_allclose(
            stack[k], G @ np.diag([0.05**2, 0.03**2]) @ G.T, rtol=1e-12, atol=1e-18
        )
        assert np.linalg.eigvalsh(stack[k]).min() > 0.0


def _stacked_case(seed: int, pose: gtsam.Pose2, noisy: bool):
    rng = np.random.default_rng(seed)
    lines = np.array([[0.1, 3.0], [math.pi / 2, 4.0], [math.pi, 2.5], [-2.0, 6.0], [2.5, 1e-9]])
    z = np.array([predict_line(pose, ln)[0] for ln in lines])
    corners = np.array([[3.0, 4.0], [-2.5, 4.0]])
    zc = np.array([predict_corner(pose, c)[0] for c in corners])
    if noisy:  # large offsets so that some blocks are in the kernels' tails
        z = z + rng.normal(scale=[0.2, 0.3], size=z.shape)
        zc = zc + rng.normal(scale=0.3, size=zc.shape)
    C = np.array([np.diag([0.05**2, 0.03**2]) + 1e-4 * np.ones((2, 2)) for _ in lines])
    Cc = np.array([corner_covariance_from_polar(0.3 * i, 3.0, 0.05, 0.03) for i in range(2)])
    return lines, z, sqrt_information(C), corners, zc, sqrt_information(Cc)


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy"])
def test_stacked_jacobian_is_weighted_numerical_jacobian_of_whitened_error(kernel: str) -> None:
    for i, pose in enumerate(_poses(31, 9)):
        lines, z, S, corners, zc, Sc = _stacked_case(i, pose, noisy=True)
        args = (lines, z, S, corners, zc, Sc)
        e0, H0 = stacked_error_and_jacobian(pose, *args)
        e, H = stacked_error_and_jacobian(pose, *args, kernel=kernel, param=1.0)
        # Unweighted: the exact derivative of the whitened error.
        f = lambda p, a=args: stacked_error_and_jacobian(p, *a)[0]  # noqa: E731
        num = numericalDerivative11(f, pose, 1e-6)
        np.testing.assert_allclose(H0, num, atol=1e-6)
        # Weighted: IRLS weights held fixed, √w_i on each 2-block of e and H.
        w = kernel_weights(np.linalg.norm(e0.reshape(-1, 2), axis=1), kernel, 1.0)
        sw = np.repeat(np.sqrt(w), 2)
        np.testing.assert_allclose(e, sw * e0, atol=1e-12)
        np.testing.assert_allclose(H, sw[:, None] * num, atol=1e-6)
        if kernel != "none":
            assert np.any(w < 0.999)  # the tails are exercised


def test_stacked_accepts_pose_as_array() -> None:
    pose = gtsam.Pose2(1.0, -2.0, 3.0)
    lines, z, S, corners, zc, Sc = _stacked_case(0, pose, noisy=True)
    a = stacked_error_and_jacobian(pose, lines, z, S, corners, zc, Sc)
    b = stacked_error_and_jacobian(np.array([1.0, -2.0, 3.0]), lines, z, S, corners, zc, Sc)
    np.testing.assert_array_equal(a[0], b[0])
    np.testing.assert_array_equal(a[1], b[1])


@pytest.mark.parametrize(
    ("kernel", "make"),
    [
        ("huber", gtsam.noiseModel.mEstimator.Huber.Create),
        ("cauchy", gtsam.noiseModel.mEstimator.Cauchy.Create),
    ],
)
def test_kernel_weights_match_gtsam_mestimators(kernel: str, make) -> None:
    norms = np.array([0.0, 0.1, 0.9, 1.0, 1.345, 2.0, 10.0, 1e3])
    for k in (0.5, 1.345, 2.3849):
        ref = np.array([make(k).weight(n) for n in norms])
        np.testing.assert_allclose(kernel_weights(norms, kernel, k), ref, rtol=1e-12)


def test_sqrt_information_matches_gtsam_gaussian_R() -> None:
    rng = np.random.default_rng(3)
    covs = []
    for _ in range(6):
        M = rng.normal(size=(2, 2))
        covs.append(M @ M.T + 0.01 * np.eye(2))
    S = sqrt_information(np.array(covs))
    for C, R in zip(covs, S, strict=True):
        np.testing.assert_allclose(R, gtsam.noiseModel.Gaussian.Covariance(C).R(), atol=1e-9)
        np.testing.assert_allclose(R.T @ R, np.linalg.inv(C), atol=1e-9)
        assert R[1, 0] == 0.0
