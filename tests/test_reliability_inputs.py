"""Untrusted scenario files and maps as large as real buildings.

A scenario file may come from anyone: its name never chooses a folder outside the output
folder, a path never goes through a wall, a map that is not a file is said to be what it
is, every numeric setting is checked against the range its docstring states, and a graph
that cannot be solved names the setting behind it. A map of 10,000 walls loads and
localizes with the same candidates as a brute-force search over every wall.
"""

from __future__ import annotations

import dataclasses
import math
import os
import re

import gtsam
import numpy as np
import pytest
from test_bad_input import MAP, SCENARIO, one_error_line, snapshot, sub

from graphloc import config as cfg
from graphloc.association import candidates
from graphloc.association.gate import associate
from graphloc.cli import main
from graphloc.config_loader import section_from_table
from graphloc.errors import FieldError, GraphlocError, shown
from graphloc.native import COMPILED
from graphloc.world import linemap
from graphloc.world.floorplan import room_centre, room_grid, room_grid_walls
from graphloc.world.map_io import load_map, map_to_toml
from graphloc.world.scenario import bundled_datasets_dir, load_scenario, suspect_settings


def write_case(root, scenario=SCENARIO, map_text=MAP):
    (root / "map.toml").write_text(map_text)
    (root / "scenario.toml").write_text(scenario)
    return root / "scenario.toml"


def cli_error(root, scenario, capsys, *, map_text=MAP, out=None):
    """Run ``graphloc run`` on the scenario (default output folder); its one error line."""
    path = write_case(root, scenario, map_text)
    before = snapshot(root)
    old = os.getcwd()
    os.chdir(root)
    try:
        code = main(["run", str(path), "--no-rerun", "-q", *(["--out", str(out)] if out else [])])
    finally:
        os.chdir(old)
    line = one_error_line(capsys.readouterr().err)
    assert code == 2, line
    assert snapshot(root) == before  # nothing written, not even runs/
    return line


# ---- the name chooses no folder outside the output folder


@pytest.mark.parametrize(
    "name",
    ["../escaped", "/tmp/absolute", "a/b", "a\\\\b", "..", ".", "a\\u0000b", "tab\\there",
     "esc\\u001b[31m", " padded", "x" * 101],
)  # fmt: skip
def test_a_name_that_is_not_one_folder_name_is_refused(name, tmp_path, capsys):
    work = tmp_path / "work"
    work.mkdir()
    scenario = sub(SCENARIO, 'name = "room_run"', f'name = "{name}"')
    line = cli_error(work, scenario, capsys)
    assert "scenario.toml: name: must be one folder name" in line
    assert sorted(p.name for p in tmp_path.iterdir()) == ["work"]  # nothing beside it


def test_a_scenario_built_in_code_cannot_take_such_a_name():
    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor_short.toml")
    with pytest.raises(GraphlocError, match="name: must be one folder name"):
        sc.with_overrides(name="../up")
    assert sc.with_overrides(name="Büro 2 (Nord)").name == "Büro 2 (Nord)"


# ---- paths through walls


def test_a_leg_through_the_joint_of_two_walls_is_refused():
    office = load_map(bundled_datasets_dir() / "maps" / "office.toml")
    rng = np.random.default_rng(0)
    for corner in office.corner_points:
        for _ in range(20):
            d = rng.normal(size=2)
            d /= np.hypot(*d)
            a, b = corner - d * rng.uniform(0.1, 1), corner + d * rng.uniform(0.1, 1)
            assert office.first_crossing(a, b) >= 0, (a, b)


def test_a_waypoint_inside_solid_is_refused(tmp_path, capsys):
    # The office's block of rooms (listed clockwise, its front outward) is solid.
    office = (bundled_datasets_dir() / "maps" / "office.toml").read_text()
    scenario = sub(SCENARIO, 'map = "map.toml"', 'map = "office.toml"')
    scenario = sub(scenario, "[[1.0, 2.2], [11.0, 2.2]]", "[[10.0, 10.0], [12.0, 10.0]]")
    (tmp_path / "office.toml").write_text(office)
    line = cli_error(tmp_path, scenario, capsys)
    assert "path.waypoints[0]: [10.0, 10.0] lies behind every wall" in line


def test_the_corridor_and_a_room_with_a_partition_are_free_space():
    room = load_map(bundled_datasets_dir() / "maps" / "office.toml")
    assert not room.behind_walls((1.25, 1.25))
    part = linemap.LineMap.from_segments(
        "r", [[[0, 0], [12, 0]], [[12, 0], [12, 3]], [[12, 3], [0, 3]], [[0, 3], [0, 0]],
              [[6, 0], [6, 1.5]]]
    )  # fmt: skip
    assert not part.behind_walls((7.0, 1.0)) and not part.behind_walls((5.0, 1.0))


def test_overriding_the_path_checks_it_against_the_map():
    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "office.toml")
    with pytest.raises(GraphlocError, match=r"path.waypoints\[0\].*behind every wall"):
        sc.with_overrides(path={"waypoints": ((10.0, 10.0), (12.0, 10.0)), "laps": 1})


# ---- a map that is not a file; values as written


@pytest.mark.parametrize(
    ("target", "what"),
    [("/dev/null", "is a character device"), ("{dir}", "is a folder"),
     ("{dir}/pipe.toml", "is a named pipe (FIFO)")],
)  # fmt: skip
def test_a_map_that_is_not_a_file_says_what_it_is(target, what, tmp_path, capsys):
    os.mkfifo(tmp_path / "pipe.toml")
    target = target.format(dir=tmp_path)
    line = cli_error(tmp_path, sub(SCENARIO, 'map = "map.toml"', f'map = "{target}"'), capsys)
    assert f"scenario.toml: map: {target} {what}, not a map file" in line


@pytest.mark.parametrize(
    ("old", "new", "expect"),
    [("seed = 3", "seed = 1979-05-27", "seed: must be an integer in [0, 2^63), got date "
      "1979-05-27"),
     ('name = "room_run"', "name = 1979-05-27T07:32:00", "got date-time 1979-05-27T07:32:00"),
     ("step_m = 1.5", "step_m = true", "path.step_m: must be a number, got boolean true"),
     ('robust_kernel = "none"', 'robust_kernel = "tukey"', 'got "tukey"'),
     ('map = "map.toml"', 'map = "m\\u0000.toml"', 'map: a file name cannot hold a NUL '
      'character, got "m\\u0000.toml"')],
)  # fmt: skip
def test_messages_show_values_as_written(old, new, expect, tmp_path, capsys):
    line = cli_error(tmp_path, sub(SCENARIO, old, new), capsys)
    assert expect in line and "datetime" not in line and "'" not in line.split(": ", 3)[-1]


def test_deeply_nested_toml_is_a_toml_error(tmp_path, capsys):
    deep = "x = " + "[" * 5000 + "]" * 5000 + "\n"
    line = cli_error(tmp_path, SCENARIO.replace("[path]", deep + "[path]"), capsys)
    assert "scenario.toml: invalid TOML: arrays or tables nested too deeply" in line


def test_shown_writes_toml():
    assert shown("a\x00b") == '"a\\u0000b"' and shown(True) == "true" and shown(1e-300) == "1e-300"
    assert shown([1, "x"]) == '[1, "x"]' and shown(float("nan")) == "nan"


# ---- every numeric setting has a documented range, checked before use

SECTIONS = (cfg.PathConfig, cfg.SonarConfig, cfg.OdometryConfig, cfg.EstimatorsConfig,
            cfg.FaultsConfig)  # fmt: skip
_RANGE = re.compile(r"``(\w+)`` in ``(0 or )?([\[(])(\S+), (\S+)([\])])``")


def documented_ranges(cls):
    out = {}
    for name, off_or, lo_b, lo, hi, hi_b in _RANGE.findall(cls.__doc__):
        num = {"pi": math.pi, "-pi": -math.pi}
        out[name] = (bool(off_or), lo_b == "(", float(num.get(lo, lo)),
                     float(num.get(hi, hi)), hi_b == ")")  # fmt: skip
    return out


def numeric_fields(cls):
    # A float left out (None) takes a default: its range is documented all the same.
    return [f.name for f in dataclasses.fields(cls) if f.type in ("float", "int", "float | None")]


@pytest.mark.parametrize("cls", SECTIONS, ids=lambda c: c.__name__)
def test_every_numeric_setting_documents_its_range(cls):
    assert sorted(documented_ranges(cls)) == sorted(numeric_fields(cls))


def _base(cls):
    return {"waypoints": ((0.0, 0.0), (1.0, 0.0))} if cls is cfg.PathConfig else {}


def _build(cls, field, value):
    table = {**{k: list(map(list, v)) for k, v in _base(cls).items()}, field: value}
    return section_from_table(cls, table, path="s.toml", section="x")


@pytest.mark.parametrize(
    ("cls", "field"),
    [(c, f) for c in SECTIONS for f in numeric_fields(c)],
    ids=lambda x: getattr(x, "__name__", x),
)
def test_the_documented_range_is_the_checked_one(cls, field):
    off_or, lo_open, lo, hi, hi_open = documented_ranges(cls)[field]
    is_int = dict((f.name, f.type) for f in dataclasses.fields(cls))[field] == "int"
    step = 1 if is_int else None
    below = lo - step if is_int else (lo - max(abs(lo), 1e-300) * 1e-3 if lo else -1e-300)
    above = hi + step if is_int else hi + abs(hi) * 1e-3
    outside = [v for v in (below, above) if not (off_or and v == 0)]
    for v in outside:
        with pytest.raises(GraphlocError) as err:
            _build(cls, field, int(v) if is_int else v)
        assert err.value.field == f"x.{field}", (v, err.value)
    for v, is_open in ((lo, lo_open), (hi, hi_open)):
        v = int(v) if is_int else v
        try:
            _build(cls, field, v)
            assert not is_open, (field, v)
        except GraphlocError as err:
            # An open end is refused; a closed one only by a rule tying it to another field.
            others = [f for f in numeric_fields(cls) if f != field and f in err.message]
            assert is_open or err.field != f"x.{field}" or others, (field, v, err)


@pytest.mark.parametrize(
    ("old", "new", "field"),
    [("beam_width_deg = 25.0", "beam_width_deg = 1e-300", "sonar.beam_width_deg"),
     ("beam_width_deg = 25.0", "sigma_bearing_deg = 1e-300", "sonar.sigma_bearing_deg"),
     ("wheelbase_m = 0.40", "wheelbase_m = 1e-300", "odometry.wheelbase_m"),
     ("fixed_lag_steps = 20", "relinearize_skip = 20000000000000000000000000000000000000000",
      "estimators.relinearize_skip"),
     ("dropout_steps = 0", "slip_step = 2\nslip_m = 1e12", "faults.slip_m")],
)  # fmt: skip
def test_overflowing_settings_are_refused_naming_the_field(old, new, field, tmp_path, capsys):
    line = cli_error(tmp_path, sub(SCENARIO, old, new), capsys)
    assert f"scenario.toml: {field}: must" in line


# ---- a graph that cannot be solved names the settings behind it


def test_a_failed_solve_names_the_setting_far_from_its_usual_size(tmp_path, capsys):
    scenario = sub(SCENARIO, "wheelbase_m = 0.40",
                   "wheelbase_m = 0.40\nk_right_m2_per_m = 1e-14\nk_left_m2_per_m = 1e-14\n"
                   "k_slip_m2_per_m = 1e-3")  # fmt: skip
    (tmp_path / "out").mkdir()
    line = cli_error(tmp_path, scenario, capsys, out=tmp_path / "out")
    assert "could not solve the graph" in line
    assert "the likely cause: odometry.k_right_m2_per_m = 1e-14" in line


def test_suspects_are_the_settings_far_from_their_usual_size():
    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor_short.toml")
    assert suspect_settings(sc) == ""
    slip = sc.with_overrides(faults={"slip_step": 3, "slip_m": 90.0})
    assert "faults.slip_m = 90.0" in suspect_settings(slip)
    tiny = sc.with_overrides(path={"step_m": 0.001, "waypoints": sc.path.waypoints[:2]})
    assert suspect_settings(tiny).startswith("the likely cause: path.step_m = 0.001")


# ---- maps as large as real buildings


@pytest.fixture(scope="module")
def big_map():
    return room_grid(50, 50)


def test_the_room_grid_has_the_counted_walls():
    for rows, cols in ((1, 1), (2, 3), (50, 50)):
        n = 2 * (rows * (cols - 1) + cols * (rows - 1)) + 2 * (rows + cols)
        assert len(room_grid_walls(rows, cols)) == n


def test_a_10000_wall_map_loads_from_its_file(tmp_path, big_map):
    assert len(big_map.walls) == 10_000
    path = tmp_path / "big.toml"
    path.write_text(map_to_toml(big_map))
    loaded = load_map(path)
    assert np.array_equal(loaded.starts, big_map.starts) and loaded.indexed
    # Four corners at each inner grid vertex, two where an inner wall meets the outer one.
    assert len(loaded.corners) == 4 * 49 * 49 + 2 * 4 * 49 + 4


@pytest.fixture
def brute_force(monkeypatch):
    """Run the block with every map answering its queries from all its walls."""

    def use(on: bool):
        monkeypatch.setattr(linemap, "INDEX_MIN_WALLS", 10**12 if on else 256)

    return use


def _queries(world, points, reach=8.0, margin=0.3):
    return [
        (candidates.candidate_walls(world, p, reach, margin),
         candidates.candidate_corners(world, p, reach, margin),
         world.visible_walls(p, reach))
        for p in points
    ]  # fmt: skip


def test_the_index_gives_the_brute_force_candidates(big_map, brute_force):
    points = np.random.default_rng(4).uniform(-1.0, 201.0, (150, 2))
    indexed = _queries(big_map, points)
    brute_force(True)
    brute = _queries(big_map, points)
    for a, b in zip(indexed, brute, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))
    assert np.mean([len(q[0]) for q in brute]) > 2  # the rooms' walls are seen


@pytest.mark.parametrize("map_name", ["corridor", "office"])
def test_the_index_forced_on_a_bundled_map_changes_nothing(map_name, monkeypatch):
    world = load_map(bundled_datasets_dir() / "maps" / f"{map_name}.toml")
    x0, y0, x1, y1 = world.bounds
    pts = np.random.default_rng(5).uniform((x0, y0), (x1, y1), (200, 2))
    plain = _queries(world, pts)
    monkeypatch.setattr(linemap, "INDEX_MIN_WALLS", 1)
    indexed = _queries(load_map(bundled_datasets_dir() / "maps" / f"{map_name}.toml"), pts)
    for a, b in zip(plain, indexed, strict=True):
        assert all(np.array_equal(x, y) for x, y in zip(a, b, strict=True))


@pytest.mark.skipif(COMPILED is None, reason="the compiled association kernel is not built")
def test_the_compiled_association_on_the_index_matches_the_reference(big_map):
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import Scenario

    rng = np.random.default_rng(6)
    row = 24
    (x0, y0), (x1, _) = room_centre(row, 0), room_centre(row, 49)
    base = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor_short.toml")
    sc = Scenario(
        name="big", file=None, map_path=base.map_path, seed=1, world_map=big_map,
        path=cfg.PathConfig(waypoints=((x0, y0), (x1, y0))), sonar=base.sonar,
        odometry=base.odometry, estimators=base.estimators, faults=base.faults,
    )  # fmt: skip
    run = simulate_run(sc, seed=1)
    P = np.diag([0.05, 0.05, 0.01]) ** 2
    for data in run.steps[1::3]:
        x, y, th = data.pose_true + rng.normal(0, [0.05, 0.05, 0.01])
        kw = dict(gate_d2=9.21, ambiguity_margin=1.0, max_range_m=sc.sonar.max_range_m,
                  visibility_margin_m=0.3)  # fmt: skip
        c = associate(data.feature_stack, gtsam.Pose2(x, y, th), P, big_map, backend="c", **kw)
        r = associate(data.feature_stack, gtsam.Pose2(x, y, th), P, big_map, backend="numpy",
                      **kw)  # fmt: skip
        assert np.array_equal(c.status, r.status) and np.array_equal(c.map_index, r.map_index)
        assert len(c.map_index) > 0


def test_section_errors_name_the_field():
    with pytest.raises(FieldError):
        cfg.SonarConfig(sigma_range_m=1e-300)
