r"""``graphloc compare``: every estimator on the same simulated runs, many Monte Carlo trials.

Trial ``i`` simulates the scenario with seed ``seed + i`` (one generator per trial) and
feeds that one run to odometry, EKF, iSAM2, batch and fixed-lag alike. Trials run in
parallel with joblib (``jobs``) or on a ``dask.distributed`` cluster (``scheduler``).
The smoothers are scored twice: on their final (smoothed) trajectory, and on their
online estimates (``isam2_online``, ``fixed_lag_online``: the newest pose at each step).

Nothing finished is lost: each trial is appended to ``trials.jsonl`` the moment it
completes (:mod:`graphloc.outputs.trial_store`). A rerun into the same folder with the same
settings and ``resume=True`` (``--resume``) reuses those trials. On an interrupt the
results, the report and the figures are written from the trials that finished.

Aggregates (``results.json``): median, mean and 95th percentile over trials of the end
errors and the ATE; the Cramér–Rao bound of batch smoothing on each run
(``cramer_rao_batch``: the predicted position RMSE over all poses, ``sqrt(mean_k tr P_k)``,
and at the end, from the information matrix at the true poses, see
:func:`graphloc.estimators.batch.cramer_rao_bound`); the pose NEES and its verdict
(:mod:`graphloc.evaluation.consistency`); per-step wall time (median, p99) and the final
solve's time.
"""

from __future__ import annotations

import math
import sys
from collections.abc import Callable, Iterator, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.atomic import ensure_writable_dir, write_text
from graphloc.errors import GraphlocError
from graphloc.estimators import ESTIMATOR_NAMES
from graphloc.evaluation import metrics
from graphloc.evaluation.consistency import nees_verdict
from graphloc.evaluation.run_summary import (
    FeatureStatistics,
    TrajectoryAccuracy,
    round_significant,
)
from graphloc.outputs import trial_store
from graphloc.outputs.report import PAPER_TABLE1, markdown_report
from graphloc.outputs.run_folder import dumps_json, scenario_config
from graphloc.runner import localize_many, resolve_scenario, simulate

__all__ = [
    "CompareResult",
    "aggregate",
    "compare_scenario",
    "run_trial",
]

_ONLINE = ("isam2", "fixed_lag")
#: Two median end errors closer than this (0.1 mm) count as equal in the claims.
EQUAL_WITHIN_M = 1e-4
_PRIMARY = "isam2"


@dataclass(frozen=True)
class CompareResult:
    """What :func:`compare_scenario` produced."""

    out_dir: Path
    results: dict[str, Any]
    files: dict[str, Path]
    interrupted: bool


def _r(x: float, digits: int = 8) -> float | None:
    # The comparison's records keep 8 significant digits (a run's outputs keep 10).
    return round_significant(x, digits)


def run_trial(
    scenario: Any,
    trial: int,
    seed: int,
    names: Sequence[str] = ESTIMATOR_NAMES,
    keep_paths: bool = False,
) -> dict[str, Any]:
    """Simulate one run and score every estimator on it; a JSON-ready record.

    Parameters
    ----------
    scenario
        The scenario.
    trial
        The trial's index (for the record).
    seed
        The run's seed.
    names
        The estimators.
    keep_paths
        Include the trajectories and position covariances (for the path figures).
    """
    run = simulate(scenario, seed)
    truth = np.asarray(run.poses_true, dtype=float).reshape(-1, 3)
    runs = localize_many(run, list(names), primary=_PRIMARY if _PRIMARY in names else None)
    record: dict[str, Any] = {"trial": trial, "seed": seed, "steps": len(run.steps)}
    record["distance_m"] = _r(float(np.sum(np.hypot(*np.diff(truth[:, :2], axis=0).T))))
    ests: dict[str, Any] = {}
    for name, r in runs.items():
        variants = [(name, r.poses, r.covariances)]
        if name in _ONLINE and not np.array_equal(r.poses, r.online_poses):
            variants.append((f"{name}_online", r.online_poses, r.online_covariances))
        for key, poses, covs in variants:
            block = TrajectoryAccuracy.of(poses, covs, truth).to_dict()
            block["position_error_m"] = [_r(v, 6) for v in metrics.position_errors(poses, truth)]
            block["nees"] = [_r(v, 6) for v in metrics.nees(poses, covs, truth)]
            t = metrics.timing_stats(r.step_s)
            block["step_ms"] = {"median": _r(t.median_ms, 4), "p99": _r(t.p99_ms, 4)}
            block["finish_ms"] = _r(r.finish_s * 1e3, 4)
            if r.kidnap_steps:
                block["kidnap_steps"] = list(r.kidnap_steps)
            ests[key] = block
    record["estimators"] = ests
    if "batch" in names:
        record["cramer_rao_batch"] = _cramer_rao_record(scenario, run, truth)
    if run.faults:
        record["faults"] = [
            {"step": ev.step, "end_step": ev.end_step, "kind": ev.kind, "detail": ev.detail}
            for ev in run.faults
        ]
    record["features"] = FeatureStatistics.of(
        run.steps, runs.get(_PRIMARY) or next(iter(runs.values()))
    ).to_dict()
    if keep_paths:
        record["paths"] = {
            "truth": truth.round(6).tolist(),
            **{
                name: {
                    "poses": r.poses.round(6).tolist(),
                    "covariances": r.covariances.round(12).tolist(),
                }
                for name, r in runs.items()
            },
        }
    return record


def _cramer_rao_record(scenario: Any, run: Any, truth: np.ndarray) -> dict[str, float | None]:
    """The batch CRB of one run: predicted position RMSE over all poses and at the end, m."""
    from graphloc.estimators.batch import cramer_rao_bound

    P = cramer_rao_bound(
        scenario.world_map,
        scenario.estimators,
        run.steps,
        truth,
        scenario.estimators.initial_covariance,
        scenario.sonar,
    )
    tr = np.trace(P[:, :2, :2], axis1=1, axis2=2)  # rotation-invariant: body = world
    return {"ate_rmse_m": _r(math.sqrt(float(np.mean(tr)))), "end_m": _r(math.sqrt(tr[-1]))}


def _stats(values: Sequence[float | None]) -> dict[str, float | None]:
    v = np.array([x for x in values if x is not None], dtype=float)
    if v.size == 0:
        return {"median": None, "mean": None, "p95": None}
    return {
        "median": _r(float(np.median(v))),
        "mean": _r(float(np.mean(v))),
        "p95": _r(float(np.percentile(v, 95))),
    }


def _per_step(trials: Sequence[dict], name: str, key: str) -> np.ndarray:
    rows = [t["estimators"][name][key] for t in trials if name in t["estimators"]]
    n = min(len(r) for r in rows)
    return np.array([[np.nan if v is None else v for v in r[:n]] for r in rows], dtype=float)


def aggregate(
    trials: Sequence[dict[str, Any]], scenario_name: str, trials_requested: int
) -> dict[str, Any]:
    """Results over finished trials (the content of ``results.json``)."""
    trials = sorted(trials, key=lambda t: t["trial"])
    n = len(trials)
    out: dict[str, Any] = {
        "scenario": scenario_name,
        "trials_requested": trials_requested,
        "trials_completed": n,
        "seeds": [t["seed"] for t in trials],
        "steps": trials[0]["steps"] if trials else 0,
        "distance_m": _r(float(np.mean([t["distance_m"] for t in trials]))) if trials else 0.0,
        "estimators": {},
    }
    if not trials:
        return out
    names = list(trials[0]["estimators"])
    band = metrics.chi2_band(3, n)
    for name in names:
        blocks = [t["estimators"][name] for t in trials if name in t["estimators"]]
        end = {k: _stats([b["end_error"][k] for b in blocks]) for k in ("x_m", "y_m", "theta_rad")}
        end["position_m"] = _stats(
            [math.hypot(b["end_error"]["x_m"], b["end_error"]["y_m"]) for b in blocks]
        )
        nees_steps = _per_step(trials, name, "nees")
        anees = np.nanmean(nees_steps, axis=0)
        verdict = nees_verdict(nees_steps, band)
        step_medians = [b["step_ms"]["median"] for b in blocks]
        step_p99 = [b["step_ms"]["p99"] for b in blocks]
        out["estimators"][name] = {
            "end_error": end,
            "ate_rmse_m": _stats([b["ate_rmse_m"] for b in blocks]),
            "nees": {
                "mean": _r(float(np.nanmean(anees))),
                "band_95": [_r(band[0]), _r(band[1])],
                "pass": verdict.passed,
                "steps_in_band": _r(verdict.in_band),
                "steps_in_band_min": _r(verdict.in_band_min),
                "mean_band": [_r(verdict.mean_band[0]), _r(verdict.mean_band[1])],
                "effective_steps": _r(verdict.effective_steps, 4),
                "per_step_mean": [_r(v, 6) for v in anees],
            },
            "step_ms": {
                "median": _r(float(np.median(step_medians))),
                "p99": _r(float(np.max(step_p99))),
            },
            "finish_ms": {"median": _r(float(np.median([b["finish_ms"] for b in blocks])))},
            # Trials in which the estimator declared a kidnapping (a false alarm without one).
            "kidnap_trials": sum(1 for b in blocks if b.get("kidnap_steps")),
        }
    bounds = [t["cramer_rao_batch"] for t in trials if "cramer_rao_batch" in t]
    if bounds:
        out["cramer_rao_batch"] = {
            "ate_rmse_m": _stats([b["ate_rmse_m"] for b in bounds]),
            "end_m": _stats([b["end_m"] for b in bounds]),
        }
    feats = [t["features"] for t in trials]
    tw = sum(f["classification"]["true_walls"] for f in feats)
    tc = sum(f["classification"]["true_corners"] for f in feats)
    ok_w = sum(
        (f["classification"]["wall_rate"] or 0.0) * f["classification"]["true_walls"] for f in feats
    )
    ok_c = sum(
        (f["classification"]["corner_rate"] or 0.0) * f["classification"]["true_corners"]
        for f in feats
    )
    out["features"] = {
        "extracted_per_run": _r(float(np.mean([f["extracted"] for f in feats]))),
        "associated_per_run": _r(float(np.mean([f["associated"] for f in feats]))),
        "gated_out_per_run": _r(float(np.mean([f["gated_out"] for f in feats]))),
        "wall_rate": _r(ok_w / tw) if tw else None,
        "corner_rate": _r(ok_c / tc) if tc else None,
    }
    faults = [t["faults"] for t in trials if t.get("faults")]
    if faults:
        out["faults"] = faults[0]  # the same table for every trial; the first trial's events
    out["paper"] = PAPER_TABLE1
    out["checks"] = _checks(out["estimators"])
    return out


def _checks(est: dict[str, Any]) -> dict[str, bool | None]:
    """The accuracy claims, each against the paper's Table 1 or the abstract."""

    def med(name: str, *keys: str) -> float | None:
        block = est.get(name)
        if block is None:
            return None
        for k in keys:
            block = block[k]
        return block

    odo = med("odometry", "end_error", "x_m", "median")
    ekf = med("ekf", "end_error", "x_m", "median")
    isam = med("isam2_online", "end_error", "position_m", "median")
    if isam is None:  # no separate online variant (it equalled the final trajectory)
        isam = med("isam2", "end_error", "position_m", "median")
    ekf_pos = med("ekf", "end_error", "position_m", "median")
    batch_ate = med("batch", "ate_rmse_m", "median")
    paper_odo, paper_ekf = PAPER_TABLE1["odometry"]["x_m"], PAPER_TABLE1["ekf"]["x_m"]
    assert paper_odo is not None and paper_ekf is not None  # printed in the paper
    return {
        "odometry_end_x_within_2x_of_paper": None
        if odo is None
        else bool(paper_odo / 2 <= odo <= paper_odo * 2),
        "ekf_end_x_at_or_below_paper": None if ekf is None else bool(ekf <= paper_ekf),
        # iSAM2 online is the EKF up to relinearization: their per-run end errors differ
        # by tens of micrometres either way, so "no worse" allows that much.
        "isam2_online_no_worse_than_ekf": None
        if isam is None or ekf_pos is None
        else bool(isam <= ekf_pos + EQUAL_WITHIN_M),
        "batch_ate_below_1cm": None if batch_ate is None else bool(batch_ate < 0.01),
    }


def _iter_local(
    scenario: Any, todo: Sequence[tuple[int, int]], jobs: int
) -> Iterator[dict[str, Any]]:
    if jobs == 1 or len(todo) <= 1:
        for trial, seed in todo:
            yield run_trial(scenario, trial, seed, keep_paths=trial == 0)
        return
    from joblib import Parallel, delayed

    par = Parallel(n_jobs=jobs, return_as="generator_unordered")
    yield from par(delayed(run_trial)(scenario, t, s, keep_paths=t == 0) for t, s in todo)


def _connect(address: str) -> Any:
    """A ``dask.distributed`` client, or the project's error naming ``--scheduler``."""
    try:
        from dask.distributed import Client
    except ImportError:
        raise GraphlocError(
            "needs dask.distributed: pip install 'graphloc[distributed]'", field="--scheduler"
        ) from None
    try:
        return Client(address, timeout="3s")
    except (OSError, TimeoutError, ValueError) as err:
        raise GraphlocError(
            f"cannot connect to the scheduler at {address!r} ({err})", field="--scheduler"
        ) from None


def _iter_dask(
    scenario: Any, todo: Sequence[tuple[int, int]], client: Any
) -> Iterator[dict[str, Any]]:
    from dask.distributed import as_completed

    try:
        futures = [
            client.submit(run_trial, scenario, t, s, keep_paths=t == 0, pure=False) for t, s in todo
        ]
        for fut in as_completed(futures):
            yield fut.result()
    finally:
        client.close()


def _figures(
    out: Path, scenario: Any, trials: Sequence[dict], results: dict[str, Any]
) -> dict[str, Path]:
    from graphloc.outputs import figures

    files: dict[str, Path] = {}
    if not trials:
        return files
    with_paths = [t for t in trials if "paths" in t]
    if with_paths:
        p = with_paths[0]["paths"]
        truth = np.asarray(p["truth"], float)

        def est(name: str) -> tuple[np.ndarray, np.ndarray]:
            return np.asarray(p[name]["poses"], float), np.asarray(p[name]["covariances"], float)

        if "odometry" in p:
            files["paths_odometry.png"] = figures.plot_paths(
                out / "paths_odometry.png",
                scenario.world_map,
                truth,
                {"odometry": est("odometry")},
                f"{scenario.name}: odometry only (seed {with_paths[0]['seed']})",
            )
        line_based = {n: est(n) for n in ("ekf", "isam2") if n in p}
        if line_based:
            files["paths_estimated.png"] = figures.plot_paths(
                out / "paths_estimated.png",
                scenario.world_map,
                truth,
                line_based,
                f"{scenario.name}: line-based localization (seed {with_paths[0]['seed']})",
            )
    names = list(results["estimators"])
    files["error_vs_step.png"] = figures.plot_errors(
        out / "error_vs_step.png",
        {n: _per_step(trials, n, "position_error_m") for n in names},
        f"Position error, {len(trials)} trial(s)",
    )
    band = results["estimators"][names[0]]["nees"]["band_95"]
    files["nees_vs_step.png"] = figures.plot_nees(
        out / "nees_vs_step.png",
        {n: np.asarray(results["estimators"][n]["nees"]["per_step_mean"], float) for n in names},
        band,
        len(trials),
    )
    return files


def compare_scenario(
    scenario: Any = None,
    trials: int = 20,
    jobs: int = 1,
    out_dir: str | Path | None = None,
    scheduler: str | None = None,
    seed: int | None = None,
    progress: bool = True,
    resume: bool = False,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
) -> CompareResult:
    """Run the Monte Carlo comparison and write ``results.json``, ``report.md`` and figures.

    Parameters
    ----------
    scenario
        A ``Scenario``, a scenario file, or ``None`` for the bundled corridor.
    trials
        Number of trials (seeds ``seed, seed + 1, ...``).
    jobs
        Parallel local workers (joblib); ``-1`` for every core.
    out_dir
        Output folder (default ``runs/<scenario>-compare-<seed>``).
    scheduler
        Address of a ``dask.distributed`` scheduler (replaces the local workers).
    seed
        First seed (default: the scenario's).
    progress
        Progress bar over trials on stderr (only when it is a terminal).
    resume
        Keep the trials already in the folder's ``trials.jsonl`` that were run with the
        same scenario, settings, seeds and graphloc version, and run only the others.
        Without it an existing ``trials.jsonl`` is replaced.
    on_trial
        Called with each finished trial's record (after it is saved).

    Returns
    -------
    CompareResult
        ``interrupted`` is True when a ``KeyboardInterrupt`` stopped the trials; the files
        then describe the trials that finished.
    """
    if trials < 1:
        raise GraphlocError(f"must be >= 1, got {trials}", field="--trials")
    if jobs == 0 or jobs < -1:
        raise GraphlocError(f"must be >= 1 or -1 (all cores), got {jobs}", field="--jobs")
    sc = resolve_scenario(scenario)
    first = int(sc.seed if seed is None else seed)
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"{sc.name}-compare-{first}"
    out = ensure_writable_dir(out, field="--out")
    client = _connect(scheduler) if scheduler else None  # fail before writing a file
    cfg = scenario_config(sc, estimators=list(ESTIMATOR_NAMES), first_seed=first)
    fingerprint = trial_store.fingerprint({k: v for k, v in cfg.items() if k != "run"})
    files: dict[str, Path] = {"config.json": write_text(out / "config.json", dumps_json(cfg))}
    jsonl = out / "trials.jsonl"
    wanted = [(i, first + i) for i in range(trials)]
    if resume:
        finished = trial_store.load_finished(jsonl, fingerprint, {s for _, s in wanted})
    else:
        finished = {}
        write_text(jsonl, "")
    todo = [(i, s) for i, s in wanted if i not in finished]
    from tqdm import tqdm

    bar = tqdm(
        total=trials,
        initial=len(finished),
        desc=f"{sc.name} compare",
        unit="trial",
        file=sys.stderr,
        disable=not (progress and sys.stderr.isatty()),
        dynamic_ncols=True,
    )
    interrupted = False
    source = _iter_dask(sc, todo, client) if client is not None else _iter_local(sc, todo, jobs)
    try:
        for record in source:
            record["config"] = fingerprint
            trial_store.append(jsonl, record)
            finished[record["trial"]] = record
            bar.update(1)
            if on_trial is not None:
                on_trial(record)
    except KeyboardInterrupt:
        interrupted = True
    finally:
        close = getattr(source, "close", None)
        if close is not None:
            try:
                close()
            except KeyboardInterrupt:
                interrupted = True
        bar.close()
    files["trials.jsonl"] = jsonl
    done = [finished[i] for i in sorted(finished)]
    results = aggregate(done, sc.name, trials)
    results["interrupted"] = interrupted
    if done:
        files.update(_figures(out, sc, done, results))
    files["results.json"] = write_text(out / "results.json", dumps_json(results))
    if done:
        figure_names = [n for n in files if n.endswith(".png")]
        files["report.md"] = write_text(out / "report.md", markdown_report(results, figure_names))
    else:
        files["report.md"] = write_text(
            out / "report.md",
            f"# graphloc comparison: {sc.name}\n\nNo trial finished "
            f"(0 of {trials}); nothing to report yet.\n",
        )
    return CompareResult(out_dir=out, results=results, files=files, interrupted=interrupted)
