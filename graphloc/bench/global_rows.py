r"""Benchmark rows of global localization on the office floor (88 walls, unknown start).

Workload: the bundled ``office`` scenario with ``[start] known = false``, simulated once
with the scenario's seed; the first ``size`` steps (0: all of them).

Rows:

- ``global_sweep``: :func:`~graphloc.association.hypotheses.sweep_hypotheses` of one sweep
  (candidate poses from pairs of features, the pre-score, the merge and the verification
  of the best against the whole sweep), default settings, every sweep of the run;
- ``tracker_step``: one step of the tracked hypotheses
  (:class:`~graphloc.estimators.multi_hypothesis.HypothesisTracker`: every hypothesis's
  filter predicts, associates and updates, the weights, merge and prune) with at most
  :data:`TRACKED` hypotheses; the tracker runs through the run as global localization runs
  it, the sweep's new hypotheses (the ``global_sweep`` work) are left out of the time, and
  before each timed step the bank is cut to its :data:`TRACKED` heaviest;
- ``mcl_step``: one step of the ``mcl`` particle filter (motion, weighing the sweep's
  200 bearings with the likelihood field, estimate, resampling), each timed step started
  from :data:`MCL_PARTICLES` particles drawn from the cloud the previous step left.
"""

from __future__ import annotations

import statistics
import time
from typing import Any

import numpy as np

__all__ = ["MCL_PARTICLES", "TRACKED", "row_global_sweep", "row_mcl_step", "row_tracker_step"]

#: Hypotheses a timed ``tracker_step`` starts with, at most.
TRACKED = 20
#: Particles a timed ``mcl_step`` starts with.
MCL_PARTICLES = 2000


def _office_unknown(size: int) -> tuple[Any, Any, list]:
    from graphloc.config import StartConfig
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import bundled_datasets_dir, load_scenario

    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "office.toml")
    sc = sc.with_overrides(start=StartConfig(known=False))
    run = simulate_run(sc)
    steps = list(run.steps[:size] if size > 0 else run.steps)
    return sc, run, steps


def _stats(t_s: list[float]) -> dict[str, float]:
    t = np.asarray(t_s, dtype=float) * 1e3
    return {"median_ms": float(np.median(t)), "p99_ms": float(np.percentile(t, 99))}


def row_global_sweep(size: int) -> dict[str, Any]:
    """Hypotheses of one office sweep, ms per sweep (median and p99 over every sweep).

    ``hypotheses``: the median number returned; ``candidates``: the median number of
    candidate poses the pairwise constraints let through.
    """
    from graphloc.association.hypotheses import sweep_hypotheses

    sc, _, steps = _office_unknown(size)
    t, n_hyp, n_cand = [], [], []
    for data in steps:
        t0 = time.perf_counter()
        found = sweep_hypotheses(data.features, sc.world_map, max_range_m=sc.sonar.max_range_m)
        t.append(time.perf_counter() - t0)
        n_hyp.append(len(found.hypotheses))
        n_cand.append(found.n_candidates)
    out = _stats(t)
    out |= {"sweeps": len(steps), "hypotheses": statistics.median(n_hyp)}
    out["candidates"] = statistics.median(n_cand)
    return out


def row_tracker_step(size: int) -> dict[str, Any]:
    """One step of at most :data:`TRACKED` tracked hypotheses, ms (births not timed).

    ``hypotheses``: the median bank size at the timed steps; ``per_hypothesis_ms``: the
    median of each step's time over its bank size.
    """
    from graphloc.estimators.multi_hypothesis import HypothesisTracker

    sc, _, steps = _office_unknown(size)
    t, n_hyp, per = [], [], []
    tracker = HypothesisTracker(sc.world_map, sc.estimators, sc.sonar, sc.start)
    births, spent = tracker._births, [0.0]

    def timed_births(data: Any) -> None:
        t0 = time.perf_counter()
        try:
            births(data)
        finally:
            spent[0] += time.perf_counter() - t0

    tracker._births = timed_births
    for data in steps:
        tracker.hyps = sorted(tracker.hyps, key=lambda h: -h.log_w)[:TRACKED]
        n = len(tracker.hyps)
        spent[0] = 0.0
        t0 = time.perf_counter()
        tracker.step(data)
        elapsed = time.perf_counter() - t0 - spent[0]
        if n and data.odometry is not None:
            t.append(elapsed)
            n_hyp.append(n)
            per.append(elapsed / n)
    out = _stats(t)
    out |= {"steps": len(t), "hypotheses": statistics.median(n_hyp) if n_hyp else 0}
    out["per_hypothesis_ms"] = 1e3 * statistics.median(per) if per else float("nan")
    return out


def row_mcl_step(size: int) -> dict[str, Any]:
    """One ``mcl`` step from :data:`MCL_PARTICLES` particles on the office run, ms.

    ``bearings``: the median number of bearings a sweep has; ``echoes``: of those, the
    median number with an echo (the ones a step weighs).
    """
    from graphloc.estimators.mcl import MclEstimator

    sc, run, steps = _office_unknown(size)
    t, echoes, bearings = [], [], []
    est = MclEstimator(sc.world_map, sc.estimators, sonar=sc.sonar)
    est.initialize(run.poses_true[0], sc.estimators.initial_covariance)
    draw = np.random.default_rng(0)
    for data in steps:
        n = est.particles.shape[0]
        if n != MCL_PARTICLES:  # the KLD bound moved the count: draw the cloud anew
            pick = draw.choice(n, MCL_PARTICLES, replace=n < MCL_PARTICLES)
            est.particles, est.log_w = est.particles[pick], est.log_w[pick]
        t0 = time.perf_counter()
        est.step(data)
        t.append(time.perf_counter() - t0)
        if data.scan is not None:
            r = np.asarray(data.scan.range_m, dtype=float)
            bearings.append(r.size)
            echoes.append(int(np.count_nonzero(np.isfinite(r) & (r > 0.0))))
    out = _stats(t)
    out |= {"steps": len(steps), "particles": MCL_PARTICLES}
    out["bearings"] = statistics.median(bearings) if bearings else 0
    out["echoes"] = statistics.median(echoes) if echoes else 0
    return out
