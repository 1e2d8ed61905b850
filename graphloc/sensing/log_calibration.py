"""The sonar-noise calibration (paper §2.3) from run logs with truth.

A run log (:mod:`graphloc.sensing.run_log`) with ``truth.tum`` holds what a simulated run
with truth gives :func:`graphloc.sensing.calibration.calibrate`: the sweeps (its pings,
from which the features are extracted with the log's ``[sonar]`` settings, as a run from
the log does: :func:`graphloc.sensing.log_steps.build_run`), the true pose of each sweep,
and the map it was recorded in. :func:`calibrate_logs` pools the residuals of every log,
each against its own map, into the same maximum-likelihood fit of ``σφ, σr``, walls and
corners apart. A log written from a simulated run (``graphloc simulate``) gives the same
fit as that run calibrated directly, bit for bit: its pings, truth and settings are the
run's.

In the calibration file, ``scenario`` names the logs, ``trials`` counts them and
``first_seed`` is the first log's simulation seed (0 for recorded data).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

from graphloc.errors import GraphlocError
from graphloc.sensing.calibration import SonarCalibration, fit_runs
from graphloc.sensing.log_steps import LoggedRun, build_run, log_map
from graphloc.sensing.run_log import RunLog, read_run_log

__all__ = ["calibrate_logs", "logged_run_with_truth"]


def logged_run_with_truth(
    log: RunLog | str | Path, map_file: str | Path | None = None
) -> LoggedRun:
    """A log's steps (features extracted) with their true poses, in its map.

    Parameters
    ----------
    log
        A :class:`~graphloc.sensing.run_log.RunLog` or a log folder.
    map_file
        The map (default: the one the log names).

    Raises
    ------
    GraphlocError
        For a bad log, a log without ``truth.tum``, a log that names no map when none is
        given, a bad map.
    """
    if not isinstance(log, RunLog):
        log = read_run_log(log)
    folder = None if log.file is None else log.file.parent
    if not log.has_truth:
        raise GraphlocError(
            "missing: the calibration fits the features against the true poses",
            path=None if folder is None else folder / "truth.tum",
        )
    return build_run(log, *log_map(log, map_file))


def calibrate_logs(
    logs: Sequence[RunLog | str | Path], map_file: str | Path | None = None
) -> SonarCalibration:
    """Fit σφ, σr of walls and of corners by ML from run logs with truth.

    Parameters
    ----------
    logs
        Run logs (or their folders), at least one, each with ``truth.tum``.
    map_file
        The map of every log (default: each log's own).

    Returns
    -------
    SonarCalibration
        ``scenario`` the logs' names, ``trials`` their number, ``first_seed`` the first
        log's seed.

    Raises
    ------
    GraphlocError
        For a bad log, a log without truth or without a map, fewer than 10 features of
        a kind associated with the truth.
    """
    if not logs:
        raise GraphlocError("needs at least one run log", field="--log")
    runs = [logged_run_with_truth(log, map_file) for log in logs]
    walls, corners = fit_runs(
        (run.steps, run.scenario.world_map, run.scenario.sonar.max_range_m) for run in runs
    )
    return SonarCalibration(
        walls=walls,
        corners=corners,
        scenario=", ".join(run.scenario.name for run in runs),
        trials=len(runs),
        first_seed=runs[0].scenario.seed,
        n_stops=sum(1 for run in runs for s in run.steps if s.pose_true is not None),
    )
