r"""A comparison's figures over its Monte Carlo trials, from the trials' records.

:func:`aggregate` turns the finished trials (one JSON-ready record per trial, the lines of
``trials.jsonl``) into a :class:`~graphloc.evaluation.comparison_results.ComparisonSummary`.
Over the ``N`` finished trials, per estimator:

- end errors: median, mean and 95th percentile of the absolute end errors εx, εy (m),
  εθ (rad) and of the end position error ``‖(εx, εy)‖`` (m); the same for the ATE, the
  position RMSE over all poses without alignment (m);
- pose NEES: at each step the mean over the trials, ``ANEES_k``; their mean over the steps;
  the two-sided 95 % band of a mean of ``N`` χ²_3 values; the verdict of
  :func:`graphloc.evaluation.consistency.nees_verdict`;
- wall time: the median over trials of each trial's median step time, the largest of the
  trials' 99th percentiles, and the median final-solve time (ms);
- with the odometry's calibration as a state: for each of ``e_R``, ``e_L``, ``e_b`` the
  fraction of trials whose ``estimate ± 2σ`` holds the truth (``coverage_2sigma``).

Over all trials: the Cramér–Rao bound of batch smoothing (median, mean and 95th percentile
of each trial's predicted position RMSE, over all poses and at the end, m), and of
``batch_refine`` (the map prior included) with, when both smoothers ran, the ratio of its
ATE median to known-map ``batch``'s and the floor its bound sets on that ratio, bound median
/ ``batch``'s ATE median (:class:`~graphloc.evaluation.comparison_results.RefineGain`);
features per run
on average, and classification rates pooled over the trials (correct / true count); the
accuracy claims against the source paper's Table 1 (:data:`PAPER_TABLE1`) and its abstract
(:func:`judge_claims`). Every figure keeps 8 significant digits (the per-step means 6).

Missing values: a record's ``null`` (a figure that was not finite when the trial ran) is
left out of the statistics over trials, and a per-step NEES ``null`` out of that step's
mean. A NaN or an infinity in a record is refused (``ValueError``, naming the trial and
the field): it would turn an aggregate into ``null`` without a word.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Mapping, Sequence
from typing import Any

import numpy as np

from graphloc.evaluation import metrics
from graphloc.evaluation.comparison_results import (
    CalibrationCoverage,
    Checks,
    ComparisonSummary,
    CramerRaoStats,
    EndErrorStats,
    EstimatorStats,
    FeatureStats,
    NeesStats,
    RefineGain,
    StepTimeStats,
    TrialStats,
)
from graphloc.evaluation.consistency import nees_verdict
from graphloc.evaluation.global_localization import GlobalStats, trial_lost
from graphloc.evaluation.map_accuracy import ErrorStats, MapSummary, WallErrors
from graphloc.evaluation.run_summary import OdometryCalibration, round_significant
from graphloc.sensing.faults import FaultEvent

__all__ = ["EQUAL_WITHIN_M", "PAPER_TABLE1", "aggregate", "judge_claims", "per_step_values"]

#: The source paper's Table 1 (end-point error of the corridor run), metres; εy and εθ are
#: not printed in the paper.
PAPER_TABLE1: dict[str, dict[str, float | None]] = {
    "odometry": {"x_m": 0.631, "y_m": None, "theta_rad": None},
    "ekf": {"x_m": 0.035, "y_m": None, "theta_rad": None},
    "ekf_paper": {"x_m": 0.035, "y_m": None, "theta_rad": None},
}

#: Two median end errors closer than this (0.1 mm) count as equal in the claims.
EQUAL_WITHIN_M = 1e-4


def _r(x: float, digits: int = 8) -> float | None:
    # The comparison's figures keep 8 significant digits (a run's outputs keep 10).
    return round_significant(x, digits)


def _finite(values: Sequence[float | None], what: str) -> list[float | None]:
    """``values``, refused if one is a NaN or an infinity (``None`` is a missing value)."""
    for i, x in enumerate(values):
        if x is not None and not math.isfinite(x):
            raise ValueError(f"{what}: value {i} is {x!r}, not finite")
    return list(values)


def _trial_stats(values: Sequence[float | None], what: str = "a figure") -> TrialStats:
    """Median, mean and 95th percentile of ``values``, the missing (``None``) ones left out."""
    v = np.array([x for x in _finite(values, what) if x is not None], dtype=float)
    if v.size == 0:
        return TrialStats(None, None, None)
    return TrialStats(
        _r(float(np.median(v))), _r(float(np.mean(v))), _r(float(np.percentile(v, 95)))
    )


def per_step_values(trials: Sequence[Mapping[str, Any]], name: str, key: str) -> np.ndarray:
    """A per-step series of one estimator over the trials, ``(N trials, K steps)``.

    Parameters
    ----------
    trials
        The trials' records.
    name
        The estimator.
    key
        The series in the estimator's block of a record (``"nees"``, ``"position_error_m"``).

    Returns
    -------
    numpy.ndarray
        One row per trial that ran the estimator, cut to the shortest series; a missing
        value is NaN.
    """
    rows = [t["estimators"][name][key] for t in trials if name in t["estimators"]]
    n = min(len(r) for r in rows)
    for t, r in zip((t for t in trials if name in t["estimators"]), rows, strict=True):
        _finite(r[:n], f"trial {t['trial']}: estimators.{name}.{key}")
    return np.array([[np.nan if v is None else v for v in r[:n]] for r in rows], dtype=float)


def _nees_stats(
    trials: Sequence[Mapping[str, Any]], name: str, band: tuple[float, float]
) -> NeesStats:
    nees_steps = per_step_values(trials, name, "nees")
    anees = np.nanmean(nees_steps, axis=0)
    verdict = nees_verdict(nees_steps, band)  # judged on the unrounded band
    return NeesStats(
        mean=_r(float(np.nanmean(anees))),
        band_95=(_r(band[0]), _r(band[1])),
        passed=verdict.passed,
        steps_in_band=_r(verdict.in_band),
        steps_in_band_min=_r(verdict.in_band_min),
        mean_band=(_r(verdict.mean_band[0]), _r(verdict.mean_band[1])),
        effective_steps=_r(verdict.effective_steps, 4),
        per_step_mean=tuple(_r(v, 6) for v in anees),
    )


def _estimator_stats(
    trials: Sequence[Mapping[str, Any]], name: str, band: tuple[float, float]
) -> EstimatorStats:
    blocks = [t["estimators"][name] for t in trials if name in t["estimators"]]
    ends = [b["end_error"] for b in blocks]
    where = f"estimators.{name}"
    end = EndErrorStats(
        *(
            _trial_stats([e[k] for e in ends], f"{where}.end_error.{k}")
            for k in ("x_m", "y_m", "theta_rad")
        ),
        position_m=_trial_stats(
            [math.hypot(e["x_m"], e["y_m"]) for e in ends], f"{where}.end_error"
        ),
    )
    step_median = _finite([b["step_ms"]["median"] for b in blocks], f"{where}.step_ms.median")
    step_p99 = _finite([b["step_ms"]["p99"] for b in blocks], f"{where}.step_ms.p99")
    finish = _finite([b["finish_ms"] for b in blocks], f"{where}.finish_ms")
    return EstimatorStats(
        end_error=end,
        ate_rmse_m=_trial_stats([b["ate_rmse_m"] for b in blocks], f"{where}.ate_rmse_m"),
        nees=_nees_stats(trials, name, band),
        step_ms=StepTimeStats(
            median=_r(float(np.median(step_median))),
            p99=_r(float(np.max(step_p99))),
        ),
        finish_ms_median=_r(float(np.median(finish))),
        kidnap_trials=sum(1 for b in blocks if b.get("kidnap_steps")),
        odometry_calibration=_calibration_coverage(blocks),
        lost_trials=sum(1 for b in blocks if trial_lost(b["end_error"])),
        global_localization=GlobalStats.of([b["global"] for b in blocks])
        if blocks and all("global" in b for b in blocks)
        else None,
    )


def _calibration_coverage(blocks: Sequence[Mapping[str, Any]]) -> CalibrationCoverage | None:
    """The fraction of trials whose 2σ calibration interval holds the truth, per component."""
    calib = [
        OdometryCalibration.from_dict(b["odometry_calibration"])
        for b in blocks
        if "odometry_calibration" in b
    ]
    if not calib:
        return None
    held = np.array([c.covers(2.0) for c in calib], dtype=float)
    a, b, c = (_r(float(v)) for v in held.mean(axis=0))
    return CalibrationCoverage((a, b, c), len(calib))


def _map_stats(trials: Sequence[Mapping[str, Any]]) -> MapSummary | None:
    """Each figure of the trials' ``map`` blocks, the median over the trials."""
    blocks = [MapSummary.from_dict(t["map"]) for t in trials if "map" in t]
    if not blocks:
        return None

    def med(values: list[float]) -> float:
        finite = [v for v in values if not math.isnan(v)]
        return float(_r(float(np.median(finite)))) if finite else math.nan

    def errors(per_trial: list[WallErrors]) -> WallErrors:
        return WallErrors(
            *(
                ErrorStats(
                    med([getattr(e, part).median for e in per_trial]),
                    med([getattr(e, part).p95 for e in per_trial]),
                )
                for part in ("normal_m", "angle_deg")
            )
        )

    names = list(dict.fromkeys(n for b in blocks for n in b.refined_error))
    return MapSummary(
        walls=blocks[0].walls,
        walls_seen=round(float(np.median([b.walls_seen for b in blocks]))),
        given_error=errors([b.given_error for b in blocks]),
        refined_error={
            n: errors([b.refined_error[n] for b in blocks if n in b.refined_error]) for n in names
        },
    )


def _cramer_rao_stats(
    trials: Sequence[Mapping[str, Any]], key: str = "cramer_rao_batch"
) -> CramerRaoStats | None:
    bounds = [t[key] for t in trials if key in t]
    if not bounds:
        return None
    return CramerRaoStats(
        ate_rmse_m=_trial_stats([b["ate_rmse_m"] for b in bounds], "cramer_rao_batch.ate_rmse_m"),
        end_m=_trial_stats([b["end_m"] for b in bounds], "cramer_rao_batch.end_m"),
    )


def _refine_gain(
    estimators: Mapping[str, EstimatorStats], bound: CramerRaoStats | None
) -> RefineGain | None:
    """``batch_refine``'s ATE median over ``batch``'s, and the floor of that ratio its
    Cramér–Rao bound sets (``None`` unless both smoothers and the bound are there)."""
    batch, refine = estimators.get("batch"), estimators.get("batch_refine")
    if batch is None or refine is None or bound is None:
        return None
    b, r, crb = batch.ate_rmse_m.median, refine.ate_rmse_m.median, bound.ate_rmse_m.median

    def ratio(num: float | None, den: float | None) -> float | None:
        return None if num is None or not den else _r(num / den)

    return RefineGain(
        ate_ratio=ratio(r, b), bound_ratio=ratio(crb, b), ate_over_bound=ratio(r, crb)
    )


def _feature_stats(trials: Sequence[Mapping[str, Any]]) -> FeatureStats:
    feats = [t["features"] for t in trials]
    cls = [f["classification"] for f in feats]
    true_walls = sum(c["true_walls"] for c in cls)
    true_corners = sum(c["true_corners"] for c in cls)
    ok_walls = sum((c["wall_rate"] or 0.0) * c["true_walls"] for c in cls)
    ok_corners = sum((c["corner_rate"] or 0.0) * c["true_corners"] for c in cls)
    return FeatureStats(
        extracted_per_run=_r(float(np.mean([f["extracted"] for f in feats]))),
        associated_per_run=_r(float(np.mean([f["associated"] for f in feats]))),
        gated_out_per_run=_r(float(np.mean([f["gated_out"] for f in feats]))),
        wall_rate=_r(ok_walls / true_walls) if true_walls else None,
        corner_rate=_r(ok_corners / true_corners) if true_corners else None,
    )


def _first_faults(trials: Sequence[Mapping[str, Any]]) -> tuple[FaultEvent, ...]:
    # The same table for every trial: the first trial's events stand for all.
    for t in trials:
        if t.get("faults"):
            return tuple(FaultEvent(**ev) for ev in t["faults"])
    return ()


def judge_claims(
    estimators: Mapping[str, EstimatorStats],
    paper: Mapping[str, Mapping[str, float | None]] | None = None,
) -> Checks:
    """The accuracy claims, judged on the medians over the trials.

    Parameters
    ----------
    estimators
        The estimators' figures.
    paper
        The paper's Table 1 (default :data:`PAPER_TABLE1`), metres.

    Returns
    -------
    Checks
        Each claim true or false, ``None`` where an estimator it needs did not run.
    """
    paper = PAPER_TABLE1 if paper is None else paper

    def median(name: str, figure: Callable[[EstimatorStats], TrialStats]) -> float | None:
        e = estimators.get(name)
        return None if e is None else figure(e).median

    odo_x = median("odometry", lambda e: e.end_error.x_m)
    ekf_x = median("ekf", lambda e: e.end_error.x_m)
    ekf_pos = median("ekf", lambda e: e.end_error.position_m)
    isam_pos = median("isam2_online", lambda e: e.end_error.position_m)
    if isam_pos is None:  # no separate online variant (it equalled the final trajectory)
        isam_pos = median("isam2", lambda e: e.end_error.position_m)
    batch_ate = median("batch", lambda e: e.ate_rmse_m)
    paper_odo, paper_ekf = paper["odometry"]["x_m"], paper["ekf"]["x_m"]
    assert paper_odo is not None and paper_ekf is not None  # printed in the paper
    return Checks(
        odometry_end_x_within_2x_of_paper=None
        if odo_x is None
        else bool(paper_odo / 2 <= odo_x <= paper_odo * 2),
        ekf_end_x_at_or_below_paper=None if ekf_x is None else bool(ekf_x <= paper_ekf),
        # iSAM2 online is the EKF up to relinearization: their per-run end errors differ
        # by tens of micrometres either way, so "no worse" allows that much.
        isam2_online_no_worse_than_ekf=None
        if isam_pos is None or ekf_pos is None
        else bool(isam_pos <= ekf_pos + EQUAL_WITHIN_M),
        batch_ate_below_1cm=None if batch_ate is None else bool(batch_ate < 0.01),
    )


def aggregate(
    trials: Sequence[Mapping[str, Any]],
    scenario_name: str,
    trials_requested: int,
    interrupted: bool = False,
) -> ComparisonSummary:
    """The summary of the finished trials (the content of ``results.json``).

    Parameters
    ----------
    trials
        The finished trials' records, in any order (sorted by trial index here).
    scenario_name
        The scenario's name.
    trials_requested
        How many trials the comparison asked for.
    interrupted
        Whether an interrupt stopped the trials.
    """
    trials = sorted(trials, key=lambda t: t["trial"])
    n = len(trials)
    head: dict[str, Any] = {
        "scenario": scenario_name,
        "trials_requested": trials_requested,
        "trials_completed": n,
        "seeds": tuple(t["seed"] for t in trials),
        "interrupted": interrupted,
    }
    if not trials:
        return ComparisonSummary(**head, steps=0, distance_m=0.0, estimators={})
    band = metrics.chi2_band(3, n)
    estimators = {name: _estimator_stats(trials, name, band) for name in trials[0]["estimators"]}
    crb_refine = _cramer_rao_stats(trials, "cramer_rao_batch_refine")
    return ComparisonSummary(
        **head,
        steps=trials[0]["steps"],
        distance_m=_r(float(np.mean(_finite([t["distance_m"] for t in trials], "distance_m")))),
        estimators=estimators,
        cramer_rao_batch=_cramer_rao_stats(trials),
        cramer_rao_batch_refine=crb_refine,
        map=_map_stats(trials),
        refine_gain=_refine_gain(estimators, crb_refine),
        features=_feature_stats(trials),
        faults=_first_faults(trials),
        paper={name: dict(row) for name, row in PAPER_TABLE1.items()},
        checks=judge_claims(estimators),
    )
