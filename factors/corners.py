r"""Corner measurement model: a world point seen from a robot pose.

A corner feature is the corner's position ``z = [x, y]`` in the robot frame {R}. For a pose
``x = [t, θ]`` and a world point ``p``:

.. math::

    z = R(θ)ᵀ (p − t).

Jacobians, the pose in GTSAM's Pose2 body tangent (``retract(δ) = x · Expmap(δ)``, the
position moving by ``R(θ) δ_xy`` to first order), and the point additive:

.. math::

    J_{z,pose} = \begin{bmatrix} −1 & 0 & z_y \\ 0 & −1 & −z_x \end{bmatrix},
    \qquad J_{z,point} = R(θ)ᵀ.

This is ``gtsam.Pose2.transformTo(p)`` with its Jacobians; the vectorised form here serves
the stacked factor and the filter.

Noise. The sonar measures a corner in polar form, bearing ``b`` and range ``r``, with
independent noise ``σ_b, σ_r``. With ``z = r [cos b, sin b]`` and
``G = ∂z/∂[b, r] = [[−r sin b, cos b], [r cos b, sin b]]``, the first-order covariance is
``G diag(σ_b², σ_r²) Gᵀ``.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

__all__ = [
    "corner_covariance_from_polar",
    "corner_covariances_from_polar",
    "predict_corner",
    "predict_corners",
]


def predict_corners(
    x_m: float, y_m: float, theta_rad: float, points_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """World points seen from a pose, vectorised over ``m`` points.

    Parameters
    ----------
    x_m, y_m, theta_rad
        Robot pose in the world frame.
    points_world
        ``(m, 2)`` world points, metres.

    Returns
    -------
    z : numpy.ndarray
        ``(m, 2)`` points in the robot frame.
    J_z_pose : numpy.ndarray
        ``(m, 2, 3)`` Jacobians w.r.t. the pose in GTSAM's Pose2 body tangent.
    J_z_point : numpy.ndarray
        ``(m, 2, 2)`` Jacobians w.r.t. the world point (all ``R(θ)ᵀ``).
    """
    points_world = np.asarray(points_world, dtype=float)
    c, s = math.cos(theta_rad), math.sin(theta_rad)
    dx = points_world[:, 0] - x_m
    dy = points_world[:, 1] - y_m
    m = dx.shape[0]
    z = np.empty((m, 2))
    z[:, 0] = c * dx + s * dy
    z[:, 1] = -s * dx + c * dy
    J_pose = np.zeros((m, 2, 3))
    J_pose[:, 0, 0] = -1.0
    J_pose[:, 1, 1] = -1.0
    J_pose[:, 0, 2] = z[:, 1]
    J_pose[:, 1, 2] = -z[:, 0]
    J_point = np.broadcast_to(np.array([[c, s], [-s, c]]), (m, 2, 2)).copy()
    return z, J_pose, J_point


def predict_corner(
    pose: gtsam.Pose2, point_world: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """A world point (a corner) seen from a robot pose, with its Jacobians.

    Parameters
    ----------
    pose
        Robot pose in the world frame.
    point_world
        ``(2,)`` corner position in the world frame, metres.

    Returns
    -------
    z : numpy.ndarray
        ``(2,)`` the point in the robot frame ``[x_m, y_m]``.
    J_z_pose : numpy.ndarray
        ``(2, 3)`` Jacobian w.r.t. the pose in GTSAM's Pose2 body tangent.
    J_z_point : numpy.ndarray
        ``(2, 2)`` Jacobian w.r.t. the world point.
    """
    z, J_pose, J_point = predict_corners(
        pose.x(), pose.y(), pose.theta(), np.asarray(point_world, dtype=float).reshape(1, 2)
    )
    return z[0], J_pose[0], J_point[0]


def corner_covariances_from_polar(
    bearing_rad: np.ndarray, range_m: np.ndarray, sigma_bearing_rad: float, sigma_range_m: float
) -> np.ndarray:
    """Covariances of robot-frame corner positions measured as bearing and range.

    ``G diag(σ_b², σ_r²) Gᵀ`` written out: with ``c, s = cos b, sin b``,
    ``[[r²σ_b² s² + σ_r² c², (σ_r² − r²σ_b²) c s], [·, r²σ_b² c² + σ_r² s²]]``, exactly
    symmetric.

    Parameters
    ----------
    bearing_rad, range_m
        ``(m,)`` measured bearings (sensor frame) and ranges of the corners.
    sigma_bearing_rad, sigma_range_m
        Standard deviations of the bearing and range noise (independent).

    Returns
    -------
    numpy.ndarray
        ``(m, 2, 2)`` first-order covariances of ``[x_m, y_m] = r [cos b, sin b]``.
    """
    b = np.asarray(bearing_rad, dtype=float)
    r = np.asarray(range_m, dtype=float)
    c, s = np.cos(b), np.sin(b)
    rs2 = r * r * sigma_bearing_rad**2
    sr2 = sigma_range_m**2
    out = np.empty((*np.broadcast_shapes(b.shape, r.shape), 2, 2))
    out[..., 0, 0] = rs2 * s * s + sr2 * c * c
    out[..., 0, 1] = out[..., 1, 0] = (sr2 - rs2) * c * s
    out[..., 1, 1] = rs2 * c * c + sr2 * s * s
    return out


def corner_covariance_from_polar(
    bearing_rad: float, range_m: float, sigma_bearing_rad: float, sigma_range_m: float
) -> np.ndarray:
    """Covariance of one robot-frame corner position measured as bearing and range.

    Parameters
    ----------
    bearing_rad, range_m
        The measured bearing (sensor frame) and range of the corner.
    sigma_bearing_rad, sigma_range_m
        Standard deviations of the bearing and range noise (independent).

    Returns
    -------
    numpy.ndarray
        ``(2, 2)`` first-order covariance of ``[x_m, y_m] = r [cos b, sin b]``
        (:func:`corner_covariances_from_polar` for one corner).
    """
    return corner_covariances_from_polar(bearing_rad, range_m, sigma_bearing_rad, sigma_range_m)
