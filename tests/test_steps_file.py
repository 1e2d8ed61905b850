"""steps.jsonl: per step and estimator, the lost score, the NIS test, the status, the error."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
from scipy import stats

from graphloc.config import StartConfig
from graphloc.errors import GraphlocError
from graphloc.evaluation import metrics
from graphloc.evaluation.step_scores import STATUSES, STEP_FIELDS
from graphloc.outputs import entities as ent
from graphloc.outputs.steps_file import read_steps
from graphloc.runner import resolve_scenario, run


@pytest.fixture(scope="module")
def unknown_start_run(tmp_path_factory):
    sc = resolve_scenario("office").with_overrides(start=StartConfig(known=False))
    result = run(sc, "ekf", seed=4, record=True)
    out = tmp_path_factory.mktemp("run")
    result.write(out, timing=False)
    return result, out


def test_the_header_names_the_estimators_and_the_units(unknown_start_run) -> None:
    _, out = unknown_start_run
    head = json.loads((out / "steps.jsonl").read_text().splitlines()[0])
    assert head["schema_version"] == 1
    assert head["estimators"] == ["odometry", "ekf"]
    assert set(head["fields"]) == {"index", *STEP_FIELDS}


def test_steps_read_back_hold_the_run_figures(unknown_start_run) -> None:
    result, out = unknown_start_run
    back = read_steps(out / "steps.jsonl")
    loc = result.localizations["ekf"]
    g = result.summary.estimators["ekf"].global_localization
    assert [s.index for s in back.steps] == [s.index for s in result.run.steps]
    assert back.series("ekf", "lost_score") == loc.global_start.lost_score.tolist()
    err = metrics.position_errors(loc.online_poses, result.run.poses_true)
    assert back.series("ekf", "position_error_m") == pytest.approx(err.tolist())
    status = back.series("ekf", "status")
    assert set(status) <= set(STATUSES)
    k = g.localized_step
    assert status[:k] == ["searching"] * k and status[k] == "localized"


def test_the_p_value_is_the_chi2_tail_of_the_summed_nis(unknown_start_run) -> None:
    _, out = unknown_start_run
    for step in read_steps(out / "steps.jsonl").steps:
        e = step.estimators["ekf"]
        if e.n_matched == 0:
            assert e.nis_p_value is None
            continue
        total = e.n_matched * e.nis_mean
        assert e.nis_p_value == pytest.approx(stats.chi2.sf(total, 2 * e.n_matched))


def test_a_declared_kidnapping_marks_the_steps_lost_until_found_again(tmp_path: Path) -> None:
    sc = resolve_scenario("faults_kidnap").with_overrides(start=StartConfig(relocalize=True))
    result = run(sc, "ekf", seed=1, record=False)
    result.write(tmp_path, timing=False)
    back = read_steps(tmp_path / "steps.jsonl")
    status = np.array(back.series("ekf", "status"))
    idx = np.array([s.index for s in back.steps])
    lost = np.zeros(idx.size, dtype=bool)
    for declared, again in result.localizations["ekf"].global_start.kidnaps:
        lost |= (idx >= declared) & (idx < (idx.max() + 1 if again is None else again))
    assert lost.any()
    assert set(status[lost]) == {"lost"} and set(status[~lost]) == {"localized"}


def test_a_trusted_start_is_not_scored_and_a_kidnapping_marks_its_step(tmp_path: Path) -> None:
    result = run("faults_kidnap", "ekf", seed=1, record=False)
    result.write(tmp_path, timing=False)
    back = read_steps(tmp_path / "steps.jsonl")
    status = back.series("ekf", "status")
    declared = set(result.localizations["ekf"].kidnap_steps)
    assert declared
    assert {s.index for s, st in zip(back.steps, status, strict=True) if st == "lost"} == declared
    assert back.series("ekf", "lost_score") == [None] * len(back.steps)
    assert back.series("ekf", "n_hypotheses") == [1] * len(back.steps)


def test_the_recording_carries_the_lost_score_series(unknown_start_run) -> None:
    from collections import defaultdict

    import pyarrow as pa
    from rerun.chunk import RrdReader

    result, out = unknown_start_run
    entity = "/" + ent.series_path("lost_score", "ekf")
    values: dict[int, float] = defaultdict(float)
    for chunk in RrdReader(out / "run.rrd").stream().to_chunks():
        if chunk.entity_path != entity or chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        steps = pa.array(batch.column(batch.schema.get_field_index("step"))).to_pylist()
        col = next(f.name for f in batch.schema if f.name.endswith(":scalars"))
        for k, v in zip(steps, batch.column(col).to_pylist(), strict=True):
            values[k] = v[0] if isinstance(v, list) else v
    score = result.localizations["ekf"].global_start.lost_score
    assert sorted(values) == [s.index for s in result.run.steps]
    assert [values[k] for k in sorted(values)] == pytest.approx(list(score))


def test_a_file_that_is_not_steps_jsonl_is_refused(tmp_path: Path) -> None:
    bad = tmp_path / "steps.jsonl"
    bad.write_text('{"schema_version": 2}\n')
    with pytest.raises(GraphlocError, match=r"steps\.jsonl.*schema_version"):
        read_steps(bad)
