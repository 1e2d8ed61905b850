"""Line maps: read-back, Hessian lines, corner labels, visibility and ray casting."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.world.linemap import LineMap, per_map
from graphloc.world.map_io import load_map, map_to_toml
from graphloc.world.scenario import bundled_datasets_dir

MAPS = sorted((bundled_datasets_dir() / "maps").glob("*.toml"))


def room(w: float = 4.0, h: float = 3.0) -> LineMap:
    """A rectangular room, walls counter-clockwise (free space inside)."""
    return LineMap.from_segments(
        "room", [[(0, 0), (w, 0)], [(w, 0), (w, h)], [(w, h), (0, h)], [(0, h), (0, 0)]]
    )


def recess() -> LineMap:
    """A corridor wall along y = 0 (free space y > 0) with a door recess x in [2, 3]."""
    return LineMap.from_segments(
        "recess",
        [
            [(0, 0), (2, 0)],
            [(2, 0), (2, -0.5)],
            [(2, -0.5), (3, -0.5)],
            [(3, -0.5), (3, 0)],
            [(3, 0), (5, 0)],
        ],
    )


@pytest.mark.parametrize("path", MAPS, ids=lambda p: p.stem)
def test_bundled_map_round_trip(path, tmp_path):
    m = load_map(path)
    out = tmp_path / "again.toml"
    out.write_text(map_to_toml(m))
    m2 = load_map(out)
    assert m2.name == m.name
    for attr in ("starts", "ends", "lines", "corner_points", "corner_concave", "corner_walls"):
        np.testing.assert_array_equal(getattr(m2, attr), getattr(m, attr))
    np.testing.assert_array_equal(np.isnan(m2.reflectivity), np.isnan(m.reflectivity))


def test_reflectivity_round_trip(tmp_path):
    p = tmp_path / "m.toml"
    p.write_text(
        'name = "two"\n[[walls]]\nstart = [0, 0]\nend = [1, 0]\nreflectivity = 0.5\n'
        "[[walls]]\nstart = [1, 0]\nend = [1, 1]\n"
    )
    m = load_map(p)
    assert m.reflectivity[0] == 0.5 and np.isnan(m.reflectivity[1])
    p.write_text(map_to_toml(m))
    m2 = load_map(p)
    assert m2.walls[0].reflectivity == 0.5 and m2.walls[1].reflectivity is None


@pytest.mark.parametrize("path", MAPS, ids=lambda p: p.stem)
def test_lines_contain_both_endpoints(path):
    m = load_map(path)
    alpha, rho = m.lines[:, 0], m.lines[:, 1]
    assert np.all(rho >= 0.0)
    assert np.all((alpha > -math.pi) & (alpha <= math.pi))
    n = np.stack([np.cos(alpha), np.sin(alpha)], axis=1)
    for pts in (m.starts, m.ends):
        np.testing.assert_allclose(np.einsum("ij,ij->i", n, pts) - rho, 0.0, atol=1e-12)
    # The normal is perpendicular to the segment.
    d = m.ends - m.starts
    np.testing.assert_allclose(np.einsum("ij,ij->i", n, d), 0.0, atol=1e-12)


def test_line_values_by_hand():
    m = LineMap.from_segments(
        "l",
        [
            [(0, 2), (5, 2)],  # y = 2: alpha = pi/2, rho = 2
            [(3, -1), (3, 1)],  # x = 3: alpha = 0, rho = 3
            [(-1, 0), (0, -1)],  # x + y = -1: alpha = -3pi/4, rho = 1/sqrt 2
            [(0, 0), (1, 1)],  # through the origin: rho = 0, left normal (-1, 1)/sqrt 2
        ],
    )
    expected = [
        [math.pi / 2, 2.0],
        [0.0, 3.0],
        [-3 * math.pi / 4, 1 / math.sqrt(2)],
        [3 * math.pi / 4, 0.0],
    ]
    np.testing.assert_allclose(m.lines, expected, atol=1e-12)


def test_room_corners_all_concave():
    m = room()
    assert len(m.corners) == 4
    assert m.corner_concave.all()
    np.testing.assert_allclose(
        sorted(map(tuple, m.corner_points)), [(0, 0), (0, 3), (4, 0), (4, 3)], atol=0
    )
    # From inside, all four corners are visible; from outside (behind a wall) none is.
    np.testing.assert_array_equal(m.visible_corners([1.0, 1.0], 10.0), [0, 1, 2, 3])
    assert m.visible_corners([-1.0, 1.5], 10.0).size == 0


def test_recess_corners_concave_at_back_convex_at_jambs():
    m = recess()
    by_pos = {tuple(np.round(c.position, 9)): c.concave for c in m.corners}
    assert by_pos == {(2.0, 0.0): False, (2.0, -0.5): True, (3.0, -0.5): True, (3.0, 0.0): False}


def test_reversed_orientation_labels_room_corners_convex_but_visibility_is_geometric():
    m = LineMap.from_segments(
        "cw", [[(0, 0), (0, 3)], [(0, 3), (4, 3)], [(4, 3), (4, 0)], [(4, 0), (0, 0)]]
    )
    assert not m.corner_concave.any()
    np.testing.assert_array_equal(m.visible_corners([1.0, 1.0], 10.0), [0, 1, 2, 3])


def test_collinear_walls_make_no_corner():
    m = LineMap.from_segments("c", [[(0, 0), (1, 0)], [(1, 0), (2, 0)], [(2, 0), (2, 1)]])
    assert [c.walls for c in m.corners] == [(1, 2)]


def test_visible_walls_foot_range_and_occlusion():
    m = LineMap.from_segments(
        "occ",
        [
            [(0, 0), (10, 0)],  # 0: floor, y = 0
            [(2, 1), (4, 1)],  # 1: a shorter wall between the robot and the floor
            [(0, 5), (10, 5)],  # 2: ceiling, y = 5
            [(20, -1), (20, 6)],  # 3: far wall, foot outside range from x < 12
        ],
    )
    # Above the short wall: it hides the floor behind it.
    np.testing.assert_array_equal(m.visible_walls([3.0, 2.0], 8.0), [1, 2])
    # Beside it: the floor is seen.
    np.testing.assert_array_equal(m.visible_walls([6.0, 2.0], 8.0), [0, 2])
    # Range cut: ceiling at 3 m is out of a 2.5 m range.
    np.testing.assert_array_equal(m.visible_walls([6.0, 2.0], 2.5), [0])
    # The foot must lie on the segment: from x = 12 the floor and ceiling end at x = 10.
    np.testing.assert_array_equal(m.visible_walls([12.0, 2.0], 8.5), [3])


def test_visible_corners_line_of_sight_through_a_recess_opening():
    m = recess()
    back_left = next(k for k, c in enumerate(m.corners) if np.allclose(c.position, [2, -0.5]))
    # Corner (2, -0.5): seen through the opening from (3.5, 1); the sight line from
    # (9, 1) meets y = 0 at x = 2 + 7/3 > 3, inside the wall: occluded.
    assert back_left in m.visible_corners([3.5, 1.0], 8.0)
    assert back_left not in m.visible_corners([9.0, 1.0], 8.0)
    # Left of x = 2 the position is outside its interior sector.
    assert back_left not in m.visible_corners([1.5, 1.0], 8.0)
    # Range.
    assert back_left not in m.visible_corners([3.5, 1.0], 1.0)


def test_first_hit_hand_computed():
    m = room(4.0, 3.0)
    o = np.array([1.0, 1.0])
    dirs = np.array([[1, 0], [0, 1], [-1, 0], [0, -1], [1, 1], [3, 2]], dtype=float)
    dist, idx = m.first_hit(o, dirs)
    # (3, 2) hits x = 4 at t = 1 along (3, 2) from (1, 1): (4, 3) is the corner; distance √13.
    np.testing.assert_allclose(dist, [3.0, 2.0, 1.0, 1.0, 2 * math.sqrt(2), math.sqrt(13)])
    assert list(idx[:5]) == [1, 2, 3, 0, 2]
    assert idx[5] in (1, 2)


def test_first_hit_nearest_wall_and_misses():
    m = LineMap.from_segments("two", [[(5, -1), (5, 1)], [(2, -1), (2, 1)]])
    dist, idx = m.first_hit([0.0, 0.0], np.array([[2.0, 0.0], [-1.0, 0.0], [0.0, 1.0]]))
    assert dist[0] == pytest.approx(2.0) and idx[0] == 1
    assert np.isinf(dist[1]) and idx[1] == -1
    assert np.isinf(dist[2]) and idx[2] == -1


def test_first_hit_max_range_filter_agrees_within_range():
    m = load_map(bundled_datasets_dir() / "maps" / "corridor.toml")
    a = np.random.default_rng(3).uniform(-math.pi, math.pi, 500)
    d = np.stack([np.cos(a), np.sin(a)], axis=1)
    for p in ([-1.0, 10.0], [-0.2, 40.3], [-1.7, 74.0]):
        full, i_full = m.first_hit(p, d)
        cut, i_cut = m.first_hit(p, d, max_range_m=8.0)
        near = full <= 8.0
        np.testing.assert_array_equal(cut[near], full[near])
        np.testing.assert_array_equal(i_cut[near], i_full[near])


def test_first_crossing():
    m = recess()
    assert m.first_crossing([1.0, 1.0], [4.0, 1.0]) == -1
    assert m.first_crossing([1.0, 1.0], [1.0, -1.0]) == 0
    assert m.first_crossing([2.5, 1.0], [2.5, -0.2]) == -1  # into the recess
    assert m.first_crossing([2.5, 1.0], [2.5, -0.5]) == 2  # ends on the recess back
    assert m.first_crossing([-1.0, 0.0], [0.5, 0.0]) == 0  # along the wall's line


def test_per_map_builds_once_per_map_object_and_lets_the_map_go():
    import gc
    import weakref

    built = []

    @per_map
    def walls_of(world_map):
        built.append(world_map)
        return len(world_map.walls)

    path = bundled_datasets_dir() / "maps" / "corridor.toml"
    a, b = load_map(path), load_map(path)
    assert (walls_of(a), walls_of(a), walls_of(b)) == (len(a.walls),) * 3
    assert built == [a, b] and built[0] is a and built[1] is b  # once each, by identity
    gone = weakref.ref(a)
    built.clear()
    del a
    gc.collect()
    assert gone() is None  # the cache does not keep a map alive
