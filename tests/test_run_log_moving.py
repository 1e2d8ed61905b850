"""A run log of sweeps taken while moving: the log's replay equals the direct run."""

from __future__ import annotations

from pathlib import Path

import pytest

from graphloc.cli import main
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


@pytest.fixture(scope="module", params=sorted(SCENARIOS))
def moving(request, tmp_path_factory) -> tuple[Path, Path]:
    folder = tmp_path_factory.mktemp(request.param)
    scenario = _scenario(folder, request.param)
    log = folder / "log"
    assert main(["simulate", str(scenario), "--seed", str(SEED), "--out", str(log), "-q"]) == 0
    return scenario, log


def test_a_moving_run_from_its_log_equals_the_direct_run(tmp_path, moving):
    scenario, log = moving
    direct, logged = tmp_path / "direct", tmp_path / "logged"
    common = ["--estimator", "ekf", "--no-rerun", "--no-timing", "-q"]
    assert main(["run", str(scenario), "--seed", str(SEED), "--out", str(direct), *common]) == 0
    assert main(["run", "--log", str(log), "--out", str(logged), *common]) == 0
    for name in COMPARED:
        assert (logged / name).read_bytes() == (direct / name).read_bytes(), name
