"""The command line end to end: run, compare, replay's input checks, bad input, determinism."""

from __future__ import annotations

import json
from collections import Counter
from pathlib import Path

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from graphloc.cli import main
from graphloc.comparison import compare_scenario
from graphloc.outputs import entities
from graphloc.outputs.trajectory_io import read_tum
from graphloc.runner import run
from graphloc.world.scenario import bundled_datasets_dir

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"
SEED = 5


@pytest.fixture(scope="module")
def cli_run(tmp_path_factory):
    """``graphloc run`` on the short corridor, through main(), reproducible summary."""
    out = tmp_path_factory.mktemp("cli") / "run"
    code = main(["run", str(SHORT), "--seed", str(SEED), "--out", str(out), "--quiet",
                 "--no-timing"])  # fmt: skip
    assert code == 0
    return out


@pytest.fixture(scope="module")
def lib_run(tmp_path_factory):
    """The same run through the library, with timings, no recording."""
    return run(SHORT, seed=SEED, record=False)


def test_run_writes_every_file(cli_run):
    names = {p.name for p in cli_run.iterdir()}
    expected = {"run.rrd", "truth.tum", "isam2.tum", "odometry.tum", "summary.json",
                "summary.md", "timing.json", "steps.jsonl", "config.json",
                "covariances.json"}  # fmt: skip
    assert names == expected  # and no temporary file left behind


def test_summary_keys(cli_run, lib_run):
    summary = json.loads((cli_run / "summary.json").read_text())
    assert list(summary)[:6] == [
        "schema_version", "scenario", "seed", "steps", "distance_m", "estimators"
    ]  # fmt: skip
    assert summary["schema_version"] == 1
    assert summary["scenario"] == "corridor_short" and summary["seed"] == SEED
    assert summary["steps"] == len(lib_run.poses_true)
    assert summary["distance_m"] == pytest.approx(29.0, abs=1.0)
    for name in ("odometry", "isam2"):
        est = summary["estimators"][name]
        assert set(est["end_error"]) == {"x_m", "y_m", "theta_rad"}
        assert {"ate_rmse_m", "nees_mean"} <= set(est)
        assert "step_ms" not in est  # --no-timing
        assert set(lib_run.summary.to_dict()["estimators"][name]["step_ms"]) == {"median", "p99"}
    f = summary["features"]
    assert {"extracted", "associated", "gated_out", "classification"} <= set(f)
    assert f["associated"] + f["gated_out"] + f["ambiguous"] == f["extracted"]
    assert 0.0 <= f["classification"]["wall_rate"] <= 1.0


def test_tum_files_hold_the_runs_poses(cli_run, lib_run):
    _, truth = read_tum(cli_run / "truth.tum")
    np.testing.assert_allclose(truth, lib_run.poses_true, atol=2e-9)
    for name in ("isam2", "odometry"):
        t, poses = read_tum(cli_run / f"{name}.tum")
        np.testing.assert_array_equal(t, np.arange(len(truth)))
        est = lib_run.localizations[name].poses
        np.testing.assert_allclose(poses[:, :2], est[:, :2], atol=2e-9)
        dtheta = np.angle(np.exp(1j * (poses[:, 2] - est[:, 2])))
        np.testing.assert_allclose(dtheta, 0.0, atol=1e-8)


def test_summary_end_error_matches_the_trajectories(cli_run):
    summary = json.loads((cli_run / "summary.json").read_text())
    _, truth = read_tum(cli_run / "truth.tum")
    _, odo = read_tum(cli_run / "odometry.tum")
    e = summary["estimators"]["odometry"]["end_error"]
    assert e["x_m"] == pytest.approx(abs(odo[-1, 0] - truth[-1, 0]), abs=1e-8)
    assert e["y_m"] == pytest.approx(abs(odo[-1, 1] - truth[-1, 1]), abs=1e-8)
    ate = np.sqrt(np.mean(np.sum((odo[:, :2] - truth[:, :2]) ** 2, axis=1)))
    assert summary["estimators"]["odometry"]["ate_rmse_m"] == pytest.approx(ate, rel=1e-6)


def test_same_seed_gives_identical_files(cli_run, lib_run, tmp_path):
    again = tmp_path / "again"
    assert main(["run", str(SHORT), "--seed", str(SEED), "--out", str(again), "-q",
                 "--no-timing", "--no-rerun"]) == 0  # fmt: skip
    for name in ("summary.json", "summary.md", "truth.tum", "isam2.tum", "odometry.tum"):
        assert (again / name).read_bytes() == (cli_run / name).read_bytes(), name
    # With timings, summary.json differs from the reproducible one only in step_ms.
    timed = json.loads((lib_run.write(tmp_path / "lib"))["summary.json"].read_text())
    for est in timed["estimators"].values():
        del est["step_ms"], est["finish_ms"]
    assert timed == json.loads((cli_run / "summary.json").read_text())


def test_different_seed_gives_a_different_run(cli_run, tmp_path):
    other = tmp_path / "other"
    assert main(["run", str(SHORT), "--seed", str(SEED + 1), "--out", str(other), "-q",
                 "--no-rerun"]) == 0  # fmt: skip
    assert (other / "odometry.tum").read_bytes() != (cli_run / "odometry.tum").read_bytes()


def test_recording_of_a_real_run(cli_run):
    n = json.loads((cli_run / "summary.json").read_text())["steps"]
    rows: Counter[str] = Counter()
    static = {}
    for chunk in RrdReader(cli_run / "run.rrd").stream().to_chunks():
        static[chunk.entity_path] = chunk.is_static
        if not chunk.is_static:
            batch = chunk.to_record_batch()
            steps = pa.array(batch.column(batch.schema.get_field_index("step"))).to_pylist()
            rows[chunk.entity_path] += len(steps)
    assert static["/" + entities.MAP_WALLS] and static["/" + entities.MAP_CORNERS]
    for entity in entities.entity_paths(["isam2", "odometry"]):
        assert rows["/" + entity] == n, entity
    for series in entities.SERIES:
        assert rows["/" + entities.series_path(series, "isam2")] == n


def test_run_prints_table_one(tmp_path, capsys):
    assert main(["run", str(SHORT), "--out", str(tmp_path / "t"), "--no-rerun", "-q"]) == 0
    out = capsys.readouterr().out
    assert "εx [m]" in out and "odometry only" in out and "iSAM2" in out and "0.631" in out


@pytest.fixture(scope="module")
def compared(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp") / "c"
    code = main(["compare", str(SHORT), "--trials", "3", "--out", str(out), "--quiet"])
    assert code == 0
    return out


def test_compare_end_to_end(compared):
    results = json.loads((compared / "results.json").read_text())
    assert results["trials_completed"] == 3 and not results["interrupted"]
    assert len(set(results["seeds"])) == 3
    for name in ("odometry", "ekf", "isam2", "batch", "fixed_lag"):
        r = results["estimators"][name]
        assert set(r["end_error"]["x_m"]) == {"median", "mean", "p95"}
        assert set(r["ate_rmse_m"]) == {"median", "mean", "p95"}
        lo, hi = r["nees"]["band_95"]
        # χ²_9 quantiles 2.700 and 19.023 (tables), over 3 trials
        assert lo == pytest.approx(2.700 / 3, abs=1e-3) and hi == pytest.approx(
            19.023 / 3, abs=1e-3
        )
        nees = r["nees"]
        mlo, mhi = nees["mean_band"]
        assert nees["pass"] == (
            nees["steps_in_band"] >= nees["steps_in_band_min"] and mlo <= nees["mean"] <= mhi
        )
        assert r["step_ms"]["median"] > 0
    lines = (compared / "trials.jsonl").read_text().splitlines()
    assert len(lines) == 3
    report = (compared / "report.md").read_text()
    assert "0.631" in report and "0.035" in report and "Table 1" in report
    for png in ("paths_odometry.png", "paths_estimated.png", "error_vs_step.png",
                "nees_vs_step.png"):  # fmt: skip
        data = (compared / png).read_bytes()
        assert data[:8] == b"\x89PNG\r\n\x1a\n" and len(data) > 5000


def test_compare_all_estimators_see_the_same_runs(compared):
    trials = [json.loads(x) for x in (compared / "trials.jsonl").read_text().splitlines()]
    results = json.loads((compared / "results.json").read_text())
    odo = [t["estimators"]["odometry"]["end_error"]["x_m"] for t in trials]
    assert results["estimators"]["odometry"]["end_error"]["x_m"]["median"] == pytest.approx(
        float(np.median(odo))
    )


def test_interrupted_compare_keeps_finished_trials(tmp_path):
    seen = []

    def stop_after_first(record):
        seen.append(record["trial"])
        raise KeyboardInterrupt

    res = compare_scenario(SHORT, trials=3, out_dir=tmp_path, progress=False,
                           on_trial=stop_after_first)  # fmt: skip
    assert res.interrupted and seen == [0]
    assert len((tmp_path / "trials.jsonl").read_text().splitlines()) == 1
    results = json.loads((tmp_path / "results.json").read_text())
    assert results["trials_completed"] == 1 and results["trials_requested"] == 3
    assert "Interrupted" in (tmp_path / "report.md").read_text()
    # Resuming runs only the missing trials.
    done = []
    res = compare_scenario(SHORT, trials=2, out_dir=tmp_path, progress=False, resume=True,
                           on_trial=lambda r: done.append(r["trial"]))  # fmt: skip
    assert done == [1] and res.results["trials_completed"] == 2


def _one_error_line(capsys) -> str:
    err = capsys.readouterr().err
    lines = err.strip().splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("graphloc: error: ")
    assert "Traceback" not in err
    return lines[0]


def test_missing_scenario(tmp_path, capsys):
    missing = tmp_path / "nope.toml"
    assert main(["run", str(missing), "--out", str(tmp_path / "o")]) == 2
    assert str(missing) in _one_error_line(capsys)


def test_malformed_scenario_names_file_and_field(tmp_path, capsys):
    map_file = (SHORT.parent / "../maps/corridor.toml").resolve()
    bad = tmp_path / "bad.toml"
    text = SHORT.read_text().replace('"../maps/corridor.toml"', f'"{map_file}"')
    bad.write_text(text.replace("[path]", "[path]\nstep_mm = 2.0", 1))
    assert main(["run", str(bad), "--out", str(tmp_path / "o"), "--no-rerun"]) == 2
    line = _one_error_line(capsys)
    assert str(bad) in line and "path.step_mm" in line and "step_m" in line


def test_unwritable_out_dir(tmp_path, capsys):
    blocker = tmp_path / "file"
    blocker.write_text("not a folder")
    bad = blocker / "out"
    assert main(["run", str(SHORT), "--out", str(bad), "--no-rerun"]) == 2
    assert str(bad) in _one_error_line(capsys)
    assert main(["compare", str(SHORT), "--trials", "1", "--out", str(bad)]) == 2
    assert str(bad) in _one_error_line(capsys)


def test_unknown_estimator(tmp_path, capsys):
    assert main(["run", str(SHORT), "--estimator", "ekff", "--out", str(tmp_path)]) == 2
    line = _one_error_line(capsys)
    assert "--estimator" in line and "'ekf'" in line
    assert list(tmp_path.iterdir()) == []


def test_replay_of_a_file_that_is_not_a_recording(tmp_path, capsys):
    fake = tmp_path / "run.rrd"
    fake.write_text("hello")
    assert main(["replay", str(fake)]) == 2
    assert str(fake) in _one_error_line(capsys)


@pytest.mark.parametrize(
    "argv",
    [
        ["run", "--seed", "-3"],
        ["run", "--seed", "x"],
        ["compare", "--trials", "0"],
        ["compare", "--jobs", "0"],
        ["frobnicate"],
        [],
        ["replay"],
    ],
)
def test_bad_arguments(argv, capsys):
    assert main(argv) == 2
    _one_error_line(capsys)


def test_missing_scheduler_extra_or_bad_address(tmp_path, capsys):
    code = main(["compare", str(SHORT), "--trials", "1", "--out", str(tmp_path),
                 "--scheduler", "tcp://127.0.0.1:1"])  # fmt: skip
    assert code == 2
    assert "--scheduler" in _one_error_line(capsys)
    assert list(tmp_path.iterdir()) == []


def test_help_exits_zero(capsys):
    with pytest.raises(SystemExit) as ex:
        main(["run", "--help"])
    assert ex.value.code == 0
    assert "--estimator" in capsys.readouterr().out


def test_package_paths_exist():
    assert Path(SHORT).is_file()
