"""The vectorised parts of global localization equal the per-candidate definitions."""

from __future__ import annotations

import numpy as np
import pytest
from scipy.spatial import cKDTree

from graphloc.association import hypotheses as hyp
from graphloc.association.candidates import line_representatives
from graphloc.association.sweep_tables import map_tables, near_any, visible_counts
from graphloc.runner import simulate
from graphloc.world.linemap import LineMap


def _room() -> LineMap:
    pts = [(0, 0), (8, 0), (8, 3), (3, 3), (3, 6), (0, 6)]
    return LineMap.from_segments("L", [(pts[i], pts[(i + 1) % 6]) for i in range(6)])


def _office() -> LineMap:
    return simulate("office", 1).scenario.world_map


MAPS = {"room": _room, "office": _office}


def _poses(world_map: LineMap, n: int, seed: int) -> np.ndarray:
    x0, y0, x1, y1 = world_map.bounds
    rng = np.random.default_rng(seed)
    return rng.uniform([x0, y0, -np.pi], [x1, y1, np.pi], size=(n, 3))


@pytest.mark.parametrize("name", sorted(MAPS))
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_prescore_equals_every_candidate_against_every_line(name: str, seed: int) -> None:
    world_map = MAPS[name]()
    tab = map_tables(world_map)
    rng = np.random.default_rng(seed)
    cand = _poses(world_map, 3000, seed)
    # Features drawn near what some candidates see, so that many but not all are explained.
    zw = np.column_stack([rng.uniform(-np.pi, np.pi, 4), rng.uniform(0.2, 8.0, 4)])
    zc = rng.uniform(-6.0, 6.0, size=(5, 2))
    for s in (hyp.HypothesisSettings(), hyp.HypothesisSettings(explain_tol_m=1.5)):
        fast = hyp._prescore(cand, zw, zc, tab, s)
        ref = hyp._prescore_reference(cand, zw, zc, tab.lines, tab.tree, s)
        np.testing.assert_array_equal(fast, ref)
        assert fast.max() > 0 and fast.min() < zw.shape[0] + zc.shape[0]


@pytest.mark.parametrize("seed", [0, 1])
def test_near_any_equals_the_nearest_neighbour_within_the_radius(seed: int) -> None:
    rng = np.random.default_rng(seed)
    targets = rng.uniform(0.0, 20.0, size=(40, 2))
    points = rng.uniform(-3.0, 23.0, size=(5000, 2))
    for r in (0.3, 0.8, 2.5):
        d, _ = cKDTree(targets).query(points, distance_upper_bound=r)
        got = near_any(points, targets, r)
        np.testing.assert_array_equal(got, d < r)
        assert got.any() and not got.all()
    assert not near_any(points, np.zeros((0, 2)), 1.0).any()


@pytest.mark.parametrize("name", sorted(MAPS))
def test_visible_counts_equal_the_maps_own_visibility(name: str) -> None:
    world_map = MAPS[name]()
    rep = line_representatives(world_map)
    xy = _poses(world_map, 200, 3)[:, :2]
    for max_range_m in (3.0, 8.0):
        n_lines, n_corners = visible_counts(world_map, xy, max_range_m)
        for k, p in enumerate(xy):
            walls = world_map.visible_walls(p, max_range_m)
            if rep is not None and walls.size:
                walls = np.unique(rep[walls])
            assert n_lines[k] == walls.size
            assert n_corners[k] == world_map.visible_corners(p, max_range_m).size
        assert n_lines.max() > 0 and n_corners.max() > 0


def test_each_hypothesis_is_the_pose_log_likelihood_at_its_pose() -> None:
    run = simulate("office", 2)
    world_map, max_range_m = run.scenario.world_map, run.scenario.sonar.max_range_m
    for k in (0, 5, 11):
        found = hyp.sweep_hypotheses(run.steps[k].features, world_map, max_range_m=max_range_m)
        assert found.hypotheses
        for h in found.hypotheses:
            ref = hyp.pose_log_likelihood(
                run.steps[k].features, h.pose_world, world_map, max_range_m=max_range_m
            )
            assert ref.log_likelihood == h.log_likelihood
            assert (ref.n_matched, ref.n_unexplained, ref.n_missing) == (
                h.n_matched,
                h.n_unexplained,
                h.n_missing,
            )
