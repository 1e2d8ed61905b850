"""The compiled fast paths (graphloc.native) against their Python/NumPy references.

Each kernel must give the reference's result: the same statuses, matches and flags, and
the same numbers to rounding. Seeded samplers cover the edges: headings at ±π, lines
through the robot (ρ ≈ 0), the robot on either side of a wall, invalid features, corners
only, no candidates, an uncertain map.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import gtsam
import numpy as np
import pytest

from factors.line_priors import collapse_line_measurements, line_prior_factors
from factors.lines import predict_lines
from graphloc import native
from graphloc.association.gate import MatchStatus, associate
from graphloc.estimators import kidnap
from graphloc.estimators.kidnap import multipath_candidates
from graphloc.measurements import Feature, FeatureKind, invalid_features, stack_features
from graphloc.sensing.synthetic import octagon_map
from graphloc.world.map_io import load_map

pytestmark = pytest.mark.skipif(not native.available(), reason="the C fast path is not built")

MAPS = Path(__file__).resolve().parents[1] / "datasets" / "maps"
WALL_R = np.diag([math.radians(3.0) ** 2, 0.03**2])


def _maps():
    return [load_map(MAPS / "corridor.toml"), load_map(MAPS / "office.toml"), octagon_map()]


def _random_features(world, rng, xy, th, *, with_bad: bool) -> list[Feature]:
    """Noisy features of the visible walls and corners, plus junk."""
    feats = []
    vis = world.visible_walls(xy, 6.0)
    if len(vis):
        off = rng.normal(0.0, 0.05, 2)
        z, _, _ = predict_lines(
            xy[0] + off[0], xy[1] + off[1], th, world.lines[vis], line_jacobian=False
        )
        for zi in z:
            feats.append(Feature(FeatureKind.WALL, zi + rng.normal(0.0, [0.05, 0.03]), WALL_R))
    for c in world.visible_corners(xy, 6.0)[:3]:
        d = world.corner_points[c] - xy
        zc = np.array(
            [math.cos(th) * d[0] + math.sin(th) * d[1], -math.sin(th) * d[0] + math.cos(th) * d[1]]
        )
        feats.append(Feature(FeatureKind.CORNER, zc + rng.normal(0.0, 0.03, 2), np.eye(2) * 1e-3))
    if with_bad:
        feats.append(Feature(FeatureKind.WALL, np.array([np.nan, 1.0]), WALL_R))
        feats.append(Feature(FeatureKind.CORNER, np.array([1.0, 1.0]), -np.eye(2)))
    rng.shuffle(feats)
    return feats


def _association_cases(n_per_map: int = 150):
    rng = np.random.default_rng(2024)
    for world in _maps():
        lo, hi = np.array(world.bounds[:2]), np.array(world.bounds[2:])
        for k in range(n_per_map):
            xy = lo + rng.random(2) * (hi - lo)
            # Headings at the wrap point every few cases.
            th = (math.pi - 1e-12, -math.pi + 1e-12, rng.uniform(-math.pi, math.pi))[k % 3]
            sig = rng.uniform(0.01, 0.3, 3)
            P = np.diag(sig**2)
            P[0, 1] = P[1, 0] = 0.3 * sig[0] * sig[1]
            feats = _random_features(world, rng, xy, th, with_bad=k % 5 == 0)
            if k % 11 == 0:  # corners only
                feats = [f for f in feats if f.kind is FeatureKind.CORNER]
            kw = {
                "gate_d2": 9.21,
                "ambiguity_margin": 1.0,
                "max_range_m": 6.0,
                "visibility_margin_m": 0.0 if k % 4 == 0 else 0.5,
                "C_line": np.diag([1e-4, 4e-4]) if k % 3 == 0 else None,
            }
            yield world, feats, gtsam.Pose2(xy[0], xy[1], th), P, kw


def _same_association(a, b) -> None:
    np.testing.assert_array_equal(a.status, b.status)
    np.testing.assert_array_equal(a.feature_index, b.feature_index)
    np.testing.assert_array_equal(a.map_index, b.map_index)
    np.testing.assert_array_equal(a.is_wall, b.is_wall)
    np.testing.assert_array_equal(a.stack_rows, b.stack_rows)
    np.testing.assert_allclose(a.d2, b.d2, rtol=1e-10, atol=1e-12)
    np.testing.assert_allclose(a.nearest_d2, b.nearest_d2, rtol=1e-10, atol=1e-12)


def test_associate_kernel_equals_numpy_reference():
    n_cases = n_matched = n_ambiguous = 0
    for world, feats, pose, P, kw in _association_cases():
        ref = associate(feats, pose, P, world, backend="numpy", **kw)
        fast = associate(feats, pose, P, world, backend="c", **kw)
        _same_association(ref, fast)
        n_cases += 1
        n_matched += ref.n_accepted
        n_ambiguous += ref.n_ambiguous
    # The sampler must exercise the interesting outcomes, not only empty ones.
    assert n_cases == 450 and n_matched > 1000 and n_ambiguous > 0


def test_associate_kernel_without_candidates_or_features():
    world = octagon_map()
    far = gtsam.Pose2(100.0, 100.0, 0.3)  # outside the room: nothing in reach
    feats = [Feature(FeatureKind.WALL, np.array([0.1, 2.0]), WALL_R)]
    kw = {"gate_d2": 9.21, "ambiguity_margin": 1.0, "max_range_m": 6.0, "visibility_margin_m": 0.5}
    for features in (feats, []):
        ref = associate(features, far, np.eye(3) * 1e-2, world, backend="numpy", **kw)
        fast = associate(features, far, np.eye(3) * 1e-2, world, backend="c", **kw)
        _same_association(ref, fast)
    assert fast.status.tolist() == [] or fast.status.tolist() == [MatchStatus.GATED]


def test_associate_backend_argument_is_checked():
    world = octagon_map()
    with pytest.raises(ValueError, match="backend must be"):
        associate([], gtsam.Pose2(), np.eye(3), world, gate_d2=9.21, ambiguity_margin=1.0,
                  max_range_m=6.0, visibility_margin_m=0.5, backend="fortran")  # fmt: skip


def test_kernel_refuses_buffers_of_the_wrong_size():
    stack = stack_features([Feature(FeatureKind.WALL, np.array([0.1, 2.0]), WALL_R)])
    with pytest.raises(ValueError, match="R has"):
        native.COMPILED.check_features(stack.z, np.zeros(3), np.empty(1, dtype=bool))
    with pytest.raises(ValueError, match=r"(lines|z) has"):
        native.COMPILED.collapse_lines(0.0, 0.0, np.zeros(4), np.zeros(2), np.zeros(4))


def test_check_features_kernel_equals_reference():
    rng = np.random.default_rng(7)
    n = 400
    z = rng.normal(0.0, 2.0, (n, 2))
    R = np.empty((n, 2, 2))
    for i in range(n):
        A = rng.normal(0.0, 0.1, (2, 2))
        R[i] = A @ A.T + np.eye(2) * rng.choice([0.0, 1e-6, -1e-3])
    # Edges: non-finite entries, asymmetry just inside and outside the tolerance, zeros.
    z[::37, 0] = np.nan
    z[5::41, 1] = np.inf
    R[3::29, 0, 1] += 1e-3
    R[7::31, 1, 0] += 1e-12
    R[11::43] = 0.0
    R[13::47, 1, 1] = np.nan
    expected = invalid_features(z, R)
    got = np.empty(n, dtype=bool)
    native.COMPILED.check_features(np.ascontiguousarray(z), np.ascontiguousarray(R), got)
    np.testing.assert_array_equal(got, expected)
    assert 0 < expected.sum() < n


def test_multipath_kernel_equals_reference(monkeypatch):
    rng = np.random.default_rng(11)
    n_ghosts = 0
    for trial in range(300):
        n = int(rng.integers(0, 10))
        feats = []
        for _ in range(n):
            kind = FeatureKind.WALL if rng.random() < 0.8 else FeatureKind.CORNER
            # Bearings clustered, some across ±π, so that ghosts occur.
            centre = float(rng.choice([0.3, math.pi - 0.01, -math.pi + 0.01]))
            phi = centre + rng.normal(0.0, 0.05)
            cov = WALL_R if rng.random() < 0.9 else np.diag([-1.0, 1.0])
            feats.append(Feature(kind, np.array([phi, rng.uniform(0.5, 4.0)]), cov))
        stack = stack_features(feats)
        fast = multipath_candidates(stack)
        monkeypatch.setattr(kidnap, "COMPILED", None)
        ref = multipath_candidates(stack)
        monkeypatch.undo()
        np.testing.assert_array_equal(fast, ref, err_msg=f"trial {trial}")
        n_ghosts += int(ref.sum())
    assert n_ghosts > 50  # the sampler makes ghosts, across ±π too


def _line_cases():
    rng = np.random.default_rng(5)
    world = load_map(MAPS / "corridor.toml")
    for k in range(200):
        n = int(rng.integers(1, 9))
        idx = rng.choice(len(world.lines), n, replace=False)
        xy = rng.uniform([-2.0, -2.0], [3.0, 80.0])
        th = (math.pi - 1e-9, rng.uniform(-math.pi, math.pi))[k % 2]
        z, _, _ = predict_lines(xy[0], xy[1], th, world.lines[idx], line_jacobian=False)
        z = z + rng.normal(0.0, [0.05, 0.03], z.shape)
        var = rng.uniform(1e-4, 1e-2, (n, 2))
        cov = np.zeros((n, 2, 2))
        cov[:, 0, 0], cov[:, 1, 1] = var[:, 0], var[:, 1]
        yield world.lines[idx], z, cov, gtsam.Pose2(xy[0], xy[1], th)


def test_collapse_lines_kernel_equals_reference():
    for lines, z, cov, pose in _line_cases():
        ref = collapse_line_measurements(lines, z, cov, pose)
        fast = native.COMPILED.collapse_lines(pose.x(), pose.y(), lines, z, cov)
        np.testing.assert_allclose(fast[:5], ref[:5], rtol=1e-12, atol=1e-9)
        # The mean heading may sit on either side of ±π; compare it wrapped.
        d = (fast[5] - ref.theta_rad + math.pi) % (2 * math.pi) - math.pi
        assert abs(d) < 1e-12
        assert fast[6] == pytest.approx(ref.w_sum, rel=1e-14)


def test_collapse_lines_kernel_refuses_what_the_reference_refuses():
    lines, z = np.array([[0.0, 2.0]]), np.array([[0.1, 1.9]])
    for cov in (np.array([[[1e-3, 1e-5], [1e-5, 1e-3]]]), np.array([[[1e-3, 0.0], [0.0, 0.0]]])):
        with pytest.raises(ValueError, match="diagonal covariances with positive variances"):
            line_prior_factors(1, lines, z, cov, np.zeros(3))
        with pytest.raises(ValueError, match="diagonal covariances with positive variances"):
            native.COMPILED.collapse_lines(0.0, 0.0, lines, z, cov)


def _run_corridor(tmp_path: Path, estimator: str, pure: bool) -> tuple[np.ndarray, dict]:
    out = tmp_path / f"{estimator}-{'pure' if pure else 'native'}"
    env = {**os.environ, "GRAPHLOC_PURE_PYTHON": "1" if pure else "0"}
    scenario = MAPS.parent / "scenarios" / "corridor.toml"
    cmd = [sys.executable, "-m", "graphloc.cli", "run", str(scenario), "--estimator", estimator]
    cmd += ["--no-rerun", "--no-timing", "--quiet", "--out", str(out)]
    subprocess.run(cmd, check=True, env=env, capture_output=True, timeout=300)
    tum = np.loadtxt(out / f"{estimator}.tum", comments="#")
    return tum, json.loads((out / "summary.json").read_text())


@pytest.mark.parametrize("estimator", ["isam2", "ekf", "fixed_lag"])
def test_a_whole_run_is_the_same_with_the_python_references(tmp_path, estimator):
    # GRAPHLOC_PURE_PYTHON=1 swaps every compiled path for its reference: the paper
    # corridor, end to end, must give the same trajectory and the same feature counts.
    fast, fast_summary = _run_corridor(tmp_path, estimator, pure=False)
    ref, ref_summary = _run_corridor(tmp_path, estimator, pure=True)
    np.testing.assert_allclose(fast, ref, rtol=0, atol=1e-8)
    assert fast_summary["features"] == ref_summary["features"]
    assert fast_summary["estimators"].keys() == ref_summary["estimators"].keys()


def test_a_stale_build_is_not_used(monkeypatch):
    monkeypatch.setattr(native.COMPILED, "API_VERSION", native.API_VERSION + 1)
    with pytest.warns(RuntimeWarning, match="stale"):
        assert native._load() is None
    monkeypatch.setenv("GRAPHLOC_PURE_PYTHON", "1")
    assert native._load() is None
