"""The stacked factor of a step's measurements of line variables (factors.line_variable_factors).

Its Jacobians are the numerical derivatives of its whitened error, and it linearizes to the
sum of the single factors (``pose_line_factor``, ``corner_on_lines_factor``) with Gaussian
or robust noise models: the same Hessian and gradient.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest
from gtsam.utils.numerical_derivative import numericalDerivative21, numericalDerivative22

from factors.corner_factors import corner_from_lines, corner_on_lines_factor
from factors.line_factors import kernel_weights, pose_line_factor, sqrt_information
from factors.line_variable_factors import (
    compiled_line_variable_error,
    corners_from_lines,
    stacked_line_variable_error,
    stacked_line_variable_factor,
)
from graphloc.native import COMPILED

X = gtsam.symbol("x", 0)
KEYS = [gtsam.symbol("l", j) for j in range(4)]
LINES = np.array([[0.1, 3.0], [1.7, 2.0], [np.pi - 0.2, 4.0], [-1.5, 1.0]])
#: Which line each wall measurement sees (one twice), and each corner's two lines.
LINE_INDEX = np.array([0, 1, 2, 3, 1], dtype=np.int64)
CORNER_INDEX = np.array([[0, 1], [2, 3], [1, 2]], dtype=np.int64)


def _case(seed: int) -> dict:
    rng = np.random.default_rng(seed)
    pose = gtsam.Pose2(*rng.normal(scale=[0.5, 0.5, 0.6]))
    lines = LINES + rng.normal(scale=[0.02, 0.05], size=LINES.shape)
    z = rng.normal(scale=[0.3, 0.4], size=(len(LINE_INDEX), 2)) + np.array([0.0, 2.0])
    zc = rng.normal(scale=1.0, size=(len(CORNER_INDEX), 2))
    cov = np.array([np.diag([0.01, 0.02]) + 0.003 for _ in LINE_INDEX])
    covc = np.array([np.diag([0.02, 0.03]) + 0.005 * i for i in range(len(CORNER_INDEX))])
    return {"pose": pose, "lines": lines, "z": z, "zc": zc, "cov": cov, "covc": covc}


def _values(pose: gtsam.Pose2, lines: np.ndarray) -> gtsam.Values:
    v = gtsam.Values()
    v.insert(X, pose)
    for key, line in zip(KEYS, lines, strict=True):
        v.insert(key, np.asarray(line, dtype=float))
    return v


def _noise(cov: np.ndarray, kernel: str) -> gtsam.noiseModel.Base:
    gauss = gtsam.noiseModel.Gaussian.Covariance(cov)
    if kernel == "none":
        return gauss
    make = (
        gtsam.noiseModel.mEstimator.Huber
        if kernel == "huber"
        else gtsam.noiseModel.mEstimator.Cauchy
    )
    return gtsam.noiseModel.Robust.Create(make.Create(1.0), gauss)


def test_corners_from_lines_stack_the_single_intersections() -> None:
    c = _case(0)
    l1, l2 = c["lines"][CORNER_INDEX[:, 0]], c["lines"][CORNER_INDEX[:, 1]]
    p, J1, J2, valid = corners_from_lines(l1, l2)
    assert valid.all()
    for i in range(len(l1)):
        p_i, J1_i, J2_i = corner_from_lines(l1[i], l2[i])
        np.testing.assert_allclose(p[i], p_i, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(J1[i], J1_i, rtol=1e-12, atol=1e-12)
        np.testing.assert_allclose(J2[i], J2_i, rtol=1e-12, atol=1e-12)
    parallel = np.array([[0.3, 1.0]])
    assert not corners_from_lines(parallel, parallel + np.array([0.01, 1.0]))[3][0]


@pytest.mark.parametrize("seed", range(5))
def test_jacobians_are_the_numerical_derivatives_of_the_whitened_error(seed: int) -> None:
    c = _case(seed)
    S, Sc = sqrt_information(c["cov"]), sqrt_information(c["covc"])
    fixed = (LINE_INDEX, c["z"], S, CORNER_INDEX, c["zc"], Sc)
    pose_xyt = lambda p: np.array([p.x(), p.y(), p.theta()])  # noqa: E731
    _, H_pose, H_lines = stacked_line_variable_error(pose_xyt(c["pose"]), c["lines"], *fixed)
    for j in range(len(KEYS)):

        def f(p: gtsam.Pose2, line: np.ndarray, j: int = j) -> np.ndarray:
            lines = c["lines"].copy()
            lines[j] = line
            return stacked_line_variable_error(pose_xyt(p), lines, *fixed)[0]

        line_j = np.asarray(c["lines"][j], dtype=float)
        np.testing.assert_allclose(
            H_lines[j], numericalDerivative22(f, c["pose"], line_j, 1e-6), atol=1e-5
        )
        if j == 0:
            num = numericalDerivative21(f, c["pose"], line_j, 1e-6)
            np.testing.assert_allclose(H_pose, num, atol=1e-5)


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy"])
@pytest.mark.parametrize("seed", range(3))
def test_stacked_factor_linearizes_to_the_sum_of_the_single_factors(kernel: str, seed: int) -> None:
    c = _case(seed)
    values = _values(c["pose"], c["lines"])
    singles, stacked = gtsam.NonlinearFactorGraph(), gtsam.NonlinearFactorGraph()
    for i, j in enumerate(LINE_INDEX):
        singles.add(pose_line_factor(X, KEYS[j], c["z"][i], _noise(c["cov"][i], kernel)))
    for i, (a, b) in enumerate(CORNER_INDEX):
        noise = _noise(c["covc"][i], kernel)
        singles.add(corner_on_lines_factor(X, KEYS[a], KEYS[b], c["zc"][i], noise))
    corner_keys = [[KEYS[a], KEYS[b]] for a, b in CORNER_INDEX]
    line_keys = [KEYS[j] for j in LINE_INDEX]
    factor = stacked_line_variable_factor(
        X, line_keys, c["z"], c["cov"], corner_keys, c["zc"], c["covc"], kernel, 1.0
    )
    stacked.add(factor)
    assert list(factor.keys()) == [X, *KEYS]
    order = gtsam.Ordering()
    for key in (X, *KEYS):
        order.push_back(key)
    A1, b1 = singles.linearize(values).hessian(order)
    A2, b2 = stacked.linearize(values).hessian(order)
    np.testing.assert_allclose(A2, A1, rtol=1e-10, atol=1e-10 * np.abs(A1).max())
    np.testing.assert_allclose(b2, b1, rtol=1e-10, atol=1e-10 * np.abs(b1).max())
    # ½‖b‖² of the linearization: the reweighted squared error the solvers read.
    zero = gtsam.VectorValues()
    for key, dim in ((X, 3), *((key, 2) for key in KEYS)):
        zero.insert(key, np.zeros(dim))
    e1, e2 = singles.linearize(values).error(zero), stacked.linearize(values).error(zero)
    assert e2 == pytest.approx(e1, rel=1e-10)
    if kernel != "none":  # the kernels' tails are exercised
        e = stacked_line_variable_error(
            np.array([c["pose"].x(), c["pose"].y(), c["pose"].theta()]),
            c["lines"],
            LINE_INDEX,
            c["z"],
            sqrt_information(c["cov"]),
            CORNER_INDEX,
            c["zc"],
            sqrt_information(c["covc"]),
        )[0]
        assert np.any(kernel_weights(np.linalg.norm(e.reshape(-1, 2), axis=1), kernel, 1.0) < 0.9)


def test_parallel_lines_in_an_iterate_carry_no_information() -> None:
    c = _case(1)
    lines = c["lines"].copy()
    lines[1] = lines[0] + np.array([0.01, 1.0])  # corner 0 joins two nearly parallel lines
    S, Sc = sqrt_information(c["cov"]), sqrt_information(c["covc"])
    xyt = np.array([c["pose"].x(), c["pose"].y(), c["pose"].theta()])
    e, H_pose, H_lines = stacked_line_variable_error(
        xyt, lines, LINE_INDEX, c["z"], S, CORNER_INDEX, c["zc"], Sc
    )
    k = len(LINE_INDEX)
    rows = slice(2 * k, 2 * k + 2)
    assert not e[rows].any() and not H_pose[rows].any() and not H_lines[:, rows].any()
    assert np.all(np.isfinite(e)) and e[: 2 * k].any()


def test_bad_input_is_refused() -> None:
    c = _case(0)
    with pytest.raises(ValueError, match="distinct"):
        stacked_line_variable_factor(
            X,
            [],
            np.zeros((0, 2)),
            np.zeros((0, 2, 2)),
            [[KEYS[0], KEYS[0]]],
            c["zc"][:1],
            c["covc"][:1],
        )
    with pytest.raises(ValueError, match="at least one"):
        stacked_line_variable_factor(
            X,
            [],
            np.zeros((0, 2)),
            np.zeros((0, 2, 2)),
            np.zeros((0, 2)),
            np.zeros((0, 2)),
            np.zeros((0, 2, 2)),
        )
    with pytest.raises(ValueError, match="kernel"):
        stacked_line_variable_factor(
            X,
            KEYS[:1],
            c["z"][:1],
            c["cov"][:1],
            np.zeros((0, 2)),
            np.zeros((0, 2)),
            np.zeros((0, 2, 2)),
            "tukey",
        )


@pytest.mark.skipif(COMPILED is None, reason="no compiled fast path in this install")
@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy"])
@pytest.mark.parametrize("seed", range(4))
def test_compiled_error_equals_the_numpy_reference(kernel: str, seed: int) -> None:
    c = _case(seed)
    lines = c["lines"].copy()
    if seed == 3:
        lines[1] = lines[0] + np.array([0.01, 1.0])  # a corner of parallel lines
    S = np.ascontiguousarray(sqrt_information(c["cov"]))
    Sc = np.ascontiguousarray(sqrt_information(c["covc"]))
    xyt = np.array([c["pose"].x(), c["pose"].y(), c["pose"].theta()])
    for rows, corners in ((LINE_INDEX, CORNER_INDEX), (LINE_INDEX[:0], CORNER_INDEX)):
        args = (xyt, lines, rows, c["z"][: len(rows)], S[: len(rows)], corners, c["zc"], Sc)
        ref = stacked_line_variable_error(*args, kernel=kernel, param=1.0)
        fast = compiled_line_variable_error(*args, kernel=kernel, param=1.0)
        for a, b in zip(fast, ref, strict=True):
            np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
    empty = np.zeros((0, 2), dtype=np.int64)
    args = (xyt, lines, LINE_INDEX, c["z"], S, empty, np.zeros((0, 2)), np.zeros((0, 2, 2)))
    fast, ref = compiled_line_variable_error(*args), stacked_line_variable_error(*args)
    for a, b in zip(fast, ref, strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-12, atol=1e-12 * np.abs(b).max())
