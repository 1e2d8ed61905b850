r"""Maximum-likelihood calibration of the sonar's wall-feature noise (paper §2.3).

The source paper fitted ``σφ`` and ``σr`` of ``R = diag(σφ², σr²)`` (its eq. 11) offline
by maximum likelihood over features logged during a run with known poses. Here:

1. **Residuals.** For each wall feature ``z = [φ, r]`` of a step with a known pose
   ``x``, the walls visible from ``x`` give predicted lines ``h(z_W, x)``
   (``factors.predict_lines``); the feature is associated with the nearest one inside a
   window ``|e_φ| ≤ W_φ, |e_r| ≤ W_r`` (``e = z − h``, angle wrapped), distance
   ``(e_φ/W_φ)² + (e_r/W_r)²``. Features with no line inside the window are dropped.
2. **Likelihood.** Residuals are a mixture: with probability ``1 − ε`` the sensor model
   ``N(0, diag(σφ², σr²))``, with probability ``ε`` an outlier spread uniformly over the
   window (a misassociation, a region cut short by a nearer echo). The ML estimate of
   ``(σφ, σr, ε)`` is found by expectation–maximisation: responsibilities
   ``w_i = (1−ε) N_i / ((1−ε) N_i + ε / (4 W_φ W_r))``, then
   ``σφ² = Σ w_i e_φ,i² / Σ w_i``, ``σr² = Σ w_i e_r,i² / Σ w_i``, ``ε = 1 − mean(w)``.
   Without outliers this is the plain ML estimate ``σ² = mean(e²)``.

Logs. :func:`save_feature_log` / :func:`load_feature_log` keep the features of a run with
the true (hand-measured, in the paper) pose of each stop in one ``.npz`` file: arrays
``step`` (k,), ``pose`` (k, 3), ``kind`` (k,, 0 wall, 1 corner), ``z`` (k, 2),
``covariance`` (k, 2, 2), one row per feature, so that real logs can be calibrated too.
"""

from __future__ import annotations

import io
import math
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from factors import predict_lines, wrap_angle
from graphloc.atomic import write_bytes
from graphloc.errors import GraphlocError
from graphloc.measurements import Feature, FeatureKind, StepData

__all__ = [
    "NoiseFit",
    "fit_wall_noise",
    "load_feature_log",
    "save_feature_log",
    "wall_residuals",
]

_LOG_SHAPES = {"step": (), "pose": (3,), "kind": (), "z": (2,), "covariance": (2, 2)}


@dataclass(frozen=True)
class NoiseFit:
    """The fitted wall-feature noise.

    Attributes
    ----------
    sigma_bearing_rad, sigma_range_m
        ML standard deviations of ``φ`` and ``r``.
    outlier_fraction
        Fitted share ``ε`` of residuals explained by the uniform outlier component.
    n_residuals
        Residuals used (associated features).
    n_iterations
        EM iterations run.
    """

    sigma_bearing_rad: float
    sigma_range_m: float
    outlier_fraction: float
    n_residuals: int
    n_iterations: int

    @property
    def sigma_bearing_deg(self) -> float:
        """σφ in degrees."""
        return math.degrees(self.sigma_bearing_rad)


def wall_residuals(
    steps: Iterable[Any],
    world_map: Any,
    max_range_m: float,
    *,
    window_bearing_rad: float = math.radians(20.0),
    window_range_m: float = 0.3,
) -> np.ndarray:
    """Residuals ``z − h(z_W, x_true)`` of logged wall features against the map.

    Parameters
    ----------
    steps
        Logged steps (``graphloc.measurements.StepData``) with ``pose_true`` and
        ``features``; steps without a true pose are skipped.
    world_map
        The map (``graphloc.world.linemap.LineMap``).
    max_range_m
        Range within which map walls are candidates (the sonar's maximum range).
    window_bearing_rad, window_range_m
        Half-widths of the association window.

    Returns
    -------
    numpy.ndarray
        ``(k, 2)`` residuals ``[e_φ_rad, e_r_m]`` of the associated wall features.
    """
    out: list[np.ndarray] = []
    for step in steps:
        pose = step.pose_true
        if pose is None:
            continue
        walls = [f for f in step.features if f.kind == FeatureKind.WALL]
        if not walls:
            continue
        visible = world_map.visible_walls(np.asarray(pose[:2]), max_range_m + window_range_m)
        if visible.shape[0] == 0:
            continue
        h, _, _ = predict_lines(
            float(pose[0]), float(pose[1]), float(pose[2]), world_map.lines[visible]
        )
        z = np.array([f.z for f in walls])  # (k, 2)
        e_phi = wrap_angle(z[:, None, 0] - h[None, :, 0])
        e_r = z[:, None, 1] - h[None, :, 1]
        d = (e_phi / window_bearing_rad) ** 2 + (e_r / window_range_m) ** 2
        best = np.argmin(d, axis=1)
        rows = np.arange(z.shape[0])
        inside = (np.abs(e_phi[rows, best]) <= window_bearing_rad) & (
            np.abs(e_r[rows, best]) <= window_range_m
        )
        out.append(np.column_stack((e_phi[rows, best], e_r[rows, best]))[inside])
    return np.concatenate(out) if out else np.zeros((0, 2))


def fit_wall_noise(
    residuals: np.ndarray,
    *,
    window_bearing_rad: float = math.radians(20.0),
    window_range_m: float = 0.3,
    max_iterations: int = 200,
    tolerance: float = 1e-10,
) -> NoiseFit:
    """Maximum-likelihood ``σφ, σr`` (and outlier share) from wall-feature residuals.

    Parameters
    ----------
    residuals
        ``(k, 2)`` residuals ``[e_φ_rad, e_r_m]`` (:func:`wall_residuals`).
    window_bearing_rad, window_range_m
        The association window the residuals were taken in (support of the outliers).
    max_iterations, tolerance
        EM stopping rule (relative change of both σ²).

    Returns
    -------
    NoiseFit

    Raises
    ------
    GraphlocError
        With fewer than 10 residuals (nothing to calibrate from).
    """
    e = np.asarray(residuals, dtype=float).reshape(-1, 2)
    k = e.shape[0]
    if k < 10:
        raise GraphlocError(
            f"needs at least 10 associated wall features, got {k}", field="features"
        )
    e2 = e * e
    var = np.median(e2, axis=0) / 0.4549  # robust start: median of χ²₁ is 0.4549
    var = np.maximum(var, 1e-12)
    eps = 0.05
    density_out = 1.0 / (4.0 * window_bearing_rad * window_range_m)
    n_iter = 0
    while n_iter < max_iterations:
        n_iter += 1
        log_in = -0.5 * (e2[:, 0] / var[0] + e2[:, 1] / var[1]) - 0.5 * np.log(
            (2.0 * math.pi) ** 2 * var[0] * var[1]
        )
        p_in = (1.0 - eps) * np.exp(log_in)
        w = p_in / (p_in + eps * density_out)
        sw = float(np.sum(w))
        new_var = np.maximum((w @ e2) / sw, 1e-12)
        eps = min(max(1.0 - sw / k, 1e-9), 0.5)
        done = np.all(np.abs(new_var - var) <= tolerance * var)
        var = new_var
        if done:
            break
    return NoiseFit(
        sigma_bearing_rad=float(math.sqrt(var[0])),
        sigma_range_m=float(math.sqrt(var[1])),
        outlier_fraction=float(eps),
        n_residuals=k,
        n_iterations=n_iter,
    )


def save_feature_log(path: str | Path, steps: Iterable[Any]) -> Path:
    """Write the features of logged steps with their true poses to ``path`` (``.npz``).

    Steps without a true pose are skipped; steps are numbered by their position in
    ``steps``. The file is written atomically.
    """
    rows: dict[str, list[Any]] = {name: [] for name in _LOG_SHAPES}
    # Rows are keyed by the step's position in ``steps`` (several runs may be logged one
    # after another, their own step indices restarting at 0).
    for number, step in enumerate(steps):
        if step.pose_true is None:
            continue
        for f in step.features:
            rows["step"].append(number)
            rows["pose"].append(np.asarray(step.pose_true, dtype=float))
            rows["kind"].append(int(f.kind == FeatureKind.CORNER))
            rows["z"].append(np.asarray(f.z, dtype=float))
            rows["covariance"].append(np.asarray(f.covariance, dtype=float))
    arrays = {
        name: np.array(values, dtype=float if name not in ("step", "kind") else int).reshape(
            (len(values), *shape)
        )
        for (name, values), shape in zip(rows.items(), _LOG_SHAPES.values(), strict=True)
    }
    buf = io.BytesIO()
    np.savez(buf, **arrays)
    return write_bytes(path, buf.getvalue())


def load_feature_log(path: str | Path) -> list[StepData]:
    """Read a feature log written by :func:`save_feature_log` back into steps.

    Raises
    ------
    GraphlocError
        Naming the file, and the array at fault: unreadable or not an ``.npz``, a missing
        array, a wrong shape, a non-finite value, a kind other than 0 or 1.
    """
    try:
        with np.load(path, allow_pickle=False) as data:
            arrays = {name: data[name] for name in data.files}
    except FileNotFoundError:
        raise GraphlocError("no such file", path=path) from None
    except (OSError, ValueError, zipfile.BadZipFile) as err:
        raise GraphlocError(f"not a feature log (.npz): {err}", path=path) from None
    k = None
    for name, shape in _LOG_SHAPES.items():
        if name not in arrays:
            raise GraphlocError("missing array", path=path, field=name)
        a = arrays[name]
        if k is None:
            k = a.shape[0] if a.ndim else -1
        if a.shape != (k, *shape):
            raise GraphlocError(
                f"must have shape {(k, *shape)}, got {a.shape}", path=path, field=name
            )
        if not np.all(np.isfinite(a)):
            i = int(np.flatnonzero(~np.isfinite(a.reshape(k, -1)).all(axis=1))[0])
            raise GraphlocError("must be finite", path=path, field=f"{name}[{i}]")
    bad = ~np.isin(arrays["kind"], (0, 1))
    if np.any(bad):
        raise GraphlocError(
            "must be 0 (wall) or 1 (corner)",
            path=path,
            field=f"kind[{int(np.flatnonzero(bad)[0])}]",
        )
    steps: list[StepData] = []
    order = np.argsort(arrays["step"], kind="stable")
    for idx in np.split(order, np.flatnonzero(np.diff(arrays["step"][order])) + 1):
        if idx.shape[0] == 0:
            continue
        feats = tuple(
            Feature(
                kind=FeatureKind.CORNER if arrays["kind"][i] else FeatureKind.WALL,
                z=arrays["z"][i].copy(),
                covariance=arrays["covariance"][i].copy(),
            )
            for i in idx
        )
        steps.append(StepData(int(arrays["step"][idx[0]]), None, feats, arrays["pose"][idx[0]]))
    return steps
