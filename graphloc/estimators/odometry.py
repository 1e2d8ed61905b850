r"""Dead reckoning: odometry increments composed, covariance grown, features ignored.

``x_k = x_{k−1} · u_k`` and ``P_k = F P_{k−1} Fᵀ + Q_k`` with ``F = Ad(u_k⁻¹)``, the
covariance in the body tangent (see :mod:`graphloc.estimators.prediction`). The baseline every
other estimator is measured against.
"""

from __future__ import annotations

from graphloc.estimators.base import Estimator, StepUpdate
from graphloc.estimators.prediction import predict_pose
from graphloc.measurements import StepData

__all__ = ["OdometryEstimator"]


class OdometryEstimator(Estimator):
    """Odometry only."""

    name = "odometry"

    def _reset(self) -> None:
        self.pose = self.pose0
        self.P = self.cov0.copy()

    def _step(self, data: StepData) -> StepUpdate:
        if data.odometry is not None:
            self.pose, self.P = predict_pose(self.pose, self.P, data.odometry)
        return StepUpdate(self.pose, self.P, None)
