r"""Accuracy and consistency metrics of an estimated trajectory against the truth.

Pure functions on arrays: poses are ``(n, 3)`` arrays ``[x_m, y_m, theta_rad]`` in the
world frame, covariances ``(n, 3, 3)`` in GTSAM's Pose2 *body* tangent (the frame
``ISAM2.marginalCovariance`` and every graphloc estimator report).

End error (the paper's Table 1), per component, absolute, heading wrapped to (−π, π]:

.. math:: ε_x = |x̂_n − x_n|,\quad ε_y = |ŷ_n − y_n|,\quad ε_θ = |\mathrm{wrap}(θ̂_n − θ_n)|

Absolute trajectory error, RMSE of the position over all poses, *without* alignment
(the map fixes the frame, so aligning would hide a real offset):

.. math:: \mathrm{ATE} = \sqrt{\tfrac1n \sum_k \lVert p̂_k − p_k \rVert^2}

Pose NEES, with the error in the tangent of the estimate (so it matches the body-tangent
covariance):

.. math:: e_k = \hat x_k.\mathrm{localCoordinates}(x_k),\qquad
          ε_k = e_kᵀ P_k^{-1} e_k \sim χ²_3

NIS of an innovation ``ν`` with covariance ``S``: ``νᵀ S⁻¹ ν ∼ χ²_m``.

Error along and across the path (the paper's figures 2 and 3 show it growing along the
corridor): with ``u_k = [cos θ_k, sin θ_k]`` the true heading (a differential drive moves
along it) and ``n_k = [−sin θ_k, cos θ_k]`` its left normal, the position error
``e_k = p̂_k − p_k`` splits into ``e_k · u_k`` (along, positive ahead) and ``e_k · n_k``
(across, positive to the left). Their standard deviations are ``sqrt(uᵀ Σ_W u)`` and
``sqrt(nᵀ Σ_W n)``, ``Σ_W = R(θ̂) Σ_B R(θ̂)ᵀ`` the position covariance in the world.
The distance travelled is the length of the true path up to the step.

χ² band: the mean of ``N`` independent χ²_d values, times ``N``, is χ²_{N·d}; the
two-sided 95 % band of the mean is ``[χ²_{N·d}(0.025), χ²_{N·d}(0.975)] / N``
(3 dof, 100 trials: [2.54, 3.50]).
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from factors import wrap_angle

__all__ = [
    "EndError",
    "PathFrameErrors",
    "TimingStats",
    "ate_rmse",
    "chi2_band",
    "end_error",
    "heading_errors",
    "nees",
    "nis",
    "path_frame_errors",
    "pose_errors_tangent",
    "position_errors",
    "timing_stats",
]


@dataclass(frozen=True)
class EndError:
    """Absolute error of the last pose, world frame: metres, metres, radians."""

    x_m: float
    y_m: float
    theta_rad: float


@dataclass(frozen=True)
class PathFrameErrors:
    """Position errors along and across the true path, and their standard deviations.

    Attributes
    ----------
    distance_m
        ``(n,)`` length of the true path up to each step, metres.
    along_m, across_m
        ``(n,)`` the error ahead along the true heading, and to its left, metres.
    sigma_along_m, sigma_across_m
        ``(n,)`` the estimator's standard deviations in those directions, metres.
    """

    distance_m: np.ndarray
    along_m: np.ndarray
    across_m: np.ndarray
    sigma_along_m: np.ndarray
    sigma_across_m: np.ndarray


@dataclass(frozen=True)
class TimingStats:
    """Summary of per-step wall times, in milliseconds."""

    median_ms: float
    p99_ms: float
    mean_ms: float
    max_ms: float


def _poses(a: np.ndarray, name: str) -> np.ndarray:
    arr = np.asarray(a, dtype=float)
    if arr.ndim == 1:
        arr = arr[None, :]
    if arr.ndim != 2 or arr.shape[1] != 3:
        raise ValueError(f"{name} must have shape (n, 3), got {arr.shape}")
    return arr


def _same_length(est: np.ndarray, true: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    e, t = _poses(est, "poses_est"), _poses(true, "poses_true")
    if e.shape != t.shape:
        raise ValueError(f"pose arrays differ in shape: {e.shape} vs {t.shape}")
    return e, t


def end_error(poses_est: np.ndarray, poses_true: np.ndarray) -> EndError:
    """Absolute error of the last pose (the paper's εx, εy, εθ).

    Parameters
    ----------
    poses_est, poses_true
        ``(n, 3)`` world poses, or a single ``(3,)`` pose each.
    """
    e, t = _same_length(poses_est, poses_true)
    d = e[-1] - t[-1]
    return EndError(
        x_m=float(abs(d[0])), y_m=float(abs(d[1])), theta_rad=float(abs(wrap_angle(d[2])))
    )


def position_errors(poses_est: np.ndarray, poses_true: np.ndarray) -> np.ndarray:
    """Per-step Euclidean position error ``‖p̂_k − p_k‖``, metres, shape ``(n,)``."""
    e, t = _same_length(poses_est, poses_true)
    return np.hypot(e[:, 0] - t[:, 0], e[:, 1] - t[:, 1])


def heading_errors(poses_est: np.ndarray, poses_true: np.ndarray) -> np.ndarray:
    """Per-step absolute heading error ``|wrap(θ̂_k − θ_k)|``, radians, shape ``(n,)``."""
    e, t = _same_length(poses_est, poses_true)
    return np.abs(wrap_angle(e[:, 2] - t[:, 2]))


def path_frame_errors(
    poses_est: np.ndarray, covariances: np.ndarray, poses_true: np.ndarray
) -> PathFrameErrors:
    """Position error along and across the true path, with its standard deviations.

    Parameters
    ----------
    poses_est, poses_true
        ``(n, 3)`` world poses ``[x_m, y_m, θ_rad]``.
    covariances
        ``(n, 3, 3)`` the estimates' covariances, Pose2 body tangent.
    """
    e, t = _same_length(poses_est, poses_true)
    cov = np.asarray(covariances, dtype=float).reshape(-1, 3, 3)[:, :2, :2]
    err = e[:, :2] - t[:, :2]
    u = np.stack([np.cos(t[:, 2]), np.sin(t[:, 2])], axis=1)
    n = np.stack([-u[:, 1], u[:, 0]], axis=1)
    c, s = np.cos(e[:, 2]), np.sin(e[:, 2])
    rot = np.stack([np.stack([c, -s], axis=1), np.stack([s, c], axis=1)], axis=1)
    sigma_w = rot @ cov @ rot.transpose(0, 2, 1)

    def spread(d: np.ndarray) -> np.ndarray:
        return np.sqrt(np.clip(np.einsum("ki,kij,kj->k", d, sigma_w, d), 0.0, None))

    step = np.hypot(*np.diff(t[:, :2], axis=0).T)
    return PathFrameErrors(
        distance_m=np.concatenate([[0.0], np.cumsum(step)]),
        along_m=np.einsum("ki,ki->k", err, u),
        across_m=np.einsum("ki,ki->k", err, n),
        sigma_along_m=spread(u),
        sigma_across_m=spread(n),
    )


def ate_rmse(poses_est: np.ndarray, poses_true: np.ndarray) -> float:
    """Absolute trajectory error: RMSE of the position over all poses, no alignment, metres."""
    err = position_errors(poses_est, poses_true)
    return float(np.sqrt(np.mean(err**2)))


def pose_errors_tangent(poses_est: np.ndarray, poses_true: np.ndarray) -> np.ndarray:
    """``x̂_k.localCoordinates(x_k)`` for every step: ``(n, 3)`` in the estimate's body tangent."""
    e, t = _same_length(poses_est, poses_true)
    out = np.empty_like(e)
    for k in range(len(e)):
        pe = gtsam.Pose2(e[k, 0], e[k, 1], e[k, 2])
        pt = gtsam.Pose2(t[k, 0], t[k, 1], t[k, 2])
        out[k] = pe.localCoordinates(pt)
    return out


def nees(poses_est: np.ndarray, covariances: np.ndarray, poses_true: np.ndarray) -> np.ndarray:
    """Pose NEES ``eᵀ P⁻¹ e`` per step (χ²_3 if the estimator is consistent).

    Parameters
    ----------
    poses_est, poses_true
        ``(n, 3)`` world poses.
    covariances
        ``(n, 3, 3)`` covariances of the estimates in the Pose2 body tangent.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` NEES values, dimensionless.
    """
    err = pose_errors_tangent(poses_est, poses_true)
    cov = np.asarray(covariances, dtype=float).reshape(len(err), 3, 3)
    sol = np.linalg.solve(cov, err[:, :, None])[:, :, 0]
    return np.einsum("ki,ki->k", err, sol)


def nis(innovation: np.ndarray, covariance: np.ndarray) -> float:
    """Normalized innovation squared ``νᵀ S⁻¹ ν`` (χ²_m for an m-vector innovation).

    The angle components of ``innovation`` must already be wrapped (``line_residual``).
    """
    v = np.asarray(innovation, dtype=float).reshape(-1)
    s = np.asarray(covariance, dtype=float).reshape(len(v), len(v))
    return float(v @ np.linalg.solve(s, v))


def chi2_band(dof: int, n: int, probability: float = 0.95) -> tuple[float, float]:
    """Two-sided band of the mean of ``n`` independent χ²_dof values.

    Parameters
    ----------
    dof
        Degrees of freedom of each value (3 for a Pose2 NEES, 2 for a line NIS).
    n
        How many values are averaged (Monte Carlo trials).
    probability
        Probability mass inside the band (0.95: the 2.5 % and 97.5 % quantiles).

    Returns
    -------
    (low, high)
        ``χ²_{n·dof}`` quantiles divided by ``n``.
    """
    if n < 1 or dof < 1:
        raise ValueError(f"need n >= 1 and dof >= 1, got n={n}, dof={dof}")
    from scipy import stats  # about 0.5 s to import: only the comparison needs it

    tail = (1.0 - probability) / 2.0
    total = n * dof
    return float(stats.chi2.ppf(tail, total) / n), float(stats.chi2.ppf(1.0 - tail, total) / n)


def timing_stats(elapsed_s: np.ndarray) -> TimingStats:
    """Median, 99th percentile, mean and maximum of per-step times given in seconds."""
    ms = np.asarray(elapsed_s, dtype=float).reshape(-1) * 1e3
    if ms.size == 0:
        return TimingStats(0.0, 0.0, 0.0, 0.0)
    return TimingStats(
        median_ms=float(np.median(ms)),
        p99_ms=float(np.percentile(ms, 99)),
        mean_ms=float(np.mean(ms)),
        max_ms=float(np.max(ms)),
    )
