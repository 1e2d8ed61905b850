r"""An odometry factor that also estimates the robot's calibration.

The wheel encoders are read with the nominal radii and wheelbase; the robot's real ones
differ by the scale errors ``c = [e_R, e_L, e_b]`` (``graphloc.world.motion``). The
increment ``Δ̃`` the odometry reports then moves, to first order, by ``J_e c`` in its
Pose2 tangent (``J_e`` is ``OdometryIncrement.calibration_jacobian``): for the true
relative motion ``Δ``, ``Δ̃ ≈ Δ · Exp(J_e c)``. So a factor on ``(xᵢ, xⱼ, c)`` predicts the
reported increment from the two poses and ``c`` and compares it with ``Δ̃``:

.. math::

    e(x_i, x_j, c) = \mathrm{Log}\big(Δ̃^{-1}\, x_i^{-1} x_j\, \mathrm{Exp}(J_e c)\big),

whitened by the increment's random-error covariance ``Q``. With ``c = 0`` it is
``BetweenFactorPose2``'s error. Its zero, for given ``xᵢ`` and ``c``, is
``xⱼ = xᵢ · Δ̃ · Exp(−J_e c)``: the measured increment corrected by ``c``.

Jacobians, with right perturbations ``x ⊕ δ = x · Exp(δ)`` (GTSAM's Pose2 tangent), ``D =
xᵢ⁻¹ xⱼ``, ``G = Exp(J_e c)``, ``E = Δ̃⁻¹ D G`` and ``L = dLog(E)``
(``Pose2.LogmapDerivative``):

- ``xⱼ · Exp(δ)``: ``E → E · Exp(Ad(G⁻¹) δ)``, so ``∂e/∂δⱼ = L Ad(G⁻¹)``;
- ``xᵢ · Exp(δ)``: ``D → Exp(−δ) D``, ``E → E · Exp(−Ad((D G)⁻¹) δ)``, so
  ``∂e/∂δᵢ = −L Ad((D G)⁻¹)``;
- ``c + δ``: ``Exp(J_e (c + δ)) = G · Exp(J_r(J_e c) J_e δ)`` to first order (``J_r`` the
  right Jacobian of Exp, ``Pose2.ExpmapDerivative``), so ``∂e/∂c = L J_r(J_e c) J_e``.

The tests check them against ``gtsam.utils.numerical_derivative``, θ near ±π included.
"""

from __future__ import annotations

import gtsam
import numpy as np

__all__ = [
    "calibrated_odometry_error",
    "calibrated_odometry_factor",
    "corrected_increment",
]


def corrected_increment(
    delta_meas: gtsam.Pose2, J_e: np.ndarray, calibration: np.ndarray
) -> gtsam.Pose2:
    """The relative motion the reported increment implies for a calibration: ``Δ̃ · Exp(−J_e c)``.

    Parameters
    ----------
    delta_meas
        The reported increment ``Δ̃`` (frame of the previous pose).
    J_e
        ``(3, 3)`` its calibration Jacobian.
    calibration
        ``(3,)`` ``c = [e_R, e_L, e_b]``, dimensionless scale errors.
    """
    return delta_meas.compose(gtsam.Pose2.Expmap(-np.asarray(J_e) @ np.asarray(calibration)))


def calibrated_odometry_error(
    pose_i: gtsam.Pose2,
    pose_j: gtsam.Pose2,
    calibration: np.ndarray,
    delta_meas: gtsam.Pose2,
    J_e: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The factor's error and its Jacobians (see the module docstring).

    Parameters
    ----------
    pose_i, pose_j
        The two poses, world frame.
    calibration
        ``(3,)`` ``c = [e_R, e_L, e_b]``.
    delta_meas
        The reported increment ``Δ̃``.
    J_e
        ``(3, 3)`` its calibration Jacobian.

    Returns
    -------
    e : numpy.ndarray
        ``(3,)`` error in the Pose2 tangent at ``Δ̃`` (unwhitened).
    H_i, H_j : numpy.ndarray
        ``(3, 3)`` its Jacobians w.r.t. the two poses (body tangents).
    H_c : numpy.ndarray
        ``(3, 3)`` its Jacobian w.r.t. ``c``.
    """
    shift = np.asarray(J_e, dtype=float) @ np.asarray(calibration, dtype=float)
    G = gtsam.Pose2.Expmap(shift)
    DG = pose_i.between(pose_j).compose(G)
    E = delta_meas.between(DG)
    L = gtsam.Pose2.LogmapDerivative(E)
    H_j = L @ G.inverse().AdjointMap()
    H_i = -L @ DG.inverse().AdjointMap()
    H_c = L @ gtsam.Pose2.ExpmapDerivative(shift) @ J_e
    return gtsam.Pose2.Logmap(E), H_i, H_j, H_c


def calibrated_odometry_factor(
    key_i: int,
    key_j: int,
    key_c: int,
    delta_meas: gtsam.Pose2,
    J_e: np.ndarray,
    noise_model: gtsam.noiseModel.Base,
) -> gtsam.CustomFactor:
    """Odometry between two ``Pose2`` variables that depends on the calibration ``c``.

    Parameters
    ----------
    key_i, key_j
        Keys of the previous and the new ``Pose2``.
    key_c
        Key of the calibration, a 3-vector ``[e_R, e_L, e_b]``.
    delta_meas
        The reported increment ``Δ̃``.
    J_e
        ``(3, 3)`` its calibration Jacobian (``OdometryIncrement.calibration_jacobian``).
    noise_model
        3-dimensional noise model in the tangent at ``Δ̃`` (the random-error covariance).

    Returns
    -------
    gtsam.CustomFactor
        Error ``Log(Δ̃⁻¹ xᵢ⁻¹ xⱼ Exp(J_e c))``.
    """
    ki, kj, kc = int(key_i), int(key_j), int(key_c)
    J_e = np.array(J_e, dtype=float).reshape(3, 3)
    delta_meas = gtsam.Pose2(delta_meas.x(), delta_meas.y(), delta_meas.theta())

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        e, H_i, H_j, H_c = calibrated_odometry_error(
            values.atPose2(ki), values.atPose2(kj), values.atVector(kc), delta_meas, J_e
        )
        if H is not None:
            H[0], H[1], H[2] = H_i, H_j, H_c
        return e

    return gtsam.CustomFactor(noise_model, [ki, kj, kc], error)
