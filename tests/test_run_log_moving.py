"""A run log of sweeps taken while moving: the log's replay equals the direct run."""

from __future__ import annotations

import shutil
import tomllib
from pathlib import Path

import numpy as np
import pytest
import tomli_w

from graphloc.cli import main
from graphloc.sensing.log_steps import ping_offsets
from graphloc.sensing.run_log import Pings
from graphloc.world.scenario import bundled_datasets_dir

MAPS = bundled_datasets_dir() / "maps"
SEED = 5
COMPARED = ("truth.tum", "odometry.tum", "ekf.tum", "summary.md", "summary.json")
MOVING = "continuous = true\nspeed_mps = 0.3\nsweep_s = 2.0\n"
# A straight corridor, and an office run round a 90° corner (turns within a sweep).
SCENARIOS = {
    "corridor": (
        'map = "{maps}/corridor.toml"\n[path]\nwaypoints = [[-1.0, 2.0], [-1.0, 20.0]]\n'
        "step_m = 1.45\n"
    ),
    "office": (
        'map = "{maps}/office.toml"\n[path]\n'
        "waypoints = [[1.25, 1.25], [28.75, 1.25], [28.75, 12.0]]\nstep_m = 1.5\n"
    ),
}


def _scenario(folder: Path, which: str) -> Path:
    path = folder / f"{which}_moving.toml"
    text = f'name = "{which}_moving"\nseed = {SEED}\n' + SCENARIOS[which].format(maps=MAPS)
    path.write_text(text + MOVING)
    return path


def _simulate(folder: Path, which: str) -> tuple[Path, Path]:
    scenario = _scenario(folder, which)
    log = folder / "log"
    assert main(["simulate", str(scenario), "--seed", str(SEED), "--out", str(log), "-q"]) == 0
    return scenario, log


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def moving(request, tmp_path_factory) -> tuple[Path, Path]:
    return _simulate(tmp_path_factory.mktemp(request.param), request.param)


@pytest.fixture(scope="module")
def corridor_log(tmp_path_factory) -> Path:
    return _simulate(tmp_path_factory.mktemp("corridor"), "corridor")[1]


def test_a_moving_run_from_its_log_equals_the_direct_run(tmp_path, moving):
    scenario, log = moving
    direct, logged = tmp_path / "direct", tmp_path / "logged"
    common = ["--estimator", "ekf", "--no-rerun", "--no-timing", "-q"]
    assert main(["run", str(scenario), "--seed", str(SEED), "--out", str(direct), *common]) == 0
    assert main(["run", "--log", str(log), "--out", str(logged), *common]) == 0
    for name in COMPARED:
        assert (logged / name).read_bytes() == (direct / name).read_bytes(), name


def test_a_moving_log_says_so_in_version_2_with_offsets_and_wheel_rolls(moving):
    _, log = moving
    manifest = tomllib.loads((log / "log.toml").read_text())
    assert manifest["format_version"] == 2
    assert manifest["sweep"] == {"continuous": True, "speed_mps": 0.3, "wheelbase_m": 0.4}
    assert (log / "pings.csv").read_text().splitlines()[0].endswith(",source,offset_s")
    assert (
        (log / "odometry.csv")
        .read_text()
        .splitlines()[0]
        .endswith(
            ",distance_m,turn1_right_m,turn1_left_m,straight_right_m,straight_left_m,"
            "turn2_right_m,turn2_left_m"
        )
    )


def test_without_offsets_a_sweeps_middle_is_halfway_between_its_first_and_last_ping():
    t = np.array([10.0, 10.5, 11.0, 20.0, 21.0, 21.5, 22.0])
    pings = Pings(t, np.zeros(7), np.ones(7), np.ones(7))
    bounds = np.array([0, 3, 7])
    np.testing.assert_array_equal(
        ping_offsets(pings, bounds), [-0.5, 0.0, 0.5, -1.0, 0.0, 0.5, 1.0]
    )


def _manifest(key: str, value: str | None):
    """An edit of ``log.toml``: ``key`` (``table.key``) set to ``value`` (TOML), or removed."""

    def edit(log: Path) -> None:
        doc = tomllib.loads((log / "log.toml").read_text())
        table, _, name = key.rpartition(".")
        where = doc[table] if table else doc
        if value is None:
            del where[name]
        else:
            where[name] = tomllib.loads(f"v = {value}")["v"]
        (log / "log.toml").write_text(tomli_w.dumps(doc))

    return edit


def _drop_column(name: str):
    def edit(log: Path) -> None:
        rows = [r.split(",") for r in (log / "odometry.csv").read_text().splitlines()]
        i = rows[0].index(name)
        (log / "odometry.csv").write_text("\n".join(",".join(r[:i] + r[i + 1 :]) for r in rows))

    return edit


BAD = {
    "no speed": (_manifest("sweep.speed_mps", None), "log.toml: sweep.speed_mps: missing"),
    "no wheelbase": (_manifest("sweep.wheelbase_m", None), "log.toml: sweep.wheelbase_m: missing"),
    "speed not positive": (
        _manifest("sweep.speed_mps", "0.0"),
        "log.toml: sweep.speed_mps: must be a positive number",
    ),
    "sweep in version 1": (
        _manifest("format_version", "1"),
        "log.toml: sweep: needs format_version = 2",
    ),
    "unknown version": (
        _manifest("format_version", "3"),
        "log.toml: format_version: format_version 3; this graphloc reads 1 or 2",
    ),
    "unknown sweep key": (
        _manifest("sweep.duration_s", "2.0"),
        "log.toml: sweep.duration_s: unknown key",
    ),
    "half the wheel rolls": (
        _drop_column("turn2_left_m"),
        "odometry.csv: turn2_left_m: missing column",
    ),
}


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_moving_log_is_one_line_naming_file_and_field(tmp_path, corridor_log, capsys, case):
    edit, expected = BAD[case]
    log = tmp_path / "bad"
    shutil.copytree(corridor_log, log)
    edit(log)
    code = main(["run", "--log", str(log), "--out", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("graphloc: error: ") and err.count("\n") == 1
    assert expected in err, err
    assert not (tmp_path / "out").exists()
