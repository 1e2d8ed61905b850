r"""One step's measurements of uncertain map lines as one factor on the pose and the lines.

With the map's lines as variables ``L(j) = [α_W, ρ_W]`` a step measures ``k`` walls (each a
line ``z_i`` of wall ``j_i``, :func:`factors.line_factors.pose_line_factor` alone) and ``m``
corners (each the join of two walls ``(a_i, b_i)``,
:func:`factors.corner_factors.corner_on_lines_factor` alone).
:func:`stacked_line_variable_factor` holds all of them in one factor on
``[X(n), L(u₁) … L(u_q)]``, the ``q`` distinct walls involved, with the error of size
``2(k + m)``: lines first, then corners, in the order given.

Each block is the model of the single factor: the residual ``r_i`` (line: predicted minus
measured, the angle wrapped; corner: ``R(θ)ᵀ (A⁻¹ρ − t) − z_i``), whitened by the
measurement's square-root information ``R_i`` (``R_iᵀ R_i = Σ_i⁻¹``), ``e_i = R_i r_i``, and
with a robust kernel scaled by ``√w_i``, ``w_i = w(‖e_i‖)`` held fixed, exactly as GTSAM's
``noiseModel.Robust`` reweights a whitened system (see :mod:`factors.line_factors`). The
Jacobian of block ``i`` is ``√w_i R_i [J_pose, J_line]`` with the model's Jacobians in
the pose (Pose2 body tangent) and in its line(s), and zero in the other lines. So the
factor (Unit noise) linearizes to the sum of the single factors' linearizations: same
``AᵀA``, same ``Aᵀb``, same ``½‖b‖²`` — one Python callback per step instead of one per
measurement.

Corners of two lines nearly parallel in an iterate (``|det A| < MIN_CORNER_DET``) carry no
information there, as in the single factor: zero error and Jacobian for that block.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.corner_factors import MIN_CORNER_DET
from factors.corners import predict_corners
from factors.line_factors import (
    ROBUST_KERNEL_THRESHOLDS,
    _weights_from_squared,
    sqrt_information,
)
from factors.lines import line_residual, predict_lines
from graphloc.native import COMPILED

#: Kernel codes of ``graphloc._kernels.line_variable_error``.
_KERNEL_CODE = {"none": 0, "huber": 1, "cauchy": 2}

__all__ = [
    "compiled_line_variable_error",
    "corners_from_lines",
    "stacked_line_variable_error",
    "stacked_line_variable_factor",
]


def corners_from_lines(
    lines1: np.ndarray, lines2: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Intersections of ``m`` pairs of lines ``[α_rad, ρ_m]`` and their Jacobians, vectorised.

    :func:`factors.corner_factors.corner_from_lines` for a stack: ``p = A⁻¹ρ``,
    ``∂p/∂ρᵢ = A⁻¹eᵢ``, ``∂p/∂αᵢ = −A⁻¹eᵢ (mᵢ · p)``.

    Parameters
    ----------
    lines1, lines2
        ``(m, 2)`` the two lines of each corner, world frame.

    Returns
    -------
    p : numpy.ndarray
        ``(m, 2)`` the corners, world frame, metres (zero where not valid).
    J1, J2 : numpy.ndarray
        ``(m, 2, 2)`` Jacobians of ``p`` w.r.t. each line's ``[α, ρ]`` (zero where not valid).
    valid : numpy.ndarray
        ``(m,)`` bool: ``|det A| ≥ MIN_CORNER_DET`` (the lines make a corner).
    """
    a1, r1 = lines1[:, 0], lines1[:, 1]
    a2, r2 = lines2[:, 0], lines2[:, 1]
    c1, s1, c2, s2 = np.cos(a1), np.sin(a1), np.cos(a2), np.sin(a2)
    det = c1 * s2 - s1 * c2
    valid = np.abs(det) >= MIN_CORNER_DET
    inv_det = np.where(valid, 1.0, 0.0) / np.where(valid, det, 1.0)
    # A⁻¹ = [[s2, −s1], [−c2, c1]] / det: its columns are A⁻¹e₁, A⁻¹e₂.
    col1 = np.stack([s2, -c2], axis=1) * inv_det[:, None]
    col2 = np.stack([-s1, c1], axis=1) * inv_det[:, None]
    p = col1 * r1[:, None] + col2 * r2[:, None]
    m1p = -s1 * p[:, 0] + c1 * p[:, 1]
    m2p = -s2 * p[:, 0] + c2 * p[:, 1]
    J1 = np.stack([-col1 * m1p[:, None], col1], axis=2)
    J2 = np.stack([-col2 * m2p[:, None], col2], axis=2)
    return p, J1, J2, valid


def stacked_line_variable_error(
    pose: np.ndarray,
    line_values: np.ndarray,
    line_index: np.ndarray,
    z: np.ndarray,
    sqrt_info: np.ndarray,
    corner_index: np.ndarray,
    z_corners: np.ndarray,
    sqrt_info_c: np.ndarray,
    kernel: str = "none",
    param: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Whitened (and reweighted) error of one step and its Jacobians in the pose and lines.

    Parameters
    ----------
    pose
        ``[x_m, y_m, θ_rad]`` robot pose, world frame.
    line_values
        ``(q, 2)`` the current values of the step's distinct line variables ``[α_W, ρ_W]``.
    line_index, z, sqrt_info
        ``(k,)`` row of ``line_values`` each line measurement sees, ``(k, 2)`` measured
        robot-frame lines ``[φ_rad, r_m]``, ``(k, 2, 2)`` square-root information.
    corner_index, z_corners, sqrt_info_c
        ``(m, 2)`` rows of ``line_values`` of each corner's two lines, ``(m, 2)`` measured
        robot-frame positions (metres), ``(m, 2, 2)`` square-root information.
    kernel, param
        Robust kernel per measurement (see the module docstring) and its threshold.

    Returns
    -------
    e : numpy.ndarray
        ``(2(k + m),)`` error, lines first then corners.
    H_pose : numpy.ndarray
        ``(2(k + m), 3)`` Jacobian w.r.t. the pose (body tangent).
    H_lines : numpy.ndarray
        ``(q, 2(k + m), 2)`` Jacobian w.r.t. each line variable.
    """
    x, y, th = float(pose[0]), float(pose[1]), float(pose[2])
    k, m, q = len(line_index), len(corner_index), len(line_values)
    # Unwhitened rows of every measurement: residual (n, 2), pose Jacobian (n, 2, 3), and
    # the Jacobian in its first line (n, 2, 2) and, for a corner, in its second.
    r = np.empty((k + m, 2))
    Jp = np.zeros((k + m, 2, 3))
    J1 = np.zeros((k + m, 2, 2))
    if k:
        z_pred, Jp[:k], J1[:k] = predict_lines(x, y, th, line_values[line_index])
        r[:k] = line_residual(z_pred, z)
    if m:
        p, Jc1, Jc2, valid = corners_from_lines(
            line_values[corner_index[:, 0]], line_values[corner_index[:, 1]]
        )
        c_pred, J_cpose, J_point = predict_corners(x, y, th, p)
        ok = valid[:, None, None]  # lines parallel in an iterate: no information
        r[k:] = np.where(valid[:, None], c_pred - z_corners, 0.0)
        Jp[k:] = np.where(ok, J_cpose, 0.0)
        J1[k:] = np.where(ok, J_point @ Jc1, 0.0)
        J2 = np.where(ok, J_point @ Jc2, 0.0)
    S = np.concatenate([sqrt_info, sqrt_info_c]) if m and k else (sqrt_info if k else sqrt_info_c)
    e = np.matmul(S, r[:, :, None])[:, :, 0]  # (n, 2) whitened blocks
    if kernel != "none":
        sw = np.sqrt(_weights_from_squared(e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1], kernel, param))
        S = S * sw[:, None, None]
        e = e * sw[:, None]
    n = 2 * (k + m)
    H_lines = np.zeros((q, k + m, 2, 2))
    H_lines[np.concatenate([line_index, corner_index[:, 0]]), np.arange(k + m)] = S @ J1
    if m:
        H_lines[corner_index[:, 1], np.arange(k, k + m)] = S[k:] @ J2
    return e.reshape(n), (S @ Jp).reshape(n, 3), H_lines.reshape(q, n, 2)


def compiled_line_variable_error(
    pose: np.ndarray,
    line_values: np.ndarray,
    line_index: np.ndarray,
    z: np.ndarray,
    sqrt_info: np.ndarray,
    corner_index: np.ndarray,
    z_corners: np.ndarray,
    sqrt_info_c: np.ndarray,
    kernel: str = "none",
    param: float | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """:func:`stacked_line_variable_error` in ``graphloc._kernels`` (same arguments, same
    results); the reference itself where this install has no compiled path.

    The index arrays must be ``int64`` and the others ``float64``, all C-contiguous.
    """
    if COMPILED is None:
        return stacked_line_variable_error(
            pose,
            line_values,
            line_index,
            z,
            sqrt_info,
            corner_index,
            z_corners,
            sqrt_info_c,
            kernel,
            param,
        )
    q, n = len(line_values), 2 * (len(line_index) + len(corner_index))
    e, H_pose, H_lines = np.empty(n), np.empty((n, 3)), np.empty((q, n, 2))
    k = ROBUST_KERNEL_THRESHOLDS[kernel] if param is None else float(param)
    COMPILED.line_variable_error(
        float(pose[0]),
        float(pose[1]),
        float(pose[2]),
        line_values,
        line_index,
        z,
        sqrt_info,
        corner_index,
        z_corners,
        sqrt_info_c,
        _KERNEL_CODE[kernel],
        k,
        e,
        H_pose,
        H_lines,
    )
    return e, H_pose, H_lines


def _checked(
    line_keys, z_meas, covariances, corner_line_keys, z_corners, corner_covariances, kernel
) -> tuple[list[int], np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The factor's inputs checked: distinct keys, row indices, measurements, sqrt-info."""
    if kernel not in ROBUST_KERNEL_THRESHOLDS:
        raise ValueError(
            f"unknown robust kernel {kernel!r}; expected one of {sorted(ROBUST_KERNEL_THRESHOLDS)}"
        )
    lk = np.asarray(line_keys, dtype=np.int64).reshape(-1)
    ck = np.asarray(corner_line_keys, dtype=np.int64).reshape(-1, 2)
    z = np.asarray(z_meas, dtype=float).reshape(-1, 2)
    zc = np.asarray(z_corners, dtype=float).reshape(-1, 2)
    if len(z) != len(lk) or len(zc) != len(ck):
        raise ValueError("line variable factor: as many keys as measurements are needed")
    if len(lk) + len(ck) == 0:
        raise ValueError("a stacked factor needs at least one measurement")
    if np.any(ck[:, 0] == ck[:, 1]):
        raise ValueError("a corner joins two distinct line variables")
    S = sqrt_information(np.asarray(covariances, dtype=float).reshape(-1, 2, 2))
    Sc = sqrt_information(np.asarray(corner_covariances, dtype=float).reshape(-1, 2, 2))
    if len(S) != len(lk) or len(Sc) != len(ck):
        raise ValueError("line variable factor: as many covariances as measurements are needed")
    distinct = list(dict.fromkeys([*lk.tolist(), *ck.reshape(-1).tolist()]))
    row_of = {key: i for i, key in enumerate(distinct)}
    line_index = np.array([row_of[key] for key in lk.tolist()], dtype=np.int64)
    corner_index = np.array([row_of[key] for key in ck.reshape(-1).tolist()], dtype=np.int64)
    z, zc, S, Sc = (np.ascontiguousarray(a) for a in (z, zc, S, Sc))
    return distinct, line_index, corner_index.reshape(-1, 2), z, S, zc, Sc


def stacked_line_variable_factor(
    pose_key: int,
    line_keys: np.ndarray,
    z_meas: np.ndarray,
    covariances: np.ndarray,
    corner_line_keys: np.ndarray,
    z_corners: np.ndarray,
    corner_covariances: np.ndarray,
    kernel: str = "none",
    kernel_param: float | None = None,
) -> gtsam.CustomFactor:
    """One factor for a step's measurements of line variables (see the module docstring).

    Parameters
    ----------
    pose_key
        Key of the ``Pose2`` variable.
    line_keys, z_meas, covariances
        ``(k,)`` key of the line variable each line measurement sees, ``(k, 2)`` measured
        robot-frame lines ``[φ_rad, r_m]``, ``(k, 2, 2)`` their covariances.
    corner_line_keys, z_corners, corner_covariances
        ``(m, 2)`` keys of each corner's two (distinct) line variables, ``(m, 2)`` measured
        robot-frame positions (metres), ``(m, 2, 2)`` their covariances.
    kernel, kernel_param
        ``"none"``, ``"huber"`` or ``"cauchy"``, per measurement; ``kernel_param`` ``None``
        takes the default of :data:`factors.line_factors.ROBUST_KERNEL_THRESHOLDS`.

    Returns
    -------
    gtsam.CustomFactor
        On ``[pose_key, *distinct line keys in order of first appearance]``, Unit noise of
        dimension ``2(k + m)``: the whitening is inside.

    Raises
    ------
    ValueError
        On no measurements, mismatched shapes, a corner of one line twice, a
        non-positive-definite covariance or an unknown kernel.
    """
    distinct, line_index, corner_index, z, S, zc, Sc = _checked(
        line_keys, z_meas, covariances, corner_line_keys, z_corners, corner_covariances, kernel
    )
    n = 2 * (len(line_index) + len(corner_index))
    pk = int(pose_key)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        pose = values.atPose2(pk)
        lines = np.array([values.atPoint2(key) for key in distinct], dtype=float)
        e, H_pose, H_lines = compiled_line_variable_error(
            (pose.x(), pose.y(), pose.theta()),
            lines,
            line_index,
            z,
            S,
            corner_index,
            zc,
            Sc,
            kernel,
            kernel_param,
        )
        if H is not None:
            H[0] = H_pose
            for i in range(len(distinct)):
                H[i + 1] = H_lines[i]
        return e

    return gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(n), [pk, *distinct], error)
