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

Reliability: the trials are generated as they are needed (a request for a billion trials
starts at once and holds a bounded queue); a folder is written by one comparison at a
time (:func:`graphloc.atomic.folder_lock`); a resume continues exactly the comparison the
folder holds or is refused; the files describing finished trials are written whole even
when a signal arrives meanwhile (:func:`graphloc.atomic.deferred_signals`). Local worker
processes watch the process that started them and end when it is gone, whatever ended it.

Each trial's record (:func:`run_trial`) holds per estimator the end errors, the ATE, the
mean NEES and the per-step position errors and NEES (and, for an estimator that held the
odometry's calibration as a state, its ``odometry_calibration`` {``estimate``, ``sigma``,
``truth``}); the Cramér–Rao bound of batch
smoothing on the run (``cramer_rao_batch``: the predicted position RMSE over all poses,
``sqrt(mean_k tr P_k)``, and at the end, from the information matrix at the true poses, see
:func:`graphloc.estimators.batch.cramer_rao_bound`); per-step wall time (median, p99) and
the final solve's time. Beside ``ekf``, ``ekf_paper`` is the paper's own filter on the same
run (walls only, the eq. 7 classifier, its world-frame equations: ``preset = "paper"``),
the like-for-like row of Table 1; on a scenario with that preset (``corridor_paper``),
``ekf`` is graphloc's EKF (walls and corners) on the same run instead, so Table 1 holds
both rows either way. With ``calibrate_odometry`` the bound holds the calibration ``c``
too. The aggregates over the trials are described in
:mod:`graphloc.evaluation.aggregation`.
"""

from __future__ import annotations

import dataclasses
import itertools
import os
import sys
import threading
import time
import warnings
from collections.abc import Callable, Iterable, Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Any, Protocol

from graphloc.atomic import (
    deferred_signals,
    ensure_writable_dir,
    folder_lock,
    remove_stale_temporaries,
    write_text,
)
from graphloc.errors import GraphlocError
from graphloc.estimators import ESTIMATOR_NAMES, check_name
from graphloc.evaluation.aggregation import aggregate
from graphloc.evaluation.comparison_results import ComparisonSummary
from graphloc.outputs.figures import comparison_figures
from graphloc.outputs.report import markdown_report
from graphloc.outputs.run_folder import dumps_json, scenario_config
from graphloc.outputs.trial_store import TrialStore
from graphloc.runner import resolve_scenario
from graphloc.trial import comparison_names, run_trial

if TYPE_CHECKING:
    from graphloc.world.linemap import LineMap
    from graphloc.world.scenario import Scenario

__all__ = [
    "COMPARISON_FILES",
    "ComparisonResult",
    "TrialSink",
    "WrittenComparison",
    "compare",
    "compare_scenario",
    "comparison_names",
    "run_trial",
]

#: The files :meth:`ComparisonResult.write` may write, drawn from the trials.
COMPARISON_FILES = (
    "config.json",
    "results.json",
    "report.md",
    "paths_odometry.png",
    "paths_estimated.png",
    "error_vs_step.png",
    "nees_vs_step.png",
)


class TrialSink(Protocol):
    """Where :func:`compare` keeps its trials as they finish (a :class:`TrialStore`)."""

    def start(self, config: Mapping[str, Any], first_seed: int, trials: int) -> Mapping[int, dict]:
        """Begin a comparison of ``config``, seeds ``first_seed + i`` for ``i < trials``.

        Returns the trials finished earlier, by index.
        """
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


_PARENT_POLL_S = 0.2
_watching_parent = False


def _watch_parent(parent: int) -> None:
    """In a worker process: end it as soon as the process ``parent`` is gone.

    The parent may die of any signal, SIGKILL included, without a word to its workers;
    a worker then finds itself adopted by another process and exits. The parent's pid
    comes with the task, not from ``os.getppid()`` at the task's start: a worker whose
    first task arrives after the parent died would otherwise watch its adopter.
    """
    global _watching_parent
    if _watching_parent:
        return
    _watching_parent = True

    def watch() -> None:
        while os.getppid() == parent:
            time.sleep(_PARENT_POLL_S)
        os._exit(1)

    threading.Thread(target=watch, name="graphloc-parent-watch", daemon=True).start()


def _run_trial_in_worker(
    scenario: Scenario,
    trial: int,
    seed: int,
    names: Sequence[str],
    keep_paths: bool,
    parent: int,
) -> dict[str, Any]:
    _watch_parent(parent)
    return run_trial(scenario, trial, seed, names, keep_paths=keep_paths)


def _iter_local(
    scenario: Scenario,
    todo: Iterable[tuple[int, int]],
    count: int,
    jobs: int,
    names: Sequence[str] = ESTIMATOR_NAMES,
) -> Iterator[dict[str, Any]]:
    if jobs == 1 or count <= 1:
        for trial, seed in todo:
            yield run_trial(scenario, trial, seed, names, keep_paths=trial == 0)
        return
    from joblib import Parallel, delayed
    from joblib.externals.loky import get_reusable_executor

    # joblib takes the tasks from the generator a few at a time (pre_dispatch).
    par = Parallel(n_jobs=jobs, return_as="generator_unordered")
    try:
        yield from par(
            delayed(_run_trial_in_worker)(scenario, t, s, names, t == 0, os.getpid())
            for t, s in todo
        )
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
    scenario: Scenario,
    todo: Iterable[tuple[int, int]],
    client: Any,
    names: Sequence[str] = ESTIMATOR_NAMES,
) -> Iterator[dict[str, Any]]:
    from dask.distributed import as_completed

    tasks = iter(todo)
    # A bounded number of trials in flight: a long request never builds every future.
    in_flight = max(2, 2 * sum(client.nthreads().values()))
    try:

        def submit(batch: Iterable[tuple[int, int]]) -> list[Any]:
            return [
                client.submit(run_trial, scenario, t, s, names, keep_paths=t == 0, pure=False)
                for t, s in batch
            ]

        queue = as_completed(submit(itertools.islice(tasks, in_flight)))
        for fut in queue:
            yield fut.result()
            for nxt in submit(itertools.islice(tasks, 1)):
                queue.add(nxt)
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
            with deferred_signals():  # kept in the store and in the results, or in neither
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
                with warnings.catch_warnings():
                    # joblib warns that it cancelled the trials under way: they were meant to be.
                    warnings.simplefilter("ignore", UserWarning)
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
    extra_estimators: Sequence[str] = (),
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
    extra_estimators
        Estimators run beside :data:`~graphloc.estimators.ESTIMATOR_NAMES` (``("mcl",)``).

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
    names = comparison_names(sc) + tuple(
        check_name(n, field="--with-mcl") for n in extra_estimators
    )
    cfg = scenario_config(sc, estimators=list(names), first_seed=first)
    finished: dict[int, dict[str, Any]] = {}
    if store is not None:
        # The run settings (estimators, first seed) do not change a trial's outcome.
        trial_config = {k: v for k, v in cfg.items() if k != "run"}
        finished.update(store.start(trial_config, first, trials))
    count = trials - len(finished)
    # A generator, not a list: the trials are made as the workers take them.
    todo = ((i, first + i) for i in range(trials) if i not in finished)
    if client is not None:
        source = _iter_dask(sc, todo, client, names)
    else:
        source = _iter_local(sc, todo, count, jobs, names)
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
    extra_estimators: Sequence[str] = (),
) -> WrittenComparison:
    """Run the comparison with its trials kept in ``trials.jsonl``, then write its files.

    What ``graphloc compare`` runs: :func:`compare` with a
    :class:`~graphloc.outputs.trial_store.TrialStore` in ``out_dir``, then
    :meth:`ComparisonResult.write` into the same folder, also after an interrupt.

    Parameters
    ----------
    scenario, trials, jobs, scheduler, seed, progress, on_trial, extra_estimators
        As for :func:`compare`.
    out_dir
        Output folder (default ``runs/<scenario>-compare-<seed>``).
    resume
        Continue the comparison the folder's ``trials.jsonl`` holds: keep its trials and
        run only the others. It must be the same comparison (scenario, settings, first
        seed, graphloc version), or a :class:`~graphloc.errors.GraphlocError` refuses it;
        ``trials`` may differ. Without it the folder's earlier comparison is replaced.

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
    with folder_lock(out, field="--out"):
        remove_stale_temporaries(out)  # left by a writer that was killed
        store = TrialStore(out / "trials.jsonl", resume=resume, derived=COMPARISON_FILES)
        result = compare(
            sc,
            trials,
            jobs,
            seed=first,
            scheduler=scheduler,
            store=store,
            progress=progress,
            on_trial=on_trial,
            extra_estimators=extra_estimators,
        )
        # What finished is written whole: an interrupt now waits for the files.
        with deferred_signals():
            files = {"trials.jsonl": store.path, **result.write(out)}
    return WrittenComparison(comparison=result, out_dir=out, files=files)
