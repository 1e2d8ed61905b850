r"""Many small EKFs stepped together: the tracked pose hypotheses of global localization.

Each of ``K`` filters holds a pose ``x̂ₖ`` and a body-tangent covariance ``Pₖ``; all see the
same step. One step is :class:`~graphloc.estimators.ekf.EkfEstimator`'s, batched:

- predict through the common increment ``u`` (covariance ``Q``): ``x̂ₖ⁻ = x̂ₖ · u``,
  ``Pₖ⁻ = F Pₖ Fᵀ + Q`` with ``F = Ad(u⁻¹)``, one stacked product for all ``k``;
- associate from each ``(x̂ₖ⁻, Pₖ⁻)`` (one compiled call per filter), re-associated with the
  recovery boost when the kidnap statistic finds the step suspicious, as every estimator
  does (:mod:`graphloc.estimators.base`);
- every filter's matches stacked into one array: the predicted lines
  ``[α − θ, ρ − x cos α − y sin α]`` (normalized) and corners ``R(θ)ᵀ(p − t)``, their
  Jacobians, whitening by the square-root information and the robust weights, for all
  measurements of all filters at once;
- the update ``S = H P⁻ Hᵀ + I``, ``K = P⁻ Hᵀ S⁻¹``, ``x̂ = x̂⁻ · Exp(−K e)`` and the Joseph
  form, for all filters in one stacked solve: a filter with fewer matches than the most
  has zero rows added to ``H`` and ``e``, which adds identity blocks to ``S`` and changes
  neither ``K e`` nor ``K H`` nor ``K Kᵀ``.

The results are the per-filter EKF's to rounding (held by the tests). :func:`bank_supported`
says which settings the bank covers: the body-frame EKF on a known map, without the
odometry's calibration as a state; for the others the tracker steps one EKF per hypothesis.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass

import gtsam
import numpy as np

from factors.line_factors import _weights_from_squared, sqrt_information
from factors.lines import wrap_angle
from graphloc.association.gate import Association, associate, gate_threshold
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.estimators.kidnap import KidnapMonitor, multipath_candidates
from graphloc.estimators.prediction import check_state, odometry_covariance
from graphloc.measurements import FeatureKind, StepData
from graphloc.world.linemap import LineMap

__all__ = ["BankStep", "FilterBank", "bank_supported", "compose", "retract"]


def bank_supported(config: EstimatorsConfig) -> bool:
    """Whether :class:`FilterBank` steps filters of these settings as ``EkfEstimator`` does."""
    return config.ekf_frame == "body" and not config.calibrate_odometry and config.map_line_known


def compose(poses: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``xₖ · d`` for ``(K, 3)`` poses ``[x, y, θ]``, increments ``d`` ``(3,)`` or ``(K, 3)``."""
    d = np.broadcast_to(np.asarray(delta, dtype=float), poses.shape)
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    return np.column_stack(
        [
            poses[:, 0] + c * d[:, 0] - s * d[:, 1],
            poses[:, 1] + s * d[:, 0] + c * d[:, 1],
            wrap_angle(poses[:, 2] + d[:, 2]),
        ]
    )


def retract(poses: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``xₖ · Exp(δₖ)`` (Pose2's exponential map) for ``(K, 3)`` poses and tangents."""
    vx, vy, w = delta[:, 0], delta[:, 1], delta[:, 2]
    small = np.abs(w) < 1e-10
    safe = np.where(small, 1.0, w)
    sw, cw = np.sin(w), np.cos(w)
    tx = np.where(small, vx, (sw * vx - (1.0 - cw) * vy) / safe)
    ty = np.where(small, vy, ((1.0 - cw) * vx + sw * vy) / safe)
    return compose(poses, np.column_stack([tx, ty, w]))


@dataclass(frozen=True)
class BankStep:
    """The filters after one step.

    Attributes
    ----------
    poses, covariances
        ``(K, 3)`` ``[x_m, y_m, θ_rad]`` world frame and ``(K, 3, 3)`` body tangent.
    associations
        Each filter's association (the one its update fused).
    """

    poses: np.ndarray
    covariances: np.ndarray
    associations: tuple[Association, ...]


class FilterBank:
    """``K`` EKFs on one map, stepped together (see the module notes).

    Parameters
    ----------
    world_map, config, sonar
        As for :func:`graphloc.estimators.create` (``config`` as :func:`bank_supported`).
    name
        The estimator named in a state error.
    """

    def __init__(
        self, world_map: LineMap, config: EstimatorsConfig, sonar: SonarConfig, name: str = "ekf"
    ):
        self.world_map, self.config, self.sonar, self.name = world_map, config, sonar, name
        self.gate_d2 = gate_threshold(config.gate_probability)
        self.monitor = KidnapMonitor(config.kidnap_nis_threshold, config.kidnap_steps)
        s_xy, s_th = config.recovery_sigma_xy_m, math.radians(config.recovery_sigma_theta_deg)
        self.recovery_boost = np.diag([s_xy**2, s_xy**2, s_th**2]) if s_xy > 0 else None

    def _associate(self, data: StepData, pose: np.ndarray, P: np.ndarray) -> Association:
        return associate(
            data.feature_stack,
            gtsam.Pose2(float(pose[0]), float(pose[1]), float(pose[2])),
            P,
            self.world_map,
            gate_d2=self.gate_d2,
            ambiguity_margin=self.config.ambiguity_margin,
            max_range_m=self.sonar.max_range_m,
            visibility_margin_m=self.config.visibility_margin_m,
        )

    def _associate_all(
        self, data: StepData, poses: np.ndarray, P: np.ndarray, recover: bool
    ) -> list[Association]:
        """Each filter's association; ``P`` is widened in place where recovery is taken."""
        stack = data.feature_stack
        out = [self._associate(data, poses[k], P[k]) for k in range(poses.shape[0])]
        if not recover:
            return out
        for k in np.flatnonzero(self._statistics(out, stack) > self.monitor.threshold):
            P_wide = P[k] + self.recovery_boost
            wide = self._associate(data, poses[k], P_wide)
            if wide.n_accepted and not self.monitor.suspicious(wide, stack):
                out[k], P[k] = wide, P_wide
        return out

    @staticmethod
    def _statistics(assoc: list[Association], stack) -> np.ndarray:
        """:meth:`KidnapMonitor.statistic` of each association (``nan``: fewer than two)."""
        values = np.array([a.nearest_d2 for a in assoc], dtype=float).reshape(len(assoc), -1)
        if values.shape[1] == len(stack) and values.shape[1] > 1:
            values = values[:, ~multipath_candidates(stack)]
        if values.shape[1] == 0:
            return np.full(len(assoc), np.nan)
        finite = np.isfinite(values)
        n = np.count_nonzero(finite, axis=1)
        v = np.sort(np.where(finite, values, np.inf), axis=1)  # the finite ones first
        rows, half = np.arange(v.shape[0]), n // 2
        hi = v[rows, np.minimum(half, v.shape[1] - 1)]
        lo = v[rows, np.maximum(half - 1, 0)]
        # statistics.median: the middle one, or the mean of the two middle ones.
        med = np.where(n % 2 == 1, hi, (lo + hi) / 2)
        return np.where(n >= 2, med, np.nan)

    def step(self, data: StepData, poses: np.ndarray, covariances: np.ndarray) -> BankStep:
        """One step of every filter from ``(K, 3)`` poses and ``(K, 3, 3)`` covariances.

        ``data.odometry`` ``None``: no prediction (a filter's first step).

        Raises
        ------
        GraphlocError
            When a filter's state stops being finite or positive definite.
        """
        if not self.config.use_corners and data.features:
            walls = tuple(f for f in data.features if f.kind is FeatureKind.WALL)
            data = dataclasses.replace(data, features=walls)
        poses = np.asarray(poses, dtype=float).reshape(-1, 3)
        P = np.asarray(covariances, dtype=float).reshape(-1, 3, 3).copy()
        if data.odometry is not None:
            u = data.odometry.pose
            F = u.inverse().AdjointMap()
            P = F @ P @ F.T + odometry_covariance(data.odometry)
            P = 0.5 * (P + np.swapaxes(P, 1, 2))
            poses = compose(poses, np.array([u.x(), u.y(), u.theta()]))
        recover = data.odometry is not None and self.recovery_boost is not None
        assoc = self._associate_all(data, poses, P, recover)
        e, H, owner = self._measurements(data, poses, assoc)
        poses, P = self._update(poses, P, e, H, owner)
        if not _all_sound(poses, P):  # name the first broken filter's step as a filter would
            for k in range(poses.shape[0]):
                check_state(poses[k], P[k], data.index, self.name)
        return BankStep(poses, P, tuple(assoc))

    def _measurements(
        self, data: StepData, poses: np.ndarray, assoc: list[Association]
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Whitened errors ``(n, 2)``, Jacobians ``(n, 2, 3)`` and filter of each match.

        Per filter its lines first, then its corners, each in the association's order: the
        rows of the stacked factor.
        """
        stack, wm = data.feature_stack, self.world_map
        matched = [(k, a) for k, a in enumerate(assoc) if a.n_accepted]
        if not matched:
            return np.zeros((0, 2)), np.zeros((0, 2, 3)), np.zeros(0, dtype=int)
        owner = np.concatenate([np.full(a.n_accepted, k) for k, a in matched])
        rows = np.concatenate([a.stack_rows for _, a in matched])
        index = np.concatenate([a.map_index for _, a in matched])
        corner = ~np.concatenate([a.is_wall for _, a in matched])
        order = np.lexsort((corner, owner))
        owner, rows, index, corner = owner[order], rows[order], index[order], corner[order]
        z, pose = stack.z[rows], poses[owner]
        r, J = np.empty((owner.size, 2)), np.empty((owner.size, 2, 3))
        wall = ~corner
        r[wall], J[wall] = _line_rows(pose[wall], wm.lines[index[wall]], z[wall])
        pts = wm.corner_points[index[corner]].reshape(-1, 2)
        r[corner], J[corner] = _corner_rows(pose[corner], pts, z[corner])
        S = sqrt_information(stack.covariance[rows])
        e = np.matmul(S, r[:, :, None])[:, :, 0]
        H = np.matmul(S, J)
        if self.config.robust_kernel != "none":
            sq = e[:, 0] * e[:, 0] + e[:, 1] * e[:, 1]
            kernel, param = self.config.robust_kernel, self.config.robust_kernel_param
            sw = np.sqrt(_weights_from_squared(sq, kernel, param))
            e, H = e * sw[:, None], H * sw[:, None, None]
        return e, H, owner

    @staticmethod
    def _update(
        poses: np.ndarray, P: np.ndarray, e: np.ndarray, H: np.ndarray, owner: np.ndarray
    ) -> tuple[np.ndarray, np.ndarray]:
        """The Joseph-form update of every filter with matches, zero rows padding the rest."""
        if owner.size == 0:
            return poses, P
        count = np.bincount(owner)  # owner is sorted: each filter's rows are one run
        ks = np.flatnonzero(count)
        count = count[ks]
        row = np.repeat(np.arange(ks.size), count)
        m = 2 * int(count.max())
        slot = np.arange(owner.size) - (np.cumsum(count) - count)[row]
        Hp = np.zeros((ks.size, m // 2, 2, 3))
        ep = np.zeros((ks.size, m // 2, 2))
        Hp[row, slot], ep[row, slot] = H, e
        Hp, ep = Hp.reshape(ks.size, m, 3), ep.reshape(ks.size, m)
        Pk = P[ks]
        HP = Hp @ Pk
        S = HP @ np.swapaxes(Hp, 1, 2) + np.eye(m)
        K = np.swapaxes(np.linalg.solve(S, HP), 1, 2)  # P Hᵀ S⁻¹
        delta = -np.einsum("kij,kj->ki", K, ep)
        IKH = np.eye(3) - K @ Hp
        P_new = IKH @ Pk @ np.swapaxes(IKH, 1, 2) + K @ np.swapaxes(K, 1, 2)
        poses, P = poses.copy(), P.copy()
        poses[ks] = retract(poses[ks], delta)
        P[ks] = 0.5 * (P_new + np.swapaxes(P_new, 1, 2))
        return poses, P


def _all_sound(poses: np.ndarray, P: np.ndarray) -> bool:
    """Whether every state is finite with a positive-definite covariance (``check_state``)."""
    if not (np.isfinite(poses).all() and np.isfinite(P).all()):
        return False
    S = 0.5 * (P + np.swapaxes(P, 1, 2))
    a, b, c = S[:, 0, 0], S[:, 0, 1], S[:, 0, 2]
    d, e, f = S[:, 1, 1], S[:, 1, 2], S[:, 2, 2]
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    return bool(((a > 0.0) & (a * d - b * b > 0.0) & (det > 0.0)).all())


def _line_rows(
    poses: np.ndarray, lines: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Residual ``h − z`` (angle wrapped) and pose Jacobian of each line, as ``predict_lines``."""
    a_w = lines[:, 0]
    ca, sa = np.cos(a_w), np.sin(a_w)
    rho = lines[:, 1] - poses[:, 0] * ca - poses[:, 1] * sa
    sign = np.copysign(1.0, rho)
    rel = a_w - poses[:, 2]
    c, s = sign * np.cos(rel), sign * np.sin(rel)
    alpha = np.arctan2(s, c)
    alpha[alpha <= -math.pi] = math.pi
    r = np.column_stack([wrap_angle(alpha - z[:, 0]), sign * rho - z[:, 1]])
    J = np.zeros((a_w.size, 2, 3))
    J[:, 0, 2] = -1.0
    J[:, 1, 0], J[:, 1, 1] = -c, -s
    return r.reshape(-1, 2), J


def _corner_rows(
    poses: np.ndarray, points: np.ndarray, z: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Residual ``h − z`` and pose Jacobian of each corner, as ``predict_corners``."""
    c, s = np.cos(poses[:, 2]), np.sin(poses[:, 2])
    dx, dy = points[:, 0] - poses[:, 0], points[:, 1] - poses[:, 1]
    zx, zy = c * dx + s * dy, -s * dx + c * dy
    J = np.zeros((dx.size, 2, 3))
    J[:, 0, 0] = J[:, 1, 1] = -1.0
    J[:, 0, 2], J[:, 1, 2] = zy, -zx
    return np.column_stack([zx - z[:, 0], zy - z[:, 1]]).reshape(-1, 2), J
