r"""GTSAM factor for a corner (point) measurement of a pose.

The error is ``h(p, x) − z_meas`` with ``h(p, x) = R(θ)ᵀ (p − t)`` from
:func:`factors.corners.predict_corner` (the corner in the robot frame); the Jacobian w.r.t.
the pose is that model's, in GTSAM's Pose2 body tangent. The caller's noise model whitens it
(e.g. ``Gaussian.Covariance(corner_covariance_from_polar(...))``, or a Robust model).
Corners can also go into :func:`factors.line_factors.stacked_line_factor` with a step's lines.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.corners import predict_corner

__all__ = ["corner_factor"]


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
