"""PNG figures of a comparison, drawn with matplotlib's Agg backend (no display needed).

- ``paths_odometry.png``: an overview of the map, the true path and the dead-reckoning
  path with its 3σ position ellipses at true size (the source paper's figure 2);
- ``path_error_odometry.png``: its error along and across the path against the distance
  travelled, with the ±3σ band (what the paper's figure 2 shows growing);
- ``paths_estimated.png``: the overview with the line-based estimators, their error from
  the true path and their ellipses both exaggerated × :data:`~graphloc.outputs.scene.ELLIPSE_SCALE`
  (centimetres do not show on a map of tens of metres) (the paper's figure 3);
- ``path_error_estimated.png``: their error along and across the path with ±3σ bands;
- ``error_vs_step.png``: position error against step per estimator, median over trials
  with the 5–95 % spread;
- ``nees_vs_step.png``: pose NEES against step (mean over trials) with the 95 % χ² band.

Ellipses come from body-tangent covariances rotated into the world
(:func:`graphloc.outputs.scene.covariance_ellipse_world`); the along/across errors are
:func:`graphloc.evaluation.metrics.path_frame_errors`. Every legend names each line and
states the exaggeration. Files are written atomically. :func:`comparison_figures` draws
them from a comparison's summary and its trials' records (the path figures from the first
trial that kept its trajectories).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.atomic import atomic_path
from graphloc.evaluation.aggregation import per_step_values
from graphloc.evaluation.comparison_results import ComparisonSummary
from graphloc.evaluation.metrics import PathFrameErrors, path_frame_errors
from graphloc.outputs.scene import covariance_ellipse_world, ellipse_label, ellipse_scale

__all__ = [
    "comparison_figures",
    "plot_errors",
    "plot_nees",
    "plot_path_errors",
    "plot_paths",
]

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
# Text readable at 100 % zoom at the saved resolution.
_RC = {"font.size": 11, "axes.titlesize": 12, "legend.fontsize": 10}


def _plt() -> Any:
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    plt.rcParams.update(_RC)
    return plt


def _save(fig: Any, path: Path) -> Path:
    with atomic_path(path) as tmp:
        fig.savefig(tmp, format="png", dpi=100, bbox_inches="tight")
    _plt().close(fig)
    return path


def _draw_map(ax: Any, world_map: Any) -> None:
    starts = np.asarray(world_map.starts, float)
    ends = np.asarray(world_map.ends, float)
    for i, (s, e) in enumerate(zip(starts, ends, strict=True)):
        label = "map walls" if i == 0 else None
        ax.plot([s[0], e[0]], [s[1], e[1]], color="0.25", lw=1.5, label=label)


def plot_paths(
    path: str | Path,
    world_map: Any,
    poses_true: np.ndarray,
    estimates: Mapping[str, tuple[np.ndarray, np.ndarray]],
    title: str,
    ellipse_every: int = 4,
) -> Path:
    """Overview: the map, the true path, estimated paths and 3σ ellipses every few steps.

    The error of a line-based estimator from the true path and its ellipses are both
    drawn × :func:`~graphloc.outputs.scene.ellipse_scale` (dead reckoning's at true
    size), so their relation is kept; the legend says so.

    Parameters
    ----------
    estimates
        ``name -> (poses (n, 3), covariances (n, 3, 3) body tangent)``.
    """
    plt = _plt()
    lo = np.minimum(np.min(world_map.starts, 0), np.min(world_map.ends, 0))
    hi = np.maximum(np.max(world_map.starts, 0), np.max(world_map.ends, 0))
    span = hi - lo + 1.0
    # Equal axes: the figure takes the map's shape, within readable limits.
    long_side = 10.0
    w, h = (
        (long_side, long_side * span[1] / span[0])
        if span[0] >= span[1]
        else (long_side * span[0] / span[1], long_side)
    )
    # The legend goes beside the axes: 4 inches for it.
    fig, ax = plt.subplots(figsize=(float(np.clip(w, 3, 10)) + 4, float(np.clip(h, 4.5, 10))))
    _draw_map(ax, world_map)
    t = np.asarray(poses_true, float)
    ax.plot(t[:, 0], t[:, 1], "-", color=_COLORS["truth"], lw=1.2, label="true path")
    for name, (poses, covs) in estimates.items():
        k_s = ellipse_scale(name)
        p = np.asarray(poses, float).copy()
        p[:, :2] = t[:, :2] + k_s * (p[:, :2] - t[:, :2])
        color = _COLORS.get(name)
        what = "path" if k_s == 1.0 else f"path, error × {k_s:g}"
        ax.plot(p[:, 0], p[:, 1], ".-", ms=2.5, lw=0.9, color=color, label=f"{name} {what}")
        for j, k in enumerate(range(0, len(p), max(1, ellipse_every))):
            outline = covariance_ellipse_world(p[k], covs[k], scale=k_s)
            label = f"{name} position ellipse, {ellipse_label(name)}" if j == 0 else None
            ax.plot(outline[:, 0], outline[:, 1], lw=0.7, color=color, alpha=0.8, label=label)
    ax.set_aspect("equal", adjustable="box")
    ax.set_xlabel("x [m]")
    ax.set_ylabel("y [m]")
    ax.set_title(title)
    ax.legend(loc="upper left", bbox_to_anchor=(1.02, 1.0), framealpha=0.9)
    ax.grid(alpha=0.3)
    return _save(fig, Path(path))


def plot_path_errors(
    path: str | Path,
    errors: Mapping[str, PathFrameErrors],
    title: str,
) -> Path:
    """Error along and across the true path against the distance travelled, ±3σ bands.

    Centimetres when every error and band is under half a metre, else metres.

    Parameters
    ----------
    errors
        ``name -> PathFrameErrors`` (:func:`~graphloc.evaluation.metrics.path_frame_errors`).
    """
    plt = _plt()
    biggest = max(
        float(
            np.max(
                np.abs(
                    np.concatenate(
                        [e.along_m, e.across_m, 3 * e.sigma_along_m, 3 * e.sigma_across_m]
                    )
                )
            )
        )
        for e in errors.values()
    )
    scale, unit = (100.0, "cm") if biggest < 0.5 else (1.0, "m")
    fig, axes = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    parts = (("along", "along the path (+ ahead)"), ("across", "across the path (+ left)"))
    for ax, (key, what) in zip(axes, parts, strict=True):
        for name, e in errors.items():
            color = _COLORS.get(name)
            value = scale * getattr(e, f"{key}_m")
            band = 3 * scale * getattr(e, f"sigma_{key}_m")
            ax.plot(e.distance_m, value, lw=1.3, color=color, label=f"{name} error")
            ax.fill_between(
                e.distance_m, -band, band, color=color, alpha=0.15, lw=0, label=f"{name} ±3σ"
            )
        ax.axhline(0.0, color="0.3", lw=0.8)
        ax.set_ylabel(f"error {what} [{unit}]")
        ax.grid(alpha=0.3)
    axes[0].set_title(title)
    axes[0].legend(loc="upper left", ncol=2, framealpha=0.9)
    axes[1].set_xlabel("distance travelled [m]")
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
        ax.plot(k, np.median(e, axis=0), lw=1.3, color=color, label=f"{name} median")
        if e.shape[0] > 1:
            lo, hi = np.percentile(e, [5, 95], axis=0)
            ax.fill_between(k, lo, hi, color=color, alpha=0.15, lw=0, label=f"{name} 5–95 %")
    ax.set_yscale("log")
    ax.set_xlabel("step (stop number)")
    ax.set_ylabel("position error [m]")
    ax.set_title(title)
    ax.legend(framealpha=0.9)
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
    ax.axhline(3.0, color="0.3", lw=0.8, ls="--", label="expected value 3")
    ax.set_yscale("log")
    ax.set_xlabel("step")
    ax.set_ylabel("pose NEES (3 dof, dimensionless)")
    ax.set_title("Consistency: NEES against step")
    ax.legend(framealpha=0.9)
    ax.grid(alpha=0.3, which="both")
    return _save(fig, Path(path))


def _path_figures(
    out_dir: Path, world_map: Any, scenario_name: str, trial: Mapping[str, Any]
) -> dict[str, Path]:
    """The paper's figures 2 and 3 from one trial's kept trajectories, and their errors."""
    p = trial["paths"]
    truth = np.asarray(p["truth"], float)

    def est(name: str) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(p[name]["poses"], float), np.asarray(p[name]["covariances"], float)

    files: dict[str, Path] = {}
    seed = trial["seed"]
    groups = (
        ("odometry", ("odometry",), "odometry only"),
        ("estimated", ("ekf", "isam2"), "line-based localization"),
    )
    for suffix, names, what in groups:
        chosen = {n: est(n) for n in names if n in p}
        if not chosen:
            continue
        name = f"paths_{suffix}.png"
        files[name] = plot_paths(
            out_dir / name, world_map, truth, chosen, f"{scenario_name}: {what} (seed {seed})"
        )
        name = f"path_error_{suffix}.png"
        files[name] = plot_path_errors(
            out_dir / name,
            {n: path_frame_errors(poses, covs, truth) for n, (poses, covs) in chosen.items()},
            f"{scenario_name}: {what}, error against the distance travelled (seed {seed})",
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
