r"""GTSAM factors for line (and corner) measurements of a pose.

All factors evaluate the models of :mod:`factors.lines` and :mod:`factors.corners`; the
Jacobians come from there and are never re-derived here.

- :func:`line_factor`: unary, a known map line ``z_W`` measured from pose ``x``:
  ``e = line_residual(h(z_W, x), z_meas)``, the caller's noise model (Gaussian or robust).
- :func:`pose_line_factor`: binary, the map line a variable ``[α_W, ρ_W]`` (a ``Point2`` in
  ``Values``) — for uncertain maps.
- :func:`stacked_line_factor`: all ``k`` line and ``m`` corner measurements of one step in a
  single factor with an error of size ``2(k + m)``, whitened inside.

The stacked factor. With ``r_i`` the residual of measurement ``i`` and ``R_i`` its square-root
information (upper triangular, ``R_iᵀ R_i = Σ_i⁻¹``, the matrix GTSAM's Gaussian noise model
uses), the whitened block is ``e_i = R_i r_i`` with Jacobian ``R_i J_i``. The factor carries a
Unit noise model, so without a kernel its ``error()`` is ``½ Σ ‖e_i‖²`` and its linearization
is that of ``k + m`` separate Gaussian factors: same ``b``, same ``AᵀA``.

Robust kernels apply per measurement, by iteratively reweighted least squares like GTSAM's
``noiseModel.Robust`` (block reweighting): with ``n_i = ‖e_i‖`` and the kernel's weight
``w_i = w(n_i)`` (Huber: ``1`` if ``n ≤ k`` else ``k/n``; Cauchy: ``1/(1 + (n/k)²)``), the factor
returns ``√w_i e_i`` and the Jacobian ``√w_i R_i J_i``, the weight held fixed. Consequences:

- the linearized system (A, b) equals that of separate factors with
  ``Robust(kernel, Gaussian(Σ_i))`` noise models, so Gauss–Newton / iSAM2 steps are the same;
- ``error()`` is the robust loss ``Σ ρ(n_i)`` (Huber: ``n²/2`` up to ``k``, then
  ``k n − k²/2``; Cauchy: ``(k²/2) log(1 + n²/k²)``), as ``Robust`` noise models report it: when
  GTSAM asks for the error alone (no Jacobian), each block is returned scaled to
  ``√(2ρ(n_i)) / n_i · e_i``. The linearization's ``½‖b‖² = ½ Σ w_i n_i²`` is a surrogate
  that the reweighted steps need not decrease, so a step must be judged by ``error()``;
- the Jacobian is not the derivative of the returned error (``∂w/∂x`` is dropped on purpose).

:func:`stacked_error_and_jacobian` is the pure function behind the stacked factor; a filter
can call it directly for its update (whitened innovation, unit measurement noise).
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.corners import predict_corners
from factors.lines import line_residual, predict_line, predict_lines

__all__ = [
    "ROBUST_KERNEL_THRESHOLDS",
    "kernel_weights",
    "line_factor",
    "pose_line_factor",
    "sqrt_information",
    "stacked_error_and_jacobian",
    "stacked_line_factor",
]

#: Kernel names and their default thresholds (95 % efficiency under Gaussian noise).
ROBUST_KERNEL_THRESHOLDS: dict[str, float] = {"none": 0.0, "huber": 1.345, "cauchy": 2.3849}


def kernel_weights(norms: np.ndarray, kernel: str, param: float | None = None) -> np.ndarray:
    """IRLS weights ``w(n)`` of a robust kernel at whitened residual norms ``n``.

    Parameters
    ----------
    norms
        ``(n,)`` norms of whitened residual blocks (dimensionless).
    kernel
        ``"none"``, ``"huber"`` or ``"cauchy"``.
    param
        Kernel threshold ``k``; ``None`` takes the default of :data:`ROBUST_KERNEL_THRESHOLDS`.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` weights in ``(0, 1]`` (the same as ``gtsam.noiseModel.mEstimator``'s
        ``weight``).
    """
    norms = np.asarray(norms, dtype=float)
    return _weights_from_squared(norms * norms, kernel, param)


def _weights_from_squared(sq_norms: np.ndarray, kernel: str, param: float | None) -> np.ndarray:
    # From squared norms: the stacked factor then needs no square root for Cauchy.
    if kernel == "none":
        return np.ones_like(sq_norms)
    k = ROBUST_KERNEL_THRESHOLDS[kernel] if param is None else float(param)
    if kernel == "huber":
        # min(1, k/n) written as k / max(n, k): one branch-free expression, no 0/0.
        return k / np.maximum(np.sqrt(sq_norms), k)
    if kernel == "cauchy":
        return 1.0 / (1.0 + sq_norms * (1.0 / (k * k)))
    raise ValueError(
        f"unknown robust kernel {kernel!r}; expected one of {sorted(ROBUST_KERNEL_THRESHOLDS)}"
    )


def _loss_scales(sq_norms: np.ndarray, kernel: str, param: float | None) -> np.ndarray:
    """``√(2ρ(n)) / n`` per block, from squared norms: the block scaled by it has ``½‖·‖² = ρ``."""
    k = ROBUST_KERNEL_THRESHOLDS[kernel] if param is None else float(param)
    n = np.sqrt(sq_norms)
    if kernel == "huber":
        two_rho = np.where(n <= k, sq_norms, 2.0 * k * n - k * k)
    else:  # cauchy
        two_rho = k * k * np.log1p(sq_norms / (k * k))
    # ρ(n) / (n²/2) → 1 as n → 0 for both kernels: a zero block stays zero.
    return np.sqrt(np.divide(two_rho, sq_norms, out=np.ones_like(sq_norms), where=sq_norms > 0))


def sqrt_information(covariances: np.ndarray) -> np.ndarray:
    """Upper-triangular square-root information matrices of a stack of covariances.

    Parameters
    ----------
    covariances
        ``(k, d, d)`` symmetric positive-definite covariances.

    Returns
    -------
    numpy.ndarray
        ``(k, d, d)`` upper-triangular ``R`` with ``Rᵀ R = Σ⁻¹`` and a positive diagonal (the
        ``R()`` of ``gtsam.noiseModel.Gaussian.Covariance(Σ)``).

    Raises
    ------
    ValueError
        If a covariance is not positive definite.
    """
    covariances = np.asarray(covariances, dtype=float)
    try:
        info = np.linalg.inv(covariances)
        lower = np.linalg.cholesky(0.5 * (info + np.swapaxes(info, -1, -2)))
    except np.linalg.LinAlgError as exc:
        raise ValueError("measurement covariance is not positive definite") from exc
    return np.swapaxes(lower, -1, -2)


def _pose_xyt(pose: gtsam.Pose2 | np.ndarray) -> tuple[float, float, float]:
    if isinstance(pose, gtsam.Pose2):
        return pose.x(), pose.y(), pose.theta()
    return float(pose[0]), float(pose[1]), float(pose[2])


def stacked_error_and_jacobian(
    pose: gtsam.Pose2 | np.ndarray,
    lines: np.ndarray | None,
    z: np.ndarray | None,
    sqrt_info: np.ndarray | None,
    corners: np.ndarray | None = None,
    z_corners: np.ndarray | None = None,
    sqrt_info_c: np.ndarray | None = None,
    kernel: str = "none",
    param: float | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Whitened (and robustly reweighted) error and Jacobian of one step's measurements.

    Parameters
    ----------
    pose
        Robot pose, a ``gtsam.Pose2`` or ``[x_m, y_m, θ_rad]`` in the world frame.
    lines, z, sqrt_info
        ``(k, 2)`` world map lines, ``(k, 2)`` measured robot-frame lines ``[φ_rad, r_m]``,
        ``(k, 2, 2)`` their square-root information (:func:`sqrt_information`). ``None`` or
        empty for no lines.
    corners, z_corners, sqrt_info_c
        ``(m, 2)`` world corner points, ``(m, 2)`` measured robot-frame positions, ``(m, 2, 2)``
        square-root information. ``None`` or empty for no corners.
    kernel, param
        Robust kernel applied per measurement (see the module docstring) and its threshold.

    Returns
    -------
    e : numpy.ndarray
        ``(2(k + m),)`` error, lines first then corners, each block ``√w_i R_i r_i``.
    H : numpy.ndarray
        ``(2(k + m), 3)`` Jacobian w.r.t. the pose in GTSAM's Pose2 body tangent, each block
        ``√w_i R_i J_i`` (weights held fixed).
    """
    x, y, th = _pose_xyt(pose)
    r_blocks = []
    j_blocks = []
    s_blocks = []
    if lines is not None and len(lines):
        z_pred, J_pose, _ = predict_lines(x, y, th, lines, line_jacobian=False)
        r_blocks.append(line_residual(z_pred, z))
        j_blocks.append(J_pose)
        s_blocks.append(sqrt_info)
    if corners is not None and len(corners):
        c_pred, J_cpose, _ = predict_corners(x, y, th, corners)
        r_blocks.append(c_pred - z_corners)
        j_blocks.append(J_cpose)
        s_blocks.append(sqrt_info_c)
    if len(r_blocks) == 1:
        r, J, S = r_blocks[0], j_blocks[0], s_blocks[0]
    else:
        r = np.concatenate(r_blocks)
        J = np.concatenate(j_blocks)
        S = np.concatenate(s_blocks)
    e = np.matmul(S, r[:, :, None])  # (n, 2, 1) whitened blocks
    H = np.matmul(S, J)  # (n, 2, 3)
    if kernel != "none":
        sq = e[:, 0, 0] * e[:, 0, 0] + e[:, 1, 0] * e[:, 1, 0]
        sw = np.sqrt(_weights_from_squared(sq, kernel, param))[:, None, None]
        e = e * sw
        H = H * sw
    return e.reshape(-1), H.reshape(-1, 3)


def _check_pairs(world: np.ndarray, meas: np.ndarray, what: str) -> tuple[np.ndarray, np.ndarray]:
    world = np.asarray(world, dtype=float).reshape(-1, 2)
    meas = np.asarray(meas, dtype=float).reshape(-1, 2)
    if world.shape != meas.shape:
        raise ValueError(f"{what}: {len(world)} map entries but {len(meas)} measurements")
    return world, meas


def stacked_line_factor(
    pose_key: int,
    lines_world: np.ndarray | None,
    z_meas: np.ndarray | None,
    covariances: np.ndarray | None,
    corners_world: np.ndarray | None = None,
    z_corners: np.ndarray | None = None,
    corner_covariances: np.ndarray | None = None,
    kernel: str = "none",
    kernel_param: float | None = None,
) -> gtsam.CustomFactor:
    """One factor for all line (and corner) measurements of a pose, error size ``2(k + m)``.

    Parameters
    ----------
    pose_key
        Key of the ``Pose2`` variable.
    lines_world, z_meas, covariances
        ``(k, 2)`` associated world map lines, ``(k, 2)`` measured robot-frame lines
        ``[φ_rad, r_m]``, ``(k, 2, 2)`` measurement covariances (may be ``None`` for k = 0).
    corners_world, z_corners, corner_covariances
        ``(m, 2)`` associated world corners, ``(m, 2)`` measured robot-frame positions,
        ``(m, 2, 2)`` covariances; ``None`` for no corners.
    kernel, kernel_param
        ``"none"``, ``"huber"`` or ``"cauchy"``, applied per measurement by IRLS weights;
        ``kernel_param`` ``None`` takes the default of :data:`ROBUST_KERNEL_THRESHOLDS`.

    Returns
    -------
    gtsam.CustomFactor
        With a Unit noise model of dimension ``2(k + m)``; the whitening is inside.

    Raises
    ------
    ValueError
        On no measurements, mismatched shapes, a non-positive-definite covariance or an
        unknown kernel.
    """
    if kernel not in ROBUST_KERNEL_THRESHOLDS:
        raise ValueError(
            f"unknown robust kernel {kernel!r}; expected one of {sorted(ROBUST_KERNEL_THRESHOLDS)}"
        )
    lines = z = S = None
    k = m = 0
    if lines_world is not None and len(lines_world):
        lines, z = _check_pairs(lines_world, z_meas, "lines")
        S = sqrt_information(np.asarray(covariances, dtype=float).reshape(-1, 2, 2))
        k = len(lines)
        if len(S) != k:
            raise ValueError(f"lines: {k} measurements but {len(S)} covariances")
    corners = zc = Sc = None
    if corners_world is not None and len(corners_world):
        corners, zc = _check_pairs(corners_world, z_corners, "corners")
        Sc = sqrt_information(np.asarray(corner_covariances, dtype=float).reshape(-1, 2, 2))
        m = len(corners)
        if len(Sc) != m:
            raise ValueError(f"corners: {m} measurements but {len(Sc)} covariances")
    if k + m == 0:
        raise ValueError("a stacked factor needs at least one measurement")
    key = int(pose_key)

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        pose = values.atPose2(key)
        if H is None and kernel != "none":
            # The error alone: the robust loss, as a Robust noise model reports it.
            e, _ = stacked_error_and_jacobian(pose, lines, z, S, corners, zc, Sc)
            blocks = e.reshape(-1, 2)
            sq = np.einsum("ij,ij->i", blocks, blocks)
            return (blocks * _loss_scales(sq, kernel, kernel_param)[:, None]).reshape(-1)
        e, J = stacked_error_and_jacobian(pose, lines, z, S, corners, zc, Sc, kernel, kernel_param)
        if H is not None:
            H[0] = J
        return e

    noise = gtsam.noiseModel.Unit.Create(2 * (k + m))
    return gtsam.CustomFactor(noise, [key], error)


def line_factor(
    pose_key: int, line_world: np.ndarray, z_meas: np.ndarray, noise_model: gtsam.noiseModel.Base
) -> gtsam.CustomFactor:
    """Unary factor: a known map line measured from a pose.

    Parameters
    ----------
    pose_key
        Key of the ``Pose2`` variable.
    line_world
        ``(2,)`` world map line ``[α_W_rad, ρ_W_m]``.
    z_meas
        ``(2,)`` measured robot-frame line ``[φ_rad, r_m]``.
    noise_model
        2-dimensional noise model (Gaussian, or Robust for a kernel).

    Returns
    -------
    gtsam.CustomFactor
        Error ``line_residual(h(line_world, pose), z_meas)``.
    """
    key = int(pose_key)
    line_world = np.asarray(line_world, dtype=float).copy()
    z_meas = np.asarray(z_meas, dtype=float).copy()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        z, J_pose, _ = predict_line(values.atPose2(key), line_world)
        if H is not None:
            H[0] = J_pose
        return line_residual(z, z_meas)

    return gtsam.CustomFactor(noise_model, [key], error)


def pose_line_factor(
    pose_key: int, line_key: int, z_meas: np.ndarray, noise_model: gtsam.noiseModel.Base
) -> gtsam.CustomFactor:
    """Binary factor: a pose and a line variable ``[α_W, ρ_W]`` (a ``Point2`` in ``Values``).

    Parameters
    ----------
    pose_key
        Key of the ``Pose2`` variable.
    line_key
        Key of the line variable, inserted as a numpy ``(2,)`` array ``[α_W_rad, ρ_W_m]``.
    z_meas
        ``(2,)`` measured robot-frame line ``[φ_rad, r_m]``.
    noise_model
        2-dimensional noise model.

    Returns
    -------
    gtsam.CustomFactor
        Error ``line_residual(h(line, pose), z_meas)`` with Jacobians for both keys.
    """
    pk, lk = int(pose_key), int(line_key)
    z_meas = np.asarray(z_meas, dtype=float).copy()

    def error(this: gtsam.CustomFactor, values: gtsam.Values, H: list | None) -> np.ndarray:
        z, J_pose, J_line = predict_line(values.atPose2(pk), values.atPoint2(lk))
        if H is not None:
            H[0] = J_pose
            H[1] = J_line
        return line_residual(z, z_meas)

    return gtsam.CustomFactor(noise_model, [pk, lk], error)
