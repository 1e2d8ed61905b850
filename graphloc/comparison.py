r"""``graphloc compare``: every estimator on the same simulated runs, many Monte Carlo trials.

Trial ``i`` simulates the scenario with seed ``seed + i`` (one generator per trial) and
feeds that one run to odometry, EKF, iSAM2, batch and fixed-lag alike. Trials run in
parallel with joblib (``jobs``) or on a ``dask.distributed`` cluster (``scheduler``).
The smoothers are scored twice: on their final (smoothed) trajectory, and on their
online estimates (``isam2_online``, ``fixed_lag_online``: the newest pose at each step).

Computing and writing are apart. :func:`compare` runs the trials and returns a
:class:`ComparisonResult` (the figures of
:class:`~graphloc.evaluation.comparison_results.ComparisonSummary`, the trials' records,
the configuration); it writes nothing unless it is given a trial store (:class:`TrialSink`),
to which each trial goes the moment it completes and from which the trials finished
earlier come back. :meth:`ComparisonResult.write` writes ``config.json``, the figures,
``results.json`` and ``report.md``. :func:`compare_scenario` is both with
``trials.jsonl`` as the store (:class:`graphloc.outputs.trial_store.TrialStore`): nothing
finished is lost, a rerun into the same folder with the same settings and
``resume=True`` (``--resume``) reuses those trials, and on an interrupt the files are
written from the trials that finished.

Each trial's record (:func:`run_trial`) holds per estimator the end errors, the ATE, the
mean NEES and the per-step position errors and NEES; the Cramér–Rao bound of batch
smoothing on the run (``cramer_rao_batch``: the predicted position RMSE over all poses,
``sqrt(mean_k tr P_k)``, and at the end, from the information matrix at the true poses, see
:func:`graphloc.estimators.batch.cramer_rao_bound`); per-step wall time (median, p99) and
the final solve's time. The aggregates over the trials are described in
:mod:`graphloc.evaluation.aggregation`.
"""

from __future__ import annotations

import dataclasses
import math
import sys
from collections.abc import Callable, Collection, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

import numpy as np

from graphloc.atomic import ensure_writable_dir, write_text
from graphloc.errors import GraphlocError
from graphloc.estimators import ESTIMATOR_NAMES, REFINING_NAMES
from graphloc.evaluation import metrics
from graphloc.evaluation.aggregation import aggregate
from graphloc.evaluation.comparison_results import ComparisonSummary
from graphloc.evaluation.map_accuracy import summarize_map
from graphloc.evaluation.run_summary import (
    FeatureStatistics,
    TrajectoryAccuracy,
    round_significant,
)
from graphloc.outputs.figures import comparison_figures
from graphloc.outputs.report import markdown_report
from graphloc.outputs.run_folder import dumps_json, scenario_config
from graphloc.outputs.trial_store import TrialStore
from graphloc.runner import localize_many, resolve_scenario, simulate

if TYPE_CHECKING:
    from graphloc.world.linemap import LineMap
    from graphloc.world.scenario import Scenario

__all__ = [
    "ComparisonResult",
    "TrialSink",
    "WrittenComparison",
    "compare",
    "compare_scenario",
    "comparison_names",
    "run_trial",
]

_ONLINE = ("isam2", "fixed_lag")
_PRIMARY = "isam2"


def _r(x: float, digits: int = 8) -> float | None:
    # The comparison's records keep 8 significant digits (a run's outputs keep 10).
    return round_significant(x, digits)


def run_trial(
    scenario: Scenario,
    trial: int,
    seed: int,
    names: Sequence[str] | None = None,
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
        The estimators; ``None``: :func:`comparison_names` of the scenario.
    keep_paths
        Include the trajectories and position covariances (for the path figures).
    """
    names = comparison_names(scenario) if names is None else names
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
    if "batch_refine" in names:
        record["cramer_rao_batch_refine"] = _cramer_rao_record(scenario, run, truth, refine=True)
    map_block = summarize_map(run, runs)
    if map_block is not None:
        record["map"] = map_block.to_dict()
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


def comparison_names(scenario: Scenario) -> tuple[str, ...]:
    """The estimators a comparison runs: the known-map ones, and the refining ones too when
    the world differs from the map or the map file states how well it is known."""
    uncertain = scenario.world.active or scenario.world_map.line_sigma is not None
    return tuple(n for n in ESTIMATOR_NAMES if uncertain or n not in REFINING_NAMES)


def _cramer_rao_record(
    scenario: Scenario, run: Any, truth: np.ndarray, refine: bool = False
) -> dict[str, float | None]:
    """The batch CRB of one run (``refine``: of ``batch_refine``, the map prior included):
    predicted position RMSE over all poses and at the end, m."""
    from graphloc.estimators.batch import cramer_rao_bound
    from graphloc.estimators.refine import cramer_rao_bound_refine

    bound = cramer_rao_bound_refine if refine else cramer_rao_bound
    P = bound(
        scenario.world_map,
        scenario.estimators,
        run.steps,
        truth,
        scenario.estimators.initial_covariance,
        scenario.sonar,
    )
    tr = np.trace(P[:, :2, :2], axis1=1, axis2=2)  # rotation-invariant: body = world
    return {"ate_rmse_m": _r(math.sqrt(float(np.mean(tr)))), "end_m": _r(math.sqrt(tr[-1]))}


class TrialSink(Protocol):
    """Where :func:`compare` keeps its trials as they finish (a :class:`TrialStore`)."""

    def start(self, config: Mapping[str, Any], seeds: Collection[int]) -> Mapping[int, dict]:
        """Begin a comparison of ``config`` over ``seeds``; the trials finished earlier."""
        ...

    def append(self, record: Mapping[str, Any]) -> None:
        """Keep one finished trial's record."""
        ...


@dataclass(frozen=True, kw_only=True)
class ComparisonResult(ComparisonSummary):
    """A comparison: its figures over the finished trials, and what its files need.

    The figures are those of :class:`ComparisonSummary` (``result.estimators["ekf"].nees.mean``;
    :meth:`to_dict` is ``results.json``); besides them the map, the trials' records and the
    configuration, which :meth:`write` turns into the comparison's files.
    """

    world_map: LineMap = dataclasses.field(repr=False, compare=False)
    """The scenario's map (for the path figures)."""
    trials: tuple[dict[str, Any], ...] = dataclasses.field(repr=False)
    """The finished trials' records (:func:`run_trial`), in trial order."""
    config: Mapping[str, Any] = dataclasses.field(repr=False)
    """The resolved scenario and settings (``config.json``)."""

    def write(self, out_dir: str | Path) -> dict[str, Path]:
        """Write ``config.json``, the figures, ``results.json`` and ``report.md``.

        Parameters
        ----------
        out_dir
            The folder (created if needed). The figures are drawn only when a trial
            finished; the report then embeds them.

        Returns
        -------
        dict[str, Path]
            File name -> path of every file written.
        """
        out = ensure_writable_dir(out_dir, field="out_dir")
        files = {"config.json": write_text(out / "config.json", dumps_json(dict(self.config)))}
        files.update(comparison_figures(out, self.world_map, self, self.trials))
        files["results.json"] = write_text(out / "results.json", dumps_json(self.to_dict()))
        figures = [name for name in files if name.endswith(".png")]
        files["report.md"] = write_text(out / "report.md", markdown_report(self, figures))
        return files


@dataclass(frozen=True)
class WrittenComparison:
    """What :func:`compare_scenario` produced: the comparison, its folder and its files."""

    comparison: ComparisonResult
    out_dir: Path
    files: dict[str, Path]

    @property
    def interrupted(self) -> bool:
        """True when an interrupt stopped the trials; the files describe those that finished."""
        return self.comparison.interrupted

    @property
    def results(self) -> dict[str, Any]:
        """The content of ``results.json``, as plain JSON data."""
        return self.comparison.to_dict()


def _iter_local(
    scenario: Scenario, todo: Sequence[tuple[int, int]], jobs: int
) -> Iterator[dict[str, Any]]:
    if jobs == 1 or len(todo) <= 1:
        for trial, seed in todo:
            yield run_trial(scenario, trial, seed, keep_paths=trial == 0)
        return
    from joblib import Parallel, delayed
    from joblib.externals.loky import get_reusable_executor

    par = Parallel(n_jobs=jobs, return_as="generator_unordered")
    try:
        yield from par(delayed(run_trial)(scenario, t, s, keep_paths=t == 0) for t, s in todo)
    finally:
        # loky keeps its workers for later calls; a comparison leaves no process behind.
        get_reusable_executor().shutdown(wait=True)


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
    scenario: Scenario, todo: Sequence[tuple[int, int]], client: Any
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


def _check_counts(trials: int, jobs: int) -> None:
    if trials < 1:
        raise GraphlocError(f"must be >= 1, got {trials}", field="--trials")
    if jobs == 0 or jobs < -1:
        raise GraphlocError(f"must be >= 1 or -1 (all cores), got {jobs}", field="--jobs")


def _collect(
    source: Iterator[dict[str, Any]],
    finished: dict[int, dict[str, Any]],
    bar: Any,
    store: TrialSink | None,
    on_trial: Callable[[dict[str, Any]], None] | None,
) -> bool:
    """Take the trials from ``source`` into ``finished`` (and the store) until it ends.

    True if a ``KeyboardInterrupt`` stopped it; the trials that finished are kept.
    """
    interrupted = False
    try:
        for record in source:
            if store is not None:
                store.append(record)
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
    return interrupted


def _progress_bar(total: int, initial: int, name: str, progress: bool) -> Any:
    from tqdm import tqdm

    return tqdm(
        total=total,
        initial=initial,
        desc=f"{name} compare",
        unit="trial",
        file=sys.stderr,
        disable=not (progress and sys.stderr.isatty()),
        dynamic_ncols=True,
    )


def compare(
    scenario: Scenario | str | Path | None = None,
    trials: int = 20,
    jobs: int = 1,
    seed: int | None = None,
    scheduler: str | None = None,
    *,
    store: TrialSink | None = None,
    progress: bool = False,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
) -> ComparisonResult:
    """Run the Monte Carlo comparison; compute only (files go through ``store`` alone).

    Parameters
    ----------
    scenario
        A ``Scenario``, a scenario file, or ``None`` for the bundled corridor.
    trials
        Number of trials (seeds ``seed, seed + 1, ...``).
    jobs
        Parallel local workers (joblib); ``-1`` for every core.
    seed
        First seed (default: the scenario's).
    scheduler
        Address of a ``dask.distributed`` scheduler (replaces the local workers).
    store
        Where each finished trial is kept the moment it completes, and where the trials
        finished earlier come from (they are not run again); none by default.
    progress
        Progress bar over trials on stderr (only when it is a terminal).
    on_trial
        Called with each finished trial's record (after the store has it).

    Returns
    -------
    ComparisonResult
        ``interrupted`` is True when a ``KeyboardInterrupt`` stopped the trials; the result
        then describes the trials that finished.
    """
    _check_counts(trials, jobs)
    sc = resolve_scenario(scenario)
    first = int(sc.seed if seed is None else seed)
    client = _connect(scheduler) if scheduler else None  # fail before the store is touched
    cfg = scenario_config(sc, estimators=list(comparison_names(sc)), first_seed=first)
    wanted = [(i, first + i) for i in range(trials)]
    finished: dict[int, dict[str, Any]] = {}
    if store is not None:
        # The run settings (estimators, first seed) do not change a trial's outcome.
        trial_config = {k: v for k, v in cfg.items() if k != "run"}
        finished.update(store.start(trial_config, [s for _, s in wanted]))
    todo = [(i, s) for i, s in wanted if i not in finished]
    source = _iter_dask(sc, todo, client) if client is not None else _iter_local(sc, todo, jobs)
    bar = _progress_bar(trials, len(finished), sc.name, progress)
    interrupted = _collect(source, finished, bar, store, on_trial)
    done = tuple(finished[i] for i in sorted(finished))
    summary = aggregate(done, sc.name, trials, interrupted=interrupted)
    figures = {f.name: getattr(summary, f.name) for f in dataclasses.fields(summary)}
    return ComparisonResult(**figures, world_map=sc.world_map, trials=done, config=cfg)


def compare_scenario(
    scenario: Scenario | str | Path | None = None,
    trials: int = 20,
    jobs: int = 1,
    out_dir: str | Path | None = None,
    scheduler: str | None = None,
    seed: int | None = None,
    progress: bool = True,
    resume: bool = False,
    on_trial: Callable[[dict[str, Any]], None] | None = None,
) -> WrittenComparison:
    """Run the comparison with its trials kept in ``trials.jsonl``, then write its files.

    What ``graphloc compare`` runs: :func:`compare` with a
    :class:`~graphloc.outputs.trial_store.TrialStore` in ``out_dir``, then
    :meth:`ComparisonResult.write` into the same folder, also after an interrupt.

    Parameters
    ----------
    scenario, trials, jobs, scheduler, seed, progress, on_trial
        As for :func:`compare`.
    out_dir
        Output folder (default ``runs/<scenario>-compare-<seed>``).
    resume
        Keep the trials already in the folder's ``trials.jsonl`` that were run with the
        same scenario, settings, seeds and graphloc version, and run only the others.
        Without it an existing ``trials.jsonl`` is replaced.

    Returns
    -------
    WrittenComparison
        ``interrupted`` is True when a ``KeyboardInterrupt`` stopped the trials; the files
        then describe the trials that finished.
    """
    _check_counts(trials, jobs)
    sc = resolve_scenario(scenario)
    first = int(sc.seed if seed is None else seed)
    out = Path(out_dir) if out_dir is not None else Path("runs") / f"{sc.name}-compare-{first}"
    out = ensure_writable_dir(out, field="--out")
    store = TrialStore(out / "trials.jsonl", resume=resume)
    result = compare(
        sc,
        trials,
        jobs,
        seed=first,
        scheduler=scheduler,
        store=store,
        progress=progress,
        on_trial=on_trial,
    )
    files = {"trials.jsonl": store.path, **result.write(out)}
    return WrittenComparison(comparison=result, out_dir=out, files=files)
