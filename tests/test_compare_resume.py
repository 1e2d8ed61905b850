"""Resuming a comparison after a crash cut ``trials.jsonl``: no finished trial is lost."""

from __future__ import annotations

import json

import pytest

from graphloc.comparison import compare_scenario
from graphloc.world.scenario import bundled_datasets_dir

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"


@pytest.fixture(scope="module")
def two_trials(tmp_path_factory):
    out = tmp_path_factory.mktemp("resume")
    compare_scenario(SHORT, trials=2, out_dir=out, progress=False)
    return (out / "trials.jsonl").read_bytes()


def _resume(out, trials=2):
    done: list[int] = []
    compare_scenario(
        SHORT,
        trials=trials,
        out_dir=out,
        progress=False,
        resume=True,
        on_trial=lambda r: done.append(r["trial"]),
    )
    return done


def _trials(path) -> list[int]:
    text = path.read_text(encoding="utf-8")
    assert text.endswith("\n")
    return [json.loads(line)["trial"] for line in text.splitlines()]


def test_a_cut_last_line_is_dropped_and_the_next_record_starts_its_own_line(
    two_trials, tmp_path, capsys
):
    first, second = two_trials.splitlines(keepends=True)
    jsonl = tmp_path / "trials.jsonl"
    jsonl.write_bytes(first + second[: len(second) // 2])  # the crash cut trial 1's line
    assert _resume(tmp_path) == [1]
    assert "skipped 1 unreadable line" in capsys.readouterr().err
    assert _trials(jsonl) == [0, 1]
    # A second resume finds both trials: the one run after the crash was not lost.
    assert _resume(tmp_path) == []
    assert _trials(jsonl) == [0, 1]


def test_a_complete_last_line_without_its_newline_is_kept(two_trials, tmp_path, capsys):
    jsonl = tmp_path / "trials.jsonl"
    jsonl.write_bytes(two_trials.rstrip(b"\n"))  # the crash came between record and newline
    assert _resume(tmp_path, trials=3) == [2]
    assert "unreadable" not in capsys.readouterr().err
    assert _trials(jsonl) == [0, 1, 2]


@pytest.mark.parametrize(
    "bad",
    [
        lambda rec: [rec["trial"]],  # valid JSON, not an object
        lambda rec: {k: v for k, v in rec.items() if k != "trial"},  # a key missing
        lambda rec: {**rec, "trial": str(rec["trial"])},  # a wrong type
        lambda rec: {**rec, "seed": [rec["seed"]]},  # an unhashable seed
        lambda rec: {**rec, "estimators": None},
    ],
)
def test_a_well_formed_line_that_is_not_a_record_is_skipped_like_a_cut_one(
    two_trials, tmp_path, capsys, bad
):
    first, second = two_trials.splitlines(keepends=True)
    jsonl = tmp_path / "trials.jsonl"
    jsonl.write_bytes(first + json.dumps(bad(json.loads(second))).encode() + b"\n")
    assert _resume(tmp_path) == [1]
    assert "skipped 1 unreadable line" in capsys.readouterr().err
    assert _resume(tmp_path) == []
