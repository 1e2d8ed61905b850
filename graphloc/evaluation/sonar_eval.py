"""How good the simulated sonar's features are, measured on a map and a set of poses.

Three figures, each on the same sweeps:

- both classifiers' confusion matrices (:func:`confusion_matrices`);
- the wall features' error against the true predicted lines ``h(z_W, x_true)``: its plain
  standard deviation and the maximum-likelihood fit (``graphloc.sensing.calibration``), beside the
  configured ``σφ, σr`` the estimators assume;
- the time to simulate one sweep and extract its features (median, p90, p99).

Pure: returns data. ``tools/sonar_report.py`` and ``tools/bench_sonar.py`` print it.
"""

from __future__ import annotations

import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.config import SonarConfig
from graphloc.measurements import FeatureKind, StepData
from graphloc.sensing.calibration import NoiseFit, fit_wall_noise, wall_residuals
from graphloc.sensing.classify import eq7_is_corner, profile_is_corner
from graphloc.sensing.features import extract_features
from graphloc.sensing.sonar import simulate_scan

__all__ = [
    "SonarEvaluation",
    "SonarTiming",
    "confusion_matrices",
    "evaluate_sonar",
    "time_sonar",
]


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


def confusion_matrices(
    extractions: Iterable[Any], config: SonarConfig | None = None
) -> dict[str, dict[str, Any]]:
    """Both classifiers' confusion matrices over the same extracted features.

    Parameters
    ----------
    extractions
        ``graphloc.sensing.features.Extraction`` objects (each carries, per feature, the eq. 7
        ``N``, the profile likelihood ratio and the ground-truth class), or simulated
        ``graphloc.sensing.scan.Scan`` objects, extracted here with ``config``. Features of
        spurious echoes (no ground truth) are left out.
    config
        Needed only when scans are given.

    Returns
    -------
    dict
        ``{"eq7": m, "profile": m}`` with ``m = {"matrix": [[ww, wc], [cw, cc]],
        "wall_correct": rate, "corner_correct": rate, "n_walls": int, "n_corners": int}``;
        rows are the true class (wall, corner), columns the assigned class.
    """
    truth: list[np.ndarray] = []
    eq7: list[np.ndarray] = []
    prof: list[np.ndarray] = []
    for ex in extractions:
        if not hasattr(ex, "features"):  # a raw scan
            if config is None:
                raise TypeError("confusion_matrices needs the SonarConfig to extract scans")
            ex = extract_features(ex, config)
        tk = np.array(
            [
                -1 if f.true_kind is None else int(f.true_kind == FeatureKind.CORNER)
                for f in ex.features
            ],
            dtype=int,
        )
        truth.append(tk)
        eq7.append(eq7_is_corner(ex.eq7_n))
        prof.append(profile_is_corner(ex.profile_llr))
    t = np.concatenate(truth) if truth else np.zeros(0, dtype=int)
    result: dict[str, dict[str, Any]] = {}
    for name, pred_list in (("eq7", eq7), ("profile", prof)):
        p = np.concatenate(pred_list).astype(int) if pred_list else np.zeros(0, dtype=int)
        known = t >= 0
        m = np.zeros((2, 2), dtype=int)
        np.add.at(m, (t[known], p[known]), 1)
        n_w, n_c = int(m[0].sum()), int(m[1].sum())
        result[name] = {
            "matrix": m.tolist(),
            "wall_correct": float(m[0, 0] / n_w) if n_w else float("nan"),
            "corner_correct": float(m[1, 1] / n_c) if n_c else float("nan"),
            "n_walls": n_w,
            "n_corners": n_c,
        }
    return result
