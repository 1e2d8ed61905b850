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

Corners apart. A corner feature is a robot-frame point ``q = r [cos φ, sin φ]`` whose
covariance is ``G diag(σφ², σr²) Gᵀ`` (``G`` the polar Jacobian). Its polar residuals
against the map corner ``p`` seen from the true pose, ``[φ(q) − φ(R(θ)ᵀ(p − t)),
|q| − |p − t|]``, are exactly the whitened components of that covariance to first order
(the Jacobian's determinant ``r`` does not depend on σ), so the same EM fits ``σφ, σr``
of corners from them (:func:`corner_residuals`).

:func:`calibrate` does both over simulated runs with truth
(:func:`graphloc.sensing.log_calibration.calibrate_logs` over run logs with truth); a
scenario's
``[estimators] sonar_noise`` gives the result to the estimators
(:func:`graphloc.sensing.simulation.with_noise_model`).

Logs. :func:`save_feature_log` / :func:`load_feature_log` keep the features of a run with
the true (hand-measured, in the paper) pose of each stop in one ``.npz`` file: arrays
``step`` (k,), ``pose`` (k, 3), ``kind`` (k,, 0 wall, 1 corner), ``z`` (k, 2),
``covariance`` (k, 2, 2), one row per feature, so that real logs can be calibrated too.
"""

from __future__ import annotations

import io
import math
import zipfile
from collections.abc import Iterable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from factors import predict_lines, wrap_angle
from graphloc.atomic import write_bytes
from graphloc.errors import GraphlocError
from graphloc.measurements import Feature, FeatureKind, StepData
from graphloc.world.sonar_noise import KindNoise, sonar_noise_document

__all__ = [
    "NoiseFit",
    "SonarCalibration",
    "calibrate",
    "corner_residuals",
    "fit_runs",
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
        out.append(_nearest_inside(e_phi, e_r, window_bearing_rad, window_range_m))
    return np.concatenate(out) if out else np.zeros((0, 2))


def corner_residuals(
    steps: Iterable[Any],
    world_map: Any,
    max_range_m: float,
    *,
    window_bearing_rad: float = math.radians(20.0),
    window_range_m: float = 0.3,
) -> np.ndarray:
    """Polar residuals of logged corner features against the map's corners, true poses.

    Parameters
    ----------
    steps
        Logged steps with ``pose_true`` and ``features``; steps without a true pose are
        skipped.
    world_map
        The map (its visible concave corners are the candidates).
    max_range_m
        Range within which map corners are candidates, metres.
    window_bearing_rad, window_range_m
        Half-widths of the association window (as :func:`wall_residuals`).

    Returns
    -------
    numpy.ndarray
        ``(k, 2)`` residuals ``[e_φ_rad, e_r_m]``: measured minus predicted bearing
        (wrapped) and range of the associated corner features, sensor frame.
    """
    out: list[np.ndarray] = []
    for step in steps:
        pose = step.pose_true
        corners = [f for f in step.features if f.kind == FeatureKind.CORNER]
        if pose is None or not corners:
            continue
        visible = world_map.visible_corners(np.asarray(pose[:2]), max_range_m + window_range_m)
        if visible.shape[0] == 0:
            continue
        c, s = math.cos(float(pose[2])), math.sin(float(pose[2]))
        d = world_map.corner_points[visible] - np.asarray(pose[:2], dtype=float)
        q_pred = np.column_stack((c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1]))
        q = np.array([f.z for f in corners])  # (k, 2) robot frame
        e_phi = wrap_angle(
            np.arctan2(q[:, 1], q[:, 0])[:, None] - np.arctan2(q_pred[:, 1], q_pred[:, 0])[None]
        )
        e_r = np.hypot(q[:, 0], q[:, 1])[:, None] - np.hypot(q_pred[:, 0], q_pred[:, 1])[None]
        out.append(_nearest_inside(e_phi, e_r, window_bearing_rad, window_range_m))
    return np.concatenate(out) if out else np.zeros((0, 2))


def _nearest_inside(
    e_phi: np.ndarray, e_r: np.ndarray, window_bearing_rad: float, window_range_m: float
) -> np.ndarray:
    """Each feature's residual to its nearest candidate, for those inside the window."""
    d = (e_phi / window_bearing_rad) ** 2 + (e_r / window_range_m) ** 2
    best = np.argmin(d, axis=1)
    rows = np.arange(e_phi.shape[0])
    inside = (np.abs(e_phi[rows, best]) <= window_bearing_rad) & (
        np.abs(e_r[rows, best]) <= window_range_m
    )
    return np.column_stack((e_phi[rows, best], e_r[rows, best]))[inside]


def fit_wall_noise(
    residuals: np.ndarray,
    *,
    window_bearing_rad: float = math.radians(20.0),
    window_range_m: float = 0.3,
    max_iterations: int = 200,
    tolerance: float = 1e-10,
    kind: str = "wall",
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
    kind
        What the residuals are of (``"wall"``, or ``"corner"`` for
        :func:`corner_residuals`), for the error message.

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
            f"needs at least 10 associated {kind} features, got {k}", field="features"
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


@dataclass(frozen=True)
class SonarCalibration:
    """The ML sonar noise of a scenario's simulated runs, walls and corners apart.

    Attributes
    ----------
    walls, corners
        The fits.
    scenario
        The scenario's name.
    trials, first_seed
        Runs simulated (seeds ``first_seed, first_seed + 1, ...``).
    n_stops
        Stops with a true pose the residuals came from.
    """

    walls: NoiseFit
    corners: NoiseFit
    scenario: str
    trials: int
    first_seed: int
    n_stops: int

    def kinds(self) -> tuple[KindNoise, KindNoise]:
        """The two fits as a calibration file's ``[walls]`` and ``[corners]``."""
        return tuple(  # type: ignore[return-value]
            KindNoise(
                sigma_phi_deg=round(fit.sigma_bearing_deg, 6),
                sigma_r_m=round(fit.sigma_range_m, 8),
                n=fit.n_residuals,
                outlier_fraction=round(min(fit.outlier_fraction, 0.5), 6),
            )
            for fit in (self.walls, self.corners)
        )

    def to_dict(self) -> dict[str, Any]:
        """The calibration file's contents (``schema_version = 1``)."""
        walls, corners = self.kinds()
        return sonar_noise_document(
            walls, corners, scenario=self.scenario, trials=self.trials, first_seed=self.first_seed
        )

    def write(self, path: str | Path) -> Path:
        """Write the calibration file (TOML) atomically; a scenario's ``sonar_noise`` reads it."""
        import tomli_w

        return write_bytes(path, tomli_w.dumps(self.to_dict()).encode())


def calibrate(scenario: Any, trials: int = 10, first_seed: int | None = None) -> SonarCalibration:
    """Fit σφ, σr of walls and of corners by ML from simulated runs with truth (paper §2.3).

    Parameters
    ----------
    scenario
        A ``graphloc.world.scenario.Scenario``; its ``[sonar]`` is the simulated sensor.
    trials
        Runs to simulate, >= 1.
    first_seed
        Seed of the first run (default: the scenario's).

    Returns
    -------
    SonarCalibration

    Raises
    ------
    GraphlocError
        When fewer than 10 features of a kind could be associated with the truth.
    """
    from graphloc.sensing.simulation import simulate_run  # the sonar stack loads on use

    first = int(scenario.seed if first_seed is None else first_seed)
    steps: list[StepData] = []
    for i in range(trials):
        steps.extend(simulate_run(scenario, seed=first + i).steps)
    walls, corners = fit_runs([(steps, scenario.world_map, scenario.sonar.max_range_m)])
    return SonarCalibration(
        walls=walls,
        corners=corners,
        scenario=scenario.name,
        trials=trials,
        first_seed=first,
        n_stops=sum(1 for s in steps if s.pose_true is not None),
    )


def fit_runs(runs: Iterable[tuple[Sequence[Any], Any, float]]) -> tuple[NoiseFit, NoiseFit]:
    """Fit walls and corners apart over runs, each against its own map.

    Parameters
    ----------
    runs
        ``(steps, world_map, max_range_m)`` per run: steps with ``pose_true``, the map
        they were taken in, the sonar's maximum range (metres). The residuals of all runs
        are pooled, in order, into one fit per kind.

    Returns
    -------
    walls, corners : NoiseFit

    Raises
    ------
    GraphlocError
        When fewer than 10 features of a kind could be associated with the truth.
    """
    runs = list(runs)
    fits = []
    for residuals, kind in ((wall_residuals, "wall"), (corner_residuals, "corner")):
        parts = [residuals(steps, world_map, r_max) for steps, world_map, r_max in runs]
        fits.append(fit_wall_noise(np.concatenate(parts) if parts else np.zeros((0, 2)), kind=kind))
    return fits[0], fits[1]
