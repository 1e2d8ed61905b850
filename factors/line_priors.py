r"""Line measurements of a pose as GTSAM's built-in pose priors: exact, no Python callback.

The wall model is linear in the world coordinates of the pose. Normalize a world line
``[α_W, ρ_W]`` to the robot's side once, at a reference pose (the association's predicted
pose): ``s = sign(ρ_W − n_W·t)``, ``[α, ρ] = [α_W + π, −ρ_W]`` if ``s < 0`` else
``[α_W, ρ_W]``, ``n = [cos α, sin α]``. While the robot stays on that side,

.. math::

    h(z_W, x) = [\,α − θ,\; ρ − n·t\,], \qquad x = (t, θ),

exactly the normalized prediction of :func:`factors.lines.predict_lines`. For a measurement
``[φ, r]`` with ``R = diag(σ_φ², σ_r²)``:

- the range row ``(ρ − r − n·t)/σ_r`` is the whitened error of a ``PoseTranslationPrior2D``
  at any point ``p`` with ``n·p = ρ − r``, with the singular square-root information
  ``[[−n_x/σ_r, −n_y/σ_r], [0, 0]]`` (its error is ``t − p`` in the world frame; GTSAM
  supplies the body-tangent Jacobian ``[R(θ), 0]``);
- the angle row is, up to its sign, the error of a ``PoseRotationPrior2D`` at
  ``θ* = α − φ`` with ``σ_φ``: ``wrap(θ − θ*) = −wrap(α − θ − φ)`` (a sign flip of a whole
  row changes neither ``AᵀA`` nor ``Aᵀb``).

Collapsed form (:func:`line_prior_factors`, the default). Without a robust kernel the sum
over a step's ``k`` lines is a quadratic in ``t`` plus one in ``θ``:

.. math::

    \sum_i \frac{(n_i·t − c_i)^2}{σ_{r,i}^2} = (t − p^*)ᵀ M (t − p^*) + \text{const},
    \quad M = \sum_i \frac{n_i n_iᵀ}{σ_{r,i}^2}, \quad M p^* = \sum_i \frac{c_i n_i}{σ_{r,i}^2},

``c_i = ρ_i − r_i``: ONE translation prior at ``p*`` with square-root information ``U``,
``UᵀU = M`` (upper Cholesky factor; when every line is parallel ``M`` has rank one, ``U``'s
second row is zero and ``p*`` is the minimum-norm solution — the right-hand side lies in
``M``'s range, so the identity still holds). And ONE rotation prior at the
information-weighted mean ``θ̄ = θ*_0 + Σ w_i wrap(θ*_i − θ*_0) / W``, ``w_i = σ_{φ,i}^{-2}``,
``W = Σ w_i``, with ``σ = W^{-1/2}``: exact while ``|θ − θ̄|`` plus the spread of the
``θ*_i`` stays below π (the ``θ*_i`` are all estimates of the heading, degrees apart).
The linearization (``AᵀA``, ``Aᵀb``) then equals that of the stacked custom factor at
every pose; ``error()`` differs from it by a constant.

Scope. Only diagonal measurement covariances separate into the two priors (a correlated
``[φ, r]`` couples ``θ`` and ``t``), and only without a kernel: the stacked factor's robust
weight is one per measurement from the norm of its whitened 2-vector, and no built-in
factor on a ``Pose2`` carries both rows with an error linear in ``(t, θ)``. Corners
(``R(θ)ᵀ(p − t)``, not linear in ``(t, θ)`` jointly) stay on the custom factor.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import gtsam
import numpy as np

from factors.lines import wrap_angle

__all__ = [
    "LineCollapse",
    "collapse_line_measurements",
    "collapsed_prior_factors",
    "line_prior_factors",
    "separable_covariances",
    "side_normalized_lines",
]

#: Eigenvalue ratio below which the normal matrix counts as rank one (parallel lines).
_RANK_TOL = 1e-12


def separable_covariances(covariances: np.ndarray) -> bool:
    """Whether every ``[φ, r]`` covariance is diagonal (the case the priors represent).

    Parameters
    ----------
    covariances
        ``(k, 2, 2)`` measurement covariances.

    Returns
    -------
    bool
        True if all off-diagonal entries are exactly zero.
    """
    c = np.asarray(covariances, dtype=float).reshape(-1, 4)
    return not (c[:, 1].any() or c[:, 2].any())


def _xy(pose: gtsam.Pose2 | np.ndarray) -> tuple[float, float]:
    if isinstance(pose, gtsam.Pose2):
        return pose.x(), pose.y()
    return float(pose[0]), float(pose[1])


def side_normalized_lines(
    lines_world: np.ndarray, pose_side: gtsam.Pose2 | np.ndarray
) -> np.ndarray:
    """World lines normalized to the side of the robot at ``pose_side``.

    Parameters
    ----------
    lines_world
        ``(k, 2)`` world lines ``[α_W_rad, ρ_W_m]``.
    pose_side
        Reference pose (``gtsam.Pose2`` or ``[x_m, y_m, θ_rad]``, world frame).

    Returns
    -------
    numpy.ndarray
        ``(k, 2)`` ``[α, ρ]`` with ``ρ − n·t ≥ 0`` at the reference position (``[α_W + π,
        −ρ_W]`` where the robot is on the far side; the same sign rule, ``−0`` included, as
        :func:`factors.lines.predict_lines`).
    """
    x, y = _xy(pose_side)
    lines = np.asarray(lines_world, dtype=float).reshape(-1, 2)
    a, rho = lines[:, 0], lines[:, 1]
    sign = np.copysign(1.0, rho - x * np.cos(a) - y * np.sin(a))
    return np.column_stack([np.where(sign < 0, a + math.pi, a), sign * rho])


def _translation_sqrt_info(
    a: float, b: float, d: float, r0: float, r1: float
) -> tuple[np.ndarray, np.ndarray]:
    """For ``M = [[a, b], [b, d]]`` (PSD): upper ``U`` with ``UᵀU = M`` and ``p*``, ``M p* = r``.

    Closed-form 2×2 algebra in floats: this runs once per step on the online path, where
    the call overhead of ``numpy.linalg`` would cost more than the arithmetic.
    """
    half_tr = 0.5 * (a + d)
    disc = math.sqrt(0.25 * (a - d) ** 2 + b * b)
    lam_max, lam_min = half_tr + disc, half_tr - disc
    if lam_min > _RANK_TOL * lam_max:
        u00 = math.sqrt(a)
        u01 = b / u00
        u11 = math.sqrt(max(d - u01 * u01, 0.0))
        det = a * d - b * b
        U = np.array([[u00, u01], [0.0, u11]])
        return U, np.array([(d * r0 - b * r1) / det, (a * r1 - b * r0) / det])
    # Rank one: M = λ v vᵀ. U = [√λ vᵀ; 0] is upper triangular; p* the minimum-norm point.
    # v from the larger diagonal entry's column of M (well conditioned; M ≠ 0 here).
    vx, vy = (a, b) if a >= d else (b, d)
    norm = math.hypot(vx, vy)
    vx, vy = vx / norm, vy / norm
    sl = math.sqrt(lam_max)
    proj = (vx * r0 + vy * r1) / lam_max
    return np.array([[sl * vx, sl * vy], [0.0, 0.0]]), np.array([vx * proj, vy * proj])


class LineCollapse(NamedTuple):
    """A step's lines summed into the two quadratics of the collapsed form.

    Attributes
    ----------
    m00, m01, m11
        ``M = Σ n nᵀ / σ_r²`` (world frame, m⁻²).
    r0, r1
        ``M p* = [r0, r1]`` (m⁻¹).
    theta_rad
        ``θ̄``, the information-weighted mean heading.
    w_sum
        ``W = Σ σ_φ⁻²`` (rad⁻²): the rotation prior's information.
    """

    m00: float
    m01: float
    m11: float
    r0: float
    r1: float
    theta_rad: float
    w_sum: float


def _checked(
    lines_world: np.ndarray, z_meas: np.ndarray, covariances: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    z = np.asarray(z_meas, dtype=float).reshape(-1, 2)
    cov = np.asarray(covariances, dtype=float).reshape(-1, 2, 2)
    lines_w = np.asarray(lines_world, dtype=float).reshape(-1, 2)
    k = len(lines_w)
    if z.shape != (k, 2) or cov.shape != (k, 2, 2):
        raise ValueError(f"{k} lines but {len(z)} measurements and {len(cov)} covariances")
    if cov[:, 0, 1].any() or cov[:, 1, 0].any():
        raise ValueError("line priors need diagonal covariances with positive variances")
    return lines_w, z, cov


def _side(a_w: float, rho_w: float, x: float, y: float) -> tuple[float, float, float, float]:
    """``(n_x, n_y, ρ, α)`` of a world line on the robot's side (the rule of
    :func:`side_normalized_lines`, ``−0`` flips too)."""
    nx, ny = math.cos(a_w), math.sin(a_w)
    if math.copysign(1.0, rho_w - x * nx - y * ny) < 0.0:
        return -nx, -ny, -rho_w, a_w + math.pi
    return nx, ny, rho_w, a_w


def collapse_line_measurements(
    lines_world: np.ndarray,
    z_meas: np.ndarray,
    covariances: np.ndarray,
    pose_side: gtsam.Pose2 | np.ndarray,
) -> LineCollapse:
    """Sum ``k ≥ 1`` line measurements into :class:`LineCollapse` (the module docstring).

    Parameters are those of :func:`line_prior_factors`.

    Raises
    ------
    ValueError
        On mismatched shapes, ``k = 0``, or a covariance that is not diagonal with
        positive variances.
    """
    lines_w, z, cov = _checked(lines_world, z_meas, covariances)
    if len(lines_w) == 0:
        raise ValueError("no lines to collapse")
    x, y = _xy(pose_side)
    # One scalar pass over the (few) lines: cheaper than a dozen small numpy calls.
    a00 = a01 = a11 = r0 = r1 = 0.0  # M and its right-hand side
    anchor = w_sum = off_sum = 0.0
    rows = zip(lines_w.tolist(), z.tolist(), cov.tolist(), strict=True)
    for i, ((a_w, rho_w), (phi, r), ((var_phi, _), (_, var_r))) in enumerate(rows):
        if not (var_phi > 0.0 and var_r > 0.0):
            raise ValueError("line priors need diagonal covariances with positive variances")
        nx, ny, rho, alpha = _side(a_w, rho_w, x, y)
        c = rho - r  # n·t* = c for the position the range row wants
        theta_star = alpha - phi
        w = 1.0 / var_r
        a00 += w * nx * nx
        a01 += w * nx * ny
        a11 += w * ny * ny
        r0 += w * c * nx
        r1 += w * c * ny
        # Offsets from one anchor, wrapped: a plain mean of angles near ±π would be wrong.
        if i == 0:
            anchor = theta_star
        w_sum += 1.0 / var_phi
        off_sum += (1.0 / var_phi) * wrap_angle(theta_star - anchor)
    return LineCollapse(a00, a01, a11, r0, r1, anchor + off_sum / w_sum, w_sum)


def collapsed_prior_factors(pose_key: int, collapse: LineCollapse) -> list[gtsam.NonlinearFactor]:
    """One ``PoseTranslationPrior2D`` and one ``PoseRotationPrior2D`` from a collapse.

    Parameters
    ----------
    pose_key
        Key of the ``Pose2`` variable.
    collapse
        The step's :class:`LineCollapse` (from :func:`collapse_line_measurements` or an
        equivalent compiled path).
    """
    c = collapse
    U, p_star = _translation_sqrt_info(c.m00, c.m01, c.m11, c.r0, c.r1)
    key = int(pose_key)
    return [
        gtsam.PoseTranslationPrior2D(
            key, p_star, gtsam.noiseModel.Gaussian.SqrtInformation(U, False)
        ),
        gtsam.PoseRotationPrior2D(
            key,
            gtsam.Rot2(c.theta_rad),
            gtsam.noiseModel.Isotropic.Sigma(1, 1.0 / math.sqrt(c.w_sum)),
        ),
    ]


def line_prior_factors(
    pose_key: int,
    lines_world: np.ndarray,
    z_meas: np.ndarray,
    covariances: np.ndarray,
    pose_side: gtsam.Pose2 | np.ndarray,
    *,
    collapse: bool = True,
) -> list[gtsam.NonlinearFactor]:
    """Built-in factors equal to a step's line measurements (see the module docstring).

    Parameters
    ----------
    pose_key
        Key of the ``Pose2`` variable.
    lines_world
        ``(k, 2)`` associated world map lines ``[α_W_rad, ρ_W_m]``.
    z_meas
        ``(k, 2)`` measured robot-frame lines ``[φ_rad, r_m]``.
    covariances
        ``(k, 2, 2)`` diagonal measurement covariances.
    pose_side
        The pose at which each line's side is chosen (the association's predicted pose).
    collapse
        True: one ``PoseTranslationPrior2D`` and one ``PoseRotationPrior2D`` for all ``k``
        lines (same linearization; error off by a constant). False: one pair per line,
        whose errors sum to the stacked factor's error exactly.

    Returns
    -------
    list of gtsam.NonlinearFactor
        Empty for ``k = 0``.

    Raises
    ------
    ValueError
        On mismatched shapes or a covariance that is not diagonal with positive variances.
    """
    lines_w, z, cov = _checked(lines_world, z_meas, covariances)
    if len(lines_w) == 0:
        return []
    if collapse:
        return collapsed_prior_factors(
            pose_key, collapse_line_measurements(lines_w, z, cov, pose_side)
        )
    key = int(pose_key)
    x, y = _xy(pose_side)
    out: list[gtsam.NonlinearFactor] = []
    rows = zip(lines_w.tolist(), z.tolist(), cov.tolist(), strict=True)
    for (a_w, rho_w), (phi, r), ((var_phi, _), (_, var_r)) in rows:
        if not (var_phi > 0.0 and var_r > 0.0):
            raise ValueError("line priors need diagonal covariances with positive variances")
        nx, ny, rho, alpha = _side(a_w, rho_w, x, y)
        c = rho - r
        sr = math.sqrt(var_r)
        U = np.array([[-nx / sr, -ny / sr], [0.0, 0.0]])
        noise = gtsam.noiseModel.Gaussian.SqrtInformation(U, False)
        out.append(gtsam.PoseTranslationPrior2D(key, np.array([nx * c, ny * c]), noise))
        rot_noise = gtsam.noiseModel.Isotropic.Sigma(1, math.sqrt(var_phi))
        out.append(gtsam.PoseRotationPrior2D(key, gtsam.Rot2(alpha - phi), rot_noise))
    return out
