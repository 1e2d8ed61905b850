r"""GTSAM factor for a corner (point) measurement of a pose.

The error is ``h(p, x) − z_meas`` with ``h(p, x) = R(θ)ᵀ (p − t)`` from
:func:`factors.corners.predict_corner` (the corner in the robot frame); the Jacobian w.r.t.
the pose is that model's, in GTSAM's Pose2 body tangent. The caller's noise model whitens it
(e.g. ``Gaussian.Covariance(corner_covariance_from_polar(...))``, or a Robust model).
Corners can also go into :func:`factors.line_factors.stacked_line_factor` with a step's lines.

**A corner of two line variables** (:func:`corner_on_lines_factor`, DESIGN §6). With the
lines ``[αᵢ, ρᵢ]``, ``A = [[cos α₁, sin α₁], [cos α₂, sin α₂]]`` and ``ρ = [ρ₁, ρ₂]``, the
corner is their intersection ``p = A⁻¹ ρ``. Differentiating ``A p = ρ``:

    ∂p/∂ρᵢ = A⁻¹ eᵢ,    ∂p/∂αᵢ = −A⁻¹ eᵢ (mᵢ · p),    mᵢ = [−sin αᵢ, cos αᵢ],

and the chain rule through ``h(p, x) = R(θ)ᵀ (p − t)`` gives the Jacobians in the pose and in
both lines. Lines nearly parallel (``|det A| < MIN_CORNER_DET``) make no point: the factor
refuses them when built (:func:`corner_from_lines` raises).
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.corners import predict_corner

__all__ = ["MIN_CORNER_DET", "corner_factor", "corner_from_lines", "corner_on_lines_factor"]

#: Least ``|det A| = |sin(α₂ − α₁)|`` of two lines whose intersection is a corner (≈ 3°).
MIN_CORNER_DET = 0.05


def corner_from_lines(
    line1: np.ndarray, line2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The intersection of two lines ``[α_rad, ρ_m]`` and its Jacobians.

    Returns
    -------
    p : numpy.ndarray
        ``(2,)`` the corner, world frame, metres.
    J_p_line1, J_p_line2 : numpy.ndarray
        ``(2, 2)`` Jacobians of ``p`` w.r.t. ``[α, ρ]`` of each line.

    Raises
    ------
    ValueError
        When the lines are nearly parallel (``|det A| < MIN_CORNER_DET``).
    """
    a1, r1 = float(line1[0]), float(line1[1])
    a2, r2 = float(line2[0]), float(line2[1])
    A = np.array([[np.cos(a1), np.sin(a1)], [np.cos(a2), np.sin(a2)]])
    det = A[0, 0] * A[1, 1] - A[0, 1] * A[1, 0]
    if abs(det) < MIN_CORNER_DET:
        raise ValueError(f"lines nearly parallel (|det A| = {abs(det):.3g}): no corner")
    A_inv = np.array([[A[1, 1], -A[0, 1]], [-A[1, 0], A[0, 0]]]) / det
    p = A_inv @ np.array([r1, r2])
    jacobians = []
    for i, a in enumerate((a1, a2)):
        col = A_inv[:, i]
        m_dot_p = -np.sin(a) * p[0] + np.cos(a) * p[1]
        jacobians.append(np.stack([-col * m_dot_p, col], axis=1))
    return p, jacobians[0], jacobians[1]


def corner_on_lines_factor(
    pose_key: int,
    line1_key: int,
    line2_key: int,
    z_meas: np.ndarray,
    noise_model: gtsam.noiseModel.Base,
) -> gtsam.CustomFactor:
    """Ternary factor: a corner measured from a pose, the corner the two line variables' join.

    Parameters
    ----------
    pose_key
        Key of the ``Pose2`` variable.
    line1_key, line2_key
        Keys of the two walls' line variables ``[α_W_rad, ρ_W_m]`` (numpy ``(2,)``).
    z_meas
        ``(2,)`` measured corner position in the robot frame, metres.
    noise_model
        2-dimensional noise model.

    Returns
    -------
    gtsam.CustomFactor
        Error ``R(θ)ᵀ (A⁻¹ρ − t) − z_meas`` with Jacobians in the pose and both lines.
    """
    pk, k1, k2 = int(pose_key), int(line1_key), int(line2_key)
    z_meas = np.asarray(z_meas, dtype=float).copy()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        try:
            p, J1, J2 = corner_from_lines(values.atPoint2(k1), values.atPoint2(k2))
        except ValueError:  # the lines turned parallel in an iterate: no information
            if H is not None:
                H[0], H[1], H[2] = np.zeros((2, 3)), np.zeros((2, 2)), np.zeros((2, 2))
            return np.zeros(2)
        z, J_pose, J_point = predict_corner(values.atPose2(pk), p)
        if H is not None:
            H[0], H[1], H[2] = J_pose, J_point @ J1, J_point @ J2
        return z - z_meas

    return gtsam.CustomFactor(noise_model, [pk, k1, k2], error)


def corner_factor(
    pose_key: int,
    point_world: np.ndarray,
    z_meas: np.ndarray,
    noise_model: gtsam.noiseModel.Base,
) -> gtsam.CustomFactor:
    """Unary factor: a known map corner measured from a pose.

    Parameters
    ----------
    pose_key
        Key of the ``Pose2`` variable.
    point_world
        ``(2,)`` corner position in the world frame, metres.
    z_meas
        ``(2,)`` measured corner position in the robot frame, metres.
    noise_model
        2-dimensional noise model.

    Returns
    -------
    gtsam.CustomFactor
        Error ``predict_corner(pose, point_world) − z_meas``.
    """
    key = int(pose_key)
    point_world = np.asarray(point_world, dtype=float).copy()
    z_meas = np.asarray(z_meas, dtype=float).copy()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        z, J_pose, _ = predict_corner(values.atPose2(key), point_world)
        if H is not None:
            H[0] = J_pose
        return z - z_meas

    return gtsam.CustomFactor(noise_model, [key], error)
