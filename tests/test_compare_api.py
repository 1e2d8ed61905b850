"""The comparison as a library call: it writes nothing, resumes from a store, reads back."""

from __future__ import annotations

import json

import pytest

from graphloc.cli import main
from graphloc.comparison import compare
from graphloc.errors import GraphlocError
from graphloc.evaluation.comparison_results import SCHEMA_VERSION, ComparisonSummary
from graphloc.world.scenario import bundled_datasets_dir

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"


def _without_times(obj):
    if isinstance(obj, dict):
        return {k: _without_times(v) for k, v in obj.items() if k not in ("step_ms", "finish_ms")}
    if isinstance(obj, list):
        return [_without_times(v) for v in obj]
    return obj


@pytest.fixture(scope="module")
def computed(tmp_path_factory):
    """Two trials computed in an empty working folder, and what was in it afterwards."""
    cwd = tmp_path_factory.mktemp("cwd")
    with pytest.MonkeyPatch.context() as m:
        m.chdir(cwd)
        result = compare(SHORT, trials=2)
    return result, sorted(cwd.rglob("*"))


class ListStore:
    """A trial store in memory, primed with earlier trials."""

    def __init__(self, earlier):
        self.earlier = dict(earlier)
        self.started = []
        self.appended = []

    def start(self, config, first_seed, trials):
        self.started.append((config, list(range(first_seed, first_seed + trials))))
        return self.earlier

    def append(self, record):
        self.appended.append(record)


def test_computing_writes_nothing_and_gives_typed_results(computed):
    result, files = computed
    assert files == []
    assert result.trials_completed == 2 and not result.interrupted
    ekf = result.estimators["ekf"]
    assert ekf.nees.passed == (
        ekf.nees.steps_in_band >= ekf.nees.steps_in_band_min
        and ekf.nees.mean_band[0] <= ekf.nees.mean <= ekf.nees.mean_band[1]
    )
    assert [t["trial"] for t in result.trials] == [0, 1]


def test_write_gives_the_files_of_the_command_line(computed, tmp_path):
    result, _ = computed
    files = result.write(tmp_path / "lib")
    assert sorted(files) == sorted(
        ["config.json", "results.json", "report.md", "paths_odometry.png",
         "path_error_odometry.png", "paths_estimated.png", "path_error_estimated.png",
         "error_vs_step.png", "nees_vs_step.png"]
    )  # fmt: skip
    cli = tmp_path / "cli"
    assert main(["compare", str(SHORT), "--trials", "2", "--out", str(cli), "-q"]) == 0
    lib_results = json.loads((tmp_path / "lib" / "results.json").read_text())
    assert _without_times(lib_results) == _without_times(
        json.loads((cli / "results.json").read_text())
    )
    assert (tmp_path / "lib" / "config.json").read_bytes() == (cli / "config.json").read_bytes()

    def untimed(report: str) -> str:  # the Time section holds the wall times
        head, _, rest = report.partition("## Time")
        return head + rest[rest.index("## Features") :]

    assert untimed((tmp_path / "lib" / "report.md").read_text()) == untimed(
        (cli / "report.md").read_text()
    )


def test_results_json_reads_back_into_the_same_objects(computed, tmp_path):
    result, _ = computed
    result.write(tmp_path)
    data = json.loads((tmp_path / "results.json").read_text())
    assert next(iter(data)) == "schema_version" and data["schema_version"] == SCHEMA_VERSION
    back = ComparisonSummary.from_dict(data)
    assert back.to_dict() == data
    assert back.estimators["batch"].ate_rmse_m == result.estimators["batch"].ate_rmse_m
    with pytest.raises(GraphlocError, match="schema_version"):
        ComparisonSummary.from_dict({**data, "schema_version": SCHEMA_VERSION + 1})


def test_trials_from_the_store_are_not_run_again(computed):
    result, _ = computed
    store = ListStore({0: result.trials[0]})
    ran = []
    resumed = compare(SHORT, trials=2, store=store, on_trial=lambda r: ran.append(r["trial"]))
    assert ran == [1] and [r["trial"] for r in store.appended] == [1]
    [(config, seeds)] = store.started
    assert seeds == [result.seeds[0], result.seeds[0] + 1] and "run" not in config
    assert _without_times(resumed.to_dict()) == _without_times(result.to_dict())


def test_an_interrupt_returns_the_finished_trials():
    def stop(record):
        raise KeyboardInterrupt

    result = compare(SHORT, trials=3, on_trial=stop)
    assert result.interrupted and result.trials_completed == 1 and result.trials_requested == 3
    assert result.to_dict()["interrupted"] is True
