r"""The source paper's extended Kalman filter, in numpy, over the factors' own model.

State: a ``gtsam.Pose2`` ``x̂`` and its covariance ``P`` in the body tangent.

Predict (odometry ``u``, covariance ``Q``): ``x̂⁻ = x̂ · u``, ``P⁻ = F P Fᵀ + Q`` with
``F = Ad(u⁻¹)`` (see :mod:`graphloc.estimators.prediction`).

Update. The step's matched measurements are stacked and whitened by the same function the
stacked factor evaluates (``factors.stacked_error_and_jacobian``): error ``e = W (h(x̂⁻) − z)``
(angle rows wrapped, per-measurement IRLS weights for a robust kernel folded into ``W``),
Jacobian ``H`` in the body tangent, unit measurement noise. Then

.. math::

    S = H P⁻ Hᵀ + I,\quad K = P⁻ Hᵀ S⁻¹,\quad δ = −K e,\\
    x̂ = x̂⁻ ⊕ δ = x̂⁻ · \mathrm{Exp}(δ),\quad
    P = (I − K H) P⁻ (I − K H)ᵀ + K Kᵀ.

Solving the linearized graph ``prior(x̂, P) + between(u, Q) + stacked factor`` by one
Gauss–Newton step from ``(x̂, x̂ · u)`` and marginalizing the old pose gives exactly this
``δ`` and this ``P`` (the covariance of the linearization at ``x̂⁻``); the filter and the
graph differ only in rounding.

With the odometry's calibration as a state (``calibrate_odometry``) the state is
``[x, c]``, ``c = [e_R, e_L, e_b]``, with a ``6 × 6`` covariance: ``c`` joins at the first
increment that carries its Jacobian, with the increments' prior ``Σ_c`` and no correlation;
the prediction is :func:`~graphloc.estimators.prediction.predict_calibrated` (the
linearized factor of :mod:`factors.odometry_factors`), and the update the one above with
``H = [H_x, 0]`` (the sonar does not see ``c``), ``x̂ = x̂⁻ ⊕ δ_x``, ``ĉ = ĉ⁻ + δ_c``: again one
Gauss–Newton step of the graph ``prior(x̂, ĉ; P) + odometry(x, x', c) + sonar(x')``,
marginalized.

The paper's equations (``ekf_frame = "world"``, the ``paper`` preset). The paper keeps
``P_W`` over world coordinates ``[x, y, θ]`` and differentiates there. Predict with the
increment ``u = [u_x, u_y, u_θ]`` (robot frame of the old pose) and ``Q`` (the new pose's
frame): ``P_W⁻ = F_W P_W F_Wᵀ + G Q Gᵀ``, ``F_W = [[1, 0, −Δy], [0, 1, Δx], [0, 0, 1]]``
with ``[Δx, Δy] = R(θ) [u_x, u_y]``, ``G = T(θ⁻)``, ``T(θ) = blockdiag(R(θ), 1)``. A line
``[αW, ρW]`` is measured as ``h = [αW − θ, ρW − x cos αW − y sin αW]``, Jacobian
``H_W = [[0, 0, −1], [−cos αW, −sin αW, 0]]`` (``= H T(θ)ᵀ``, ``H`` the body one; corners
likewise); ``K = P_W H_Wᵀ S⁻¹`` and the correction is added, ``x̂ = x̂⁻ − K e``. Since
``F_W = T(θ⁻) Ad(u⁻¹) T(θ)ᵀ`` exactly, ``P_W = T P Tᵀ`` holds through prediction and
update: the two filters agree in their covariances, and in their means up to the
difference between adding ``T δ`` and retracting ``δ``, second order, at most
``|δθ| |δ_xy| / 2`` per update. The reported covariance is rotated back, ``Tᵀ P_W T``.

With an uncertain map (``map_sigma_* > 0``) the filter keeps the map out of its state and
adds ``J_z_line C_W J_z_lineᵀ`` to each measurement covariance (eq. 5), which ignores the
correlation that re-observing a line creates; the graph estimators model it exactly.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.line_factors import sqrt_information, stacked_error_and_jacobian
from graphloc.estimators.base import Estimator, StepUpdate
from graphloc.estimators.matched import measurement_arrays
from graphloc.estimators.prediction import predict_pose
from graphloc.measurements import OdometryIncrement, StepData

__all__ = [
    "EkfEstimator",
    "ekf_predict",
    "ekf_predict_world",
    "ekf_update",
    "ekf_update_joint",
    "ekf_update_stacked",
    "ekf_update_world",
    "stacked_error",
    "world_rotation",
]


def ekf_predict(
    pose: gtsam.Pose2, P: np.ndarray, odometry: OdometryIncrement
) -> tuple[gtsam.Pose2, np.ndarray]:
    """EKF prediction through an odometry increment (``predict_pose``)."""
    return predict_pose(pose, P, odometry)


def ekf_update(
    pose: gtsam.Pose2, P: np.ndarray, e: np.ndarray, H: np.ndarray
) -> tuple[gtsam.Pose2, np.ndarray]:
    """EKF correction with a whitened stacked error and its Jacobian.

    Parameters
    ----------
    pose
        Predicted pose ``x̂⁻``.
    P
        ``(3, 3)`` predicted covariance, body tangent.
    e
        ``(n,)`` whitened error ``W (h(x̂⁻) − z)``.
    H
        ``(n, 3)`` its Jacobian, body tangent.

    Returns
    -------
    pose : gtsam.Pose2
        ``x̂⁻.retract(−K e)``.
    P : numpy.ndarray
        ``(3, 3)`` Joseph-form posterior covariance.
    """
    if e.size == 0:
        return pose, P
    S = H @ P @ H.T + np.eye(e.size)
    K = np.linalg.solve(S, H @ P).T  # P Hᵀ S⁻¹ (S, P symmetric)
    delta = -K @ e
    IKH = np.eye(3) - K @ H
    # Joseph form: stays symmetric positive definite under rounding, unlike (I − KH)P.
    P_new = IKH @ P @ IKH.T + K @ K.T
    return pose.retract(delta), 0.5 * (P_new + P_new.T)


def ekf_update_joint(
    pose: gtsam.Pose2, calibration: np.ndarray, P: np.ndarray, e: np.ndarray, H: np.ndarray
) -> tuple[gtsam.Pose2, np.ndarray, np.ndarray]:
    """:func:`ekf_update` of the state ``[x, c]`` (the measurement does not see ``c``).

    Parameters
    ----------
    pose, calibration
        Predicted pose ``x̂⁻`` and calibration ``ĉ⁻`` (3,).
    P
        ``(6, 6)`` their covariance (pose body tangent, then ``c``).
    e, H
        ``(n,)`` whitened error and ``(n, 3)`` its pose Jacobian.

    Returns
    -------
    pose, calibration, P
        The corrected state, Joseph form.
    """
    if e.size == 0:
        return pose, calibration, P
    H6 = np.zeros((e.size, 6))
    H6[:, :3] = H
    S = H6 @ P @ H6.T + np.eye(e.size)
    K = np.linalg.solve(S, H6 @ P).T
    delta = -K @ e
    IKH = np.eye(6) - K @ H6
    P_new = IKH @ P @ IKH.T + K @ K.T
    return pose.retract(delta[:3]), calibration + delta[3:], 0.5 * (P_new + P_new.T)


def stacked_error(
    pose: gtsam.Pose2,
    lines: np.ndarray | None,
    z: np.ndarray | None,
    cov: np.ndarray | None,
    corners: np.ndarray | None = None,
    z_corners: np.ndarray | None = None,
    cov_corners: np.ndarray | None = None,
    kernel: str = "none",
    kernel_param: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """The whitened stacked error and its pose Jacobian (as :func:`ekf_update_stacked`)."""
    k = 0 if lines is None else len(lines)
    m = 0 if corners is None else len(corners)
    if k + m == 0:
        return np.zeros(0), np.zeros((0, 3))
    return stacked_error_and_jacobian(
        pose,
        lines if k else None,
        z if k else None,
        sqrt_information(cov) if k else None,
        corners if m else None,
        z_corners if m else None,
        sqrt_information(cov_corners) if m else None,
        kernel,
        kernel_param,
    )


def ekf_update_stacked(
    pose: gtsam.Pose2,
    P: np.ndarray,
    lines: np.ndarray,
    z: np.ndarray,
    cov: np.ndarray,
    corners: np.ndarray | None = None,
    z_corners: np.ndarray | None = None,
    cov_corners: np.ndarray | None = None,
    kernel: str = "none",
    kernel_param: float | None = None,
) -> tuple[gtsam.Pose2, np.ndarray]:
    """EKF correction with matched line (and corner) measurements.

    Parameters
    ----------
    pose, P
        Predicted pose and body-tangent covariance.
    lines, z, cov
        ``(k, 2)`` world map lines, ``(k, 2)`` measured ``[φ_rad, r_m]``, ``(k, 2, 2)``
        covariances.
    corners, z_corners, cov_corners
        ``(m, 2)`` world corners, measured robot-frame positions, covariances (or ``None``).
    kernel, kernel_param
        Robust kernel as in the stacked factor.

    Returns
    -------
    pose, P
        The corrected state.
    """
    k = 0 if lines is None else len(lines)
    m = 0 if corners is None else len(corners)
    if k + m == 0:
        return pose, P
    S_l = sqrt_information(cov) if k else None
    S_c = sqrt_information(cov_corners) if m else None
    e, H = stacked_error_and_jacobian(
        pose,
        lines if k else None,
        z if k else None,
        S_l,
        corners if m else None,
        z_corners if m else None,
        S_c,
        kernel,
        kernel_param,
    )
    return ekf_update(pose, P, e, H)


def world_rotation(theta_rad: float) -> np.ndarray:
    """``T(θ) = blockdiag(R(θ), 1)``: body-tangent perturbations to world coordinates."""
    c, s = np.cos(theta_rad), np.sin(theta_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def ekf_predict_world(
    pose: gtsam.Pose2, P_world: np.ndarray, increment: gtsam.Pose2, Q: np.ndarray | None
) -> np.ndarray:
    """The paper's prediction of the world-coordinate covariance through an increment.

    Parameters
    ----------
    pose
        The pose before the increment.
    P_world
        ``(3, 3)`` its covariance over ``[x_m, y_m, θ_rad]``, world frame.
    increment
        The odometry increment ``u``, robot frame of ``pose``.
    Q
        ``(3, 3)`` the increment's covariance in the new pose's frame (``None``: zero).

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` ``F_W P_W F_Wᵀ + G Q Gᵀ``.
    """
    c, s = np.cos(pose.theta()), np.sin(pose.theta())
    dx = c * increment.x() - s * increment.y()
    dy = s * increment.x() + c * increment.y()
    F = np.array([[1.0, 0.0, -dy], [0.0, 1.0, dx], [0.0, 0.0, 1.0]])
    P = F @ P_world @ F.T
    if Q is not None:
        G = world_rotation(pose.theta() + increment.theta())
        P = P + G @ Q @ G.T
    return 0.5 * (P + P.T)


def ekf_update_world(
    pose: gtsam.Pose2, P_world: np.ndarray, e: np.ndarray, H: np.ndarray
) -> tuple[gtsam.Pose2, np.ndarray]:
    """The paper's correction in world coordinates, from a whitened error and body Jacobian.

    Parameters
    ----------
    pose, P_world
        Predicted pose and its ``(3, 3)`` world-coordinate covariance.
    e, H
        ``(n,)`` whitened error ``W (h(x̂⁻) − z)`` and ``(n, 3)`` its body-tangent
        Jacobian; ``H T(θ)ᵀ`` is the world one.

    Returns
    -------
    pose, P_world
        ``x̂⁻ − K e`` (heading wrapped) and the Joseph-form covariance.
    """
    if e.size == 0:
        return pose, P_world
    H_w = H @ world_rotation(pose.theta()).T
    S = H_w @ P_world @ H_w.T + np.eye(e.size)
    K = np.linalg.solve(S, H_w @ P_world).T
    d = -K @ e
    IKH = np.eye(3) - K @ H_w
    P_new = IKH @ P_world @ IKH.T + K @ K.T
    new = gtsam.Pose2(pose.x() + d[0], pose.y() + d[1], pose.theta() + d[2])
    return new, 0.5 * (P_new + P_new.T)


class EkfEstimator(Estimator):
    """The paper's EKF (predict, associate, Joseph-form stacked update)."""

    name = "ekf"

    def _reset(self) -> None:
        self.pose = self.pose0
        self.P = self.cov0.copy()
        T = world_rotation(self.pose0.theta())
        self.P_world = T @ self.P @ T.T

    def _step(self, data: StepData) -> StepUpdate:
        prior_c = self._calibration_prior(data)
        if prior_c is not None:  # c joins the state, uncorrelated with the pose
            self.calibration = np.zeros(3)
            self.joint_P = np.zeros((6, 6))
            self.joint_P[:3, :3], self.joint_P[3:, 3:] = self.P, prior_c
        if self.calibration is not None:
            return self._step_calibrated(data)
        if self.config.ekf_frame == "world":
            return self._step_world(data)
        pred = self._predict_and_associate(data, self.pose, self.P)
        self.pose, self.P = pred.pose, pred.covariance
        if pred.association.n_accepted:
            _, lines, z, cov, pts, zc, covc = measurement_arrays(
                pred.association, data.feature_stack, self.world_map, self.C_line, pred.pose
            )
            self.pose, self.P = ekf_update_stacked(
                pred.pose,
                pred.covariance,
                lines,
                z,
                cov,
                pts,
                zc,
                covc,
                self.config.robust_kernel,
                self.config.robust_kernel_param,
            )
        return StepUpdate(self.pose, self.P, pred)

    def _step_calibrated(self, data: StepData) -> StepUpdate:
        pred = self._predict_and_associate(data, self.pose, self.P)
        pose, c, P6 = pred.pose, self.calibration, pred.joint_covariance
        if pred.association.n_accepted:
            _, lines, z, cov, pts, zc, covc = measurement_arrays(
                pred.association, data.feature_stack, self.world_map, self.C_line, pred.pose
            )
            e, H = stacked_error(
                pose,
                lines,
                z,
                cov,
                pts,
                zc,
                covc,
                self.config.robust_kernel,
                self.config.robust_kernel_param,
            )
            pose, c, P6 = ekf_update_joint(pose, c, P6, e, H)
        self.pose, self.calibration, self.joint_P = pose, c, P6
        self.P = P6[:3, :3].copy()
        return StepUpdate(self.pose, self.P, pred)

    def _step_world(self, data: StepData) -> StepUpdate:
        """The paper's equations: ``P_W`` predicted and corrected in world coordinates."""
        pred = self._predict_and_associate(data, self.pose, self.P)
        P_w = self.P_world
        if data.odometry is not None:
            P_w = ekf_predict_world(self.pose, P_w, data.odometry.pose, pred.odometry_covariance)
        pose = pred.pose
        if pred.association.n_accepted:
            _, lines, z, cov, pts, zc, covc = measurement_arrays(
                pred.association, data.feature_stack, self.world_map, self.C_line, pose
            )
            k, m = (0 if a is None else len(a) for a in (lines, pts))
            e, H = stacked_error_and_jacobian(
                pose,
                lines if k else None,
                z if k else None,
                sqrt_information(cov) if k else None,
                pts if m else None,
                zc if m else None,
                sqrt_information(covc) if m else None,
                self.config.robust_kernel,
                self.config.robust_kernel_param,
            )
            pose, P_w = ekf_update_world(pose, P_w, e, H)
        T = world_rotation(pose.theta())
        self.pose, self.P_world, self.P = pose, P_w, T.T @ P_w @ T
        return StepUpdate(self.pose, self.P, pred)
