"""One Monte Carlo trial of a comparison: simulate a run and score every estimator on it.

A trial's record (:func:`run_trial`), JSON-ready, holds per estimator the end errors, the
ATE, the mean NEES and its per-step series, the step times, and where they apply the
kidnappings, the odometry calibration, the global localization and the map's accuracy;
for the run, the feature statistics, the injected faults and the Cramér–Rao bound of batch
smoothing (and of ``batch_refine``). :func:`comparison_names` says which estimators a
comparison of a scenario runs.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import TYPE_CHECKING, Any

import numpy as np

from graphloc.estimators import ESTIMATOR_NAMES, REFINING_NAMES
from graphloc.evaluation import metrics
from graphloc.evaluation.global_localization import GlobalSummary, global_record, wrong_steps
from graphloc.evaluation.map_accuracy import summarize_map
from graphloc.evaluation.run_summary import (
    FeatureStatistics,
    OdometryCalibration,
    TrajectoryAccuracy,
    calibration_truth,
    round_significant,
)
from graphloc.runner import localize, localize_many, simulate
from graphloc.world.scenario import graphloc_model, paper_model

if TYPE_CHECKING:
    from graphloc.world.scenario import Scenario

__all__ = ["PAPER_ROW", "comparison_names", "run_trial"]


_ONLINE = ("isam2", "fixed_lag")


_PRIMARY = "isam2"


#: The EKF with the paper's model (walls only, eq. 7, world-frame equations), in Table 1.
PAPER_ROW = "ekf_paper"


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
    c_true = calibration_truth(scenario.odometry)
    for name, r in runs.items():
        variants = [(name, r.poses, r.covariances)]
        if name in _ONLINE and not np.array_equal(r.poses, r.online_poses):
            variants.append((f"{name}_online", r.online_poses, r.online_covariances))
        for key, poses, covs in variants:
            block = _estimator_block(r, poses, covs, truth)
            if r.calibration is not None and key == name:
                block["odometry_calibration"] = OdometryCalibration.of(
                    r.calibration, r.calibration_covariance, c_true
                ).to_dict()
            if r.global_start is not None and key == name:
                g = GlobalSummary.of(r.global_start, r.online_poses, truth)
                block["global"] = global_record(g, wrong_steps(r.online_poses, truth))
            ests[key] = block
    record["estimators"] = _with_paper_row(scenario, seed, ests, truth) if "ekf" in names else ests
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


def _estimator_block(r: Any, poses: np.ndarray, covs: np.ndarray, truth: np.ndarray) -> dict:
    """One estimator's figures in a trial's record."""
    block = TrajectoryAccuracy.of(poses, covs, truth).to_dict()
    block["position_error_m"] = [_r(v, 6) for v in metrics.position_errors(poses, truth)]
    block["nees"] = [_r(v, 6) for v in metrics.nees(poses, covs, truth)]
    t = metrics.timing_stats(r.step_s)
    block["step_ms"] = {"median": _r(t.median_ms, 4), "p99": _r(t.p99_ms, 4)}
    block["finish_ms"] = _r(r.finish_s * 1e3, 4)
    if r.kidnap_steps:
        block["kidnap_steps"] = list(r.kidnap_steps)
    return block


def _with_paper_row(
    scenario: Scenario, seed: int, ests: dict[str, Any], truth: np.ndarray
) -> dict[str, Any]:
    """The estimators' figures with the paper's model of the EKF after ``ekf`` (Table 1).

    Otherwise the same seed is simulated with the paper's model (the eq. 7 classifier
    changes the features' kinds, not the draws: the same stops, odometry and sweeps) and
    its EKF (walls only, world-frame equations) scored against the same truth. On a
    scenario with ``preset = "paper"`` its ``ekf`` is that row (renamed), and ``ekf`` is
    graphloc's EKF (walls and corners) on the same seed with the preset's settings back at
    their defaults: Table 1 has both rows either way.
    """
    paper = scenario.estimators.preset == "paper"
    other = graphloc_model(scenario) if paper else paper_model(scenario)
    r = localize(simulate(other, seed), "ekf")
    extra = _estimator_block(r, r.poses, r.covariances, truth)
    out: dict[str, Any] = {}
    for key, block in ests.items():
        if key == "ekf":
            out["ekf"] = extra if paper else block
            out[PAPER_ROW] = block if paper else extra
        else:
            out[key] = block
    return out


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

    args = (
        scenario.world_map,
        scenario.estimators,
        run.steps,
        truth,
        scenario.estimators.initial_covariance,
        scenario.sonar,
    )
    if refine:
        P = cramer_rao_bound_refine(*args)
    else:  # with calibrate_odometry, c linearized at the run's true scale errors
        P = cramer_rao_bound(*args, calibration_true=calibration_truth(scenario.odometry))
    tr = np.trace(P[:, :2, :2], axis1=1, axis2=2)  # rotation-invariant: body = world
    return {"ate_rmse_m": _r(math.sqrt(float(np.mean(tr)))), "end_m": _r(math.sqrt(tr[-1]))}
