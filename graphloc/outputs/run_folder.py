"""The run folder: the numbers of one run and the files a user opens.

Outputs in the run folder, each written atomically:

- ``run.rrd``: the Rerun recording (see :mod:`graphloc.outputs.recording`);
- ``truth.tum``, ``<estimator>.tum``, ``odometry.tum``: trajectories (final estimates:
  smoothed for the smoothers), TUM format, ``t`` = step index;
- ``covariances.json``: each estimator's per-step 3x3 pose covariance, row for row with
  its TUM file, Pose2 body tangent (:mod:`graphloc.outputs.covariance_io`);
- ``summary.json`` and ``summary.md``: accuracy, consistency and feature statistics;
- ``timing.json``: per-step wall times;
- ``steps.jsonl``: per step and estimator, the lost score, the innovation test, the
  hypotheses tracked, the status and the error (see :mod:`graphloc.outputs.steps_file`);
- ``config.json``: the resolved scenario and settings the run used.

Timing and determinism: the same scenario and seed give byte-identical TUM files,
``covariances.json``, ``config.json``, ``steps.jsonl`` and ``summary.md``. ``summary.json``
also carries each estimator's ``step_ms`` (median and p99 wall time per step) and
``finish_ms``, which no two runs share; with ``timing=False`` (``--no-timing``) it leaves
them out and is byte-identical
too. The timings always go to ``timing.json``.

The figures come from :mod:`graphloc.evaluation.run_summary`, the recording's bytes from
the run (:class:`graphloc.runner.RunResult`); :func:`write_run_folder` writes them.

A run folder holds one run and nothing else. The files are written into a temporary
folder beside it and swapped in whole (:func:`graphloc.atomic.staged_folder`), so a rerun
that fails part-way leaves the previous run as it was, and a rerun replaces every file of
the previous one (its ``run.rrd`` and ``<estimator>.tum`` included). While a run is being
written its folder is locked (:func:`graphloc.atomic.folder_lock`); a folder that holds
files that are not a run's is refused (:func:`check_run_folder`) rather than emptied.
"""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.atomic import (
    TEMPORARY_NAME,
    ensure_writable_dir,
    folder_lock,
    remove_stale_temporaries,
    staged_folder,
    write_bytes,
    write_text,
)
from graphloc.config_loader import config_to_dict
from graphloc.errors import GraphlocError
from graphloc.estimators.localization import Localization
from graphloc.evaluation import metrics
from graphloc.evaluation.run_summary import RunSummary, round_significant
from graphloc.evaluation.step_scores import step_scores
from graphloc.outputs.covariance_io import COVARIANCE_FILE, RunCovariances
from graphloc.outputs.report import format_run_table
from graphloc.outputs.steps_file import steps_jsonl
from graphloc.outputs.trajectory_io import write_tum
from graphloc.sensing.log_steps import LoggedRun
from graphloc.sensing.simulation import SimulatedRun

__all__ = [
    "RUN_FILES",
    "check_run_folder",
    "dumps_json",
    "path_text",
    "scenario_config",
    "timing_document",
    "write_run_folder",
]

#: The names a run folder holds, besides the ``<name>.tum`` trajectories.
RUN_FILES = frozenset(
    {
        "run.rrd",
        "summary.json",
        "summary.md",
        "timing.json",
        "steps.jsonl",
        "config.json",
        COVARIANCE_FILE,
    }
)


def _is_run_file(name: str) -> bool:
    return name in RUN_FILES or (name.endswith(".tum") and not name.startswith("."))


def check_run_folder(out: str | Path, field: str | None = None) -> Path:
    """Check that ``out`` can take a run: writable, beside a writable folder, no other files.

    Creates ``out`` if needed (see :func:`graphloc.atomic.ensure_writable_dir`).

    Parameters
    ----------
    out
        The run folder.
    field
        The setting that named it (``--out``), for the error message.

    Raises
    ------
    GraphlocError
        Naming the folder when it cannot be written, or when it holds files that are not
        a run's (a run folder holds one run; graphloc does not delete other files).
    """
    folder = ensure_writable_dir(out, field=field)
    foreign = sorted(
        p.name
        for p in folder.iterdir()
        if not _is_run_file(p.name) and not TEMPORARY_NAME.match(p.name)
    )
    if foreign:
        shown = ", ".join(foreign[:3]) + (", ..." if len(foreign) > 3 else "")
        raise GraphlocError(
            f"holds files that are not a run's ({shown}); a run folder holds one run: "
            "choose an empty or a run's folder",
            path=folder,
            field=field,
        )
    parent = folder.resolve().parent
    try:
        with tempfile.TemporaryFile(dir=parent):
            pass
    except OSError as err:
        raise GraphlocError(
            f"cannot write beside the output folder, in {parent} ({err.strerror or err})",
            path=folder,
            field=field,
        ) from None
    return folder


def dumps_json(obj: Any) -> str:
    """Deterministic JSON text: fixed key order as given, two-space indent, no NaN."""
    return json.dumps(obj, indent=2, allow_nan=False, ensure_ascii=False) + "\n"


def path_text(path: str | Path) -> str:
    """A path as text any file can hold: bytes that are not UTF-8 shown as ``\\xNN``.

    The operating system accepts any bytes in a path; Python keeps the ones that are not
    UTF-8 as lone surrogates, which no UTF-8 file can hold.
    """
    return os.fsencode(str(path)).decode("utf-8", "backslashreplace")


def scenario_config(scenario: Any, **settings: Any) -> dict[str, Any]:
    """The resolved scenario and run settings as a plain dict (``config.json``)."""
    cfg: dict[str, Any] = {
        "name": scenario.name,
        "scenario_file": path_text(getattr(scenario, "file", "") or ""),
        "map": path_text(getattr(scenario, "map_path", "")),
        "seed": getattr(scenario, "seed", None),
    }
    for section in ("path", "sonar", "odometry", "estimators", "faults"):
        value = getattr(scenario, section, None)
        if value is not None:
            cfg[section] = config_to_dict(value)
    noise = getattr(scenario, "estimator_noise", None)
    if noise is not None:  # the noise the features' covariances used, and its source
        cfg["sonar_noise"] = noise.to_dict()
    start = getattr(scenario, "start", None)
    if start is not None and start != type(start)():  # the default start leaves no trace
        cfg["start"] = config_to_dict(start)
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
    run: SimulatedRun | LoggedRun,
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
        The run folder: created if needed, replaced whole if it holds an earlier run.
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
        The files written, by name (their paths in ``out``).

    Raises
    ------
    GraphlocError
        When ``out`` cannot take the run (:func:`check_run_folder`), another writer holds
        it, or a write fails (naming the file in ``out``); ``out`` is then as it was.
    """
    target = check_run_folder(out, field="out_dir")
    with folder_lock(target, field="out_dir"):
        # Left by a writer that was killed: graphloc's temporary names only.
        remove_stale_temporaries(target)
        remove_stale_temporaries(target.resolve().parent, prefix=f"{target.resolve().name}.")
        with staged_folder(target) as stage:
            names = _write_files(
                stage, run, localizations, summary, estimator, recording, timing, extra_files
            )
    return {name: target / name for name in names}


def _write_files(
    out: Path,
    run: SimulatedRun,
    localizations: Mapping[str, Localization],
    summary: RunSummary,
    estimator: str,
    recording: bytes | None,
    timing: bool,
    extra_files: Mapping[str, str] | None = None,
) -> list[str]:
    """Write a run's files into ``out``; their names, in the order written."""
    files: dict[str, Path] = {}
    if recording is not None:
        files["run.rrd"] = write_bytes(out / "run.rrd", recording)
    # A run from a log without ground truth has no truth.tum.
    truth = [] if run.poses_true is None else [("truth", np.asarray(run.poses_true, float))]
    for name, poses in truth + [(n, r.poses) for n, r in localizations.items()]:
        files[f"{name}.tum"] = write_tum(out / f"{name}.tum", poses)
    table = format_run_table(summary)
    files["summary.json"] = write_text(out / "summary.json", dumps_json(summary.to_dict(timing)))
    files["summary.md"] = write_text(out / "summary.md", "```\n" + table + "\n```\n")
    files["timing.json"] = write_text(
        out / "timing.json", dumps_json(timing_document(localizations))
    )
    indices = [s.index for s in run.steps]
    scores = step_scores(indices, localizations, run.poses_true)
    files["steps.jsonl"] = write_text(out / "steps.jsonl", steps_jsonl(list(localizations), scores))
    cfg = scenario_config(
        run.scenario, estimator=estimator, seed=run.scenario.seed, rerun=recording is not None
    )
    files["config.json"] = write_text(out / "config.json", dumps_json(cfg))
    covariances = RunCovariances.from_localizations(localizations).to_dict()
    files[COVARIANCE_FILE] = write_text(out / COVARIANCE_FILE, dumps_json(covariances))
    for name, text in (extra_files or {}).items():
        files[name] = write_text(out / name, text)
    return list(files)
