"""The benchmark's synthetic workload is what it claims, and its table judges targets right."""

from __future__ import annotations

import itertools
import math

import gtsam
import numpy as np
import pytest

from factors import predict_lines
from graphloc import bench
from graphloc.bench import report, workload


def test_every_wall_of_the_loop_room_is_visible_from_every_stop():
    world = workload.loop_map()
    truth = workload.loop_truth(np.arange(200))
    for p in truth:
        assert len(world.visible_walls(p[:2], workload.LOOP_RANGE_M)) == 8
    # Consecutive stops are LOOP_STEP_M apart along the circle, heading along it.
    chord = np.hypot(*(truth[1, :2] - truth[0, :2]))
    assert chord == pytest.approx(2 * workload.LOOP_RADIUS_M * math.sin(0.1), rel=1e-12)
    assert truth[0, 2] == pytest.approx(math.pi / 2)


def test_loop_steps_are_the_model_plus_noise_of_the_stated_size():
    world = workload.loop_map()
    steps = list(workload.loop_steps(400, seed=3))
    assert steps[0].odometry is None and all(s.odometry is not None for s in steps[1:])
    res, odo = [], []
    for prev, s in itertools.pairwise(steps):
        t = s.pose_true
        z, _, _ = predict_lines(t[0], t[1], t[2], world.lines, line_jacobian=False)
        r = np.array([f.z for f in s.features]) - z
        r[:, 0] = (r[:, 0] + math.pi) % (2 * math.pi) - math.pi
        res.append(r)
        u_true = gtsam.Pose2(*prev.pose_true).between(gtsam.Pose2(*t))
        odo.append(s.odometry.pose.localCoordinates(u_true))
    res = np.concatenate(res)
    np.testing.assert_allclose(
        res.std(axis=0), [workload.SIGMA_PHI_RAD, workload.SIGMA_R_M], rtol=0.05
    )
    np.testing.assert_allclose(np.std(odo, axis=0), np.sqrt(np.diag(workload.Q_ODOMETRY)), rtol=0.1)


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
