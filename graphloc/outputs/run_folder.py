"""The run folder: the numbers of one run and the files a user opens.

Outputs in the run folder, each written atomically:

- ``run.rrd``: the Rerun recording (see :mod:`graphloc.outputs.recording`);
- ``truth.tum``, ``<estimator>.tum``, ``odometry.tum``: trajectories (final estimates:
  smoothed for the smoothers), TUM format, ``t`` = step index;
- ``summary.json`` and ``summary.md``: accuracy, consistency and feature statistics;
- ``timing.json``: per-step wall times;
- ``config.json``: the resolved scenario and settings the run used.

Timing and determinism: the same scenario and seed give byte-identical TUM files,
``config.json`` and ``summary.md``. ``summary.json`` also carries each estimator's
``step_ms`` (median and p99 wall time per step) and ``finish_ms``, which no two runs
share; with ``timing=False`` (``--no-timing``) it leaves them out and is byte-identical
too. The timings always go to ``timing.json``.

The recording is written while the run is localized (:func:`graphloc.runner.run_scenario`);
everything else here, from the finished run (:func:`write_run_folder`).
"""

from __future__ import annotations

import json
import math
from collections.abc import Iterable, Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from graphloc.atomic import write_text
from graphloc.config_loader import config_to_dict
from graphloc.evaluation import metrics
from graphloc.measurements import FeatureKind, StepData
from graphloc.outputs.report import format_run_table
from graphloc.outputs.trajectory_io import write_tum

if TYPE_CHECKING:
    from graphloc.runner import EstimatorRun

__all__ = [
    "dumps_json",
    "estimator_metrics",
    "feature_statistics",
    "round_significant",
    "run_summary",
    "scenario_config",
    "timing_document",
    "write_run_folder",
]


def round_significant(x: float, digits: int = 10) -> float | None:
    """``x`` to ``digits`` significant digits for the JSON outputs; ``None`` if not finite.

    Significant digits, not decimals: errors of 1e-4 m keep their precision.
    """
    if not math.isfinite(x):
        return None
    return float(f"{x:.{digits}g}")


def estimator_metrics(
    poses: np.ndarray, covariances: np.ndarray, poses_true: np.ndarray
) -> dict[str, Any]:
    """End error, ATE and mean NEES of one trajectory (the ``summary.json`` block)."""
    end = metrics.end_error(poses, poses_true)
    nees = metrics.nees(poses, covariances, poses_true)
    return {
        "end_error": {
            "x_m": round_significant(end.x_m),
            "y_m": round_significant(end.y_m),
            "theta_rad": round_significant(end.theta_rad),
        },
        "ate_rmse_m": round_significant(metrics.ate_rmse(poses, poses_true)),
        "nees_mean": round_significant(float(np.mean(nees))),
    }


def feature_statistics(steps: Iterable[StepData], primary: EstimatorRun | None) -> dict[str, Any]:
    """Extraction, association and classification counts of one run.

    Classification rates compare each feature's assigned class with the simulator's
    truth: the fraction of true walls classified as walls, of true corners as corners.
    """
    n = n_wall_true = n_wall_ok = n_corner_true = n_corner_ok = n_spurious = 0
    n_walls = n_corners = 0
    for data in steps:
        for f in data.features:
            n += 1
            n_walls += f.kind is FeatureKind.WALL
            n_corners += f.kind is FeatureKind.CORNER
            if f.true_kind is FeatureKind.WALL:
                n_wall_true += 1
                n_wall_ok += f.kind is FeatureKind.WALL
            elif f.true_kind is FeatureKind.CORNER:
                n_corner_true += 1
                n_corner_ok += f.kind is FeatureKind.CORNER
            else:
                n_spurious += 1
    out: dict[str, Any] = {
        "extracted": n,
        "walls": n_walls,
        "corners": n_corners,
        "associated": int(primary.n_accepted.sum()) if primary is not None else 0,
        "gated_out": int(primary.n_gated.sum()) if primary is not None else 0,
        "ambiguous": int(primary.n_ambiguous.sum()) if primary is not None else 0,
        "spurious": n_spurious,
        "classification": {
            "true_walls": n_wall_true,
            "true_corners": n_corner_true,
            "wall_rate": round_significant(n_wall_ok / n_wall_true) if n_wall_true else None,
            "corner_rate": round_significant(n_corner_ok / n_corner_true)
            if n_corner_true
            else None,
        },
    }
    return out


def _distance_m(run: Any) -> float:
    d = 0.0
    for s in run.steps:
        if s.odometry is not None and s.odometry.distance_m:
            d += float(s.odometry.distance_m)
    if d == 0.0:
        p = np.asarray(run.poses_true)[:, :2]
        d = float(np.sum(np.hypot(*np.diff(p, axis=0).T)))
    return d


def dumps_json(obj: Any) -> str:
    """Deterministic JSON text: fixed key order as given, two-space indent, no NaN."""
    return json.dumps(obj, indent=2, allow_nan=False, ensure_ascii=False) + "\n"


def _timing_block(r: EstimatorRun) -> dict[str, Any]:
    s = metrics.timing_stats(r.step_s)
    return {"median": round_significant(s.median_ms, 4), "p99": round_significant(s.p99_ms, 4)}


def scenario_config(scenario: Any, **settings: Any) -> dict[str, Any]:
    """The resolved scenario and run settings as a plain dict (``config.json``)."""
    cfg: dict[str, Any] = {
        "name": scenario.name,
        "scenario_file": str(getattr(scenario, "file", "") or ""),
        "map": str(getattr(scenario, "map_path", "")),
        "seed": getattr(scenario, "seed", None),
    }
    for section in ("path", "sonar", "odometry", "estimators", "faults"):
        value = getattr(scenario, section, None)
        if value is not None:
            cfg[section] = config_to_dict(value)
    cfg["run"] = settings
    return cfg


def run_summary(
    run: Any,
    runs: Mapping[str, EstimatorRun],
    ordered: Sequence[str],
    *,
    scenario: str,
    seed: int,
    estimator: str,
    timing: bool,
) -> dict[str, Any]:
    """The ``summary.json`` document of one run.

    Parameters
    ----------
    run
        The simulated run (``steps``, ``poses_true``, ``faults``).
    runs
        Each estimator's output (:func:`graphloc.runner.localize`).
    ordered
        The estimators in the order of their blocks.
    scenario, seed
        The scenario's name and the seed the run used.
    estimator
        The estimator whose counts are the feature statistics.
    timing
        Put ``step_ms`` and ``finish_ms`` into each block.
    """
    steps = run.steps
    poses_true = np.asarray(run.poses_true, dtype=float).reshape(-1, 3)
    summary: dict[str, Any] = {
        "scenario": scenario,
        "seed": seed,
        "steps": len(steps),
        "distance_m": round_significant(_distance_m(run)),
        "estimators": {},
    }
    for name in ordered:
        r = runs[name]
        block = estimator_metrics(r.poses, r.covariances, poses_true)
        if timing:
            block["step_ms"] = _timing_block(r)
            block["finish_ms"] = round_significant(r.finish_s * 1e3, 4)
        if not np.array_equal(r.poses, r.online_poses):
            block["online"] = estimator_metrics(r.online_poses, r.online_covariances, poses_true)
        if r.kidnap_steps:
            block["kidnap_steps"] = list(r.kidnap_steps)
        summary["estimators"][name] = block
    summary["features"] = feature_statistics(steps, runs[estimator])
    if run.faults:
        summary["faults"] = [
            {"step": ev.step, "end_step": ev.end_step, "kind": ev.kind, "detail": ev.detail}
            for ev in run.faults
        ]
    return summary


def timing_document(runs: Mapping[str, EstimatorRun]) -> dict[str, Any]:
    """Per-step wall times of each estimator, milliseconds (``timing.json``).

    Parameters
    ----------
    runs
        The run's estimators by name.

    Returns
    -------
    dict
        Per estimator: its step times and their summary, milliseconds.
    """
    return {
        name: {
            **_timing_block(r),
            "mean": round_significant(metrics.timing_stats(r.step_s).mean_ms, 4),
            "finish_ms": round_significant(r.finish_s * 1e3, 4),
            "step_ms": [round_significant(t * 1e3, 4) for t in r.step_s],
        }
        for name, r in runs.items()
    }


def write_run_folder(
    out: Path,
    sc: Any,
    seed: int,
    run: Any,
    runs: Mapping[str, EstimatorRun],
    ordered: Sequence[str],
    *,
    estimator: str,
    rerun: bool,
    timing: bool,
) -> tuple[dict[str, Any], str, dict[str, Path]]:
    """Write the TUM files, ``summary.json``, ``summary.md``, ``timing.json``, ``config.json``.

    Parameters
    ----------
    out
        The run folder (writable).
    sc
        The resolved scenario.
    seed
        The seed the run used (it may differ from the scenario's).
    run, runs
        The simulated run and each estimator's output.
    ordered
        The estimators in the order of their blocks and TUM files.
    estimator, rerun
        The run settings that go into ``config.json``; ``estimator`` also gives the
        feature statistics.
    timing
        Put per-step times into ``summary.json`` (see :func:`run_summary`).

    Returns
    -------
    tuple
        The summary document, its table (``summary.md`` without the fence) and the
        files written, by name.
    """
    poses_true = np.asarray(run.poses_true, dtype=float).reshape(-1, 3)
    summary = run_summary(
        run, runs, ordered, scenario=sc.name, seed=seed, estimator=estimator, timing=timing
    )
    timing_doc = timing_document(runs)
    files: dict[str, Path] = {}
    table = format_run_table(summary)
    for name, poses in [("truth", poses_true)] + [(n, runs[n].poses) for n in ordered]:
        files[f"{name}.tum"] = write_tum(out / f"{name}.tum", poses)
    files["summary.json"] = write_text(out / "summary.json", dumps_json(summary))
    files["summary.md"] = write_text(out / "summary.md", "```\n" + table + "\n```\n")
    files["timing.json"] = write_text(out / "timing.json", dumps_json(timing_doc))
    # The seed the run used, not the file's, at the top as in the run settings.
    used = sc if seed == sc.seed else sc.with_overrides(seed=seed)
    cfg = scenario_config(used, estimator=estimator, seed=seed, rerun=rerun)
    files["config.json"] = write_text(out / "config.json", dumps_json(cfg))
    return summary, table, files
