"""Resumable comparisons: a resume continues exactly the folder's comparison, or refuses.

Every ``trials.jsonl`` line is checked against the record's schema on reading; what does
not conform is skipped and reported (its trial runs again), never an internal error and
never a NaN that silently turns an aggregate into ``null``. A request for a huge number
of trials starts at once: the trials are generated as they are taken.
"""

from __future__ import annotations

import json
import math
import os
import resource
import signal
import subprocess
import sys
import time

import pytest

from graphloc.cli import main
from graphloc.comparison import compare_scenario
from graphloc.evaluation.aggregation import aggregate
from graphloc.world.scenario import bundled_datasets_dir

SCENARIOS = bundled_datasets_dir() / "scenarios"
SHORT = SCENARIOS / "corridor_short.toml"
FIRST_SEED = 11  # corridor_short's seed


@pytest.fixture(scope="module")
def two_trials(tmp_path_factory):
    out = tmp_path_factory.mktemp("cmp")
    compare_scenario(SHORT, trials=2, out_dir=out, progress=False)
    return (out / "trials.jsonl").read_bytes()


def resume(out, trials=2, seed=None):
    ran: list[int] = []
    written = compare_scenario(
        SHORT,
        trials=trials,
        out_dir=out,
        seed=seed,
        progress=False,
        resume=True,
        on_trial=lambda r: ran.append(r["trial"]),
    )
    return ran, written.results


def one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("graphloc: error: "), err
    return lines[0]


# ---- the folder's comparison, or a refusal


@pytest.mark.parametrize(
    "argv",
    [
        ["--seed", str(FIRST_SEED + 1)],  # another first seed
        ["--seed", str(FIRST_SEED - 1)],
        [],  # another scenario (below)
    ],
    ids=["next-seed", "earlier-seed", "other-scenario"],
)
def test_a_resume_of_another_comparison_is_refused(argv, two_trials, tmp_path, capsys):
    jsonl = tmp_path / "trials.jsonl"
    jsonl.write_bytes(two_trials)
    scenario = SHORT if argv else SCENARIOS / "faults_slip.toml"
    code = main(["compare", str(scenario), "--trials", "2", "--out", str(tmp_path), "--resume",
                 "-q", *argv])  # fmt: skip
    line = one_error_line(capsys.readouterr().err)
    assert code == 2 and str(jsonl) in line and "--resume" in line and "another comparison" in line
    assert jsonl.read_bytes() == two_trials and sorted(os.listdir(tmp_path)) == ["trials.jsonl"]


def test_a_resume_with_more_trials_continues_the_same_seeds(two_trials, tmp_path):
    (tmp_path / "trials.jsonl").write_bytes(two_trials)
    ran, results = resume(tmp_path, trials=3)
    assert ran == [2] and results["seeds"] == [FIRST_SEED, FIRST_SEED + 1, FIRST_SEED + 2]


def test_a_tampered_trial_index_is_skipped_and_its_trial_runs_again(two_trials, tmp_path, capsys):
    first, second = two_trials.splitlines(keepends=True)
    rec = json.loads(second)
    rec["trial"] = 5  # its seed stays that of trial 1
    (tmp_path / "trials.jsonl").write_bytes(first + json.dumps(rec).encode() + b"\n")
    ran, results = resume(tmp_path)
    assert ran == [1] and "skipped 1 unreadable line" in capsys.readouterr().err
    assert results["seeds"] == [FIRST_SEED, FIRST_SEED + 1] and results["trials_completed"] == 2


def test_a_repeated_trial_is_counted_once(two_trials, tmp_path, capsys):
    first, second = two_trials.splitlines(keepends=True)
    (tmp_path / "trials.jsonl").write_bytes(first + first + second)
    ran, results = resume(tmp_path)
    assert ran == [] and "skipped 1 unreadable line" in capsys.readouterr().err
    assert results["seeds"] == [FIRST_SEED, FIRST_SEED + 1] and results["trials_completed"] == 2


# ---- every line checked against the schema


def _set(path, value):
    def edit(rec):
        *keys, last = path
        node = rec
        for k in keys:
            node = node[k]
        if value is DELETE:
            del node[last]
        else:
            node[last] = value
        return json.dumps(rec).encode()

    return edit


DELETE = object()

BAD_LINES = {
    "nees-null": _set(["estimators", "ekf", "nees"], None),
    "nees-missing": _set(["estimators", "batch", "nees"], DELETE),
    "classification-null": _set(["features", "classification"], None),
    "classification-rate-missing": _set(["features", "classification", "wall_rate"], DELETE),
    "end-error-null": _set(["estimators", "isam2", "end_error"], None),
    "end-error-x-null": _set(["estimators", "odometry", "end_error", "x_m"], None),
    "step-ms-string": _set(["estimators", "ekf", "step_ms", "median"], "fast"),
    "estimator-missing": _set(["estimators", "fixed_lag"], DELETE),
    "series-too-short": lambda rec: _set(
        ["estimators", "ekf", "position_error_m"], rec["estimators"]["ekf"]["position_error_m"][:3]
    )(rec),
    "trial-bool": _set(["trial"], True),
    "nan": lambda rec: json.dumps(rec).replace('"ate_rmse_m": ', '"ate_rmse_m": NaN, "a": ', 1)
    .encode(),
    "infinity": lambda rec: json.dumps({**rec, "distance_m": math.inf}).encode(),
    "negative-infinity-in-nees": lambda rec: _set(
        ["estimators", "ekf", "nees"], [-math.inf, *rec["estimators"]["ekf"]["nees"][1:]]
    )(rec),
    "not-utf8": lambda rec: json.dumps(rec).encode().replace(b'"ekf"', b'"ek\xff"', 1),
    "not-an-object": lambda rec: b"[1, 2]",
}  # fmt: skip


@pytest.mark.parametrize("bad", list(BAD_LINES.values()), ids=list(BAD_LINES))
def test_a_line_that_does_not_conform_is_skipped_reported_and_run_again(
    bad, two_trials, tmp_path, capsys
):
    first, second = two_trials.splitlines(keepends=True)
    (tmp_path / "trials.jsonl").write_bytes(first + bad(json.loads(second)) + b"\n")
    ran, results = resume(tmp_path)
    err = capsys.readouterr().err
    assert ran == [1] and "skipped 1 unreadable line" in err and "line 2: " in err
    assert results["seeds"] == [FIRST_SEED, FIRST_SEED + 1]
    ekf = results["estimators"]["ekf"]
    assert None not in (ekf["ate_rmse_m"]["mean"], ekf["nees"]["mean"], results["distance_m"])
    assert ran == [1] and resume(tmp_path)[0] == []  # the trial run again was kept


def test_the_command_line_reports_a_skipped_line_in_one_line(two_trials, tmp_path, capsys):
    first, second = two_trials.splitlines(keepends=True)
    (tmp_path / "trials.jsonl").write_bytes(
        first + second.replace(b'"nees": [', b'"nees": null, "n": [')
    )
    code = main(["compare", str(SHORT), "--trials", "2", "--out", str(tmp_path), "--resume", "-q"])
    err = capsys.readouterr().err.splitlines()
    assert code == 0 and len(err) == 1 and "skipped 1 unreadable line" in err[0]
    assert "estimators." in err[0] and "nees" in err[0]


def test_an_aggregate_is_never_nulled_by_a_nan(two_trials):
    records = [json.loads(line) for line in two_trials.splitlines()]
    records[1]["estimators"]["ekf"]["end_error"]["x_m"] = math.nan
    with pytest.raises(ValueError, match=r"estimators\.ekf\.end_error.*nan, not finite"):
        aggregate(records, "corridor_short", 2)
    records = [json.loads(line) for line in two_trials.splitlines()]
    records[0]["estimators"]["batch"]["nees"][3] = math.inf
    with pytest.raises(ValueError, match=r"trial 0: estimators\.batch\.nees.*not finite"):
        aggregate(records, "corridor_short", 2)


# ---- large requests stream


def _limit_memory():  # the child's address space: a list of 10^9 seeds cannot fit
    limit = 6 * 1024**3
    resource.setrlimit(resource.RLIMIT_AS, (limit, limit))


def test_a_billion_trials_start_at_once(tmp_path):
    # In a process of its own with bounded memory: a list of every seed would not fit.
    code = f"""
from graphloc.comparison import compare
def stop(record):
    raise KeyboardInterrupt
result = compare({str(SHORT)!r}, trials=1_000_000_000, on_trial=stop)
assert result.interrupted and result.trials_completed == 1, result
assert result.trials_requested == 1_000_000_000 and result.seeds == ({FIRST_SEED},)
"""
    proc = subprocess.run(
        [sys.executable, "-c", code], capture_output=True, text=True, timeout=300,
        preexec_fn=_limit_memory,
    )  # fmt: skip
    assert proc.returncode == 0, proc.stderr


@pytest.mark.parametrize("jobs", ["1", "2"])
def test_a_billion_trials_from_the_command_line_keep_the_first_ones(jobs, tmp_path):
    out = tmp_path / "cmp"
    cmd = [sys.executable, "-m", "graphloc.cli", "compare", str(SHORT), "--trials",
           "1000000000", "--jobs", jobs, "--out", str(out), "-q"]  # fmt: skip
    with open(tmp_path / "err.txt", "w") as err:
        proc = subprocess.Popen(cmd, stderr=err, preexec_fn=_limit_memory)
    jsonl = out / "trials.jsonl"
    deadline = time.monotonic() + 300
    while not (jsonl.exists() and jsonl.read_bytes().count(b"\n") >= 2):
        assert proc.poll() is None, (tmp_path / "err.txt").read_text()
        assert time.monotonic() < deadline
        time.sleep(0.05)
    proc.send_signal(signal.SIGINT)
    assert proc.wait(timeout=300) == 130
    results = json.loads((out / "results.json").read_text())
    assert results["trials_requested"] == 1_000_000_000 and results["trials_completed"] >= 2
