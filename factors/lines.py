r"""Line measurement model: a map line seen from a robot pose.

A line is stored in Hessian normal form ``[α, ρ]``: the points ``(x, y)`` with
``x cos α + y sin α − ρ = 0``. ``[α + π, −ρ]`` is the same line, so every line handed out
by this module is *normalized*: ``ρ ≥ 0`` and ``α ∈ (−π, π]``.

World → robot. For a pose ``x = [x, y, θ]`` (world frame {W}) and a world line
``z_W = [α_W, ρ_W]``, the line in the robot frame {R} is

.. math::

    h(z_W, x) = [α_W − θ,\; ρ_W − x \cos α_W − y \sin α_W],

then normalized: if the second row is negative (for a normalized world line: the robot and
the origin of {W} lie on opposite sides of it), ``α += π`` and ``ρ = −ρ``; the ρ rows of both
Jacobians change sign with it (the α row is unchanged: adding π is a constant shift).

Jacobians. With respect to the line (an ordinary 2-vector, additive perturbation):

.. math::

    J_{z,line} = \begin{bmatrix} 1 & 0 \\ x \sin α_W − y \cos α_W & 1 \end{bmatrix}.

With respect to the pose in GTSAM's Pose2 tangent, the body-frame perturbation
``retract(δ) = x · Expmap(δ)``, ``δ = [dx_body, dy_body, dθ]``, under which the position
moves by ``R(θ) [dx_body, dy_body]`` to first order:

.. math::

    J_{z,pose} = \begin{bmatrix} 0 & 0 & −1 \\ −\cos(α_W − θ) & −\sin(α_W − θ) & 0
    \end{bmatrix}.

The world-frame matrix ``[[0, 0, −1], [−cos α_W, −sin α_W, 0]]`` (additive perturbation of
``[x, y, θ]``) equals ``J_{z,pose} · A(θ)ᵀ`` with ``A(θ) = blockdiag(R(θ), 1)``; a covariance
moves between the two tangents as ``P_world = A P_body Aᵀ`` (:func:`pose_covariance_to_world`,
:func:`pose_covariance_to_body`).

Covariance of a predicted line (first order, eq. 5 of the source paper):

.. math::

    C_R = J_{z,line} C_W J_{z,line}ᵀ + J_{z,pose} P J_{z,pose}ᵀ,

with ``P`` the pose covariance *in the body tangent* and ``C_W`` the map line's covariance
(zero for an exact map).

Residuals compare a predicted and a measured line with the angle row wrapped; this is the
one place angles are wrapped for every estimator. Near ``ρ = 0`` (the robot on the line)
the normalization flips α by π discontinuously; a sonar never measures such a line.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

__all__ = [
    "line_residual",
    "normalize_line",
    "pose_covariance_to_body",
    "pose_covariance_to_world",
    "predict_line",
    "predict_lines",
    "predicted_line_covariance",
    "tangent_rotation",
    "wrap_angle",
]

_TWO_PI = 2.0 * math.pi
_INV_TWO_PI = 1.0 / _TWO_PI


def _wrap_scalar(a: float) -> float:
    if -math.pi < a <= math.pi:
        return a  # exact identity inside the range keeps wrap_angle idempotent
    # The same arithmetic as the array path, so both give bit-identical results.
    w = a - _TWO_PI * math.ceil(a * _INV_TWO_PI - 0.5)
    # Rounding of 2π·n can land a hair outside (−π, π]; nudge it back.
    if w <= -math.pi:
        w += _TWO_PI
    elif w > math.pi:
        w -= _TWO_PI
    return w


def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Wrap an angle to ``(−π, π]``.

    Parameters
    ----------
    a
        Angle(s) in radians: a scalar or an array of any shape.

    Returns
    -------
    float or numpy.ndarray
        ``a + 2πn`` in ``(−π, π]``; a float for scalar input, an array of the input's
        shape otherwise. Values already inside the range are returned unchanged.
    """
    if np.ndim(a) == 0:
        return _wrap_scalar(float(a))
    a = np.asarray(a, dtype=float)
    w = a - _TWO_PI * np.ceil(a * _INV_TWO_PI - 0.5)
    if w.size == 0 or np.abs(w).max() < math.pi:
        # Common case: strictly inside; an in-range input had n = 0 and is returned exactly.
        return w
    # Edges (|w| = π, rounding of 2π·n, inputs at ±π): fix up, keep in-range inputs as they are.
    w = np.where(w <= -math.pi, w + _TWO_PI, w)
    w = np.where(w > math.pi, w - _TWO_PI, w)
    return np.where((a > -math.pi) & (a <= math.pi), a, w)


def normalize_line(line: np.ndarray) -> np.ndarray:
    """Normalize a line ``[α, ρ]`` (or an array ``(..., 2)`` of lines) to ``ρ ≥ 0``.

    Parameters
    ----------
    line
        Hessian normal form ``[α_rad, ρ_m]``, any sign of ρ, any α.

    Returns
    -------
    numpy.ndarray
        The same line(s) as ``[α, ρ]`` with ``ρ ≥ 0`` and ``α ∈ (−π, π]``
        (``[α + π, −ρ]`` where ``ρ < 0``).
    """
    line = np.asarray(line, dtype=float)
    flip = line[..., 1] < 0.0
    alpha = wrap_angle(line[..., 0] + np.where(flip, math.pi, 0.0))
    rho = np.where(flip, -line[..., 1], line[..., 1])
    return np.stack([alpha, rho], axis=-1)


def predict_lines(
    x_m: float,
    y_m: float,
    theta_rad: float,
    lines_world: np.ndarray,
    *,
    line_jacobian: bool = True,
) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """World lines seen from a pose, vectorised over ``k`` lines (the model's one derivation).

    Parameters
    ----------
    x_m, y_m, theta_rad
        Robot pose in the world frame.
    lines_world
        ``(k, 2)`` world lines ``[α_W, ρ_W]`` (any normalization).
    line_jacobian
        Whether to compute ``J_z_line`` (skipped in hot loops that do not need it).

    Returns
    -------
    z : numpy.ndarray
        ``(k, 2)`` normalized robot-frame lines ``[α, ρ]``.
    J_z_pose : numpy.ndarray
        ``(k, 2, 3)`` Jacobians w.r.t. the pose in GTSAM's Pose2 body tangent.
    J_z_line : numpy.ndarray or None
        ``(k, 2, 2)`` Jacobians w.r.t. the world line ``[α_W, ρ_W]``; ``None`` if not asked.
    """
    lines_world = np.asarray(lines_world, dtype=float)
    a_w = lines_world[:, 0]
    ca, sa = np.cos(a_w), np.sin(a_w)
    rho = lines_world[:, 1] - x_m * ca - y_m * sa
    # sign = −1 where the line is to be flipped ([α + π, −ρ]); −0.0 flips too (ρ stays 0).
    sign = np.copysign(1.0, rho)
    # cos/sin of the robot-frame angle after the flip; atan2 of them is α_W − θ (+ π)
    # wrapped to [−π, π], and only −π needs moving to π.
    rel = a_w - theta_rad
    c = sign * np.cos(rel)
    s = sign * np.sin(rel)
    k = a_w.shape[0]
    z = np.empty((k, 2))
    alpha = np.arctan2(s, c)
    if k and alpha.min() <= -math.pi:
        alpha[alpha <= -math.pi] = math.pi
    z[:, 0] = alpha
    z[:, 1] = sign * rho
    J_pose = np.zeros((k, 2, 3))
    J_pose[:, 0, 2] = -1.0
    np.negative(c, out=J_pose[:, 1, 0])
    np.negative(s, out=J_pose[:, 1, 1])
    if not line_jacobian:
        return z, J_pose, None
    J_line = np.zeros((k, 2, 2))
    J_line[:, 0, 0] = 1.0
    J_line[:, 1, 0] = sign * (x_m * sa - y_m * ca)
    J_line[:, 1, 1] = sign
    return z, J_pose, J_line


def predict_line(
    pose: gtsam.Pose2, line_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A world line seen from a robot pose, with its Jacobians.

    Parameters
    ----------
    pose
        Robot pose in the world frame.
    line_world
        World line ``[α_W_rad, ρ_W_m]``.

    Returns
    -------
    z : numpy.ndarray
        ``(2,)`` normalized robot-frame line ``[α_rad, ρ_m]``, ``ρ ≥ 0``.
    J_z_pose : numpy.ndarray
        ``(2, 3)`` Jacobian w.r.t. the pose in GTSAM's Pose2 body tangent.
    J_z_line : numpy.ndarray
        ``(2, 2)`` Jacobian w.r.t. the world line.
    """
    z, J_pose, J_line = predict_lines(
        pose.x(), pose.y(), pose.theta(), np.asarray(line_world, dtype=float).reshape(1, 2)
    )
    return z[0], J_pose[0], J_line[0]


def line_residual(z_pred: np.ndarray, z_meas: np.ndarray) -> np.ndarray:
    """Predicted minus measured line(s), the angle row wrapped to ``(−π, π]``.

    Parameters
    ----------
    z_pred, z_meas
        ``(2,)`` or ``(k, 2)`` lines ``[α_rad, ρ_m]`` in the same frame.

    Returns
    -------
    numpy.ndarray
        ``z_pred − z_meas`` of the inputs' shape.
    """
    r = np.asarray(z_pred, dtype=float) - np.asarray(z_meas, dtype=float)
    r[..., 0] = wrap_angle(r[..., 0])
    return r


def predicted_line_covariance(
    J_z_pose: np.ndarray,
    P_pose: np.ndarray,
    J_z_line: np.ndarray | None = None,
    C_line: np.ndarray | None = None,
) -> np.ndarray:
    """Covariance of a predicted robot-frame line (eq. 5), for one line or a stack.

    Parameters
    ----------
    J_z_pose
        ``(2, 3)`` (or ``(k, 2, 3)``) Jacobian(s) from :func:`predict_line` /
        :func:`predict_lines`, body tangent.
    P_pose
        ``(3, 3)`` pose covariance in the same body tangent.
    J_z_line, C_line
        ``(2, 2)`` (or ``(k, 2, 2)``) Jacobian(s) w.r.t. the world line and the map line's
        covariance(s); both or neither (an exact map line).

    Returns
    -------
    numpy.ndarray
        ``(2, 2)`` (or ``(k, 2, 2)``) ``J_z_line C_line J_z_lineᵀ + J_z_pose P_pose J_z_poseᵀ``.
    """
    if (J_z_line is None) != (C_line is None):
        raise ValueError("J_z_line and C_line go together: give both or neither")
    J_z_pose = np.asarray(J_z_pose, dtype=float)
    C = J_z_pose @ np.asarray(P_pose, dtype=float) @ np.swapaxes(J_z_pose, -1, -2)
    if J_z_line is not None:
        J_z_line = np.asarray(J_z_line, dtype=float)
        C = C + J_z_line @ np.asarray(C_line, dtype=float) @ np.swapaxes(J_z_line, -1, -2)
    return C


def tangent_rotation(theta_rad: float) -> np.ndarray:
    """``A(θ) = blockdiag(R(θ), 1)``: maps a body-tangent ``δ`` to a world ``[dx, dy, dθ]``.

    Parameters
    ----------
    theta_rad
        Heading of the pose the tangent is attached to.

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` rotation.
    """
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def pose_covariance_to_world(theta_rad: float, P_body: np.ndarray) -> np.ndarray:
    """Pose covariance from GTSAM's body tangent to world ``[x, y, θ]``: ``A P Aᵀ``.

    Parameters
    ----------
    theta_rad
        Heading of the pose.
    P_body
        ``(3, 3)`` covariance in the Pose2 body tangent (as ``Marginals`` or iSAM2 give).

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` covariance of an additive world-frame ``[x, y, θ]`` error (EKF style).
    """
    A = tangent_rotation(theta_rad)
    return A @ np.asarray(P_body, dtype=float) @ A.T


def pose_covariance_to_body(theta_rad: float, P_world: np.ndarray) -> np.ndarray:
    """Inverse of :func:`pose_covariance_to_world`: ``Aᵀ P A``.

    Parameters
    ----------
    theta_rad
        Heading of the pose.
    P_world
        ``(3, 3)`` covariance of an additive world-frame ``[x, y, θ]`` error.

    Returns
    -------
    numpy.ndarray
        ``(3, 3)`` covariance in GTSAM's Pose2 body tangent.
    """
    A = tangent_rotation(theta_rad)
    return A.T @ np.asarray(P_world, dtype=float) @ A
