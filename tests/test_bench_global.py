"""The global-localization rows of the benchmark: judged in yardstick steps, rendered."""

from __future__ import annotations

import dataclasses

import pytest

from graphloc import bench
from graphloc.bench import global_rows, report, targets
from graphloc.bench.result import MachineInfo, RowMeasurement

MACHINE = MachineInfo("test CPU", 2, "3.11", "4.3.0", "2.0", "compiled")
NAMES = [name for name, _ in targets.TARGETS][-3:]


def _raw(sweep_ms: float, tracker_ms: float, mcl_ms: float) -> tuple[RowMeasurement, ...]:
    """A run's yardstick (0.05 ms) and the three rows."""
    return (
        RowMeasurement("floor_isam2", 1000, 1, {"median_ms": 0.05, "rss_mb": 80.0}),
        RowMeasurement(
            "global_sweep",
            0,
            3,
            {
                "median_ms": sweep_ms,
                "p99_ms": 2 * sweep_ms,
                "sweeps": 125,
                "hypotheses": 20,
                "candidates": 1843.0,
                "rss_mb": 110.0,
            },
        ),
        RowMeasurement(
            "tracker_step",
            0,
            3,
            {
                "median_ms": tracker_ms,
                "p99_ms": 3 * tracker_ms,
                "steps": 124,
                "hypotheses": 16,
                "per_hypothesis_ms": tracker_ms / 16,
                "rss_mb": 110.0,
            },
        ),
        RowMeasurement(
            "mcl_step",
            0,
            3,
            {
                "median_ms": mcl_ms,
                "p99_ms": 2 * mcl_ms,
                "steps": 125,
                "particles": 2000,
                "bearings": 200,
                "echoes": 87,
                "rss_mb": 110.0,
            },
        ),
    )


def test_each_row_is_judged_by_its_median_in_yardstick_steps():
    # 60 ms is 1,200 yardstick steps (limit 1,250); 2.6 ms is 52 (limit 50); 20 ms is 400.
    checks = {t.target: t for t in targets.check_targets(_raw(60.0, 2.6, 20.0))}
    assert [checks[n].ok for n in NAMES] == [True, False, True]
    assert "1,200 yardstick steps (60.00 ms; absolute target 50 ms)" in checks[NAMES[0]].value
    # Without the yardstick nothing is judged; without the rows, neither.
    no_ys = targets.check_targets(_raw(60.0, 2.6, 20.0)[1:])
    assert [t.ok for t in no_ys[-3:]] == [None, None, None]
    assert [t.value for t in targets.check_targets(())[-3:]] == ["-", "-", "-"]


@pytest.mark.parametrize("factor", [0.25, 3.0])
def test_the_verdicts_do_not_depend_on_the_machines_speed(factor):
    raw = _raw(60.0, 2.6, 20.0)
    scaled = tuple(
        dataclasses.replace(
            r, figures={k: v * factor if k.endswith("_ms") else v for k, v in r.figures.items()}
        )
        for r in raw
    )
    assert [t.ok for t in targets.check_targets(scaled)] == [
        t.ok for t in targets.check_targets(raw)
    ]


def test_the_rows_render_in_both_tables_and_the_json():
    result = report.assemble_result(MACHINE, _raw(40.0, 1.5, 12.0))
    lines = {t.what.split(" ")[0]: t for t in result.table}
    assert lines["global_sweep"].unit == "ms/sweep" and lines["global_sweep"].size == 125
    assert lines["tracker_step"].median == 1.5 and lines["tracker_step"].p99 == 4.5
    assert "2,000 particles, 87 of 200 echo" in lines["mcl_step"].what
    table = [t for t in result.to_dict()["table"] if t["what"].startswith("global_sweep")]
    assert table[0]["median"] == 40.0 and table[0]["p99"] == 80.0 and table[0]["ratio"] is None
    text, markdown = bench.format_table(result), bench.format_markdown(result)
    for rendered in (text, markdown):
        assert "global_sweep (20 hypotheses of 1,843 candidates)" in rendered
        assert "16 hypotheses, 0.094 ms each" in rendered
        for t in result.targets[-3:]:
            assert t.value in rendered


def test_every_plan_measures_the_three_rows():
    for quick in (False, True):
        rows = [row for row, _, _ in bench.benchmark_plan(quick).entries]
        assert {"global_sweep", "tracker_step", "mcl_step", "floor_isam2"} <= set(rows)
        assert {"global_sweep", "tracker_step", "mcl_step"} <= set(bench.ROWS)


def test_the_timed_mcl_steps_start_from_the_stated_cloud():
    out = global_rows.row_mcl_step(3)
    assert out["particles"] == global_rows.MCL_PARTICLES and out["steps"] == 3
    assert out["bearings"] == 200 and 0 < out["echoes"] <= out["bearings"]
