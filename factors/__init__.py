"""Custom GTSAM factors and the measurement models behind them (numpy, scipy, gtsam; the
stacked factor of line variables also takes the compiled path of :mod:`graphloc.native`).

Models (pure functions returning value and Jacobians): :mod:`factors.lines`,
:mod:`factors.corners`. Factors: :mod:`factors.line_factors`, :mod:`factors.corner_factors`,
:mod:`factors.line_variable_factors` (a step's measurements of line variables in one factor);
the line measurements as GTSAM's built-in pose priors (no Python callback):
:mod:`factors.line_priors`.
Pose Jacobians and pose covariances are in GTSAM's Pose2 body tangent throughout.
"""

from factors.corner_factors import corner_factor as corner_factor
from factors.corners import corner_covariance_from_polar as corner_covariance_from_polar
from factors.corners import corner_covariances_from_polar as corner_covariances_from_polar
from factors.corners import predict_corner as predict_corner
from factors.corners import predict_corners as predict_corners
from factors.line_factors import ROBUST_KERNEL_THRESHOLDS as ROBUST_KERNEL_THRESHOLDS
from factors.line_factors import kernel_weights as kernel_weights
from factors.line_factors import line_factor as line_factor
from factors.line_factors import pose_line_factor as pose_line_factor
from factors.line_factors import sqrt_information as sqrt_information
from factors.line_factors import stacked_error_and_jacobian as stacked_error_and_jacobian
from factors.line_factors import stacked_line_factor as stacked_line_factor
from factors.line_priors import line_prior_factors as line_prior_factors
from factors.line_priors import separable_covariances as separable_covariances
from factors.line_priors import side_normalized_lines as side_normalized_lines
from factors.lines import line_residual as line_residual
from factors.lines import normalize_line as normalize_line
from factors.lines import pose_covariance_to_body as pose_covariance_to_body
from factors.lines import pose_covariance_to_world as pose_covariance_to_world
from factors.lines import predict_line as predict_line
from factors.lines import predict_lines as predict_lines
from factors.lines import predicted_line_covariance as predicted_line_covariance
from factors.lines import tangent_rotation as tangent_rotation
from factors.lines import wrap_angle as wrap_angle

__all__ = [
    "ROBUST_KERNEL_THRESHOLDS",
    "corner_covariance_from_polar",
    "corner_covariances_from_polar",
    "corner_factor",
    "kernel_weights",
    "line_factor",
    "line_prior_factors",
    "line_residual",
    "normalize_line",
    "pose_covariance_to_body",
    "pose_covariance_to_world",
    "pose_line_factor",
    "predict_corner",
    "predict_corners",
    "predict_line",
    "predict_lines",
    "predicted_line_covariance",
    "separable_covariances",
    "side_normalized_lines",
    "sqrt_information",
    "stacked_error_and_jacobian",
    "stacked_line_factor",
    "tangent_rotation",
    "wrap_angle",
]
