"""``graphloc run``: simulate one run, localize it step by step, write what a user opens.

One run: the scenario's world is simulated once (:func:`graphloc.sensing.simulation.simulate_run`,
one seeded generator); the chosen estimator and dead reckoning (the paper's baseline) are
fed the same steps in order; the runner, not the estimators, logs to Rerun and times each
``step`` call. The run folder (recording, trajectories, summary, timings, settings) and
what in it is byte-identical from run to run: :mod:`graphloc.outputs.run_folder`.

The estimators start from the true start pose perturbed by a draw from their own prior
(:func:`initial_estimate`), so that their start is as uncertain as they are told.
"""

from __future__ import annotations

import math
import sys
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from graphloc.atomic import ensure_writable_dir
from graphloc.errors import GraphlocError
from graphloc.estimators import check_name
from graphloc.evaluation import metrics
from graphloc.measurements import StepData
from graphloc.outputs.recording import NullLogger, RerunLogger
from graphloc.outputs.run_folder import write_run_folder

__all__ = [
    "EstimatorRun",
    "RunResult",
    "initial_estimate",
    "localize",
    "resolve_scenario",
    "run_scenario",
    "simulate",
]

BASELINE = "odometry"


@dataclass(frozen=True)
class EstimatorRun:
    """One estimator's output over one run.

    Attributes
    ----------
    name
        Estimator name.
    online_poses, online_covariances
        ``(n, 3)`` world poses and ``(n, 3, 3)`` body-tangent covariances returned by
        ``step`` (the causal estimate of the newest pose at each step).
    poses, covariances
        The final trajectory from ``finish`` (smoothed for the smoothers).
    step_s
        ``(n,)`` wall time of each ``step`` call, seconds.
    finish_s
        Wall time of ``finish``, seconds.
    n_accepted, n_gated, n_ambiguous
        ``(n,)`` feature counts per step.
    nis_mean
        ``(n,)`` mean NIS of the step's matches (``nan`` without a match).
    kidnap_steps
        Steps at which a kidnapping was declared.
    """

    name: str
    online_poses: np.ndarray
    online_covariances: np.ndarray
    poses: np.ndarray
    covariances: np.ndarray
    step_s: np.ndarray
    finish_s: float
    n_accepted: np.ndarray
    n_gated: np.ndarray
    n_ambiguous: np.ndarray
    nis_mean: np.ndarray
    kidnap_steps: tuple[int, ...] = ()


@dataclass(frozen=True)
class RunResult:
    """What :func:`run_scenario` produced."""

    scenario: str
    seed: int
    out_dir: Path | None
    poses_true: np.ndarray
    estimators: Mapping[str, EstimatorRun]
    summary: Mapping[str, Any]
    table: str
    files: Mapping[str, Path] = field(default_factory=dict)


def resolve_scenario(scenario: Any) -> Any:
    """A ``Scenario`` from a ``Scenario``, a path to a scenario file, or ``None`` (default)."""
    from graphloc.world.scenario import default_scenario_path, load_scenario

    if scenario is None:
        return load_scenario(default_scenario_path())
    if isinstance(scenario, str | Path):
        path = Path(scenario)
        if path.is_dir():
            raise GraphlocError("is a folder, not a scenario file", path=path)
        if not path.is_file():
            raise GraphlocError("scenario file not found", path=path)
        return load_scenario(path)
    return scenario


def _make_estimator(name: str, scenario: Any) -> Any:
    from graphloc import estimators

    return estimators.create(name, scenario.world_map, scenario.estimators, sonar=scenario.sonar)


@dataclass(frozen=True)
class _Run:
    steps: tuple[StepData, ...]
    poses_true: np.ndarray
    initial_pose: np.ndarray
    faults: tuple[Any, ...] = ()


def initial_estimate(pose_true: np.ndarray, cov0: np.ndarray, seed: int) -> np.ndarray:
    """The start pose the estimators are given: the truth perturbed by the prior.

    ``x̂₀ = x₀ · Exp(e)⁻¹`` with ``e ~ N(0, P₀)``, so ``x̂₀.localCoordinates(x₀) = e``:
    the prior ``(x̂₀, P₀)`` is then exactly as uncertain as it claims, which a Monte Carlo
    consistency test needs. The draw comes from its own stream,
    ``SeedSequence(seed, spawn_key=(3,))``, beside the simulation's.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(3,)))
    e = rng.multivariate_normal(np.zeros(3), np.asarray(cov0, dtype=float))
    x0 = gtsam.Pose2(float(pose_true[0]), float(pose_true[1]), float(pose_true[2]))
    est = x0.compose(gtsam.Pose2.Expmap(e).inverse())
    return np.array([est.x(), est.y(), est.theta()])


def simulate(scenario: Any, seed: int) -> _Run:
    """Simulate a run (faults included, see ``simulate_run``) and draw the start estimate."""
    from graphloc.sensing.simulation import simulate_run

    run = simulate_run(scenario, seed=seed)
    truth = np.asarray(run.poses_true, dtype=float).reshape(-1, 3)
    x0 = initial_estimate(truth[0], scenario.estimators.initial_covariance, seed)
    return _Run(tuple(run.steps), truth, x0, tuple(getattr(run, "fault_events", ())))


def _initial_pose(run: Any) -> np.ndarray:
    return np.asarray(getattr(run, "initial_pose", run.poses_true[0]), dtype=float)


def _solver_guard(call: Any, *args: Any, name: str, scenario: Any, step: int | None) -> Any:
    """Call an estimator; a graph GTSAM cannot solve becomes the project's error.

    GTSAM raises ``RuntimeError`` ("Indeterminate linear system") when the graph is too
    poorly conditioned to solve, e.g. with a start prior of metres against odometry of
    millimetres: a consequence of the settings, so the user is told which, not shown a
    solver failure. The estimators' own refusals (a state gone non-finite, a covariance
    no longer positive definite) name their field; here they gain the scenario's file.
    Both come out as ``file: estimators.<name>: ...``.
    """
    path = getattr(scenario, "file", None)
    try:
        return call(*args)
    except GraphlocError as err:
        # Only the settings' errors gain the file (bad step data is not the file's fault).
        if err.path is not None or path is None or not str(err.field).startswith("estimators"):
            raise
        raise GraphlocError(err.message, path=path, field=err.field) from None
    except RuntimeError as err:
        if "ndeterminate" not in str(err):
            raise
        where = "in its final solve" if step is None else f"at step {step}"
        raise GraphlocError(
            f"{name} could not solve the graph {where}: it is indeterminate (too poorly "
            "conditioned); check initial_sigma_*, the odometry noise and the map prior",
            path=path,
            field=f"estimators.{name}",
        ) from None


def localize(
    scenario: Any,
    run: Any,
    names: Sequence[str],
    *,
    logger: NullLogger | None = None,
    primary: str | None = None,
    progress: Any = None,
) -> dict[str, EstimatorRun]:
    """Feed every step of a simulated run to each named estimator, in step order.

    Parameters
    ----------
    scenario
        The scenario (its estimator settings and map).
    run
        A ``SimulatedRun`` (``steps``, ``poses_true``).
    names
        Estimators to run; each gets its own instance and the same steps.
    logger
        Receives poses, scans, features and events per step (default: nothing logged).
    primary
        The estimator whose pose places the scan and features in the recording
        (default: the first name).
    progress
        An object with ``update(n)`` (a tqdm bar), advanced once per step.
    """
    log = logger if logger is not None else NullLogger()
    primary = primary or names[0]
    cov0 = np.asarray(scenario.estimators.initial_covariance, dtype=float)
    x0 = _initial_pose(run)
    ests = {n: _make_estimator(n, scenario) for n in names}
    for name, e in ests.items():
        _solver_guard(e.initialize, x0, cov0, name=name, scenario=scenario, step=0)
    steps: Sequence[StepData] = run.steps
    n = len(steps)
    out: dict[str, dict[str, list]] = {
        name: {k: [] for k in ("pose", "cov", "t", "acc", "gated", "amb", "nis")} for name in names
    }
    world_map = scenario.world_map
    for data in steps:
        log.set_step(data.index)
        if data.pose_true is not None:
            log.log_truth(data.pose_true)
        prim = None
        for name, est in ests.items():
            t0 = time.perf_counter()
            s = _solver_guard(est.step, data, name=name, scenario=scenario, step=data.index)
            dt = time.perf_counter() - t0
            rec = out[name]
            rec["pose"].append(np.asarray(s.pose, dtype=float))
            rec["cov"].append(np.asarray(s.covariance, dtype=float))
            rec["t"].append(dt)
            rec["acc"].append(s.n_accepted)
            rec["gated"].append(s.n_gated)
            rec["amb"].append(s.n_ambiguous)
            nis = np.asarray(s.nis, dtype=float)
            rec["nis"].append(float(np.mean(nis)) if nis.size else math.nan)
            log.log_estimate(name, s.pose, s.covariance)
            if name == primary:
                prim = s
            if s.n_gated or s.n_ambiguous:
                what = [f"gated out {s.n_gated}"] if s.n_gated else []
                what += [f"rejected {s.n_ambiguous} as ambiguous"] if s.n_ambiguous else []
                log.log_event(
                    f"step {data.index}: {name} {' and '.join(what)} "
                    f"of {len(data.features)} features",
                    level="WARN",
                )
            if getattr(s, "kidnap_detected", False):
                log.log_event(f"step {data.index}: {name} detected a kidnapping", "ERROR")
        if prim is not None:
            log.log_scan(prim.pose, data.scan)
            log.log_features(prim.pose, data.features, prim.associations, world_map)
        if data.scan is None and data.index > 0:
            log.log_event(f"step {data.index}: no sonar sweep (dropout)", level="WARN")
        if progress is not None:
            progress.update(1)
    result: dict[str, EstimatorRun] = {}
    for name, est in ests.items():
        t0 = time.perf_counter()
        traj = _solver_guard(est.finish, name=name, scenario=scenario, step=None)
        finish_s = time.perf_counter() - t0
        rec = out[name]
        result[name] = EstimatorRun(
            name=name,
            online_poses=np.asarray(rec["pose"]).reshape(n, 3),
            online_covariances=np.asarray(rec["cov"]).reshape(n, 3, 3),
            poses=np.asarray(traj.poses, dtype=float).reshape(n, 3),
            covariances=np.asarray(traj.covariances, dtype=float).reshape(n, 3, 3),
            step_s=np.asarray(rec["t"], dtype=float),
            finish_s=finish_s,
            n_accepted=np.asarray(rec["acc"], dtype=int),
            n_gated=np.asarray(rec["gated"], dtype=int),
            n_ambiguous=np.asarray(rec["amb"], dtype=int),
            nis_mean=np.asarray(rec["nis"], dtype=float),
            kidnap_steps=tuple(getattr(traj, "kidnap_steps", ())),
        )
    return result


def _progress_bar(total: int, enabled: bool, desc: str) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        desc=desc,
        unit="step",
        file=sys.stderr,
        disable=not (enabled and sys.stderr.isatty()),
        leave=False,
        dynamic_ncols=True,
    )


def run_scenario(
    scenario: Any = None,
    estimator: str = "isam2",
    seed: int | None = None,
    out_dir: str | Path | None = None,
    rerun: bool = True,
    progress: bool = True,
    timing: bool = True,
) -> RunResult:
    """Simulate and localize one run, write its files, return everything.

    Parameters
    ----------
    scenario
        A ``Scenario``, a scenario file, or ``None`` for the bundled corridor.
    estimator
        The estimator to run (``isam2`` by default); dead reckoning always runs beside it.
    seed
        The run's seed (default: the scenario's).
    out_dir
        Output folder (default ``runs/<scenario>-<estimator>-<seed>``); ``None`` with
        ``rerun=False`` still writes to the default folder.
    rerun
        Write the Rerun recording ``run.rrd``.
    progress
        Show a progress bar on stderr (only when it is a terminal).
    timing
        Put per-step times (``step_ms``) into ``summary.json`` (they always go to
        ``timing.json``); ``False`` makes ``summary.json`` reproducible byte for byte.

    Raises
    ------
    GraphlocError
        For a missing or bad scenario, an unknown estimator, an unwritable folder.
    """
    check_name(estimator, field="estimator")
    sc = resolve_scenario(scenario)
    seed = int(sc.seed if seed is None else seed)
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"{sc.name}-{estimator}-{seed}"
    out = ensure_writable_dir(out, field="--out")
    names = [estimator] + ([BASELINE] if estimator != BASELINE else [])

    run = simulate(sc, seed)
    steps = run.steps
    poses_true = np.asarray(run.poses_true, dtype=float).reshape(-1, 3)
    files: dict[str, Path] = {}
    logger: NullLogger = (
        RerunLogger(
            out / "run.rrd", sc.world_map, recording_name=f"{sc.name} {estimator} seed {seed}"
        )
        if rerun
        else NullLogger()
    )
    bar = _progress_bar(len(steps), progress, f"{sc.name} {estimator}")
    try:
        logger.log_map(sc.world_map)
        logger.set_step(0)
        logger.log_event(f"{sc.name}: {len(steps)} steps, seed {seed}, estimator {estimator}")
        for ev in run.faults:
            logger.set_step(ev.step)
            logger.log_event(f"fault at step {ev.step}: {ev.kind}: {ev.detail}", level="WARN")
        runs = localize(sc, run, names, logger=logger, primary=estimator, progress=bar)
        steps_idx = np.array([s.index for s in steps])
        logger.log_path("truth", poses_true)
        for name, r in runs.items():
            logger.log_path(name, r.poses)
            logger.log_series(
                name,
                steps_idx,
                position_error_m=metrics.position_errors(r.online_poses, poses_true),
                heading_error_rad=metrics.heading_errors(r.online_poses, poses_true),
                nees=metrics.nees(r.online_poses, r.online_covariances, poses_true),
                nis=r.nis_mean,
                step_ms=r.step_s * 1e3,
            )
        logger.close()
    except BaseException:
        if isinstance(logger, RerunLogger):
            logger.abort()
        raise
    finally:
        bar.close()
    if rerun:
        files["run.rrd"] = out / "run.rrd"

    ordered = [BASELINE] + [n for n in names if n != BASELINE]
    summary, table, written = write_run_folder(
        out, sc, seed, run, runs, ordered, estimator=estimator, rerun=rerun, timing=timing
    )
    files.update(written)
    return RunResult(
        scenario=sc.name,
        seed=seed,
        out_dir=out,
        poses_true=poses_true,
        estimators=runs,
        summary=summary,
        table=table,
        files=files,
    )
