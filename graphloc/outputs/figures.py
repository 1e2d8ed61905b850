"""PNG figures of a comparison, drawn with matplotlib's Agg backend (no display needed).

- ``paths_odometry.png``: the map, the true path and the dead-reckoning path with its 3σ
  position ellipses (the source paper's figure 2);
- ``paths_estimated.png``: the same with the line-based estimators (the paper's figure 3);
- ``error_vs_step.png``: position error against step per estimator, median over trials
  with the 5–95 % spread;
- ``nees_vs_step.png``: pose NEES against step (mean over trials) with the 95 % χ² band.

Ellipses come from body-tangent covariances rotated into the world
(:func:`graphloc.outputs.recording.covariance_ellipse_world`). Files are written atomically.
:func:`comparison_figures` draws all four from a comparison's summary and its trials'
records (the path figures from the first trial that kept its trajectories).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.atomic import atomic_path
from graphloc.evaluation.aggregation import per_step_values
from graphloc.evaluation.comparison_results import ComparisonSummary
from graphloc.outputs.scene import covariance_ellipse_world

__all__ = ["comparison_figures", "plot_errors", "plot_nees", "plot_paths"]

_COLORS = {
    "truth": "#28aa3c",
    "odometry": "#dc3c32",
    "ekf": "#f0a01e",
    "isam2": "#286ee6",
    "isam2_online": "#7fa8f0",
    "batch": "#9646c8",
    "fixed_lag": "#14b4be",
    "fixed_lag_online": "#7ad8de",
}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _save(fig: Any, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    _plt().close(fig)
    return path


def _draw_map(ax: Any, world_map: Any) -> None:
    starts = np.asarray(world_map.starts, float)
    ends = np.asarray(world_map.ends, float)
    for s, e in zip(starts, ends, strict=True):
        ax.plot([s[0], e[0]], [s[1], e[1]], color="0.25", lw=2.0, solid_capstyle="butt")


def plot_paths(
    path: str | Path,
    world_map: Any,
    poses_true: np.ndarray,
    estimates: Mapping[str, tuple[np.ndarray, np.ndarray]],
    title: str,
    ellipse_every: int = 4,
) -> Path:
    """The map with the true path and estimated paths, 3σ ellipses every few steps.

    Parameters
    ----------
    estimates
        ``name -> (poses (n, 3), covariances (n, 3, 3) body tangent)``.
    """
    plt = _plt()
    bounds = np.vstack([world_map.starts, world_map.ends])
    span = np.ptp(bounds, axis=0) + 1.0
    width = 12.0
    height = float(np.clip(width * span[1] / span[0] * 4.0, 2.5, 9.0))
    fig, ax = plt.subplots(figsize=(width, height))
    _draw_map(ax, world_map)
    t = np.asarray(poses_true, float)
    ax.plot(t[:, 0], t[:, 1], "-", color=_COLORS["truth"], lw=1.2, label="true path")
    for name, (poses, covs) in estimates.items():
        p = np.asarray(poses, float)
        color = _COLORS.get(name, None)
        ax.plot(p[:, 0], p[:, 1], ".-", ms=2.5, lw=0.8, color=color, label=name)
        for k in range(0, len(p), max(1, ellipse_every)):
            outline = covariance_ellipse_world(p[k], covs[k])
            ax.plot(outline[:, 0], outline[:, 1], lw=0.6, color=color, alpha=0.8)
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title + "  (ellipses: 3σ position)")
    ax.legend(loc="best", fontsize=8)
    ax.grid(alpha=0.3)
    return _save(fig, Path(path))


def plot_errors(
    path: str | Path, errors: Mapping[str, np.ndarray], title: str = "Position error"
) -> Path:
    """Position error against step: median over trials, shaded 5–95 % spread.

    Parameters
    ----------
    errors
        ``name -> (n_trials, n_steps)`` position errors in metres.
    """
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for name, e in errors.items():
        e = np.asarray(e, float)
        k = np.arange(e.shape[1])
        color = _COLORS.get(name)
        ax.plot(k, np.median(e, axis=0), lw=1.3, color=color, label=name)
        if e.shape[0] > 1:
            lo, hi = np.percentile(e, [5, 95], axis=0)
            ax.fill_between(k, lo, hi, color=color, alpha=0.15, lw=0)
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("position error [m]")
    ax.set_title(title)
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, Path(path))


def plot_nees(
    path: str | Path,
    nees_mean: Mapping[str, np.ndarray],
    band: Sequence[float],
    n_trials: int,
) -> Path:
    """Mean pose NEES over trials against step, with the 95 % χ² band of that mean."""
    plt = _plt()
    fig, ax = plt.subplots(figsize=(9, 4.5))
    for name, v in nees_mean.items():
        v = np.asarray(v, float)
        ax.plot(np.arange(len(v)), v, lw=1.2, color=_COLORS.get(name), label=name)
    ax.axhspan(band[0], band[1], color="0.6", alpha=0.25, label=f"95 % band, {n_trials} trials")
    ax.axhline(3.0, color="0.3", lw=0.8, ls="--")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("pose NEES (3 dof)")
    ax.set_title("Consistency: NEES against step")
    ax.legend(fontsize=8)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, Path(path))


def _path_figures(
    out_dir: Path, world_map: Any, scenario_name: str, trial: Mapping[str, Any]
) -> dict[str, Path]:
    """The paper's figures 2 and 3 from one trial's kept trajectories."""
    p = trial["paths"]
    truth = np.asarray(p["truth"], float)

    def est(name: str) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(p[name]["poses"], float), np.asarray(p[name]["covariances"], float)

    files: dict[str, Path] = {}
    seed = trial["seed"]
    if "odometry" in p:
        files["paths_odometry.png"] = plot_paths(
            out_dir / "paths_odometry.png",
            world_map,
            truth,
            {"odometry": est("odometry")},
            f"{scenario_name}: odometry only (seed {seed})",
        )
    line_based = {n: est(n) for n in ("ekf", "isam2") if n in p}
    if line_based:
        files["paths_estimated.png"] = plot_paths(
            out_dir / "paths_estimated.png",
            world_map,
            truth,
            line_based,
            f"{scenario_name}: line-based localization (seed {seed})",
        )
    return files


def comparison_figures(
    out_dir: str | Path,
    world_map: Any,
    summary: ComparisonSummary,
    trials: Sequence[Mapping[str, Any]],
) -> dict[str, Path]:
    """Write a comparison's figures into ``out_dir``; none without a finished trial.

    Parameters
    ----------
    out_dir
        The comparison's folder.
    world_map
        The scenario's map (world frame, metres).
    summary
        The comparison's figures over its trials.
    trials
        The finished trials' records, in trial order.

    Returns
    -------
    dict[str, Path]
        File name -> path, in the order the report embeds them.
    """
    out = Path(out_dir)
    if not trials or not summary.estimators:
        return {}
    with_paths = [t for t in trials if "paths" in t]
    files = _path_figures(out, world_map, summary.scenario, with_paths[0]) if with_paths else {}
    names = list(summary.estimators)
    files["error_vs_step.png"] = plot_errors(
        out / "error_vs_step.png",
        {n: per_step_values(trials, n, "position_error_m") for n in names},
        f"Position error, {len(trials)} trial(s)",
    )
    files["nees_vs_step.png"] = plot_nees(
        out / "nees_vs_step.png",
        {n: np.asarray(summary.estimators[n].nees.per_step_mean, float) for n in names},
        summary.estimators[names[0]].nees.band_95,
        len(trials),
    )
    return files
