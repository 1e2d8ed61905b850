"""The benchmark judges ratios of figures from one run, and writes what it prints."""

from __future__ import annotations

import dataclasses
import json
import re

import pytest

from graphloc import bench
from graphloc.bench import report, targets
from graphloc.bench.result import SCHEMA_VERSION, LoadAverage, MachineInfo, RowMeasurement

MACHINE = MachineInfo("test CPU", 2, "3.11", "4.3.0", "2.0", "compiled")


def _online(median_ms: float, p99_ms: float, first_ms: float, last_ms: float) -> dict:
    return {
        "median_ms": median_ms,
        "p99_ms": p99_ms,
        "first10_ms": first_ms,
        "last10_ms": last_ms,
        "growth": last_ms / first_ms,
        "total_s": 1.0,
        "rss_mb": 80.0,
    }


def _raw() -> tuple[RowMeasurement, ...]:
    """One run's rows: the figures of another 2-core machine, some targets missed."""
    breakdown = {f"{k}_ms": 0.1 for k in ("associate", "build", "gtsam", "rest")}
    rows = [
        ("run", 0, {"wall_s": 1.9}),
        ("sonar", 300, {"median_ms": 0.8, "p99_ms": 1.5}),
        ("linearize", 2000, {"priors_us": 0.2, "stacked_us": 6.0, "floor_us": 0.6, "k": 8}),
        ("ekf", 1000, _online(0.3, 0.5, 0.3, 0.3)),
        ("floor_ekf", 1000, _online(0.05, 0.08, 0.05, 0.05)),
        # Slower than the old absolute 0.25 ms, yet 4.2x its floor: met.
        ("isam2", 1000, _online(0.356, 0.9, 0.35, 0.36)),
        ("floor_isam2", 1000, _online(0.084, 0.2, 0.08, 0.085)),
        # p99 30x its floor's median, the last 10 % twice the first, 600 MB.
        ("fixed_lag", 100_000, {**_online(0.4, 3.0, 0.3, 0.6), "rss_mb": 600.0}),
        ("floor_fixed_lag", 100_000, _online(0.1, 0.2, 0.1, 0.1)),
        ("batch", 10_000, {"solve_s": 9.0, "pass_s": 6.0, "total_s": 15.0}),  # 9x its floor
        ("floor_batch", 10_000, {"solve_s": 1.0}),
        ("breakdown_isam2", 1000, {**breakdown, "total_ms": 0.4}),
        ("office_isam2", 0, {**_online(0.5, 1.0, 0.5, 0.5), "associate_us": 40.0}),
        # 1.4x the office step; loaded in 0.9 s (10,700 yardstick steps), 150 MB.
        (
            "large_map_isam2",
            0,
            {**_online(0.7, 1.2, 0.7, 0.7), "associate_us": 55.0, "load_s": 0.9},
        ),
    ]
    measured = tuple(
        RowMeasurement(r, n, 1, {"rss_mb": 90.0, "load_rss_mb": 150.0, **f}) for r, n, f in rows
    )
    return (*measured, RowMeasurement("corridor_ekf", 0, 3, error="MemoryError"))


def _slower(raw: tuple[RowMeasurement, ...], factor: float) -> tuple[RowMeasurement, ...]:
    """The same run on a machine ``factor`` times slower: every time scales, memory not."""
    units = ("_ms", "_s", "_us")
    return tuple(
        dataclasses.replace(
            r, figures={k: v * factor if k.endswith(units) else v for k, v in r.figures.items()}
        )
        for r in raw
    )


def test_targets_are_judged_from_ratios_of_the_rows():
    got = {t.target: t.ok for t in targets.check_targets(_raw())}
    names = [name for name, _ in targets.TARGETS]
    assert list(got) == names
    yardstick_ms = 0.084
    # run: 1.9 s is 22,600 yardstick steps; sonar: 0.8 ms is 9.5.
    assert 1.9e3 / yardstick_ms < targets.RUN_MAX_YARDSTICKS and got[names[0]] is True
    assert 0.8 / yardstick_ms < targets.SONAR_MAX_YARDSTICKS and got[names[1]] is True
    assert got[names[2]] is True  # 0.2 / 0.6 us
    assert got[names[3]] is False  # isam2 meets, but fixed_lag's p99 is 30x its floor
    assert got[names[4]] is True  # 0.356 and 0.4 ms against the EKF's 0.3 (closest row)
    assert got[names[5]] is False  # fixed_lag's last 10 % is twice its first
    assert got[names[6]] is False  # batch solve 9x its floor's
    assert got[names[7]] is False  # 600 MB
    assert got[names[8]] is True  # the large map: 1.4x the office step, 150 MB to load
    slow = [
        dataclasses.replace(r, figures={**r.figures, "median_ms": 1.1})
        if r.row == "large_map_isam2"
        else r
        for r in _raw()
    ]
    assert targets.check_targets(tuple(slow))[8].ok is False  # 2.2x the office step
    # Without the fixed_lag row the online target is judged on isam2 alone: 4.2x, 10.7x.
    only_isam2 = tuple(r for r in _raw() if r.row != "fixed_lag")
    assert targets.check_targets(only_isam2)[3].ok is True
    # Without its floor (or without the yardstick) a row cannot be judged: n/a, not met.
    no_floors = tuple(r for r in only_isam2 if not r.row.startswith("floor_"))
    checks = targets.check_targets(no_floors)
    assert [checks[i].ok for i in (0, 1, 3, 6)] == [None, None, None, None]


@pytest.mark.parametrize("factor", [0.25, 3.0])
def test_the_verdicts_do_not_depend_on_the_machines_speed(factor):
    base = targets.check_targets(_raw())
    scaled = targets.check_targets(_slower(_raw(), factor))
    assert [t.ok for t in scaled] == [t.ok for t in base]

    # The ratios read the same; only the absolute figures beside them (in brackets) move.
    def ratios(check):
        return re.sub(r" \([^)]*\)", "", check.value)

    assert [ratios(t) for t in scaled] == [ratios(t) for t in base]
    assert [t.value for t in scaled] != [t.value for t in base]


def test_bench_json_and_both_tables_come_from_one_result(tmp_path, monkeypatch, capsys):
    machine = dataclasses.replace(MACHINE, load_average=LoadAverage(0.25, 1.75))
    result = report.assemble_result(machine, _raw(), quick=True, notes=("a note",))
    data = result.to_dict()
    assert list(data) == ["schema_version", "machine", "quick", "notes", "raw", "table", "targets"]
    assert data["schema_version"] == SCHEMA_VERSION == 1
    assert data["raw"][5] == {"row": "isam2", "size": 1000, "repeats": 1, **_raw()[5].figures}
    assert data["raw"][-1] == {
        "row": "corridor_ekf",
        "size": 0,
        "repeats": 3,
        "error": "MemoryError",
    }
    isam2 = next(t for t in data["table"] if t["what"] == "isam2")
    assert isam2["floor"] == 0.084 and isam2["ratio"] == pytest.approx(0.356 / 0.084)
    assert [t["ok"] for t in data["targets"]] == [t.ok for t in result.targets]
    text, markdown = bench.format_table(result), bench.format_markdown(result)
    for rendered in (text, markdown):
        assert "iSAM2 1,000 loop steps: 0.084 ms/step" in rendered  # the yardstick
        assert "load average 0.25 at the start, at most 1.75 during the run" in rendered
        assert "4.24" in rendered and "MemoryError" in rendered
        for t in result.targets:
            assert t.value in rendered
    assert "MISSED" in text and "note: a note" in text
    # The command computes, then writes that result's dict and prints that result's table.
    from graphloc import cli

    monkeypatch.setattr(bench, "run_benchmark", lambda quick, progress: result)
    out = tmp_path / "bench.json"
    assert cli.main(["bench", "--quick", "--quiet", "--out", str(out)]) == 0
    assert json.loads(out.read_text()) == json.loads(json.dumps(data))
    assert capsys.readouterr().out.strip() == text


def test_graphloc_bench_refuses_a_bad_output_path_before_measuring(tmp_path, capsys):
    from graphloc.cli import main

    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 2  # a folder, not a file
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "folder" in err[0]
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["bench", "--out", str(blocker / "bench.json")]) == 2
    assert "--out" in capsys.readouterr().err


def test_the_calibrating_row_stands_beside_the_plain_step_of_the_same_run_length():
    rows = (
        RowMeasurement("corridor_isam2", 0, 5, {**_online(0.6, 9.0, 0.8, 0.7), "steps": 103}),
        RowMeasurement(
            "corridor_isam2_calibrating", 1, 5, {**_online(1.2, 9.5, 1.0, 1.1), "steps": 103}
        ),
        RowMeasurement("corridor_isam2_laps", 10, 1, {**_online(0.5, 17, 0.5, 0.6), "steps": 1021}),
        RowMeasurement(
            "corridor_isam2_calibrating", 10, 1, {**_online(2.0, 19, 0.9, 6.9), "steps": 1021}
        ),
    )
    lines = {(t.what.split(" ")[0], t.size): t.what for t in report.table_lines(rows)}
    assert "2.00x the plain step" in lines[("corridor_isam2_calibrating", 103)]
    assert "4.00x the plain step" in lines[("corridor_isam2_calibrating", 1021)]
    assert "carried across segments" in lines[("corridor_isam2_calibrating", 1021)]
    plan = dict(((row, size), reps) for row, size, reps in bench.benchmark_plan().entries)
    assert ("corridor_isam2_laps", 10) in plan and ("corridor_isam2_calibrating", 10) in plan
    assert set(row for row, _ in plan) <= set(bench.ROWS)


def test_the_refining_rows_are_judged_against_their_floors():
    rows = [
        # 0.9 ms against a 0.2 ms floor: 4.5x, met; its p99 is shown, not judged.
        ("office_isam2_refine", 0, {**_online(0.9, 9.0, 0.8, 1.0), "associate_us": 40.0}),
        ("floor_office_isam2_refine", 0, _online(0.2, 0.5, 0.2, 0.2)),
        # A 10,000-step solve 9x its floor's: missed, the causal pass beside it.
        ("batch_refine", 10_000, {"solve_s": 4.5, "pass_s": 20.0, "total_s": 24.5}),
        ("floor_batch_refine", 10_000, {"solve_s": 0.5}),
    ]
    raw = (*_raw(), *(RowMeasurement(r, n, 1, {"rss_mb": 90.0, **f}) for r, n, f in rows))
    checks = targets.check_targets(raw)
    assert checks[9].ok is True and "4.50x" in checks[9].value
    assert checks[10].ok is False and "9.00x" in checks[10].value and "20.00 s" in checks[10].value
    assert targets.check_targets(_raw())[9].ok is None  # not measured
    lines = {t.what: t for t in report.table_lines(raw)}
    assert lines["batch_refine"].kind == "batch" and lines["batch_refine"].floor == 0.5
    assert lines["office_isam2_refine"].floor == 0.2
    assert [t.ok for t in targets.check_targets(_slower(raw, 3.0))] == [t.ok for t in checks]


@pytest.mark.parametrize(
    ("argv", "expected"),
    [
        (["nosuch", "10"], "argument ROW: invalid choice: 'nosuch'"),
        (["sonar", "-1"], "size must be at least 0 and repeats at least 1"),
        (["sonar", "10", "0"], "size must be at least 0 and repeats at least 1"),
        (["sonar"], "the following arguments are required: size"),
    ],
)
def test_one_row_command_refuses_bad_arguments_with_one_line(argv, expected, capsys):
    from graphloc.bench.__main__ import _child_main

    with pytest.raises(SystemExit) as exit_info:
        _child_main(argv)
    assert exit_info.value.code == 2
    last_line = capsys.readouterr().err.strip().splitlines()[-1]
    assert last_line.startswith("python -m graphloc.bench: error: ")
    assert expected in last_line
