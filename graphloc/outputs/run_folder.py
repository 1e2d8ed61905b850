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

The figures come from :mod:`graphloc.evaluation.run_summary`, the recording's bytes from
the run (:class:`graphloc.runner.RunResult`); :func:`write_run_folder` writes them.
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.atomic import write_bytes, write_text
from graphloc.config_loader import config_to_dict
from graphloc.estimators.localization import Localization
from graphloc.evaluation import metrics
from graphloc.evaluation.run_summary import RunSummary, round_significant
from graphloc.outputs.report import format_run_table
from graphloc.outputs.trajectory_io import write_tum
from graphloc.sensing.simulation import SimulatedRun

__all__ = ["dumps_json", "scenario_config", "timing_document", "write_run_folder"]


def dumps_json(obj: Any) -> str:
    """Deterministic JSON text: fixed key order as given, two-space indent, no NaN."""
    return json.dumps(obj, indent=2, allow_nan=False, ensure_ascii=False) + "\n"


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
    world = getattr(scenario, "world", None)
    if world is not None and world.active:  # absent when the world is the map, as before
        cfg["world"] = config_to_dict(world)
    cfg["run"] = settings
    return cfg


def timing_document(localizations: Mapping[str, Localization]) -> dict[str, Any]:
    """Per-step wall times of each estimator, milliseconds (``timing.json``).

    Parameters
    ----------
    localizations
        The run's estimators by name.

    Returns
    -------
    dict
        Per estimator: its step times and their summary, milliseconds.
    """
    doc = {}
    for name, r in localizations.items():
        t = metrics.timing_stats(r.step_s)
        doc[name] = {
            "median": round_significant(t.median_ms, 4),
            "p99": round_significant(t.p99_ms, 4),
            "mean": round_significant(t.mean_ms, 4),
            "finish_ms": round_significant(r.finish_s * 1e3, 4),
            "step_ms": [round_significant(t * 1e3, 4) for t in r.step_s],
        }
    return doc


def write_run_folder(
    out: Path,
    run: SimulatedRun,
    localizations: Mapping[str, Localization],
    summary: RunSummary,
    *,
    estimator: str,
    recording: bytes | None,
    timing: bool,
    extra_files: Mapping[str, str] | None = None,
) -> dict[str, Path]:
    """Write the run folder: recording, TUM files, summaries, timings, settings.

    Parameters
    ----------
    out
        The run folder (writable).
    run
        The simulated run (its scenario carries the seed the run used).
    localizations
        Each estimator's output, in the order of the TUM files.
    summary
        The run's figures (:func:`graphloc.evaluation.run_summary.summarize_run`).
    estimator
        The estimator the run was made for (a setting in ``config.json``).
    recording
        The Rerun recording's bytes, written as ``run.rrd``; ``None``: no recording.
    timing
        Put per-step times into ``summary.json`` (they always go to ``timing.json``).
    extra_files
        More text files to write, by file name (``world_true.toml``, ``refined_map.toml``).

    Returns
    -------
    dict
        The files written, by name.
    """
    files: dict[str, Path] = {}
    if recording is not None:
        files["run.rrd"] = write_bytes(out / "run.rrd", recording)
    truth = np.asarray(run.poses_true, dtype=float).reshape(-1, 3)
    for name, poses in [("truth", truth)] + [(n, r.poses) for n, r in localizations.items()]:
        files[f"{name}.tum"] = write_tum(out / f"{name}.tum", poses)
    table = format_run_table(summary)
    files["summary.json"] = write_text(out / "summary.json", dumps_json(summary.to_dict(timing)))
    files["summary.md"] = write_text(out / "summary.md", "```\n" + table + "\n```\n")
    files["timing.json"] = write_text(
        out / "timing.json", dumps_json(timing_document(localizations))
    )
    cfg = scenario_config(
        run.scenario, estimator=estimator, seed=run.scenario.seed, rerun=recording is not None
    )
    files["config.json"] = write_text(out / "config.json", dumps_json(cfg))
    for name, text in (extra_files or {}).items():
        files[name] = write_text(out / name, text)
    return files
