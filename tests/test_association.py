"""Data association: the gate, nearest neighbour, ambiguity rejection, visibility, kinds."""

from __future__ import annotations

import math

import gtsam
import numpy as np
import pytest
from scipy.stats import chi2

from factors.lines import line_residual, predict_line
from graphloc.association.candidates import candidate_walls
from graphloc.association.gate import (
    MatchStatus,
    associate,
    associate_candidates,
    gate_threshold,
)
from graphloc.config import SonarConfig
from graphloc.measurements import Feature, FeatureKind
from graphloc.sensing.synthetic import model_features, room_map
from graphloc.world.linemap import LineMap

MAX_RANGE = SonarConfig().max_range_m
R = SonarConfig().noise_covariance
P = np.diag([0.05**2, 0.05**2, math.radians(2.0) ** 2])


def wall(z):
    return Feature(FeatureKind.WALL, np.asarray(z, dtype=float), R.copy())


def run(features, pose, world, P_pose=P, gate=0.99, margin=1.0, vis_margin=0.3):
    return associate(
        features,
        pose,
        P_pose,
        world,
        gate_d2=gate_threshold(gate),
        ambiguity_margin=margin,
        max_range_m=MAX_RANGE,
        visibility_margin_m=vis_margin,
    )


def walls_only(features, pose, P_pose, lines, candidates, margin):
    """``associate_candidates`` against the given candidate lines, no corners, 99 % gate."""
    return associate_candidates(
        features,
        pose,
        P_pose,
        lines,
        np.asarray(candidates),
        np.zeros((0, 2)),
        np.zeros(0, int),
        gate_d2=gate_threshold(0.99),
        ambiguity_margin=margin,
    )


@pytest.mark.parametrize("p", [0.5, 0.9, 0.99, 0.999])
def test_gate_threshold_is_the_chi2_2_quantile(p):
    assert gate_threshold(p) == pytest.approx(chi2.ppf(p, 2), rel=1e-12)


def test_mahalanobis_distance_uses_eq5_innovation_covariance():
    world = room_map()
    pose = gtsam.Pose2(5.0, 4.0, 0.4)
    h, J, _ = predict_line(pose, world.lines[0])
    z = h + np.array([0.02, -0.04])
    assoc = run([wall(z)], pose, world)
    (m,) = assoc.matches
    assert (m.feature_index, m.map_index, m.kind) == (0, 0, FeatureKind.WALL)
    S = J @ P @ J.T + R
    nu = line_residual(z, h)
    assert m.d2 == pytest.approx(float(nu @ np.linalg.solve(S, nu)), rel=1e-12)
    assert assoc.nearest_d2[0] == pytest.approx(m.d2)


def test_gate_accepts_inside_and_rejects_outside():
    world = room_map()
    pose = gtsam.Pose2(5.0, 4.0, 0.4)
    h, J, _ = predict_line(pose, world.lines[0])
    s_r = math.sqrt((J @ P @ J.T + R)[1, 1])
    # A pure range offset: d² = (Δr / σ)² · (S⁻¹ correction ≥ 1), at 2.5σ inside, 3.5σ out
    near, far = wall(h + np.array([0.0, 2.0 * s_r])), wall(h + np.array([0.0, 4.0 * s_r]))
    assoc = run([near, far], pose, world)
    assert assoc.status.tolist() == [MatchStatus.ACCEPTED, MatchStatus.GATED]
    assert (assoc.n_accepted, assoc.n_gated, assoc.n_ambiguous) == (1, 1, 0)
    assert assoc.nearest_d2[1] > gate_threshold(0.99)
    # A looser gate accepts both
    assert run([near, far], pose, world, gate=0.99999).n_accepted == 2


def test_nearest_neighbour_picks_the_closer_of_two_parallel_lines():
    lines = np.array([[math.pi / 2, 1.0], [math.pi / 2, 1.25]])  # y = 1 and y = 1.25
    pose = gtsam.Pose2(3.0, 3.0, 0.0)
    h1, _, _ = predict_line(pose, lines[1])
    f = wall(h1 + np.array([0.0, 0.01]))
    P_wide = np.diag([0.1**2, 0.1**2, 0.01])
    assoc = walls_only([f], pose, P_wide, lines, [0, 1], margin=0.0)
    assert [m.map_index for m in assoc.matches] == [1]
    # Both in the gate but clearly different: still a confident match with a margin of 1
    assoc = walls_only([f], pose, P_wide, lines, [0, 1], margin=1.0)
    assert assoc.status.tolist() == [MatchStatus.ACCEPTED]


def test_feature_explained_equally_by_two_lines_is_rejected():
    lines = np.array([[math.pi / 2, 1.0], [math.pi / 2, 1.04]])
    pose = gtsam.Pose2(3.0, 3.0, 0.0)
    h0, _, _ = predict_line(pose, lines[0])
    h1, _, _ = predict_line(pose, lines[1])
    f = wall(0.5 * (h0 + h1))  # halfway: both d² equal
    assoc = walls_only([f], pose, P, lines, [0, 1], margin=1.0)
    assert assoc.status.tolist() == [MatchStatus.AMBIGUOUS]
    assert (assoc.n_accepted, assoc.n_ambiguous, assoc.n_gated) == (0, 1, 0)
    # With no margin the nearest neighbour is taken
    assoc = walls_only([f], pose, P, lines, [0, 1], margin=0.0)
    assert assoc.n_accepted == 1


def test_collinear_segments_are_one_candidate_not_an_ambiguity():
    segs = [
        [(1, 1), (5, 1)],
        [(6, 1), (10, 1)],
        [(10, 1), (10, 6)],
        [(10, 6), (1, 6)],
        [(1, 6), (1, 1)],
    ]
    world = LineMap.from_segments("gap", segs)
    pose = gtsam.Pose2(5.5, 3.0, 0.2)  # both bottom segments within the margin
    h, _, _ = predict_line(pose, world.lines[0])
    cand = candidate_walls(world, np.array([5.5, 3.0]), MAX_RANGE, 0.6)
    assert 0 in cand.tolist() and 1 not in cand.tolist()  # one candidate per infinite line
    assoc = run([wall(h)], pose, world, vis_margin=0.6)
    assert [m.map_index for m in assoc.matches] == [0]
    assert 1 in candidate_walls(world, np.array([8.0, 3.0]), MAX_RANGE, 0.6).tolist()
    # Offered both segments, the core would rightly call the feature ambiguous
    both = walls_only([wall(h)], pose, P, world.lines, [0, 1], margin=1.0)
    assert both.status.tolist() == [MatchStatus.AMBIGUOUS]


def test_occluded_wall_is_not_a_candidate():
    # An inner wall at y = 3 hides the outer wall y = 1 from a robot above it.
    segs = [
        [(1, 1), (13, 1)],
        [(13, 1), (13, 9)],
        [(13, 9), (1, 9)],
        [(1, 9), (1, 1)],
        [(4, 3), (10, 3)],
    ]
    world = LineMap.from_segments("occluded", segs)
    pose = gtsam.Pose2(7.0, 5.0, 0.0)
    h, _, _ = predict_line(pose, world.lines[0])
    assert 0 not in candidate_walls(world, np.array([7.0, 5.0]), MAX_RANGE, 0.3).tolist()
    assoc = run([wall(h)], pose, world)
    assert assoc.status.tolist() == [MatchStatus.GATED]


def test_near_miss_wall_within_margin_is_a_candidate():
    segs = [[(1, 1), (5, 1)], [(5, 1), (5, 6)], [(5, 6), (1, 6)], [(1, 6), (1, 1)]]
    world = LineMap.from_segments("box", segs)
    xy = np.array([3.0, 3.0])
    assert 0 in candidate_walls(world, xy, MAX_RANGE, 0.0).tolist()
    short = LineMap.from_segments("short", [[(1, 1), (2.8, 1)], [(5, 1), (5, 6)]])
    assert 0 not in candidate_walls(short, xy, MAX_RANGE, 0.0).tolist()
    assert 0 in candidate_walls(short, xy, MAX_RANGE, 0.3).tolist()
    assert 0 not in candidate_walls(short, xy, MAX_RANGE, 0.1).tolist()


def test_walls_match_lines_and_corners_match_corners():
    world = room_map()
    pose_xyt = np.array([6.0, 4.0, 0.7])
    feats = model_features(world, pose_xyt, None, corners=True)
    kinds = [f.kind for f in feats]
    assert FeatureKind.WALL in kinds and FeatureKind.CORNER in kinds
    assoc = run(feats, gtsam.Pose2(*pose_xyt), world)
    assert assoc.n_accepted == len(feats)
    for m in assoc.matches:
        assert m.kind is feats[m.feature_index].kind
        assert m.d2 == pytest.approx(0.0, abs=1e-20)
    # A corner reported as a wall (and a wall as a corner) is matched within its kind only
    swapped = [
        Feature(
            FeatureKind.CORNER if f.kind is FeatureKind.WALL else FeatureKind.WALL,
            f.z,
            f.covariance,
        )
        for f in feats
    ]
    assoc = run(swapped, gtsam.Pose2(*pose_xyt), world)
    for m in assoc.matches:  # only accidental fits of the other kind, never the true entry
        assert m.kind is swapped[m.feature_index].kind
        assert m.d2 > 1e-6


def test_non_finite_feature_is_refused_not_propagated():
    world = room_map()
    pose = gtsam.Pose2(5.0, 4.0, 0.4)
    h, _, _ = predict_line(pose, world.lines[0])
    bad = Feature(FeatureKind.WALL, np.array([np.nan, 1.0]), R.copy())
    assoc = run([bad, wall(h)], pose, world)
    assert assoc.status.tolist() == [MatchStatus.INVALID, MatchStatus.ACCEPTED]
    assert assoc.n_gated == 1 and assoc.n_accepted == 1
    assert np.isinf(assoc.nearest_d2[0])


def test_no_features_gives_an_empty_association():
    assoc = run([], gtsam.Pose2(5.0, 4.0, 0.0), room_map())
    assert (assoc.n_features, assoc.n_accepted, assoc.nis.size) == (0, 0, 0)


def test_true_association_survives_noise_and_pose_error_near_theta_pi():
    world = room_map()
    rng = np.random.default_rng(5)
    n_total = n_ok = 0
    for _ in range(200):
        true = np.array([rng.uniform(2.5, 11.5), rng.uniform(2.5, 7.5), rng.uniform(-1, 1)])
        true[2] = math.pi - 1e-3 if rng.random() < 0.5 else true[2]
        feats = model_features(world, true, rng)
        e = rng.multivariate_normal(np.zeros(3), P)
        pred = gtsam.Pose2(*true).compose(gtsam.Pose2(*e))
        assoc = run(feats, pred, world)
        vis = world.visible_walls(true[:2], MAX_RANGE)
        for m in assoc.matches:
            n_ok += m.map_index == vis[m.feature_index]
        n_total += assoc.n_accepted
    assert n_total > 500 and n_ok == n_total
