"""The as-built world: walls moved as the map's lines plus noise, corners kept, walls missing,
clutter beside the path, its own random stream, and ``world_true.toml`` in the run folder."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.runner import run, simulate
from graphloc.world.as_built import CLUTTER_CLEARANCE_M, WorldConfig, _segment_distance
from graphloc.world.map_io import load_map
from graphloc.world.motion import path_legs
from graphloc.world.scenario import bundled_datasets_dir, load_scenario

SCENARIOS = bundled_datasets_dir() / "scenarios"


@pytest.fixture(scope="module")
def office_asbuilt():
    return load_scenario(SCENARIOS / "office_asbuilt.toml")


def test_the_bundled_asbuilt_scenarios_state_their_world(office_asbuilt):
    corridor = load_scenario(SCENARIOS / "corridor_asbuilt.toml")
    expected = WorldConfig(
        wall_sigma_rho_m=0.03, wall_sigma_alpha_deg=0.5, missing_walls=0.03, clutter=10
    )
    assert office_asbuilt.world == expected and corridor.world == expected
    assert not load_scenario(SCENARIOS / "corridor.toml").world.active


def test_corners_follow_their_walls_and_joined_walls_stay_joined(office_asbuilt):
    ab = simulate(office_asbuilt).as_built
    given = office_asbuilt.world_map
    assert len(ab.moved.corners) == len(given.corners)
    assert [c.walls for c in ab.moved.corners] == [c.walls for c in given.corners]
    for c in ab.moved.corners:
        i, j = c.walls
        # The corner lies on both moved lines: x cos α + y sin α = ρ.
        for k in (i, j):
            a, r = ab.moved.lines[k]
            assert c.position @ [math.cos(a), math.sin(a)] == pytest.approx(r, abs=1e-9)


def test_a_wall_is_the_maps_line_moved_by_a_few_sigma(office_asbuilt):
    ab = simulate(office_asbuilt).as_built
    d = ab.moved.lines[:, 0] - office_asbuilt.world_map.lines[:, 0]
    d_alpha = np.degrees(np.angle(np.exp(2j * d)) / 2)  # directions: modulo 180°
    assert np.std(d_alpha) == pytest.approx(0.5, rel=0.4)
    assert 0 < np.max(np.abs(d_alpha)) < 5 * 0.5


def test_missing_walls_and_clutter(office_asbuilt):
    ab = simulate(office_asbuilt).as_built
    n = len(office_asbuilt.world_map.walls)
    assert len(ab.missing) == round(0.03 * n)
    assert not set(ab.missing) & set(ab.map_wall.tolist())
    assert ab.n_clutter == 10
    clutter = np.flatnonzero(ab.map_wall < 0)
    legs = [np.array(leg) for leg in path_legs(office_asbuilt.path.waypoints, 1)]
    for k in clutter:
        seg = np.stack([ab.world.starts[k], ab.world.ends[k]])
        assert min(_segment_distance(seg, leg) for leg in legs) >= CLUTTER_CLEARANCE_M


def test_the_world_has_its_own_stream(office_asbuilt):
    """Switching the world on leaves the odometry of the seed unchanged."""
    plain = office_asbuilt.with_overrides(world=WorldConfig())
    a, b = simulate(office_asbuilt, seed=5), simulate(plain, seed=5)
    assert b.as_built is None
    for sa, sb in zip(a.steps[1:], b.steps[1:], strict=True):
        assert np.array_equal(sa.odometry.pose.matrix(), sb.odometry.pose.matrix())
    again = simulate(office_asbuilt, seed=5).as_built
    assert np.array_equal(again.world.starts, a.as_built.world.starts)
    assert not np.array_equal(
        simulate(office_asbuilt, seed=6).as_built.world.starts, again.world.starts
    )


def test_the_run_folder_holds_the_true_world(office_asbuilt, tmp_path):
    res = run(office_asbuilt, "ekf", record=False)
    files = res.write(tmp_path, timing=False)
    true = load_map(files["world_true.toml"])
    assert np.array_equal(true.starts, res.run.as_built.world.starts)
    plain = run(office_asbuilt.with_overrides(world=WorldConfig()), "ekf", record=False)
    assert "world_true.toml" not in plain.write(tmp_path / "plain", timing=False)
