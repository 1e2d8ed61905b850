"""The benchmark's table judges its targets right, and its output path is checked first."""

from __future__ import annotations

from graphloc import bench
from graphloc.bench import report


def test_targets_are_judged_from_the_rows():
    raw = [
        {"row": "run", "size": 0, "wall_s": 1.2, "rss_mb": 70},
        {"row": "sonar", "size": 10, "median_ms": 0.4, "p99_ms": 0.6, "rss_mb": 80},
        {
            "row": "linearize",
            "size": 10,
            "priors_us": 0.1,
            "stacked_us": 3.0,
            "floor_us": 0.4,
            "k": 8,
            "rss_mb": 80,
        },
        {
            "row": "ekf",
            "size": 1000,
            "median_ms": 0.1,
            "p99_ms": 0.2,
            "first10_ms": 0.1,
            "last10_ms": 0.1,
            "growth": 1.0,
            "total_s": 0.1,
            "rss_mb": 80,
        },
        {
            "row": "fixed_lag",
            "size": 100_000,
            "median_ms": 0.2,
            "p99_ms": 0.5,
            "first10_ms": 0.2,
            "last10_ms": 0.4,
            "growth": 2.0,
            "total_s": 20.0,
            "rss_mb": 600,
        },
        {
            "row": "batch",
            "size": 10_000,
            "solve_s": 6.0,
            "pass_s": 3.0,
            "total_s": 9.0,
            "rss_mb": 90,
        },
    ]
    got = {t["target"]: t["ok"] for t in report.check_targets(raw)}
    names = [name for name, _ in report.TARGETS]
    assert list(got) == names
    assert got[names[0]] and got[names[1]] and got[names[2]]
    assert got[names[3]] is True  # the fixed_lag step is under 0.25 ms / 1 ms
    assert got[names[4]] is True  # 0.2 ms vs the EKF's 0.1 ms (the closest EKF row stands in)
    assert got[names[5]] is False and got[names[7]] is False and got[names[6]] is False
    table = bench.format_table(
        {
            "machine": bench.machine_info(),
            "notes": [],
            "table": report.table(raw),
            "targets": report.check_targets(raw),
        }
    )
    assert "MISSED" in table and "fixed_lag" in table
    # A run that measured the load says so beside the machine, for reading the figures.
    machine = {**bench.machine_info(), "load_average": {"start": 0.25, "max_during": 1.75}}
    loaded = bench.format_markdown({"machine": machine, "table": [], "targets": []})
    assert "load average 0.25 at the start, at most 1.75 during the run" in loaded


def test_graphloc_bench_refuses_a_bad_output_path_before_measuring(tmp_path, capsys):
    from graphloc.cli import main

    assert main(["bench", "--quick", "--out", str(tmp_path)]) == 2  # a folder, not a file
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and "--out" in err[0] and "folder" in err[0]
    blocker = tmp_path / "file"
    blocker.write_text("x")
    assert main(["bench", "--out", str(blocker / "bench.json")]) == 2
    assert "--out" in capsys.readouterr().err
