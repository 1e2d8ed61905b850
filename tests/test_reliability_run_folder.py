"""A run folder holds one run: whole, alone, written by one writer, failures named plainly.

A rerun into a folder replaces every file of the earlier run or, when it fails part-way,
leaves the earlier run as it was; a second writer into a folder in use is refused; a
failing write (a full disk included, the recording's too) is one line naming the file
the user asked for and exit 2. A full disk is simulated in-process: ``os.fsync`` (or the
write) raises ``ENOSPC`` as a file system does when it is full.
"""

from __future__ import annotations

import errno
import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

import graphloc.atomic as atomic
from graphloc.cli import main
from graphloc.runner import run
from graphloc.world.scenario import bundled_datasets_dir

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"


def contents(folder: Path) -> dict[str, bytes]:
    return {p.name: p.read_bytes() for p in sorted(folder.iterdir())}


def one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1 and lines[0].startswith("graphloc: error: "), err
    return lines[0]


def full_disk_at(monkeypatch, nth: int) -> list[int]:
    """Make the ``nth`` fsync of graphloc.atomic fail as a full disk does."""
    real = os.fsync
    calls: list[int] = []

    def fsync(fd):
        calls.append(fd)
        if len(calls) == nth:
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))
        return real(fd)

    monkeypatch.setattr(atomic.os, "fsync", fsync)
    return calls


@pytest.mark.parametrize("nth", [1, 4, 8])
def test_a_rerun_that_fails_part_way_leaves_the_earlier_run_whole(
    nth, tmp_path, capsys, monkeypatch
):
    out = tmp_path / "out"
    assert main(["run", str(SHORT), "--out", str(out), "--seed", "1", "-q"]) == 0
    earlier = contents(out)
    full_disk_at(monkeypatch, nth)
    capsys.readouterr()
    code = main(["run", str(SHORT), "--out", str(out), "--seed", "2", "-q"])
    line = one_error_line(capsys.readouterr().err)
    assert code == 2 and "No space left on device" in line
    assert contents(out) == earlier  # config.json and summary.json of seed 1, together
    assert json.loads(earlier["config.json"])["seed"] == 1
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]


@pytest.mark.parametrize(("nth", "name"), [(1, "run.rrd"), (2, "truth.tum"), (6, "summary.md")])
def test_a_failing_write_names_the_file_asked_for(nth, name, tmp_path, capsys, monkeypatch):
    # The files are written in this order: run.rrd, truth.tum, odometry.tum, isam2.tum,
    # summary.json, summary.md, timing.json, steps.jsonl, config.json, covariances.json.
    out = tmp_path / "out"
    full_disk_at(monkeypatch, nth)
    code = main(["run", str(SHORT), "--out", str(out), "-q"])
    line = one_error_line(capsys.readouterr().err)
    assert code == 2
    assert line == f"graphloc: error: {out / name}: cannot write (No space left on device)"


def test_a_full_disk_while_the_recording_is_written_fails_at_once(tmp_path, capsys, monkeypatch):
    real_fdopen = os.fdopen

    class FullDisk:
        def __init__(self, f):
            self.f = f

        def __enter__(self):
            return self

        def __exit__(self, *exc):
            self.f.close()

        def write(self, data):
            raise OSError(errno.ENOSPC, os.strerror(errno.ENOSPC))

        def __getattr__(self, name):
            return getattr(self.f, name)

    monkeypatch.setattr(atomic.os, "fdopen", lambda *a, **k: FullDisk(real_fdopen(*a, **k)))
    out = tmp_path / "out"
    code = main(["run", str(SHORT), "--out", str(out), "-q"])
    line = one_error_line(capsys.readouterr().err)
    assert code == 2 and line.startswith(f"graphloc: error: {out / 'run.rrd'}: ")
    assert list(out.iterdir()) == []


def test_a_reused_folder_holds_exactly_the_new_runs_files(tmp_path, capsys):
    out = tmp_path / "out"
    assert main(["run", str(SHORT), "--estimator", "ekf", "--out", str(out), "-q"]) == 0
    assert {"run.rrd", "ekf.tum"} <= set(contents(out))
    assert main(["run", str(SHORT), "--estimator", "batch", "--no-rerun", "--out", str(out)]) == 0
    assert sorted(contents(out)) == sorted(
        ["batch.tum", "odometry.tum", "truth.tum", "summary.json", "summary.md", "timing.json",
         "steps.jsonl", "config.json", "covariances.json"]
    )  # fmt: skip
    written = capsys.readouterr().out.splitlines()[-1]
    assert written == f"wrote {out}/: {', '.join(sorted(contents(out)))}"


def test_the_library_write_replaces_the_folder_too(tmp_path):
    out = tmp_path / "out"
    run(SHORT, "ekf").write(out)
    files = run(SHORT, "odometry", record=False).write(out)
    assert sorted(files) == sorted(p.name for p in out.iterdir())
    assert all(path.parent == out for path in files.values())


def test_a_second_writer_into_a_folder_in_use_is_refused(tmp_path):
    from graphloc.atomic import folder_lock

    out = tmp_path / "out"
    out.mkdir()
    with folder_lock(out):  # this process writes into it
        proc = subprocess.run(
            [sys.executable, "-m", "graphloc.cli", "run", str(SHORT), "--out", str(out), "-q"],
            capture_output=True,
            text=True,
            timeout=300,
        )
    line = one_error_line(proc.stderr)
    assert proc.returncode == 2 and "another graphloc is writing into this folder" in line
    assert str(out) in line and "--out" in line
    assert list(out.iterdir()) == []


def test_a_second_comparison_into_a_folder_in_use_is_refused(tmp_path):
    from graphloc.atomic import folder_lock

    out = tmp_path / "cmp"
    out.mkdir()
    with folder_lock(out):
        proc = subprocess.run(
            [sys.executable, "-m", "graphloc.cli", "compare", str(SHORT), "--trials", "1",
             "--out", str(out), "-q"],
            capture_output=True, text=True, timeout=300,
        )  # fmt: skip
    assert proc.returncode == 2 and "another graphloc is writing" in one_error_line(proc.stderr)
    assert list(out.iterdir()) == []


def test_the_lock_is_released_and_removed_after_a_run(tmp_path):
    from graphloc.atomic import folder_lock

    out = tmp_path / "out"
    assert main(["run", str(SHORT), "--out", str(out), "--no-rerun", "-q"]) == 0
    assert sorted(p.name for p in tmp_path.iterdir()) == ["out"]
    with folder_lock(out):  # free again
        pass


def test_a_folder_with_other_files_is_refused_not_emptied(tmp_path, capsys):
    out = tmp_path / "out"
    out.mkdir()
    (out / "notes.txt").write_text("mine\n")
    code = main(["run", str(SHORT), "--out", str(out), "-q"])
    line = one_error_line(capsys.readouterr().err)
    assert code == 2 and "--out" in line and "notes.txt" in line
    assert contents(out) == {"notes.txt": b"mine\n"}
