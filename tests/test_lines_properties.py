"""Properties of the line representation: wrapping, normalization, world → robot transform."""

from __future__ import annotations

import math

import gtsam
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from factors import normalize_line, predict_line, wrap_angle

# Derandomized: the same examples on every run and machine, so CI failures reproduce.
REPRODUCIBLE = settings(derandomize=True, max_examples=200, deadline=None)

angles = st.floats(min_value=-1e4, max_value=1e4, allow_nan=False)
edge_angles = st.sampled_from(
    [
        math.pi,
        -math.pi,
        math.nextafter(math.pi, 4.0),
        math.nextafter(math.pi, 0.0),
        math.nextafter(-math.pi, -4.0),
        math.nextafter(-math.pi, 0.0),
        0.0,
        -0.0,
        1e-300,
        3 * math.pi,
        -3 * math.pi,
        2 * math.pi,
        1e4 * math.pi,
    ]
)
any_angle = st.one_of(angles, edge_angles)
coords = st.floats(min_value=-50.0, max_value=50.0, allow_nan=False)
rhos = st.one_of(
    st.floats(min_value=-50.0, max_value=50.0, allow_nan=False),
    st.sampled_from([0.0, 1e-12, -1e-12]),
)


@REPRODUCIBLE
@given(any_angle)
def test_wrap_angle_scalar_in_range_and_idempotent(a: float) -> None:
    w = wrap_angle(a)
    assert isinstance(w, float)
    assert -math.pi < w <= math.pi
    assert wrap_angle(w) == w
    # Same direction: a differs from w by a multiple of 2π (up to rounding of large a).
    assert abs(math.remainder(a - w, 2 * math.pi)) < 1e-9 * max(1.0, abs(a))


@REPRODUCIBLE
@given(st.lists(any_angle, min_size=1, max_size=20))
def test_wrap_angle_array_matches_scalar(values: list[float]) -> None:
    a = np.array(values)
    w = wrap_angle(a)
    assert isinstance(w, np.ndarray) and w.shape == a.shape
    assert np.all((w > -math.pi) & (w <= math.pi))
    np.testing.assert_array_equal(wrap_angle(w), w)
    np.testing.assert_array_equal(w, [wrap_angle(v) for v in values])


def _on_line(line: np.ndarray, t: float) -> np.ndarray:
    a, r = line
    return r * np.array([math.cos(a), math.sin(a)]) + t * np.array([-math.sin(a), math.cos(a)])


def _line_eq(line: np.ndarray, p: np.ndarray) -> float:
    return p[0] * math.cos(line[0]) + p[1] * math.sin(line[0]) - line[1]


@REPRODUCIBLE
@given(any_angle, rhos, st.lists(coords, min_size=1, max_size=5))
def test_normalize_line_idempotent_and_preserves_points(a: float, r: float, ts) -> None:
    line = np.array([a, r])
    n = normalize_line(line)
    assert n[1] >= 0.0 and -math.pi < n[0] <= math.pi
    np.testing.assert_array_equal(normalize_line(n), n)
    for t in ts:
        p = _on_line(line, t)
        assert abs(_line_eq(line, p)) < 1e-9 * (1 + abs(t) + abs(r))
        assert abs(_line_eq(n, p)) < 1e-9 * (1 + abs(t) + abs(r))


@REPRODUCIBLE
@given(st.lists(st.tuples(any_angle, rhos), min_size=1, max_size=8))
def test_normalize_line_vectorised_matches_single(lines) -> None:
    arr = np.array(lines, dtype=float)
    np.testing.assert_array_equal(normalize_line(arr), [normalize_line(ln) for ln in arr])


@REPRODUCIBLE
@given(coords, coords, any_angle, any_angle, rhos, coords, coords)
def test_world_to_robot_line_agrees_with_transforming_two_points(x, y, th, a, r, t1, dt) -> None:
    pose = gtsam.Pose2(x, y, th)
    line = np.array([a, r])
    z, _, _ = predict_line(pose, line)
    assert z[1] >= 0.0 and -math.pi < z[0] <= math.pi
    t2 = t1 + 1.0 + abs(dt)
    scale = 1.0 + abs(x) + abs(y) + abs(r) + abs(t1) + abs(t2)
    for t in (t1, t2):
        q = pose.transformTo(_on_line(line, t))
        assert abs(_line_eq(z, q)) < 1e-9 * scale
    # ρ is the distance from the robot to the line through the two points.
    p1, p2 = _on_line(line, t1), _on_line(line, t2)
    d = p2 - p1
    dist = abs(d[0] * (p1[1] - y) - d[1] * (p1[0] - x)) / np.linalg.norm(d)
    assert abs(z[1] - dist) < 1e-9 * scale


def test_wrap_angle_at_float_neighbours_of_the_seams() -> None:
    seams = [n * math.pi for n in range(-41, 42, 2)] + [n * math.pi for n in range(-40, 41, 2)]
    values = []
    for c in seams:
        v = c
        for _ in range(4):
            v = math.nextafter(v, math.inf)
            values.append(v)
        v = c
        for _ in range(4):
            v = math.nextafter(v, -math.inf)
            values.append(v)
        values.append(c)
    a = np.array(values)
    w = wrap_angle(a)
    assert np.all((w > -math.pi) & (w <= math.pi))
    np.testing.assert_array_equal(wrap_angle(w), w)
    np.testing.assert_array_equal(w, [wrap_angle(v) for v in values])
