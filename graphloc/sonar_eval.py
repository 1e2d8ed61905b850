"""How good the simulated sonar's features are, measured on a map and a set of poses.

Three figures, each on the same sweeps:

- both classifiers' confusion matrices (``graphloc.classify.confusion_matrices``);
- the wall features' error against the true predicted lines ``h(z_W, x_true)``: its plain
  standard deviation and the maximum-likelihood fit (``graphloc.calibration``), beside the
  configured ``σφ, σr`` the estimators assume;
- the time to simulate one sweep and extract its features (median, p90, p99).

Pure: returns data. ``tools/sonar_report.py`` and ``tools/bench_sonar.py`` print it.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.calibration import NoiseFit, fit_wall_noise, wall_residuals
from graphloc.classify import confusion_matrices
from graphloc.config import SonarConfig
from graphloc.features import extract_features
from graphloc.measurements import StepData
from graphloc.sonar import simulate_scan

__all__ = ["SonarEvaluation", "SonarTiming", "evaluate_sonar", "time_sonar"]


@dataclass(frozen=True)
class SonarEvaluation:
    """Feature quality over many simulated sweeps.

    Attributes
    ----------
    n_sweeps, n_features
        Sweeps simulated and features extracted.
    confusion
        ``{"eq7": ..., "profile": ...}`` as returned by ``confusion_matrices``.
    fit
        ML fit of the wall-feature noise against the truth.
    std_bearing_rad, std_range_m
        Plain standard deviation of the associated wall-feature residuals.
    mean_bearing_rad, mean_range_m
        Their means (bias).
    sigma_bearing_rad, sigma_range_m
        The configured values (what the estimators assume).
    """

    n_sweeps: int
    n_features: int
    confusion: dict[str, dict[str, Any]]
    fit: NoiseFit
    std_bearing_rad: float
    std_range_m: float
    mean_bearing_rad: float
    mean_range_m: float
    sigma_bearing_rad: float
    sigma_range_m: float


@dataclass(frozen=True)
class SonarTiming:
    """Seconds to simulate one sweep and extract its features."""

    n_calls: int
    median_s: float
    p90_s: float
    p99_s: float


def evaluate_sonar(
    world_map: Any,
    poses_world: np.ndarray,
    config: SonarConfig,
    rng: np.random.Generator,
    repeats: int = 1,
) -> SonarEvaluation:
    """Simulate sweeps at every pose (``repeats`` times) and measure the features.

    Parameters
    ----------
    world_map
        The map.
    poses_world
        ``(n, 3)`` true poses ``[x_m, y_m, θ_rad]``.
    config
        Sonar settings.
    rng
        Random generator for the sweeps.
    repeats
        Sweeps per pose.
    """
    poses = np.asarray(poses_world, dtype=float).reshape(-1, 3)
    extractions = []
    steps = []
    for _ in range(repeats):
        for pose in poses:
            ex = extract_features(simulate_scan(world_map, pose, config, rng), config)
            extractions.append(ex)
            steps.append(StepData(len(steps), None, ex.features, pose))
    res = wall_residuals(steps, world_map, config.max_range_m)
    fit = fit_wall_noise(res)
    return SonarEvaluation(
        n_sweeps=len(extractions),
        n_features=sum(len(ex.features) for ex in extractions),
        confusion=confusion_matrices(extractions),
        fit=fit,
        std_bearing_rad=float(np.std(res[:, 0])),
        std_range_m=float(np.std(res[:, 1])),
        mean_bearing_rad=float(np.mean(res[:, 0])),
        mean_range_m=float(np.mean(res[:, 1])),
        sigma_bearing_rad=config.sigma_bearing_rad,
        sigma_range_m=config.sigma_range_m,
    )


def time_sonar(
    world_map: Any,
    poses_world: np.ndarray,
    config: SonarConfig,
    rng: np.random.Generator,
    n_calls: int = 2000,
) -> SonarTiming:
    """Wall-clock time of ``simulate_scan`` + ``extract_features``, cycling over poses.

    Parameters
    ----------
    world_map, poses_world, config, rng
        As for :func:`evaluate_sonar`.
    n_calls
        Number of timed sweeps (after a short warm-up).
    """
    poses = np.asarray(poses_world, dtype=float).reshape(-1, 3)
    for pose in poses[: min(20, len(poses))]:  # warm-up: caches, first-call costs
        extract_features(simulate_scan(world_map, pose, config, rng), config)
    t = np.empty(n_calls)
    clock = time.perf_counter
    for i in range(n_calls):
        pose = poses[i % len(poses)]
        t0 = clock()
        extract_features(simulate_scan(world_map, pose, config, rng), config)
        t[i] = clock() - t0
    return SonarTiming(
        n_calls=n_calls,
        median_s=float(np.median(t)),
        p90_s=float(np.percentile(t, 90)),
        p99_s=float(np.percentile(t, 99)),
    )
