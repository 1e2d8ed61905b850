"""Scenario and map files: the bundled ones load; every bad input names file and field."""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path

import numpy as np
import pytest

import graphloc
from graphloc.config import OdometryConfig
from graphloc.errors import GraphlocError
from graphloc.world.motion import plan_stops
from graphloc.world.scenario import bundled_datasets_dir, default_scenario_path, load_scenario

# A 10 m x 4 m room with a partition from the floor up to y = 2 at x = 5.
ROOM = """name = "room"
[[walls]]
start = [0.0, 0.0]
end = [10.0, 0.0]
[[walls]]
start = [10.0, 0.0]
end = [10.0, 4.0]
[[walls]]
start = [10.0, 4.0]
end = [0.0, 4.0]
[[walls]]
start = [0.0, 4.0]
end = [0.0, 0.0]
[[walls]]
start = [5.0, 0.0]
end = [5.0, 2.0]
"""

SCENARIO = """name = "s"
map = "map.toml"
seed = 1
[path]
waypoints = [[1.0, 3.0], [9.0, 3.0]]
step_m = 1.0
"""

WALL = "[[walls]]\nstart = [0.0, 0.0]\nend = [1.0, 0.0]\n"


def _edit(text: str, old: str, new: str) -> str:
    assert old in text, old
    return text.replace(old, new, 1)


# (id, map text, scenario text (None: load the map alone), file at fault, field, message part)
CASES = [
    # ---- maps
    ("map-bad-toml", "name = \n", None, "map.toml", None, "line 1"),
    ("map-unknown-key", ROOM.replace("name =", "nmae ="), None, "map.toml", "nmae", "'name'"),
    ("map-unknown-walls", 'name = "x"\n[[wall]]\nstart = [0, 0]\nend = [1, 0]\n', None,
     "map.toml", "wall", "'walls'"),
    ("map-missing-walls", 'name = "x"\n', None, "map.toml", "walls", "missing"),
    ("map-no-walls", 'name = "x"\nwalls = []\n', None, "map.toml", "walls", "no walls"),
    ("map-walls-type", 'name = "x"\nwalls = 3\n', None, "map.toml", "walls", "array of tables"),
    ("map-name-type", "name = 3\n" + WALL, None, "map.toml", "name", "string"),
    ("wall-missing-end", 'name = "x"\n[[walls]]\nstart = [0, 0]\n', None, "map.toml",
     "walls[0].end", "missing"),
    ("wall-unknown-key", _edit(ROOM, "end = [10.0, 0.0]", "edn = [10.0, 0.0]"), None,
     "map.toml", "walls[0].edn", "'end'"),
    ("wall-start-type", _edit(ROOM, "start = [10.0, 0.0]", 'start = "a"'), None, "map.toml",
     "walls[1].start", "list"),
    ("wall-start-length", _edit(ROOM, "start = [10.0, 0.0]", "start = [10.0, 0.0, 1.0]"), None,
     "map.toml", "walls[1].start", "2 elements"),
    ("wall-coordinate-type", _edit(ROOM, "end = [10.0, 0.0]", "end = [10.0, true]"), None,
     "map.toml", "walls[0].end[1]", "number"),
    ("wall-nan", _edit(ROOM, "end = [10.0, 4.0]", "end = [nan, 4.0]"), None, "map.toml",
     "walls[1].end[0]", "finite"),
    ("wall-inf", _edit(ROOM, "start = [5.0, 0.0]", "start = [5.0, -inf]"), None, "map.toml",
     "walls[4].start[1]", "finite"),
    ("wall-zero-length", ROOM + "[[walls]]\nstart = [2.0, 2.0]\nend = [2.0, 2.0]\n", None,
     "map.toml", "walls[5].end", "zero-length"),
    ("wall-duplicate", ROOM + "[[walls]]\nstart = [10.0, 4.0]\nend = [10.0, 0.0]\n", None,
     "map.toml", "walls[5]", "duplicates walls[1]"),
    ("wall-reflectivity-zero", ROOM + "reflectivity = 0.0\n", None, "map.toml",
     "walls[4].reflectivity", "(0, 1]"),
    ("wall-reflectivity-high", ROOM + "reflectivity = 1.5\n", None, "map.toml",
     "walls[4].reflectivity", "(0, 1]"),
    ("wall-reflectivity-type", ROOM + 'reflectivity = "high"\n', None, "map.toml",
     "walls[4].reflectivity", "number"),
    # ---- scenarios
    ("scn-bad-toml", ROOM, SCENARIO + "[odometry\n", "scenario.toml", None, "invalid TOML"),
    ("scn-unknown-key", ROOM, SCENARIO.replace("seed =", "sead ="), "scenario.toml", "sead",
     "'seed'"),
    ("scn-missing-seed", ROOM, SCENARIO.replace("seed = 1\n", ""), "scenario.toml", "seed",
     "missing"),
    ("scn-seed-negative", ROOM, SCENARIO.replace("seed = 1", "seed = -4"), "scenario.toml",
     "seed", "[0, 2^63)"),
    ("scn-seed-type", ROOM, SCENARIO.replace("seed = 1", 'seed = "one"'), "scenario.toml",
     "seed", "integer"),
    ("scn-missing-map-key", ROOM, SCENARIO.replace('map = "map.toml"\n', ""), "scenario.toml",
     "map", "missing"),
    ("scn-map-file-missing", ROOM, SCENARIO.replace("map.toml", "nowhere.toml"),
     "scenario.toml", "map", "not found"),
    ("scn-error-inside-map", _edit(ROOM, "end = [0.0, 0.0]", "end = [0.0]"), SCENARIO,
     "map.toml", "walls[3].end", "2 elements"),
    ("scn-missing-path", ROOM, SCENARIO[: SCENARIO.index("[path]")], "scenario.toml", "path",
     "missing"),
    ("scn-path-unknown-key", ROOM, SCENARIO.replace("step_m", "stepm"), "scenario.toml",
     "path.stepm", "'step_m'"),
    ("scn-step-zero", ROOM, SCENARIO.replace("step_m = 1.0", "step_m = 0.0"), "scenario.toml",
     "path.step_m", "[0.001, 1000]"),
    ("scn-laps-zero", ROOM, SCENARIO + "laps = 0\n", "scenario.toml", "path.laps", "[1, 1e+06]"),
    ("scn-laps-float", ROOM, SCENARIO + "laps = 2.0\n", "scenario.toml", "path.laps", "integer"),
    ("scn-one-waypoint", ROOM, SCENARIO.replace(", [9.0, 3.0]]", "]"), "scenario.toml",
     "path.waypoints", "at least two"),
    ("scn-waypoint-outside", ROOM, SCENARIO.replace("[9.0, 3.0]", "[12.0, 3.0]"),
     "scenario.toml", "path.waypoints[1]", "outside the map"),
    ("scn-path-through-wall", ROOM, SCENARIO.replace("[1.0, 3.0], [9.0, 3.0]",
                                                      "[1.0, 1.0], [9.0, 1.0]"),
     "scenario.toml", "path.waypoints[1]", "crosses walls[4]"),
    ("scn-lap-closing-leg-through-wall", ROOM,
     SCENARIO.replace("[9.0, 3.0]]", "[9.0, 3.0], [9.0, 0.5]]") + "laps = 2\n",
     "scenario.toml", "path.waypoints[2]", "next lap"),
    ("scn-odometry-zero-noise", ROOM, SCENARIO + "[odometry]\nk_left_m2_per_m = 0.0\n",
     "scenario.toml", "odometry.k_left_m2_per_m", "[1e-15, 1]"),
    ("scn-odometry-negative-noise", ROOM, SCENARIO + "[odometry]\nk_slip_m2_per_m = -1e-6\n",
     "scenario.toml", "odometry.k_slip_m2_per_m", "[1e-15, 1]"),
    ("scn-odometry-negative-calibration", ROOM,
     SCENARIO + "[odometry]\ncalibration_sigma_wheelbase = -3e-4\n", "scenario.toml",
     "odometry.calibration_sigma_wheelbase", "[0, 0.5]"),
    ("scn-odometry-calibration-string", ROOM,
     SCENARIO + '[odometry]\ncalibration_sigma_radius = "small"\n', "scenario.toml",
     "odometry.calibration_sigma_radius", "number"),
    ("scn-odometry-unknown", ROOM, SCENARIO + "[odometry]\nwheel_base_m = 0.4\n",
     "scenario.toml", "odometry.wheel_base_m", "'wheelbase_m'"),
    ("scn-sonar-nan", ROOM, SCENARIO + "[sonar]\nmax_range_m = nan\n", "scenario.toml",
     "sonar.max_range_m", "finite"),
    ("scn-section-not-table", ROOM, SCENARIO.replace("seed = 1", "seed = 1\nsonar = 3"),
     "scenario.toml", "sonar", "table"),
]  # fmt: skip


@pytest.mark.parametrize(
    ("map_text", "scenario_text", "bad_file", "field", "message"),
    [c[1:] for c in CASES],
    ids=[c[0] for c in CASES],
)
def test_bad_input_names_file_and_field(
    tmp_path, map_text, scenario_text, bad_file, field, message
):
    (tmp_path / "map.toml").write_text(map_text)
    if scenario_text is None:
        target = tmp_path / "map.toml"
        load = graphloc.load_map
    else:
        target = tmp_path / "scenario.toml"
        target.write_text(scenario_text)
        load = graphloc.load_scenario
    with pytest.raises(GraphlocError) as info:
        load(target)
    err = info.value
    assert err.path is not None and err.path.name == bad_file
    assert err.field == field
    text = str(err)
    assert bad_file in text and message in text
    assert "\n" not in text


def test_missing_map_file_names_the_file(tmp_path):
    with pytest.raises(GraphlocError, match="file not found") as info:
        graphloc.load_map(tmp_path / "absent.toml")
    assert info.value.path == tmp_path / "absent.toml"


def test_map_relative_to_scenario_file(tmp_path):
    (tmp_path / "maps").mkdir()
    (tmp_path / "scenarios").mkdir()
    (tmp_path / "maps" / "room.toml").write_text(ROOM)
    scn = tmp_path / "scenarios" / "s.toml"
    scn.write_text(SCENARIO.replace('"map.toml"', '"../maps/room.toml"'))
    sc = load_scenario(scn)
    assert sc.map_path == (tmp_path / "maps" / "room.toml").resolve()
    assert sc.world_map.name == "room" and len(sc.world_map.walls) == 5
    assert sc.file == scn and sc.seed == 1 and sc.name == "s"


BUNDLED = sorted((bundled_datasets_dir() / "scenarios").glob("*.toml"))


def test_bundled_scenarios_present():
    assert {p.stem for p in BUNDLED} >= {"corridor", "corridor_short", "office"}


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_bundled_scenario_loads_and_sonar_sees_walls_everywhere(path):
    sc = graphloc.load_scenario(path)
    poses = plan_stops(sc.path.waypoints, sc.path.step_m, sc.path.laps)
    for p in poses:
        walls = sc.world_map.visible_walls(p[:2], sc.sonar.max_range_m)
        corners = sc.world_map.visible_corners(p[:2], sc.sonar.max_range_m)
        # Two non-parallel constraints at least, and a corner for the along-path position.
        assert len(walls) >= 2 and len(corners) >= 1
        assert sc.world_map.corner_concave[corners].all()


def test_corridor_is_the_papers_experiment():
    sc = load_scenario(default_scenario_path())
    assert sc.name == "corridor"
    poses = plan_stops(sc.path.waypoints, sc.path.step_m, sc.path.laps)
    assert len(poses) == 103  # 51 steps out, 51 back
    length = np.hypot(*np.diff(poses[:, :2], axis=0).T).sum()
    assert 140.0 <= length <= 160.0
    _, y0, _, y1 = sc.world_map.bounds
    assert 70.0 <= y1 - y0 <= 80.0
    # Along world +y and back: εx, the paper's end error, is the transverse one.
    np.testing.assert_allclose(poses[:, 0], poses[0, 0], atol=1e-9)
    assert poses[0, 2] == pytest.approx(math.pi / 2) and poses[-1, 2] == pytest.approx(-math.pi / 2)
    assert sc.odometry.systematic


def test_short_scenario_has_no_odometry_bias():
    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor_short.toml")
    assert not sc.odometry.systematic
    assert len(plan_stops(sc.path.waypoints, sc.path.step_m, sc.path.laps)) == 21


def test_default_scenario_path_is_bundled():
    p = default_scenario_path()
    assert p.is_file() and p.name == "corridor.toml"
    assert Path(p).parent.parent == bundled_datasets_dir()


def test_with_overrides():
    sc = load_scenario(default_scenario_path())
    other = sc.with_overrides(seed=5, odometry={"wheelbase_error": 0.0})
    assert other.seed == 5 and sc.seed == 2007
    assert other.odometry == dataclasses.replace(sc.odometry, wheelbase_error=0.0)
    assert other.world_map is sc.world_map
    whole = sc.with_overrides(odometry=OdometryConfig())
    assert whole.odometry == OdometryConfig()
    with pytest.raises(GraphlocError, match="did you mean 'seed'"):
        sc.with_overrides(sed=1)
    with pytest.raises(GraphlocError) as info:
        sc.with_overrides(odometry={"k_left_m2_per_m": 0.0})
    assert info.value.field == "odometry.k_left_m2_per_m"
