"""One estimator's output over a whole run: what :func:`graphloc.localize` returns.

Poses are ``(n, 3)`` arrays ``[x_m, y_m, θ_rad]`` in the world frame, one row per step;
covariances are ``(n, 3, 3)`` in GTSAM's Pose2 body tangent ``[dx_body, dy_body, dθ]``
(rotate by ``blockdiag(R(θ), 1)`` for a world-frame covariance). ``online_*`` are the
causal estimates each ``step`` returned; ``poses`` / ``covariances`` the final
trajectory (``finish``), which for the smoothers is smoothed and for the filters equals
the online one.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

__all__ = ["GlobalStart", "Localization"]


@dataclass(frozen=True, eq=False)
class GlobalStart:
    """How an estimator that started without a pose found it (and found it again).

    Attributes
    ----------
    localized_step
        The first step a hypothesis was declared the pose (``None``: never).
    kidnaps
        ``(declared_step, relocalized_step)`` of each declared kidnapping
        (``relocalized_step`` ``None``: not relocalized by the end).
    lost_score
        ``(n,)`` per step, the probability that the estimate is wrong.
    n_hypotheses
        ``(n,)`` hypotheses tracked at each step (1 once declared, 0 with none; for the
        particle filter, its particles).
    """

    localized_step: int | None
    kidnaps: tuple[tuple[int, int | None], ...]
    lost_score: np.ndarray
    n_hypotheses: np.ndarray


@dataclass(frozen=True, eq=False)
class Localization:
    """One estimator's output over one run.

    Attributes
    ----------
    name
        Estimator name.
    online_poses, online_covariances
        ``(n, 3)`` world poses and ``(n, 3, 3)`` body-tangent covariances returned by
        ``step`` (the causal estimate of the newest pose at each step).
    poses, covariances
        The final trajectory from ``finish`` (smoothed for the smoothers).
    step_s
        ``(n,)`` wall time of each ``step`` call, seconds.
    finish_s
        Wall time of ``finish``, seconds.
    n_accepted, n_gated, n_ambiguous
        ``(n,)`` feature counts per step: matched, outside every gate, rejected as
        ambiguous.
    nis_mean
        ``(n,)`` mean NIS of the step's matches (``nan`` without a match).
    kidnap_steps
        Steps at which a kidnapping was declared.
    calibration, calibration_covariance
        ``(3,)`` the final estimate of the odometry's scale errors ``c = [e_R, e_L, e_b]``
        (dimensionless) and its ``(3, 3)`` covariance, when the estimator held ``c`` as a
        state (``calibrate_odometry``); ``None`` otherwise.
    global_start
        For a run whose start was unknown, how the pose was found; ``None`` otherwise.
    map_lines, map_line_covariances, map_sightings
        For an estimator that refines the map: every wall's refined ``[α_rad, ρ_m]``
        ``(n_walls, 2)``, its marginal covariance ``(n_walls, 2, 2)`` and the number of
        steps that measured it, directly or at a corner ``(n_walls,)``; ``None`` otherwise.
    """

    name: str
    online_poses: np.ndarray
    online_covariances: np.ndarray
    poses: np.ndarray
    covariances: np.ndarray
    step_s: np.ndarray
    finish_s: float
    n_accepted: np.ndarray
    n_gated: np.ndarray
    n_ambiguous: np.ndarray
    nis_mean: np.ndarray
    kidnap_steps: tuple[int, ...] = ()
    calibration: np.ndarray | None = None
    calibration_covariance: np.ndarray | None = None
    global_start: GlobalStart | None = None
    map_lines: np.ndarray | None = None
    map_line_covariances: np.ndarray | None = None
    map_sightings: np.ndarray | None = None

    @property
    def smoothed(self) -> bool:
        """True when the final trajectory differs from the online estimates."""
        return not np.array_equal(self.poses, self.online_poses)
