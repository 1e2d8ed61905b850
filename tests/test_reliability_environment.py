"""Encodings and environments: any locale, any path, no option silently meaning another.

graphloc prints what the terminal's encoding can show (``ε`` as ``e`` in ASCII), handles
paths that are not UTF-8, refuses an empty option with the one-line error naming it, and
ends quietly (status 141, as SIGPIPE would) when its stdout is a closed pipe.
"""

from __future__ import annotations

import json
import os
import subprocess
import sys
from pathlib import Path

import pytest

from graphloc.cli import main
from graphloc.world.scenario import bundled_datasets_dir

DATASETS = bundled_datasets_dir()
SHORT = DATASETS / "scenarios" / "corridor_short.toml"


def cli(*args, env=None, **kw) -> subprocess.CompletedProcess:
    base = {k: v for k, v in os.environ.items() if k not in ("LANG", "LC_ALL", "PYTHONUTF8")}
    return subprocess.run(
        [sys.executable, "-m", "graphloc.cli", *args],
        capture_output=True,
        timeout=300,
        env={**base, **(env or {})},
        **kw,
    )


LOCALES = {
    "C-locale-no-utf8-mode": {"LC_ALL": "C", "PYTHONUTF8": "0"},
    "ascii-io": {"PYTHONIOENCODING": "ascii"},
    "latin-1-io": {"PYTHONIOENCODING": "latin-1"},
}


@pytest.mark.parametrize("env", list(LOCALES.values()), ids=list(LOCALES))
@pytest.mark.parametrize("command", ["run", "compare"])
def test_any_locale_prints_what_it_can_and_succeeds(env, command, tmp_path):
    extra = ["--no-rerun"] if command == "run" else ["--trials", "1"]
    proc = cli(command, str(SHORT), "--out", str(tmp_path / "out"), *extra, env=env)
    assert proc.returncode == 0, proc.stderr.decode(errors="replace")
    encoding = env.get("PYTHONIOENCODING", "ascii")
    text = proc.stdout.decode(encoding)  # all of it in the terminal's encoding
    assert "internal error" not in proc.stderr.decode(encoding)
    if command == "run":
        assert "ex [m]" in text and "eth [deg]" in text and "wrote " in text
    else:
        assert "ex median" in text and "1 of 1 trials" in text


def test_a_utf8_terminal_still_shows_the_symbols(tmp_path):
    proc = cli("run", str(SHORT), "--out", str(tmp_path / "out"), "--no-rerun")
    assert proc.returncode == 0 and "εx [m]" in proc.stdout.decode("utf-8")


@pytest.fixture
def not_utf8_folder(tmp_path) -> bytes:
    """A scenario and its map in a folder whose name is not UTF-8."""
    root = os.fsencode(tmp_path) + b"/caf\xe9-\xff"
    for sub in (b"/scenarios", b"/maps"):
        os.makedirs(root + sub)
    with open(root + b"/maps/corridor.toml", "wb") as f:
        f.write((DATASETS / "maps" / "corridor.toml").read_bytes())
    with open(root + b"/scenarios/short.toml", "wb") as f:
        f.write(SHORT.read_bytes())
    return root


@pytest.mark.parametrize("env", [{}, LOCALES["C-locale-no-utf8-mode"]], ids=["utf8", "C"])
def test_a_path_that_is_not_utf8_works(env, not_utf8_folder):
    root = not_utf8_folder
    scenario = root + b"/scenarios/short.toml"
    run = cli(b"run", scenario, b"--out", root + b"/run\xfe", env=env)
    assert run.returncode == 0, run.stderr
    assert b"\\xff" in run.stdout  # the path shown, its odd bytes escaped
    with open(root + b"/run\xfe/config.json", "rb") as f:
        config = json.loads(f.read().decode("utf-8"))
    assert config["scenario_file"].endswith("caf\\xe9-\\xff/scenarios/short.toml")
    cmp_ = cli(
        b"compare", scenario, b"--trials", b"1", b"--out", root + b"/cmp\xfe", b"-q", env=env
    )
    assert cmp_.returncode == 0, cmp_.stderr
    assert sorted(os.listdir(root + b"/cmp\xfe"))[-1] == b"trials.jsonl"


def test_an_error_naming_a_path_that_is_not_utf8_is_one_line(not_utf8_folder):
    proc = cli(b"run", not_utf8_folder + b"/scenarios/absent.toml", b"--out", b"x")
    lines = proc.stderr.decode("ascii").splitlines()
    assert proc.returncode == 2 and len(lines) == 1 and "\\xff" in lines[0]


EMPTY_OPTIONS = {
    "run-out": (["run", str(SHORT), "--out", ""], "--out"),
    "compare-out": (["compare", str(SHORT), "--trials", "1", "--out", ""], "--out"),
    "compare-scheduler": (["compare", str(SHORT), "--trials", "1", "--scheduler", ""],
                          "--scheduler"),
    "compare-blank-scheduler": (["compare", str(SHORT), "--trials", "1", "--scheduler", " "],
                                "--scheduler"),
    "run-scenario": (["run", "", "--out", "o"], "SCENARIO"),
    "replay-recording": (["replay", ""], "RUN.rrd"),
    "replay-screenshot": (["replay", "run.rrd", "--screenshot", ""], "--screenshot"),
    "bench-out": (["bench", "--quick", "--out", ""], "--out"),
}  # fmt: skip


@pytest.mark.parametrize(("argv", "option"), list(EMPTY_OPTIONS.values()), ids=list(EMPTY_OPTIONS))
def test_an_empty_option_is_refused_naming_it(argv, option, tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    code = main(argv)
    err = capsys.readouterr().err.splitlines()
    assert code == 2 and len(err) == 1 and err[0].startswith("graphloc: error: "), err
    assert option in err[0] and "must not be empty" in err[0]
    assert os.listdir(tmp_path) == []  # nothing written in the current folder


@pytest.mark.parametrize("command", ["run", "compare"])
def test_a_closed_stdout_ends_quietly(command, tmp_path):
    extra = ["--no-rerun"] if command == "run" else ["--trials", "1"]
    args = [sys.executable, "-m", "graphloc.cli", command, str(SHORT), "--out", str(tmp_path)]
    proc = subprocess.Popen(args + extra, stdout=subprocess.PIPE, stderr=subprocess.PIPE)
    proc.stdout.close()  # the reader is gone, as after `| head -0`
    err = proc.stderr.read()
    assert proc.wait(timeout=300) == 141 and err == b""
    assert Path(tmp_path / "summary.md").exists() or Path(tmp_path / "results.json").exists()
