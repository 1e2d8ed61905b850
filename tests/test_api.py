"""The Python API: the README's example as written, and what its calls promise."""

from __future__ import annotations

import json
import re
from pathlib import Path

import numpy as np
import pytest

import graphloc
from graphloc.errors import GraphlocError

README = Path(__file__).resolve().parents[1] / "README.md"


def _api_example() -> str:
    """The section's one Python block, padded so that errors give README line numbers."""
    text = README.read_text()
    start = text.index("## Python API")
    section = text[start:].split("\n## ", 1)[0]
    (match,) = re.finditer(r"```python\n(.*?)```", section, flags=re.S)
    first_line = text[: start + match.start(1)].count("\n")
    return "\n" * first_line + match.group(1)


def test_the_readme_example_runs_as_written(tmp_path, monkeypatch, capsys):
    monkeypatch.chdir(tmp_path)
    namespace: dict = {}
    exec(compile(_api_example(), str(README), "exec"), namespace)
    run, loc, est = namespace["run"], namespace["loc"], namespace["est"]
    n = len(run.steps)
    assert loc.poses.shape == (n, 3) and loc.covariances.shape == (n, 3, 3)
    assert loc.online_poses.shape == (n, 3)
    # The step-by-step estimator and graphloc.localize see the same steps the same way.
    np.testing.assert_array_equal(namespace["trajectory"].poses, loc.poses)
    assert est.name == "isam2"
    summary = json.loads((tmp_path / "runs/x/summary.json").read_text())
    assert summary["estimators"]["batch"]["ate_rmse_m"] == pytest.approx(
        namespace["result"].summary.estimators["batch"].ate_rmse_m
    )
    assert (tmp_path / "runs/cmp/results.json").is_file()
    assert (tmp_path / "runs/cmp/report.md").is_file()


def test_the_api_speaks_numpy_only():
    run = graphloc.simulate("corridor_short", seed=5)
    loc = graphloc.localize(run, "fixed_lag")
    for value in (run.poses_true, run.initial_pose, loc.poses, loc.online_poses):
        assert type(value) is np.ndarray and value.dtype == np.float64
    assert run.initial_pose.shape == (3,)


def test_a_bundled_name_a_file_and_a_scenario_are_the_same_run():
    by_name = graphloc.simulate("corridor_short", seed=9)
    path = graphloc.runner.bundled_datasets_dir() / "scenarios" / "corridor_short.toml"
    by_file = graphloc.simulate(path, seed=9)
    by_object = graphloc.simulate(graphloc.load_scenario(path), seed=9)
    for other in (by_file, by_object):
        np.testing.assert_array_equal(other.poses_true, by_name.poses_true)
        np.testing.assert_array_equal(other.initial_pose, by_name.initial_pose)
    assert "corridor" in graphloc.bundled_scenarios()


def test_an_unknown_scenario_name_lists_the_bundled_ones():
    with pytest.raises(GraphlocError, match=r"bundled scenarios: .*corridor") as err:
        graphloc.simulate("corridoor")
    assert str(err.value).startswith("corridoor: scenario file not found")


def test_config_overrides_change_the_estimator_and_name_a_bad_field():
    run = graphloc.simulate("corridor_short", seed=4)
    wide = graphloc.localize(run, "ekf")
    narrow = graphloc.localize(run, "ekf", config={"gate_probability": 0.5})
    assert narrow.n_gated.sum() > wide.n_gated.sum()
    with pytest.raises(GraphlocError, match="gate_probabilty") as err:
        graphloc.localize(run, "ekf", config={"gate_probabilty": 0.5})
    assert err.value.field.startswith("estimators")


def test_run_writes_nothing_until_asked(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    result = graphloc.run("corridor_short", "ekf", seed=2, record=False)
    assert list(tmp_path.iterdir()) == []
    files = result.write(tmp_path / "out", timing=False)
    assert "run.rrd" not in files
    doc = json.loads(files["summary.json"].read_text())
    assert graphloc.RunSummary.from_dict(doc) == result.summary.__class__.from_dict(
        result.summary.to_dict(timing=False)
    )
    assert files["summary.md"].read_text() == "```\n" + result.table + "\n```\n"
