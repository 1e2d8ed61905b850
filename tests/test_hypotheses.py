"""Pose hypotheses from one sweep: the closed forms and the office map."""

from __future__ import annotations

import numpy as np
import pytest

from factors.lines import predict_lines, wrap_angle
from graphloc.association.hypotheses import pose_log_likelihood, sweep_hypotheses
from graphloc.measurements import Feature, FeatureKind
from graphloc.runner import simulate
from graphloc.world.linemap import LineMap


def _room() -> LineMap:
    # An L-shaped room: no symmetry that maps it onto itself.
    pts = [(0, 0), (8, 0), (8, 3), (3, 3), (3, 6), (0, 6)]
    segs = [(pts[i], pts[(i + 1) % len(pts)]) for i in range(len(pts))]
    return LineMap.from_segments("L", segs)


def _exact_features(world_map: LineMap, pose: np.ndarray) -> list[Feature]:
    walls = world_map.visible_walls(pose[:2], 8.0)
    z, _, _ = predict_lines(*pose, world_map.lines[walls], line_jacobian=False)
    cov = np.diag([0.02**2, 0.02**2])
    out = [Feature(FeatureKind.WALL, zi, cov) for zi in z]
    c, s = np.cos(pose[2]), np.sin(pose[2])
    for k in world_map.visible_corners(pose[:2], 8.0):
        d = world_map.corner_points[k] - pose[:2]
        out.append(
            Feature(FeatureKind.CORNER, np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1]]), cov)
        )
    return out


@pytest.mark.parametrize("pose", [[1.5, 1.2, 0.3], [6.0, 1.5, -2.0], [1.2, 4.5, 2.8]])
def test_exact_sweep_gives_the_pose_first(pose: list[float]) -> None:
    world_map = _room()
    truth = np.array(pose)
    hyp = sweep_hypotheses(_exact_features(world_map, truth), world_map, max_range_m=8.0)
    best = hyp.hypotheses[0].pose_world
    assert np.hypot(*(best[:2] - truth[:2])) < 1e-6
    assert abs(wrap_angle(best[2] - truth[2])) < 1e-6
    assert hyp.hypotheses[0].n_unexplained == 0 and hyp.hypotheses[0].n_missing == 0


def test_wrong_pose_is_less_likely() -> None:
    world_map = _room()
    truth = np.array([1.5, 1.2, 0.3])
    feats = _exact_features(world_map, truth)
    at_truth = pose_log_likelihood(feats, truth, world_map, max_range_m=8.0)
    elsewhere = pose_log_likelihood(feats, np.array([6.0, 1.5, 0.3]), world_map, max_range_m=8.0)
    assert at_truth.log_likelihood > elsewhere.log_likelihood


def test_prior_restricts_the_search() -> None:
    world_map = _room()
    truth = np.array([1.5, 1.2, 0.3])
    far = (np.array([6.0, 4.0, 0.0]), np.diag([0.1, 0.1, 0.01]), 9.0)
    hyp = sweep_hypotheses(_exact_features(world_map, truth), world_map, max_range_m=8.0, prior=far)
    assert all(np.hypot(*(h.pose_world[:2] - truth[:2])) > 1.0 for h in hyp.hypotheses)


def test_office_true_pose_among_hypotheses() -> None:
    run = simulate("office", 1)
    world_map = run.scenario.world_map
    for k in range(10):
        hyp = sweep_hypotheses(
            run.steps[k].features, world_map, max_range_m=run.scenario.sonar.max_range_m
        )
        truth = run.poses_true[k]
        near = [
            np.hypot(*(h.pose_world[:2] - truth[:2])) < 0.5
            and abs(wrap_angle(h.pose_world[2] - truth[2])) < 0.1
            for h in hyp.hypotheses
        ]
        assert any(near), f"step {k}"
        assert 0 < len(hyp.hypotheses) <= 20
        assert abs(hyp.weights.sum() - 1.0) < 1e-12
