"""Determinism and nothing lost.

Same scenario and seed: byte-identical ``summary.json`` (timings off, ``--no-timing``),
TUM files, ``config.json`` and ``summary.md``, in one process and across two processes
(another interpreter, another hash seed); the Rerun recording differs only in its start
time and the measured step times. Different seeds: different runs. An interrupted
``graphloc compare`` keeps every finished trial, writes a valid report of them, and a
resumed comparison ends exactly where an uninterrupted one does.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from rerun.chunk import RrdReader

from graphloc import comparison as compare
from graphloc.cli import EXIT_INTERRUPTED, main
from graphloc.world.scenario import bundled_datasets_dir

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"
MAP = (bundled_datasets_dir() / "maps" / "corridor.toml").resolve()
SEED = 21
REPRODUCIBLE = ("summary.json", "summary.md", "config.json", "truth.tum", "isam2.tum",
                "odometry.tum")  # fmt: skip
# Every random stream in play: odometry, sonar, the faults, the start estimate.
FAULTS = """
[faults]
ghost_rate = 0.5
misclassification_rate = 0.05
slip_step = 9
slip_m = 0.2
slip_rad = 0.05
dropout_start_step = 14
dropout_steps = 2
"""


@pytest.fixture(scope="module")
def scenario(tmp_path_factory) -> Path:
    """The short corridor with several faults on, as a file of its own."""
    path = tmp_path_factory.mktemp("scn") / "faulty_short.toml"
    text = SHORT.read_text().replace('"../maps/corridor.toml"', json.dumps(str(MAP)))
    path.write_text(text + FAULTS)
    return path


def _run_argv(scenario: Path, out: Path, seed: int = SEED) -> list[str]:
    return ["run", str(scenario), "--seed", str(seed), "--out", str(out), "-q", "--no-timing"]


@pytest.fixture(scope="module")
def runs(scenario, tmp_path_factory) -> dict[str, Path]:
    """Two runs in this process and one in another, same scenario and seed."""
    root = tmp_path_factory.mktemp("runs")
    out = {k: root / k for k in ("first", "second", "other_process")}
    assert main(_run_argv(scenario, out["first"])) == 0
    assert main(_run_argv(scenario, out["second"])) == 0
    env = {**os.environ, "PYTHONHASHSEED": "12345"}
    env.pop("GRAPHLOC_DEBUG", None)
    proc = subprocess.run(
        [sys.executable, "-m", "graphloc.cli", *_run_argv(scenario, out["other_process"])],
        capture_output=True,
        text=True,
        timeout=300,
        env=env,
    )
    assert proc.returncode == 0, proc.stderr
    return out


@pytest.mark.parametrize("name", REPRODUCIBLE)
@pytest.mark.parametrize("other", ["second", "other_process"])
def test_same_seed_gives_byte_identical_files(runs, name, other):
    a, b = (runs["first"] / name).read_bytes(), (runs[other] / name).read_bytes()
    assert a == b, name


def test_the_reproducible_run_had_faults_and_no_timings(runs):
    summary = json.loads((runs["first"] / "summary.json").read_text())
    kinds = {f["kind"] for f in summary["faults"]}
    assert {"ghost", "misclassification", "slip", "dropout"} <= kinds
    for est in summary["estimators"].values():
        assert "step_ms" not in est and "finish_ms" not in est


def _recording_content(path: Path) -> dict[tuple[str, str], str]:
    """Every logged value except row ids, keyed by entity and column.

    Per column the values of all its rows, as a sorted multiset: the logger's batcher
    groups rows into chunks by wall-clock time, so two equal recordings may be chunked
    differently (and a row absent from a merged chunk's column reads as null there).
    Values are compared through their ``repr`` so that NaN equals NaN.
    """
    out: dict[tuple[str, str], list[str]] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        batch = chunk.to_record_batch()
        for i, name in enumerate(batch.schema.names):
            if name == "rerun.controls.RowId":  # time-based ids, unique by design
                continue
            values = batch.column(i).to_pylist()
            key = (chunk.entity_path, name)
            out.setdefault(key, []).extend(repr(v) for v in values if v is not None)
    return {k: "\n".join(sorted(v)) for k, v in out.items()}


@pytest.mark.parametrize("other", ["second", "other_process"])
def test_recordings_differ_only_in_their_times(runs, other):
    a = _recording_content(runs["first"] / "run.rrd")
    b = _recording_content(runs[other] / "run.rrd")
    assert a.keys() == b.keys()
    differ = {k for k in a if a[k] != b[k]}
    timing = {k for k in a if k[0].startswith("/metrics/step_ms/")}
    assert ("/__properties", "RecordingInfo:start_time") in a
    assert differ <= {("/__properties", "RecordingInfo:start_time"), *timing}, differ
    # Everything that is not a time is there and equal: poses, scans, features, errors.
    assert len(a) - len(differ) > 20


def test_different_seeds_give_different_runs(runs, scenario, tmp_path):
    other = tmp_path / "other_seed"
    assert main([*_run_argv(scenario, other, SEED + 1), "--no-rerun"]) == 0
    first = runs["first"]
    # The planned stops are the same; everything drawn at random differs.
    assert (other / "truth.tum").read_bytes() == (first / "truth.tum").read_bytes()
    for name in ("isam2.tum", "odometry.tum", "summary.json"):
        assert (other / name).read_bytes() != (first / name).read_bytes(), name
    a = json.loads((first / "config.json").read_text())
    b = json.loads((other / "config.json").read_text())
    assert a["seed"] == SEED and b["seed"] == SEED + 1
    a["seed"], a["run"]["seed"], a["run"]["rerun"] = b["seed"], b["run"]["seed"], b["run"]["rerun"]
    assert a == b  # the configuration differs only in the seed (and the recording switch)
    ghosts = [
        [f["detail"] for f in json.loads((d / "summary.json").read_text())["faults"]]
        for d in (first, other)
    ]
    assert ghosts[0] != ghosts[1]  # the fault stream follows the seed too


# ---- an interrupted comparison


def _strict_json(path: Path) -> dict:
    def no_constant(name: str):
        raise AssertionError(f"{path.name} holds {name}")

    return json.loads(path.read_text(), parse_constant=no_constant)


def _without_times(obj):
    """Results with every wall time removed (the only thing two comparisons may differ in)."""
    if isinstance(obj, dict):
        return {k: _without_times(v) for k, v in obj.items() if k not in ("step_ms", "finish_ms")}
    if isinstance(obj, list):
        return [_without_times(v) for v in obj]
    return obj


def test_interrupted_compare_keeps_its_trials_and_resumes_to_the_same_results(
    tmp_path, capsys, monkeypatch
):
    trials, stop_at = 3, 2
    real_trial = compare.run_trial

    def ctrl_c_during_trial(scenario, trial, seed, *args, **kwargs):
        if trial == stop_at:  # Ctrl-C while this trial computes: it never finishes
            raise KeyboardInterrupt
        return real_trial(scenario, trial, seed, *args, **kwargs)

    out = tmp_path / "interrupted"
    argv = ["compare", str(SHORT), "--trials", str(trials), "--out", str(out), "-q"]
    with monkeypatch.context() as m:
        m.setattr(compare, "run_trial", ctrl_c_during_trial)
        assert main(argv) == EXIT_INTERRUPTED
    err = capsys.readouterr().err.strip().splitlines()
    assert err == [f"graphloc: interrupted; kept {stop_at} finished trial(s) in {out}"]

    lines = (out / "trials.jsonl").read_text().splitlines()
    assert [json.loads(x)["trial"] for x in lines] == list(range(stop_at))
    results = _strict_json(out / "results.json")
    assert results["interrupted"] and results["trials_completed"] == stop_at
    assert results["trials_requested"] == trials
    report = (out / "report.md").read_text()
    assert "Interrupted" in report and "Table 1" in report
    for png in ("error_vs_step.png", "nees_vs_step.png", "paths_estimated.png"):
        assert (out / png).read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert not [p.name for p in out.iterdir() if p.name.startswith(".") or ".part" in p.name]

    # A crash in the middle of appending the next trial leaves a cut line; it is skipped.
    with open(out / "trials.jsonl", "a", encoding="utf-8") as f:
        f.write('{"trial": 2, "seed": 13, "estim')
    assert main([*argv, "--resume"]) == 0
    resumed = _strict_json(out / "results.json")
    assert not resumed["interrupted"] and resumed["trials_completed"] == trials

    # Uninterrupted: the same results but for the wall times.
    whole = tmp_path / "whole"
    assert main(["compare", str(SHORT), "--trials", str(trials), "--out", str(whole), "-q"]) == 0
    assert _without_times(resumed) == _without_times(_strict_json(whole / "results.json"))
    assert math.isfinite(resumed["estimators"]["isam2"]["ate_rmse_m"]["median"])
