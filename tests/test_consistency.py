"""Pose NEES over Monte Carlo trials lies inside the two-sided 95 % χ² band.

Data from the estimators' own noise model (``graphloc.sensing.synthetic``): every trial
draws the initial pose error, the odometry errors and the sonar errors afresh. The error of a pose
is ``x_est.localCoordinates(x_true)`` (body tangent at the estimate, the frame of the
covariances), its NEES ``eᵀ P⁻¹ e``; averaged over ``N`` trials, ``N · NEES ~ χ²₍₃N₎``.
"""

from __future__ import annotations

import numpy as np
import pytest

from graphloc import estimators
from graphloc.config import EstimatorsConfig
from graphloc.evaluation import metrics
from graphloc.sensing.synthetic import room_map, synthetic_run

N_TRIALS = 60
N_STEPS = 15
CHECKED = (0, N_STEPS // 2, N_STEPS - 1)  # first, middle and last pose


@pytest.fixture(scope="module")
def trials():
    world = room_map()
    rng = np.random.default_rng(2024)
    cfg = EstimatorsConfig()
    out = {"isam2": [], "batch": [], "ekf": []}
    for _ in range(N_TRIALS):
        steps, truth, pose0, cov0 = synthetic_run(N_STEPS, rng, world, corners=True)
        for name in out:
            est = estimators.create(name, world, cfg)
            est.initialize(pose0, cov0)
            online = [est.step(s) for s in steps]
            if name == "ekf":
                poses = np.array([o.pose for o in online])
                covs = np.array([o.covariance for o in online])
            else:
                tr = est.finish()
                poses, covs = tr.poses, tr.covariances
            out[name].append(metrics.nees(poses, covs, truth))
    return {k: np.array(v) for k, v in out.items()}


@pytest.mark.parametrize("name", ["isam2", "batch"])
def test_smoothed_pose_nees_inside_the_95_percent_band(trials, name):
    lo, hi = metrics.chi2_band(3, N_TRIALS)
    mean = trials[name].mean(axis=0)
    for i in CHECKED:
        assert lo <= mean[i] <= hi, (
            f"{name} pose {i}: NEES {mean[i]:.2f} outside [{lo:.2f}, {hi:.2f}]"
        )


def test_ekf_nees_is_reported(trials, record_property):
    """The EKF may be inconsistent (its linearization is not iterated); report its NEES."""
    lo, hi = metrics.chi2_band(3, N_TRIALS)
    mean = trials["ekf"].mean(axis=0)
    inside = [bool(lo <= mean[i] <= hi) for i in CHECKED]
    record_property("ekf_nees", [round(float(mean[i]), 3) for i in CHECKED])
    record_property("ekf_nees_inside_band", inside)
    print(f"EKF NEES at poses {CHECKED}: {mean[list(CHECKED)].round(2)}, band [{lo:.2f}, {hi:.2f}]")
    assert np.isfinite(mean).all()
