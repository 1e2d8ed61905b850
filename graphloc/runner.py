"""One run: simulate a scenario, localize it step by step, and the whole run computed.

:func:`simulate` draws a run of a scenario (one seeded generator, see
:mod:`graphloc.sensing.simulation`); :func:`localize` feeds its steps, in order, to one
estimator and returns its :class:`~graphloc.estimators.localization.Localization`;
:func:`run` does both for the chosen estimator with dead reckoning (the paper's baseline)
beside it, records the run for the Rerun viewer, and computes its figures. Nothing here
writes a file: :meth:`RunResult.write` writes the run folder
(:mod:`graphloc.outputs.run_folder`).

The estimators start from :attr:`SimulatedRun.initial_pose` (the truth perturbed by their
own prior); the runner, not the estimators, times each ``step`` and logs what it returns.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphloc import estimators
from graphloc.config import EstimatorsConfig
from graphloc.errors import FieldError, GraphlocError
from graphloc.estimators.base import Estimator, StepEstimate
from graphloc.estimators.localization import Localization
from graphloc.estimators.multi_hypothesis import GlobalLocalizer
from graphloc.estimators.refine import midpoint_sigmas
from graphloc.estimators.start_search import create_run_estimators
from graphloc.evaluation import metrics
from graphloc.evaluation.run_summary import RunSummary, summarize_run
from graphloc.measurements import StepData
from graphloc.outputs.recording import NullLogger, RerunLogger
from graphloc.outputs.report import format_run_table
from graphloc.outputs.run_folder import write_run_folder
from graphloc.sensing.log_steps import LoggedRun, build_run, log_map
from graphloc.sensing.run_log import RunLog, read_run_log
from graphloc.sensing.simulation import SimulatedRun, simulate_run
from graphloc.world.as_built import refined_line_map
from graphloc.world.map_io import map_to_toml
from graphloc.world.scenario import (
    Scenario,
    bundled_datasets_dir,
    default_scenario_path,
    load_scenario,
    suspect_settings,
)

__all__ = [
    "BASELINE",
    "RunResult",
    "bundled_scenarios",
    "localize",
    "localize_many",
    "resolve_scenario",
    "run",
    "run_from_log",
    "simulate",
]

#: Dead reckoning, run beside every estimator as the paper's baseline.
BASELINE = "odometry"

RunLike = SimulatedRun | LoggedRun
"""A simulated run or a run read from a log: what the estimators are fed."""

ScenarioLike = Scenario | str | Path | None
"""A ``Scenario``, a bundled scenario's name (``"corridor"``), a scenario file, or ``None``
(the bundled paper corridor)."""


def bundled_scenarios() -> tuple[str, ...]:
    """The names of the bundled scenarios (``datasets/scenarios/<name>.toml``)."""
    return tuple(sorted(p.stem for p in (bundled_datasets_dir() / "scenarios").glob("*.toml")))


def resolve_scenario(scenario: ScenarioLike) -> Scenario:
    """A ``Scenario`` from a ``Scenario``, a bundled name, a scenario file, or ``None``.

    Raises
    ------
    GraphlocError
        For a file that does not exist or is a folder (naming it, and the bundled names
        when it could have been one), or a bad scenario file.
    """
    if scenario is None:
        return load_scenario(default_scenario_path())
    if isinstance(scenario, Scenario):
        return scenario
    if isinstance(scenario, str | Path):
        path = Path(scenario)
        if path.is_dir():
            raise GraphlocError("is a folder, not a scenario file", path=path)
        if path.is_file():
            return load_scenario(path)
        bundled = bundled_datasets_dir() / "scenarios" / f"{path.name}.toml"
        if path.parent == Path(".") and not path.suffix and bundled.is_file():
            return load_scenario(bundled)
        names = ", ".join(bundled_scenarios())
        raise GraphlocError(f"scenario file not found (bundled scenarios: {names})", path=path)
    raise GraphlocError(
        f"a scenario is a Scenario, a bundled name or a file, not {type(scenario).__name__}",
        field="scenario",
    )


def simulate(scenario: ScenarioLike = None, seed: int | None = None) -> SimulatedRun:
    """Simulate one run of a scenario, faults included.

    Parameters
    ----------
    scenario
        A ``Scenario``, a bundled name, a scenario file, or ``None`` (the paper corridor).
    seed
        The run's seed (default: the scenario's).
    """
    return simulate_run(resolve_scenario(scenario), seed=seed)


def _estimator_config(
    run: RunLike, config: EstimatorsConfig | Mapping[str, Any] | None
) -> EstimatorsConfig:
    """The scenario's estimator settings, replaced or overridden field by field."""
    if config is None:
        return run.scenario.estimators
    if isinstance(config, EstimatorsConfig):
        return config
    try:
        return run.scenario.estimators.with_changes(**dict(config))
    except FieldError as err:
        raise GraphlocError(err.message, field=f"estimators.{err.field}") from None
    except TypeError as err:
        raise GraphlocError(str(err), field="estimators") from None


def _solver_guard(
    call: Callable[..., Any],
    *args: Any,
    name: str,
    file: Any,
    step: int | None,
    suspects: str = "",
):
    """Call an estimator; a graph GTSAM cannot solve becomes the project's error.

    GTSAM raises ``RuntimeError`` ("Indeterminate linear system") on a graph too poorly
    conditioned to solve (a start prior of metres against odometry of millimetres): the
    user is told which settings, not shown a solver failure. The estimators' own refusals
    name their field and gain the scenario's file: ``file: estimators.<name>: ...``.
    """
    try:
        return call(*args)
    except GraphlocError as err:
        # Only the settings' errors gain the file (bad step data is not the file's fault).
        if err.path is not None or file is None or not str(err.field).startswith("estimators"):
            raise
        raise GraphlocError(err.message, path=file, field=err.field) from None
    except RuntimeError as err:
        if "ndeterminate" not in str(err):
            raise
        where = "in its final solve" if step is None else f"at step {step}"
        raise GraphlocError(
            f"{name} could not solve the graph {where}: it is indeterminate (too poorly "
            f"conditioned); {suspects or 'check the initial_sigma_*, odometry and map settings'}",
            path=file,
            field=f"estimators.{name}",
        ) from None


class _Track:
    """One estimator's per-step outputs as a run goes (the rows of its Localization)."""

    def __init__(self) -> None:
        self.poses: list[np.ndarray] = []
        self.covariances: list[np.ndarray] = []
        self.step_s: list[float] = []
        self.counts: list[tuple[int, int, int]] = []
        self.nis_mean: list[float] = []

    def add(self, s: StepEstimate, elapsed_s: float) -> None:
        self.poses.append(np.asarray(s.pose, dtype=float))
        self.covariances.append(np.asarray(s.covariance, dtype=float))
        self.step_s.append(elapsed_s)
        self.counts.append((s.n_accepted, s.n_gated, s.n_ambiguous))
        nis = np.asarray(s.nis, dtype=float)
        self.nis_mean.append(float(np.mean(nis)) if nis.size else math.nan)

    def localization(self, name: str, trajectory: Any, finish_s: float) -> Localization:
        n = len(self.poses)
        counts = np.asarray(self.counts, dtype=int).reshape(n, 3)
        refined = getattr(trajectory, "map_line_covariances", None) is not None
        return Localization(
            name=name,
            online_poses=np.asarray(self.poses).reshape(n, 3),
            online_covariances=np.asarray(self.covariances).reshape(n, 3, 3),
            poses=np.asarray(trajectory.poses, dtype=float).reshape(n, 3),
            covariances=np.asarray(trajectory.covariances, dtype=float).reshape(n, 3, 3),
            step_s=np.asarray(self.step_s, dtype=float),
            finish_s=finish_s,
            n_accepted=counts[:, 0].copy(),
            n_gated=counts[:, 1].copy(),
            n_ambiguous=counts[:, 2].copy(),
            nis_mean=np.asarray(self.nis_mean, dtype=float),
            kidnap_steps=tuple(getattr(trajectory, "kidnap_steps", ())),
            calibration=getattr(trajectory, "calibration", None),
            calibration_covariance=getattr(trajectory, "calibration_covariance", None),
            # Only the refining estimators say how well they know the lines.
            map_lines=trajectory.map_lines if refined else None,
            map_line_covariances=getattr(trajectory, "map_line_covariances", None),
            map_sightings=getattr(trajectory, "map_sightings", None),
        )


def _log_step_events(log: NullLogger, name: str, data: StepData, s: StepEstimate) -> None:
    """The step's gate rejections and kidnapping, as text log lines."""
    if s.n_gated or s.n_ambiguous:
        what = [f"gated out {s.n_gated}"] if s.n_gated else []
        what += [f"rejected {s.n_ambiguous} as ambiguous"] if s.n_ambiguous else []
        log.log_event(
            f"step {data.index}: {name} {' and '.join(what)} of {len(data.features)} features",
            level="WARN",
        )
    if s.kidnap_detected:
        log.log_event(f"step {data.index}: {name} detected a kidnapping", "ERROR")


def _feed_step(
    ests: Mapping[str, Estimator],
    tracks: Mapping[str, _Track],
    data: StepData,
    *,
    log: NullLogger,
    primary: str,
    file: Any,
    suspects: str = "",
) -> None:
    """One stop through every estimator, timed, and what they returned to the logger."""
    log.set_step(data.index)
    if data.pose_true is not None:
        log.log_truth(data.pose_true)
    prim = None
    for name, est in ests.items():
        t0 = time.perf_counter()
        s = _solver_guard(est.step, data, name=name, file=file, step=data.index, suspects=suspects)
        tracks[name].add(s, time.perf_counter() - t0)
        log.log_estimate(name, s.pose, s.covariance)
        _log_step_events(log, name, data, s)
        if name == primary:
            prim = s
    if prim is not None:
        log.log_robot(
            primary, prim.pose, prim.covariance, data.scan, data.features, prim.associations
        )
    if data.scan is None and data.index > 0:
        log.log_event(f"step {data.index}: no sonar sweep (dropout)", level="WARN")


def localize_many(
    run: RunLike,
    names: Sequence[str],
    *,
    config: EstimatorsConfig | Mapping[str, Any] | None = None,
    logger: NullLogger | None = None,
    primary: str | None = None,
    progress: Any = None,
) -> dict[str, Localization]:
    """Feed every step of a run to each named estimator, in step order.

    Parameters
    ----------
    run
        A simulated run, or a run from a log (its scenario gives the map and the settings).
    names
        Estimators to run; each gets its own instance and the same steps.
    config
        Estimator settings for all of them: an ``EstimatorsConfig``, or a mapping of its
        fields to change from the scenario's (default: the scenario's).
    logger
        Receives poses, scans, features and events per step (default: nothing logged).
    primary
        The estimator whose pose places the scan and features in the recording
        (default: the first name).
    progress
        A tqdm-like bar: ``reset(total)`` with the number of steps, then ``update(1)``
        per step.
    """
    for name in names:
        estimators.check_name(name, field="estimator")
    log = logger if logger is not None else NullLogger()
    sc, file = run.scenario, run.scenario.file
    cfg = _estimator_config(run, config)
    ests = create_run_estimators(
        sc.world_map, sc.start, cfg, sc.sonar, names, run.initial_pose, run.initial_covariance
    )
    suspects = suspect_settings(dataclasses.replace(sc, estimators=cfg))
    for name, e in ests.items():
        _solver_guard(
            e.initialize,
            run.initial_pose,
            run.initial_covariance,
            name=name,
            file=file,
            step=0,
            suspects=suspects,
        )
    tracks = {n: _Track() for n in names}
    if progress is not None:
        progress.reset(total=len(run.steps))
    for data in run.steps:
        _feed_step(
            ests, tracks, data, log=log, primary=primary or names[0], file=file, suspects=suspects
        )
        if progress is not None:
            progress.update(1)
    out = {}
    for name, est in ests.items():
        t0 = time.perf_counter()
        traj = _solver_guard(est.finish, name=name, file=file, step=None, suspects=suspects)
        loc = tracks[name].localization(name, traj, time.perf_counter() - t0)
        if isinstance(est, GlobalLocalizer) or getattr(est, "uniform_start", False):
            loc = dataclasses.replace(loc, global_start=est.record())
        out[name] = loc
    return out


def localize(
    run: SimulatedRun,
    estimator: str = "isam2",
    config: EstimatorsConfig | Mapping[str, Any] | None = None,
) -> Localization:
    """Localize a simulated run with one estimator, step by step.

    Parameters
    ----------
    run
        A run from :func:`simulate`.
    estimator
        ``odometry``, ``ekf``, ``isam2``, ``batch`` or ``fixed_lag``.
    config
        An ``EstimatorsConfig``, or a mapping of its fields to change from the
        scenario's (e.g. ``{"gate_probability": 0.95}``); default: the scenario's.

    Returns
    -------
    Localization
        Its online estimates and its final trajectory (smoothed for the smoothers).
    """
    return localize_many(run, [estimator], config=config)[estimator]


@dataclass(frozen=True, eq=False)
class RunResult:
    """One computed run: the simulation, each estimator's output, the figures, the recording.

    Attributes
    ----------
    run
        The simulated run (its scenario carries the seed used), or the run read from a
        log (:func:`run_from_log`).
    estimator
        The estimator the run was made for.
    localizations
        Dead reckoning's and the estimator's outputs, in the order of the outputs.
    summary
        The run's figures (what ``summary.json`` and the table hold).
    recording
        The Rerun recording's bytes, ``None`` when the run was computed without one.
    """

    run: RunLike
    estimator: str
    localizations: Mapping[str, Localization]
    summary: RunSummary
    recording: bytes | None = None

    @property
    def poses_true(self) -> np.ndarray | None:
        """``(n, 3)`` the true poses ``[x_m, y_m, θ_rad]`` (``None``: a log without truth)."""
        return self.run.poses_true

    @property
    def table(self) -> str:
        """The paper's Table 1 for this run, as the terminal and ``summary.md`` show it."""
        return format_run_table(self.summary)

    def write(self, out_dir: str | Path, *, timing: bool = True) -> dict[str, Path]:
        """Write the run folder (as ``graphloc run`` does); the files written, by name.

        ``timing=False`` leaves the wall times out of ``summary.json`` (byte-reproducible);
        they always go to ``timing.json``. The folder is replaced whole: it holds this
        run's files and no others (see :func:`graphloc.outputs.run_folder.write_run_folder`).
        """
        return write_run_folder(
            Path(out_dir),
            self.run,
            self.localizations,
            self.summary,
            estimator=self.estimator,
            recording=self.recording,
            timing=timing,
            extra_files=self.map_files,
        )

    @property
    def map_files(self) -> dict[str, str]:
        """The map files of the run folder, by name: ``world_true.toml`` (the true world,
        when it differs from the map) and ``refined_map.toml`` (the map the estimator
        refined, for a refining estimator)."""
        files: dict[str, str] = {}
        if getattr(self.run, "as_built", None) is not None:
            files["world_true.toml"] = map_to_toml(self.run.as_built.world)
        loc = self.localizations.get(self.estimator)
        if loc is not None and loc.map_line_covariances is not None:
            given = self.run.scenario.world_map
            refined, seen = refined_line_map(
                given,
                loc.map_lines,
                midpoint_sigmas(given, loc.map_line_covariances),
                loc.map_sightings > 0,
            )
            files["refined_map.toml"] = map_to_toml(refined, seen=seen)
        return files


def _record_run(
    logger: NullLogger, run: RunLike, estimator: str, locs: Mapping[str, Localization]
) -> None:
    """What the recording holds beside the steps: the faults, the paths, the series."""
    steps_idx = np.array([s.index for s in run.steps])
    truth = None
    if run.poses_true is not None:  # a run from a log may have no ground truth
        truth = np.asarray(run.poses_true, dtype=float).reshape(-1, 3)
        logger.log_path("truth", truth)
    for name, r in locs.items():
        logger.log_path(name, r.poses)
        errors = {}
        if truth is not None:
            errors = {
                "position_error_m": metrics.position_errors(r.online_poses, truth),
                "heading_error_rad": metrics.heading_errors(r.online_poses, truth),
                "nees": metrics.nees(r.online_poses, r.online_covariances, truth),
            }
        logger.log_series(name, steps_idx, **errors, nis=r.nis_mean, step_ms=r.step_s * 1e3)
        if r.global_start is not None:
            logger.log_series(name, steps_idx, lost_score=r.global_start.lost_score)


def _start_recording(run: RunLike, estimator: str, record: bool) -> NullLogger:
    sc = run.scenario
    if not record:
        return NullLogger()
    logger = RerunLogger(
        sc.world_map,
        recording_name=f"{sc.name} {estimator} seed {sc.seed}",
        range_m=sc.sonar.max_range_m,
        visibility_margin_m=sc.estimators.visibility_margin_m,
    )
    logger.log_map(sc.world_map)
    logger.set_step(0)
    logger.log_event(f"{sc.name}: {len(run.steps)} steps, seed {sc.seed}, estimator {estimator}")
    for ev in run.faults:
        logger.set_step(ev.step)
        logger.log_event(f"fault at step {ev.step}: {ev.kind}: {ev.detail}", level="WARN")
    return logger


def run(
    scenario: ScenarioLike = None,
    estimator: str = "isam2",
    seed: int | None = None,
    *,
    config: EstimatorsConfig | Mapping[str, Any] | None = None,
    record: bool = True,
    progress: Any = None,
) -> RunResult:
    """Simulate and localize one run, with dead reckoning beside; writes nothing.

    Parameters
    ----------
    scenario
        A ``Scenario``, a bundled name, a scenario file, or ``None`` (the paper corridor).
    estimator
        The estimator to run (``isam2`` by default).
    seed
        The run's seed (default: the scenario's).
    config
        Estimator settings (see :func:`localize`).
    record
        Record the run for the Rerun viewer (:attr:`RunResult.recording`).
    progress
        A tqdm-like bar (see :func:`localize_many`).

    Raises
    ------
    GraphlocError
        For a missing or bad scenario, an unknown estimator, a graph that cannot be solved.
    """
    estimators.check_name(estimator, field="estimator")
    sim = simulate(scenario, seed)
    names = [estimator] + ([BASELINE] if estimator != BASELINE else [])
    logger = _start_recording(sim, estimator, record)
    locs = localize_many(
        sim, names, config=config, logger=logger, primary=estimator, progress=progress
    )
    ordered = {n: locs[n] for n in [BASELINE] + [n for n in names if n != BASELINE]}
    _record_run(logger, sim, estimator, ordered)
    summary = summarize_run(sim, ordered, list(ordered), primary=estimator)
    return RunResult(sim, estimator, ordered, summary, logger.close())


def run_from_log(
    log: RunLog | str | Path,
    estimator: str = "isam2",
    *,
    map_file: str | Path | None = None,
    config: EstimatorsConfig | Mapping[str, Any] | None = None,
    record: bool = True,
    progress: Any = None,
) -> RunResult:
    """Localize a run log (:mod:`graphloc.sensing.run_log`), dead reckoning beside.

    The same as :func:`run` from the log's steps instead of a simulation: a log written by
    ``graphloc simulate`` gives the direct run's trajectories and figures exactly. Without
    truth in the log, the error figures are ``None`` and there is no ``truth.tum``.

    Parameters
    ----------
    log
        A :class:`~graphloc.sensing.run_log.RunLog` or a log folder.
    estimator
        The estimator to run.
    map_file
        The map to localize in (default: the log's).
    config
        Estimator settings (see :func:`localize`; default: the log's, else the defaults).
    record, progress
        As for :func:`run`.

    Raises
    ------
    GraphlocError
        For a bad log (naming the file, the line and the column), a missing map, an
        unknown estimator, a graph that cannot be solved.
    """
    estimators.check_name(estimator, field="estimator")
    if not isinstance(log, RunLog):
        log = read_run_log(log)
    world_map, map_path = log_map(log, map_file)
    logged = build_run(log, world_map, map_path)
    names = [estimator] + ([BASELINE] if estimator != BASELINE else [])
    logger = _start_recording(logged, estimator, record)
    locs = localize_many(
        logged,
        names,
        config=config,
        logger=logger,
        primary=estimator,
        progress=progress,
    )
    ordered = {n: locs[n] for n in [BASELINE] + [n for n in names if n != BASELINE]}
    _record_run(logger, logged, estimator, ordered)
    summary = summarize_run(logged, ordered, list(ordered), primary=estimator)
    return RunResult(logged, estimator, ordered, summary, logger.close())
