r"""``ekf_refine``: the EKF with the walls seen in its state (EKF-SLAM, the map as prior).

State: the pose ``x̂`` (a ``gtsam.Pose2``, body tangent) and the lines ``ℓⱼ = [α_W, ρ_W]`` of
the walls seen so far; one joint covariance ``Σ`` over ``[δx (3), δℓ₁ (2), …]``.

- **Augment.** A wall first measured (or a wall of a corner first measured) joins with the
  map's line as its mean, its prior covariance ``C_j``
  (:func:`graphloc.estimators.refine.map_prior_sigmas`) and no correlation.
- **Predict** (odometry ``u``, covariance ``Q``): ``x̂⁻ = x̂ · u``,
  ``Σ_xx⁻ = F Σ_xx Fᵀ + Q``, ``Σ_xℓ⁻ = F Σ_xℓ`` with ``F = Ad(u⁻¹)``; the lines do not move.
- **Update.** Each wall measurement ``z = h(x, ℓⱼ)`` (``factors.lines.predict_line``) and
  each corner measurement ``z = R(θ)ᵀ (A⁻¹ρ − t)`` on its two walls' lines
  (``factors.corner_factors.corner_from_lines``) are whitened by their covariance and
  stacked: error ``e``, Jacobian ``H`` in the pose and the lines. Then
  ``S = H Σ Hᵀ + I``, ``K = Σ Hᵀ S⁻¹``, ``δ = −K e``, ``x̂ = x̂⁻ · Exp(δ_x)``,
  ``ℓ = ℓ⁻ + δ_ℓ``, ``Σ = (I − KH) Σ (I − KH)ᵀ + K Kᵀ`` (Joseph form).

This is one Gauss–Newton step of ``isam2_refine``'s graph with the older poses
marginalized: the same model, filtered. The robust kernel, when set, weighs each
measurement as in the stacked factor (IRLS weight at the prediction).
"""

from __future__ import annotations

import numpy as np

from factors.corner_factors import MIN_CORNER_DET, corner_from_lines
from factors.corners import predict_corner
from factors.line_factors import kernel_weights, sqrt_information
from factors.lines import line_residual, predict_line
from graphloc.estimators.base import StepUpdate, Trajectory
from graphloc.estimators.ekf import EkfEstimator
from graphloc.estimators.matched import measurement_arrays
from graphloc.estimators.refine import MapPrior
from graphloc.measurements import StepData

__all__ = ["EkfRefineEstimator"]


class EkfRefineEstimator(MapPrior, EkfEstimator):
    """EKF-SLAM over the walls seen, the map as their prior."""

    name = "ekf_refine"

    def _reset(self) -> None:
        super()._reset()
        self.slot: dict[int, int] = {}  # wall index → its rows in the state after the pose
        self.lines = np.zeros((0, 2))
        self.S = self.cov0.copy()  # joint covariance
        self.sightings = np.zeros(len(self.world_map.walls), dtype=int)

    def _add_wall(self, j: int) -> int:
        if j not in self.slot:
            self.slot[j] = len(self.lines)
            self.lines = np.vstack([self.lines, self.world_map.lines[j]])
            n = self.S.shape[0]
            grown = np.zeros((n + 2, n + 2))
            grown[:n, :n] = self.S
            grown[n:, n:] = self.prior_covariances[j]
            self.S = grown
        return 3 + 2 * self.slot[j]

    def _step(self, data: StepData) -> StepUpdate:
        prev = self.pose
        pred = self._predict_and_associate(data, self.pose, self.S[:3, :3])
        if data.odometry is not None and self._n > 0:
            F = np.asarray(prev.between(pred.pose).inverse().AdjointMap())
            self.S[:3, 3:] = F @ self.S[:3, 3:]
            self.S[3:, :3] = self.S[:3, 3:].T
        self.S[:3, :3] = pred.covariance
        self.pose = pred.pose
        if pred.association.n_accepted:
            self._update(data, pred)
        self.P = self.S[:3, :3].copy()
        return StepUpdate(self.pose, self.P, pred)

    def _update(self, data: StepData, pred) -> None:
        wall_idx, _, z, cov, _, zc, covc = measurement_arrays(
            pred.association, data.feature_stack, self.world_map
        )
        corner_idx = pred.association.map_index[~pred.association.is_wall]
        rows: list[tuple[np.ndarray, list[tuple[int, np.ndarray]], np.ndarray, np.ndarray]] = []
        for j, zj, cj in zip(wall_idx, z, cov, strict=True):
            col = self._add_wall(int(j))
            zp, J_pose, J_line = predict_line(self.pose, self.lines[self.slot[int(j)]])
            rows.append((line_residual(zp, zj), [(col, J_line)], J_pose, cj))
        measured = set(np.asarray(wall_idx, dtype=int).tolist())
        for c, zk, ck in zip(corner_idx, zc, covc, strict=True):
            i, k = (int(w) for w in self.world_map.corner_walls[c])
            if (
                abs(np.sin(self.world_map.lines[k, 0] - self.world_map.lines[i, 0]))
                < MIN_CORNER_DET
            ):
                continue
            ci, ck_col = self._add_wall(i), self._add_wall(k)
            measured |= {i, k}
            p, J1, J2 = corner_from_lines(self.lines[self.slot[i]], self.lines[self.slot[k]])
            zp, J_pose, J_point = predict_corner(self.pose, p)
            rows.append((zp - zk, [(ci, J_point @ J1), (ck_col, J_point @ J2)], J_pose, ck))
        self.sightings[sorted(measured)] += 1
        if not rows:
            return
        n = self.S.shape[0]
        e = np.zeros(2 * len(rows))
        H = np.zeros((2 * len(rows), n))
        for r, (res, line_blocks, J_pose, c) in enumerate(rows):
            W = sqrt_information(np.asarray(c).reshape(1, 2, 2))[0]
            e[2 * r : 2 * r + 2] = W @ res
            H[2 * r : 2 * r + 2, :3] = W @ J_pose
            for col, J in line_blocks:
                H[2 * r : 2 * r + 2, col : col + 2] += W @ J
        if self.config.robust_kernel != "none":
            w = kernel_weights(
                np.hypot(e[0::2], e[1::2]),
                self.config.robust_kernel,
                self.config.robust_kernel_param,
            )
            sw = np.repeat(np.sqrt(w), 2)
            e, H = e * sw, H * sw[:, None]
        S_in = H @ self.S @ H.T + np.eye(len(e))
        K = np.linalg.solve(S_in, H @ self.S).T
        delta = -K @ e
        IKH = np.eye(n) - K @ H
        S_new = IKH @ self.S @ IKH.T + K @ K.T
        self.S = 0.5 * (S_new + S_new.T)
        self.pose = self.pose.retract(delta[:3])
        self.lines = self.lines + delta[3:].reshape(-1, 2)

    def finish(self) -> Trajectory:
        traj = super().finish()
        lines = np.array(self.world_map.lines, dtype=float).reshape(-1, 2)
        covs = self.prior_covariances.copy()
        for j, s in self.slot.items():
            lines[j] = self.lines[s]
            covs[j] = self.S[3 + 2 * s : 5 + 2 * s, 3 + 2 * s : 5 + 2 * s]
        return Trajectory(
            traj.name,
            traj.indices,
            traj.poses,
            traj.covariances,
            traj.kidnap_steps,
            lines,
            map_line_covariances=covs,
            map_sightings=self.sightings.copy(),
        )
