"""The paper's corridor: the line-based estimators stay localized, to the paper's accuracy.

The first trials of ``graphloc compare`` on the bundled corridor (seeds 2007–2014; seed 2013
once lost track on earlier simulated data: a recess back wall matched to the main wall
after an over-confident heading, then every feature gated out). The full 100-run figures
are in the README; this keeps a few runs honest on every test run.
"""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.estimators.batch import cramer_rao_bound
from graphloc.evaluation import metrics
from graphloc.evaluation.aggregation import PAPER_TABLE1
from graphloc.runner import localize_many, simulate
from graphloc.world.scenario import default_scenario_path, load_scenario

SEEDS = range(2007, 2015)


@pytest.fixture(scope="module")
def runs():
    sc = load_scenario(default_scenario_path())
    out = []
    for seed in SEEDS:
        run = simulate(sc, seed)
        res = localize_many(run, ["odometry", "ekf", "isam2", "batch"])
        P = cramer_rao_bound(
            sc.world_map,
            sc.estimators,
            run.steps,
            run.poses_true,
            sc.estimators.initial_covariance,
            sc.sonar,
        )
        crb = math.sqrt(float(np.mean(np.trace(P[:, :2, :2], axis1=1, axis2=2))))
        out.append((run.poses_true, res, crb))
    return out


def test_no_line_based_estimator_loses_track(runs):
    for truth, res, _ in runs:
        for name in ("ekf", "isam2"):
            r = res[name]
            assert metrics.ate_rmse(r.online_poses, truth) < 0.03, name
            assert np.mean(metrics.nees(r.online_poses, r.online_covariances, truth)) < 10.0
        assert metrics.ate_rmse(res["batch"].poses, truth) < 0.02


def test_paper_accuracy_and_the_bound(runs):
    odo_x = [metrics.end_error(res["odometry"].poses, truth).x_m for truth, res, _ in runs]
    ekf_x = [metrics.end_error(res["ekf"].poses, truth).x_m for truth, res, _ in runs]
    batch = np.array([metrics.ate_rmse(res["batch"].poses, truth) for truth, res, _ in runs])
    crb = np.array([c for _, _, c in runs])
    # Dead reckoning drifts across the corridor as in the paper (within a factor of two of
    # its εx; 0.756 m on these eight seeds); the lines hold it to millimetres.
    paper_odo, paper_ekf = PAPER_TABLE1["odometry"]["x_m"], PAPER_TABLE1["ekf"]["x_m"]
    assert paper_odo / 2 <= np.median(odo_x) <= 2 * paper_odo
    assert np.median(ekf_x) <= paper_ekf
    assert np.median(batch) < 0.01
    # Batch smoothing is efficient: its RMS error over the runs is near its bound.
    rms = math.sqrt(float(np.mean(batch**2)))
    assert 0.7 * np.mean(crb) < rms < 1.3 * np.mean(crb)
