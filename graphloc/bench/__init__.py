r"""Performance benchmark: per-step and total costs of every stage, with GTSAM's C++ floor.

Every row is measured in its own Python process (:func:`measure_row` there, launched by
:func:`run_benchmark`), so its peak resident memory (``ru_maxrss``) is its own; the
process's import of numpy + gtsam (about 80 MB) is part of every figure.

Rows (:data:`ROWS`): ours (:mod:`graphloc.bench.rows`) on the bundled corridor and the
synthetic octagon loop (:func:`graphloc.sensing.synthetic.octagon_loop_steps`), and GTSAM's
floor beside them (:mod:`graphloc.bench.floor`). :func:`run_benchmark` computes and
returns a :class:`BenchResult` (:mod:`graphloc.bench.result`) and writes nothing: the
caller writes its ``to_dict()`` as ``bench.json`` and prints :func:`format_table` of the
same object. The targets (:mod:`graphloc.bench.targets`) are ratios of figures measured in
the same run, so that they mean the same on any machine.
``python -m graphloc.bench <row> <size> <repeats>`` measures one row in the calling process
and prints its figures as JSON (:mod:`graphloc.bench.__main__`).
"""

from __future__ import annotations

import json
import os
import resource
import statistics
import subprocess
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from graphloc.bench.floor import row_floor_batch, row_floor_ekf, row_floor_online
from graphloc.bench.floor_refine import row_floor_batch_refine, row_floor_office_isam2_refine
from graphloc.bench.global_rows import row_global_sweep, row_mcl_step, row_tracker_step
from graphloc.bench.report import assemble_result, format_markdown, format_table
from graphloc.bench.result import BenchResult, LoadAverage, MachineInfo, RowMeasurement
from graphloc.bench.rows import (
    row_batch,
    row_breakdown,
    row_corridor,
    row_corridor_laps,
    row_linearize,
    row_map_steps,
    row_online,
    row_run,
    row_sonar,
)

__all__ = [
    "ROWS",
    "BenchPlan",
    "BenchResult",
    "MachineInfo",
    "RowMeasurement",
    "benchmark_plan",
    "format_markdown",
    "format_table",
    "machine_info",
    "measure_row",
    "run_benchmark",
]


def _rss_mb() -> float:
    # Linux reports ru_maxrss in KiB.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _median_of(fn: Callable[[], dict[str, Any]], repeats: int) -> dict[str, Any]:
    runs = [fn() for _ in range(max(1, repeats))]
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


#: Row name → function of (size, repeats) returning the measured figures.
ROWS: dict[str, Callable[[int, int], dict[str, Any]]] = {
    "sonar": lambda n, r: row_sonar(n),
    "linearize": lambda n, r: row_linearize(n),
    "run": lambda n, r: row_run(max(1, r)),
    "corridor_ekf": lambda n, r: row_corridor("ekf", r),
    "corridor_isam2": lambda n, r: row_corridor("isam2", r),
    "corridor_fixed_lag": lambda n, r: row_corridor("fixed_lag", r),
    "corridor_isam2_laps": lambda n, r: row_corridor_laps("isam2", n, r),
    "corridor_isam2_calibrating": lambda n, r: row_corridor_laps("isam2", n, r, calibrate=True),
    "office_isam2": lambda n, r: row_map_steps("office", "isam2", r),
    "large_map_isam2": lambda n, r: row_map_steps("large_map", "isam2", r),
    "ekf": lambda n, r: _median_of(lambda: row_online("ekf", n), r),
    "isam2": lambda n, r: _median_of(lambda: row_online("isam2", n), r),
    "fixed_lag": lambda n, r: _median_of(lambda: row_online("fixed_lag", n), r),
    "isam2_stacked": lambda n, r: _median_of(lambda: row_online("isam2", n, "stacked"), r),
    "isam2_one_tree": lambda n, r: _median_of(lambda: row_online("isam2", n, "auto", 0), r),
    "batch": lambda n, r: _median_of(lambda: row_batch(n), r),
    "breakdown_isam2": lambda n, r: _median_of(lambda: row_breakdown("isam2", n), r),
    "breakdown_fixed_lag": lambda n, r: _median_of(lambda: row_breakdown("fixed_lag", n), r),
    "floor_ekf": lambda n, r: _median_of(lambda: row_floor_ekf(n), r),
    "floor_isam2": lambda n, r: _median_of(lambda: row_floor_online("isam2", n), r),
    "floor_isam2_one_tree": lambda n, r: _median_of(lambda: row_floor_online("isam2", n, 0), r),
    "floor_fixed_lag": lambda n, r: _median_of(lambda: row_floor_online("fixed_lag", n), r),
    "floor_batch": lambda n, r: _median_of(lambda: row_floor_batch(n), r),
    "office_isam2_refine": lambda n, r: row_map_steps("office", "isam2_refine", r),
    "floor_office_isam2_refine": lambda n, r: row_floor_office_isam2_refine(r),
    "office_fixed_lag_refine": lambda n, r: row_map_steps("office", "fixed_lag_refine", r),
    "isam2_refine": lambda n, r: _median_of(lambda: row_online("isam2_refine", n), r),
    "fixed_lag_refine": lambda n, r: _median_of(lambda: row_online("fixed_lag_refine", n), r),
    "batch_refine": lambda n, r: _median_of(lambda: row_batch(n, estimator="batch_refine"), r),
    "floor_batch_refine": lambda n, r: _median_of(lambda: row_floor_batch_refine(n), r),
    "global_sweep": lambda n, r: _median_of(lambda: row_global_sweep(n), r),
    "tracker_step": lambda n, r: _median_of(lambda: row_tracker_step(n), r),
    "mcl_step": lambda n, r: _median_of(lambda: row_mcl_step(n), r),
}


def measure_row(row: str, size: int, repeats: int = 1) -> dict[str, Any]:
    """Measure one row in this process; adds its peak RSS (MB) and wall time.

    Parameters
    ----------
    row
        A key of :data:`ROWS`.
    size
        Steps (loop rows; office steps of the global rows, 0: all), calls (sonar,
        linearize), ignored by corridor rows and ``run``.
    repeats
        Independent repetitions; each figure is their median.
    """
    t0 = time.perf_counter()
    out = ROWS[row](size, repeats)
    out["rss_mb"] = _rss_mb()
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def _measure_in_subprocess(row: str, size: int, repeats: int) -> RowMeasurement:
    # A fresh process per row: its ru_maxrss is that row's peak, nothing carried over.
    proc = subprocess.run(
        [sys.executable, "-m", "graphloc.bench", row, str(size), str(repeats)],
        capture_output=True,
        text=True,
        env={**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")},
    )
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no output)"]
        return RowMeasurement(row, size, repeats, error=tail[0])
    figures = json.loads(proc.stdout.strip().splitlines()[-1])
    return RowMeasurement(row, size, repeats, figures)


@dataclass(frozen=True)
class BenchPlan:
    """What to measure: ``(row, size, repeats)`` entries in order, and notes."""

    entries: tuple[tuple[str, int, int], ...]
    notes: tuple[str, ...] = field(default_factory=tuple)


def benchmark_plan(quick: bool = False) -> BenchPlan:
    """The rows of the full benchmark (a few minutes) or of ``--quick`` (under a minute)."""
    if quick:
        entries = [
            ("sonar", 300, 1),
            ("linearize", 2000, 1),
            ("corridor_ekf", 0, 3),
            ("corridor_isam2", 0, 3),
            ("corridor_fixed_lag", 0, 3),
            ("corridor_isam2_calibrating", 1, 3),
            ("office_isam2", 0, 3),
            ("large_map_isam2", 0, 3),
            ("ekf", 1000, 1),
            ("floor_ekf", 1000, 1),
            ("isam2", 1000, 1),
            ("floor_isam2", 1000, 1),
            ("fixed_lag", 1000, 1),
            ("floor_fixed_lag", 1000, 1),
            ("batch", 1000, 1),
            ("floor_batch", 1000, 1),
            ("breakdown_isam2", 1000, 1),
            ("breakdown_fixed_lag", 1000, 1),
            ("office_isam2_refine", 0, 3),
            ("floor_office_isam2_refine", 0, 3),
            ("fixed_lag_refine", 1000, 1),
            ("batch_refine", 1000, 1),
            ("floor_batch_refine", 1000, 1),
            ("global_sweep", 30, 1),
            ("tracker_step", 30, 1),
            ("mcl_step", 30, 1),
            ("run", 0, 1),
        ]
        return BenchPlan(tuple(entries), ("quick: 1,000-step loop rows only",))
    entries = [
        ("sonar", 3000, 1),
        ("linearize", 20000, 1),
        ("corridor_ekf", 0, 5),
        ("corridor_isam2", 0, 5),
        ("corridor_fixed_lag", 0, 5),
        ("corridor_isam2_calibrating", 1, 5),
        ("corridor_isam2_laps", 10, 1),
        ("corridor_isam2_calibrating", 10, 1),
        ("office_isam2", 0, 5),
        ("large_map_isam2", 0, 5),
        ("run", 0, 5),
    ]
    for n in (1000, 10_000):
        entries += [("ekf", n, 3 if n == 1000 else 1), ("floor_ekf", n, 1)]
    for n in (1000, 10_000, 100_000):
        entries += [("isam2", n, 3 if n == 1000 else 1), ("floor_isam2", n, 1)]
    entries += [("isam2_one_tree", 10_000, 1), ("floor_isam2_one_tree", 10_000, 1)]
    entries += [("isam2_stacked", 1000, 1)]
    for n in (1000, 10_000, 100_000):
        entries += [("fixed_lag", n, 3 if n == 1000 else 1), ("floor_fixed_lag", n, 1)]
    for n in (1000, 10_000):
        entries += [("batch", n, 3 if n == 1000 else 1), ("floor_batch", n, 1)]
    entries += [("breakdown_isam2", 1000, 3), ("breakdown_fixed_lag", 1000, 3)]
    entries += [("office_isam2_refine", 0, 5), ("floor_office_isam2_refine", 0, 5)]
    entries += [("office_fixed_lag_refine", 0, 5)]
    entries += [("isam2_refine", 10_000, 1), ("fixed_lag_refine", 1000, 1)]
    entries += [("batch_refine", 10_000, 1), ("floor_batch_refine", 10_000, 1)]

    entries += [("global_sweep", 0, 3), ("tracker_step", 0, 3), ("mcl_step", 0, 3)]
    notes = (
        "isam2 keeps its Bayes tree to isam2_segment_steps poses (gtsam 4.3's update walks "
        "the whole tree); isam2_one_tree is the same estimator with one tree, for scale",
        "corridor_isam2_calibrating: the corridor (size: laps) with calibrate_odometry on; c "
        "links every odometry factor, so each segment starts from the joint marginal of the "
        "last pose and c; corridor_isam2_laps: the same laps without it",
        "batch_refine and its floor eliminate the poses first (cyclic reduction) and the 8 "
        "walls last (they link every pose); the floor is GTSAM's Gauss-Newton in that order, "
        "then "
        "every marginal from one multifrontal elimination of the graph at the optimum",
    )
    return BenchPlan(tuple(entries), notes)


def _load_average() -> float | None:
    """The 1-minute load average, or ``None`` where the system does not report it."""
    try:
        return round(os.getloadavg()[0], 2)
    except (AttributeError, OSError):
        return None


def machine_info(load_average: LoadAverage | None = None) -> MachineInfo:
    """The machine and versions a benchmark ran on, and which per-step path it used.

    Parameters
    ----------
    load_average
        The load measured over the run, if any.
    """
    from importlib.metadata import version

    cpu = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    from graphloc import native

    return MachineInfo(
        cpu=cpu,
        cores=os.cpu_count(),
        python=sys.version.split()[0],
        gtsam=version("gtsam"),
        numpy=np.__version__,
        # Which per-step path the rows ran (their processes inherit this install and env).
        per_step_path="compiled" if native.available() else "python references",
        load_average=load_average,
    )


def run_benchmark(
    quick: bool = False, progress: Callable[[RowMeasurement], None] | None = None
) -> BenchResult:
    """Measure every row of the plan, each in a fresh process, and judge the targets.

    Parameters
    ----------
    quick
        The reduced plan (under a minute) instead of the full one (a few minutes).
    progress
        Called with each row's measurement as it is taken (the edge prints).

    Returns
    -------
    BenchResult
        The machine, the plan's notes, every measured row, the table (ours beside the
        floor with the ratio) and the targets; nothing is written.
    """
    plan = benchmark_plan(quick)
    raw: list[RowMeasurement] = []
    # The machine's load tells how far to trust the figures on a shared machine.
    loads = [_load_average()]
    for row, size, repeats in plan.entries:
        measured = _measure_in_subprocess(row, size, repeats)
        raw.append(measured)
        loads.append(_load_average())
        if progress is not None:
            progress(measured)
    load = None
    if None not in loads:
        load = LoadAverage(loads[0], max(loads[1:], default=0.0))
    return assemble_result(machine_info(load), tuple(raw), quick, plan.notes)
