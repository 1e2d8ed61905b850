"""Signals and processes: whatever ends graphloc, it ends cleanly and alone.

SIGINT (Ctrl-C), SIGTERM and SIGHUP: one line on stderr, exit 128 + the signal's number,
what is being written finished or removed, what finished kept. No worker process outlives
graphloc, SIGKILL included. Temporary files of graphloc's own naming that a killed run
left are removed at the next run into the folder. The processes are the real command
line (``python -m graphloc.cli``) where a real signal is the point; a signal at an exact
moment (inside a write, after the last trial) is sent from inside the process.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

import graphloc.atomic as atomic
import graphloc.comparison as comparison
from graphloc.cli import main
from graphloc.world.scenario import bundled_datasets_dir

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"
CORRIDOR = bundled_datasets_dir() / "scenarios" / "corridor.toml"
WAIT_S = 120.0  # how long a process may take to reach the state a test waits for


def cli_command(*args: str | Path) -> list[str]:
    return [sys.executable, "-m", "graphloc.cli", *map(str, args)]


def wait_for(condition, proc: subprocess.Popen | None = None) -> None:
    """Poll ``condition`` until it holds (the process must not end first)."""
    deadline = time.monotonic() + WAIT_S
    while not condition():
        assert proc is None or proc.poll() is None, "the process ended before the test's moment"
        assert time.monotonic() < deadline, "the process never reached the test's moment"
        time.sleep(0.02)


def all_files(root: Path) -> list[str]:
    return sorted(str(p.relative_to(root)) for p in root.rglob("*"))


def stderr_lines(path: Path) -> list[str]:
    return [line for line in path.read_text().splitlines() if line.strip()]


@pytest.fixture
def spawned():
    """Processes a test starts; any left alive (and their children) are ended after it."""
    procs: list[psutil.Process] = []
    yield procs
    for proc in procs:
        try:
            for p in [*proc.children(recursive=True), proc]:
                p.kill()
        except psutil.NoSuchProcess:
            pass


def start(spawned, tmp_path: Path, *args: str | Path, **kw) -> tuple[subprocess.Popen, Path]:
    err = tmp_path / "stderr.txt"
    with open(err, "w") as f:
        proc = subprocess.Popen(cli_command(*args), stdout=subprocess.DEVNULL, stderr=f, **kw)
    spawned.append(psutil.Process(proc.pid))
    return proc, err


# ---- a run ended by a signal


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP", "SIGINT"])
def test_a_signal_during_a_run_ends_it_with_one_line_and_leaves_nothing(signame, tmp_path, spawned):
    signum = getattr(signal, signame)
    out = tmp_path / "out"
    proc, err = start(spawned, tmp_path, "run", CORRIDOR, "--out", out, "-q")
    # The lock beside the folder exists from the start of the computing to the end.
    wait_for((tmp_path / ".out.lock").exists, proc)
    proc.send_signal(signum)
    assert proc.wait(timeout=WAIT_S) == 128 + signum
    assert stderr_lines(err) == [f"graphloc: interrupted ({signame})"]
    assert all_files(tmp_path) == ["out", "stderr.txt"]  # no .part, no lock, no half run


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP"])
def test_a_signal_inside_a_write_removes_it_and_keeps_the_earlier_run(
    signame, tmp_path, capsys, monkeypatch
):
    out = tmp_path / "out"
    assert main(["run", str(SHORT), "--out", str(out), "--seed", "1", "-q"]) == 0
    before = {p.name: p.read_bytes() for p in out.iterdir()}
    real_fsync = os.fsync
    writes = []

    def fsync_then_signal(fd):
        real_fsync(fd)
        writes.append(fd)
        if len(writes) == 3:  # inside the third file's write, before its rename
            os.kill(os.getpid(), getattr(signal, signame))

    monkeypatch.setattr(atomic.os, "fsync", fsync_then_signal)
    capsys.readouterr()
    code = main(["run", str(SHORT), "--out", str(out), "--seed", "2", "-q"])
    assert code == 128 + getattr(signal, signame)
    assert capsys.readouterr().err.splitlines() == [f"graphloc: interrupted ({signame})"]
    assert {p.name: p.read_bytes() for p in out.iterdir()} == before
    assert all_files(tmp_path) == sorted(["out", *(f"out/{n}" for n in before)])


def test_stale_temporaries_of_a_killed_run_are_removed_at_the_next_run(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / ".run.rrd.k3j4h_g6.part").write_bytes(b"half a recording")
    (out / ".summary.md.abcdefgh.part").write_text("half a summary")
    (tmp_path / ".out.x1y2z3w4.part").mkdir()  # a run folder being built
    (tmp_path / ".out.x1y2z3w4.part" / "truth.tum").write_text("0 0 0\n")
    (tmp_path / ".out.q1w2e3r4.old").mkdir()  # an earlier run being replaced
    (tmp_path / ".notes.part").write_text("not graphloc's: kept\n")
    (tmp_path / ".outer.abcdefgh.part").write_text("another folder's: kept\n")
    assert main(["run", str(SHORT), "--out", str(out), "--no-rerun", "-q"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == [
        ".notes.part",
        ".outer.abcdefgh.part",
        "out",
    ]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


def test_a_killed_run_leaves_only_temporaries_the_next_run_removes(tmp_path, spawned):
    out = tmp_path / "out"
    proc, _ = start(spawned, tmp_path, "run", CORRIDOR, "--out", out, "-q")
    wait_for((tmp_path / ".out.lock").exists, proc)
    proc.send_signal(signal.SIGKILL)
    proc.wait(timeout=WAIT_S)
    assert main(["run", str(SHORT), "--out", str(out), "--no-rerun", "-q"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out", "stderr.txt"]
    assert not [p.name for p in out.iterdir() if p.name.startswith(".")]


# ---- a comparison's workers never outlive it


def live(procs: list[psutil.Process]) -> list[int]:
    alive = []
    for p in procs:
        try:
            if p.status() != psutil.STATUS_ZOMBIE:
                alive.append(p.pid)
        except psutil.NoSuchProcess:
            pass
    return alive


@pytest.mark.parametrize("signame", ["SIGTERM", "SIGHUP", "SIGINT", "SIGKILL"])
def test_no_worker_outlives_a_comparison_whatever_signal_ends_it(signame, tmp_path, spawned):
    out = tmp_path / "cmp"
    proc, err = start(
        spawned, tmp_path, "compare", SHORT, "--trials", "400", "--jobs", "2", "--out", out, "-q"
    )
    parent = psutil.Process(proc.pid)
    jsonl = out / "trials.jsonl"
    wait_for(lambda: jsonl.exists() and jsonl.read_bytes().count(b"\n") >= 1, proc)
    workers = parent.children(recursive=True)
    spawned.extend(workers)
    assert len(workers) >= 2
    proc.send_signal(getattr(signal, signame))
    code = proc.wait(timeout=WAIT_S)
    deadline = time.monotonic() + WAIT_S
    while live(workers) and time.monotonic() < deadline:
        time.sleep(0.05)
    assert live(workers) == []
    if signame != "SIGKILL":
        assert code == 128 + getattr(signal, signame)
        lines = stderr_lines(err)
        assert len(lines) == 1 and lines[0].startswith("graphloc: interrupted; kept "), lines
        results = json.loads((out / "results.json").read_text())
        assert results["interrupted"] and results["trials_completed"] >= 1


# ---- Ctrl-C at any moment


def test_ctrl_c_while_python_is_importing_is_one_line_and_exit_130(tmp_path, spawned):
    # -X importtime reports each import as it completes: numpy done means the heavy
    # imports (GTSAM, matplotlib, the estimators) are under way.
    cmd = [sys.executable, "-X", "importtime", "-m", "graphloc.cli", "run", str(SHORT)]
    cmd += ["--out", str(tmp_path / "out"), "-q"]
    proc = subprocess.Popen(cmd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    spawned.append(psutil.Process(proc.pid))
    lines = []
    for line in proc.stderr:
        lines.append(line)
        if re.search(r"\|\s+numpy$", line.rstrip()):
            break
    proc.send_signal(signal.SIGINT)
    rest = proc.stderr.read()
    assert proc.wait(timeout=WAIT_S) == 130
    ours = [x for x in (lines + rest.splitlines()) if not x.startswith("import time:")]
    assert [x.strip() for x in ours if x.strip()] == ["graphloc: interrupted (SIGINT)"]


def test_ctrl_c_after_every_trial_finished_still_writes_the_results(tmp_path, capsys, monkeypatch):
    real = comparison.comparison_figures

    def interrupted_figures(*args, **kwargs):
        os.kill(os.getpid(), signal.SIGINT)  # while the figures are being drawn
        return real(*args, **kwargs)

    monkeypatch.setattr(comparison, "comparison_figures", interrupted_figures)
    out = tmp_path / "cmp"
    code = main(["compare", str(SHORT), "--trials", "2", "--out", str(out), "-q"])
    assert code == 130
    assert capsys.readouterr().err.splitlines() == ["graphloc: interrupted (SIGINT)"]
    results = json.loads((out / "results.json").read_text())
    assert results["trials_completed"] == 2 and "report.md" in os.listdir(out)
    assert not [n for n in os.listdir(out) if n.startswith(".")]


def test_ctrl_c_in_a_folder_with_an_earlier_comparison(tmp_path, capsys, monkeypatch):
    out = tmp_path / "cmp"
    assert (
        main(["compare", str(SHORT), "--trials", "1", "--seed", "5", "--out", str(out), "-q"]) == 0
    )
    real = comparison.run_trial

    def interrupted_trial(scenario, trial, seed, *args, **kwargs):
        if trial == 1:
            os.kill(os.getpid(), signal.SIGINT)
        return real(scenario, trial, seed, *args, **kwargs)

    monkeypatch.setattr(comparison, "run_trial", interrupted_trial)
    capsys.readouterr()
    code = main(["compare", str(SHORT), "--trials", "3", "--out", str(out), "-q"])
    assert code == 130
    [line] = capsys.readouterr().err.splitlines()
    assert line == f"graphloc: interrupted; kept 1 finished trial(s) in {out}"
    results = json.loads((out / "results.json").read_text())
    # The new comparison's one finished trial, not the earlier comparison's.
    assert results["trials_completed"] == 1 and results["seeds"] == [11]
    assert [json.loads(x)["seed"] for x in (out / "trials.jsonl").read_text().splitlines()] == [11]
