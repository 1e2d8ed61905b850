r"""Prediction through odometry, and the checks on the state and the odometry it reads.

Covariances are in GTSAM's Pose2 *body* tangent (``x ⊕ δ = x · Expmap(δ)``, see
:mod:`graphloc.estimators.base`).

Prediction through an odometry increment ``u`` (a ``Pose2.between``, covariance ``Q`` in
the tangent at ``u``): ``x' = x · u``; a body perturbation ``δ`` of ``x`` moves ``x'`` by
``Ad(u⁻¹) δ``, so

.. math::

    P' = F P Fᵀ + Q, \qquad F = \mathrm{Ad}(u^{-1}),

which is exactly the marginal of the new pose in the linearized graph
``prior(x) + BetweenFactorPose2(x, x', u, Q)``.

With the odometry's calibration ``c`` as a state (``calibrate_odometry``), the state is
``[x, c]`` with a ``6 × 6`` covariance (pose body tangent, then ``c``) and the increment
is the factor of :mod:`factors.odometry_factors`: ``x' = x · Δ̃ · Exp(−J_e ĉ)``, where its
error vanishes. Linearized there, ``H_i δ + H_j δ' + H_c δc = w`` (``w ~ N(0, Q)``), so

.. math::

    δ' = −H_j^{-1} H_i δ − H_j^{-1} H_c δc + H_j^{-1} w,\qquad
    P' = F P Fᵀ + \mathrm{blockdiag}(H_j^{-1} Q H_j^{-ᵀ}, 0),\quad
    F = \begin{bmatrix} −H_j^{-1} H_i & −H_j^{-1} H_c \\ 0 & I \end{bmatrix},

the marginal of ``(x', c)`` in the linearized graph ``prior(x, c) + factor(x, x', c)``
(with ``ĉ = 0``, ``−H_j^{-1} H_i = Ad(u⁻¹)`` and the noise is ``Q``: the plain prediction).
An increment without a calibration Jacobian says nothing about ``c``: ``J_e = 0``.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from factors.odometry_factors import calibrated_odometry_error, corrected_increment
from graphloc.errors import GraphlocError
from graphloc.measurements import OdometryIncrement

__all__ = [
    "calibration_jacobian_of",
    "check_state",
    "odometry_covariance",
    "pose_to_array",
    "predict_calibrated",
    "predict_pose",
]


def pose_to_array(pose: gtsam.Pose2) -> np.ndarray:
    """``[x, y, θ]`` of a ``gtsam.Pose2``."""
    return np.array([pose.x(), pose.y(), pose.theta()])


def odometry_covariance(odometry: OdometryIncrement, random_only: bool = False) -> np.ndarray:
    """The increment's covariance, symmetrized and checked.

    Parameters
    ----------
    odometry
        The increment.
    random_only
        Its random error's covariance alone (``random_covariance``, where it has one):
        what an odometry factor that estimates the calibration takes.

    Raises
    ------
    GraphlocError
        If it is not finite or not positive definite.
    """
    cov = odometry.covariance
    if random_only and odometry.random_covariance is not None:
        cov = odometry.random_covariance
    Q = np.asarray(cov, dtype=float).reshape(3, 3)
    Q = 0.5 * (Q + Q.T)
    # A sum is finite only if every term is (or an overflow, as bad): two calls, not four.
    if not (math.isfinite(float(Q.sum())) and math.isfinite(float(np.sum(odometry.delta)))):
        raise GraphlocError("odometry increment or its covariance is not finite", field="odometry")
    if not _positive_definite_3x3(Q):
        raise GraphlocError(
            "odometry covariance is not positive definite", field="odometry.covariance"
        )
    return Q


def _positive_definite_3x3(P: np.ndarray, symmetrize: bool = False) -> bool:
    """Sylvester's criterion on a symmetric 3x3 (leading principal minors > 0).

    ``symmetrize``: test ``(P + Pᵀ)/2`` (its lower triangle is read too).
    """
    (a, b, c), (b2, d, e), (c2, e2, f) = P.tolist()
    if symmetrize:
        b, c, e = 0.5 * (b + b2), 0.5 * (c + c2), 0.5 * (e + e2)
    m2 = a * d - b * b
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    return a > 0.0 and m2 > 0.0 and det > 0.0


def predict_pose(
    pose: gtsam.Pose2, P: np.ndarray, odometry: OdometryIncrement, Q: np.ndarray | None = None
) -> tuple[gtsam.Pose2, np.ndarray]:
    """Compose a pose with an odometry increment: ``x' = x · u``, ``P' = F P Fᵀ + Q``.

    Parameters
    ----------
    pose
        Current pose, world frame.
    P
        ``(3, 3)`` its covariance, body tangent.
    odometry
        The measured increment and its covariance.
    Q
        Covariance to use instead of the increment's own (already checked).

    Returns
    -------
    pose_pred : gtsam.Pose2
    P_pred : numpy.ndarray
        ``(3, 3)`` body tangent at ``pose_pred``.
    """
    u = odometry.pose
    F = u.inverse().AdjointMap()
    P_pred = F @ P @ F.T + (odometry_covariance(odometry) if Q is None else Q)
    return pose.compose(u), 0.5 * (P_pred + P_pred.T)


def calibration_jacobian_of(odometry: OdometryIncrement) -> np.ndarray:
    """The increment's ``J_e`` (zeros when it has none: it says nothing about ``c``)."""
    J_e = odometry.calibration_jacobian
    return np.zeros((3, 3)) if J_e is None else np.asarray(J_e, dtype=float).reshape(3, 3)


def predict_calibrated(
    pose: gtsam.Pose2,
    calibration: np.ndarray,
    P: np.ndarray,
    odometry: OdometryIncrement,
    Q: np.ndarray,
) -> tuple[gtsam.Pose2, np.ndarray]:
    """Predict ``[x, c]`` through an increment whose factor depends on ``c`` (see above).

    Parameters
    ----------
    pose
        Current pose, world frame.
    calibration
        ``(3,)`` current estimate ``ĉ = [e_R, e_L, e_b]``.
    P
        ``(6, 6)`` covariance of ``[x, c]`` (pose body tangent, then ``c``).
    odometry
        The increment.
    Q
        ``(3, 3)`` its noise (random error; already checked).

    Returns
    -------
    pose_pred : gtsam.Pose2
        ``x · Δ̃ · Exp(−J_e ĉ)``.
    P_pred : numpy.ndarray
        ``(6, 6)`` covariance of ``[x', c]``.
    """
    J_e = calibration_jacobian_of(odometry)
    pose_pred = pose.compose(corrected_increment(odometry.pose, J_e, calibration))
    _, H_i, H_j, H_c = calibrated_odometry_error(pose, pose_pred, calibration, odometry.pose, J_e)
    Hj_inv = np.linalg.inv(H_j)
    F = np.eye(6)
    F[:3, :3] = -Hj_inv @ H_i
    F[:3, 3:] = -Hj_inv @ H_c
    P_pred = F @ P @ F.T
    P_pred[:3, :3] += Hj_inv @ Q @ Hj_inv.T
    return pose_pred, 0.5 * (P_pred + P_pred.T)


def check_state(pose: np.ndarray, P: np.ndarray, index: int, estimator: str | None = None) -> None:
    """Refuse a state with a non-finite entry or a covariance that is not positive definite.

    Parameters
    ----------
    pose, P
        The state: ``(3,)`` ``[x_m, y_m, θ_rad]`` (world frame) and its ``(3, 3)``
        body-tangent covariance.
    index
        The step, for the message.
    estimator
        The estimator's name: the error's field is ``estimators.<name>``
        (``estimators`` without it).

    Raises
    ------
    GraphlocError
        Naming the estimator and the step; the run stops rather than continue on a
        broken state.
    """
    xyt = np.asarray(pose)
    P = np.asarray(P, dtype=float)
    field = "estimators" if estimator is None else f"estimators.{estimator}"
    if not (math.isfinite(float(xyt.sum())) and math.isfinite(float(P.sum()))):
        raise GraphlocError(f"estimate became non-finite at step {index}", field=field)
    if P.shape != (3, 3) or not _positive_definite_3x3(P, symmetrize=True):
        raise GraphlocError(
            f"pose covariance stopped being positive definite at step {index}", field=field
        )
