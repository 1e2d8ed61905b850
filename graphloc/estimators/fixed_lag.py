r"""Fixed-lag smoothing: iSAM2 over a sliding window, bounded memory for unbounded runs.

``gtsam.IncrementalFixedLagSmoother`` with a lag of ``fixed_lag_steps``; the timestamp of
pose ``n`` is ``n``, so the window keeps the poses ``n − lag … n`` and marginalizes the
older ones into a prior on the window (their information is kept, their variables
dropped). Each step adds the same new factors as :mod:`graphloc.estimators.isam2` and
reports the estimate and marginal covariance of the newest pose.

The trajectory from :meth:`FixedLagEstimator.finish` is the fixed-lag smoothed one: each
pose's estimate and marginal covariance from the window shortly before it leaves, and the
window's estimates at the end. Departing poses are read in blocks of
``b = min(DEPARTURE_BLOCK, lag + 1)``: when pose ``k₀`` (a multiple of ``b``) is about to
leave, poses ``k₀ … k₀ + b − 1`` are read from that update, so pose ``k`` carries
``lag − (k − k₀)`` later steps of smoothing, between ``lag − b + 1`` and ``lag``. Why: a
marginal deep in the window costs a pass over the whole window's Bayes tree after each
update, and the first of a block's marginals pays it for all of them (the cached
shortcuts serve the rest). The odometry's calibration ``c`` (``calibrate_odometry``) is
constant over the run and linked to every odometry factor: its timestamp is renewed at
every step, so it never leaves the window, and the online state is the joint marginal of
the newest pose and ``c``.

With an uncertain map the line variables are constant too and are treated alike: from
its first sighting a wall's ``L(j)`` has its timestamp renewed at every step, so the
departing poses are marginalized onto the lines they saw and a wall seen again later (a
second lap) is the same variable, with all it learned. The window then holds the newest
poses and every wall seen so far (memory bounded by the map, not by the run). Why not
marginalize a wall once unseen for a lag: its next sighting would need a fresh variable
with the map's prior ``N(ℓ_j, C_j)``, although the wall's error ``ℓ_true − ℓ_j`` is the
same one the marginalized poses (and through them the window) already carry; the prior
is then counted twice, and the poses that see the wall again get a covariance smaller than
their error (office_asbuilt, Cauchy, 75 trials: NEES 3.42 on the second lap against
``isam2_refine``'s 3.29, and 3.27 with every wall kept).

With line variables each measurement is its own factor
(``StepGraphBuilder(one_factor_per_step=False)``), not one stacked factor per step as in
iSAM2 and batch: the smoother's results depend on which measurements share a factor (its
relinearization and marginalization work factor by factor; on office_asbuilt one factor
per step moved the smoothed poses by up to 0.9 mm), and per measurement they stay those of
the single factors.
"""

from __future__ import annotations

import gtsam
import numpy as np

from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.estimators.base import Estimator, RowBuffer, StepUpdate, Trajectory
from graphloc.estimators.graph import CALIBRATION_KEY, StepGraphBuilder, X
from graphloc.estimators.isam2 import isam2_params, joint_pose_calibration
from graphloc.estimators.prediction import pose_to_array
from graphloc.measurements import StepData

__all__ = ["DEPARTURE_BLOCK", "FixedLagEstimator"]

#: Departing poses are read from the window this many at a time (see the module docstring).
DEPARTURE_BLOCK = 5


class FixedLagEstimator(Estimator):
    """Incremental fixed-lag smoother over odometry and stacked sonar factors."""

    name = "fixed_lag"

    def __init__(self, world_map, config: EstimatorsConfig, sonar: SonarConfig | None = None):
        super().__init__(world_map, config, sonar)
        self.lag = float(config.fixed_lag_steps)
        self.block = min(DEPARTURE_BLOCK, int(config.fixed_lag_steps) + 1)

    def _reset(self) -> None:
        self.smoother = gtsam.IncrementalFixedLagSmoother(self.lag, isam2_params(self.config))
        self.builder = StepGraphBuilder(self.world_map, self.config, one_factor_per_step=False)
        self._smoothed = RowBuffer(12)  # pose (3) and covariance (9) of each departed pose
        self.pose = self.pose0
        self.P = self.cov0.copy()

    def _step(self, data: StepData) -> StepUpdate:
        n = self._n
        prior_c = self._calibration_prior(data)
        if prior_c is not None:  # c becomes a state, uncorrelated with the pose
            self.calibration = np.zeros(3)
            self.joint_P = np.zeros((6, 6))
            self.joint_P[:3, :3], self.joint_P[3:, 3:] = self.P, prior_c
        prev = (self.pose0, self.cov0) if n == 0 else (self.pose, self.P)
        pred = self._predict_and_associate(data, *prev)
        sf = self.builder.build(
            n,
            data,
            pred.association,
            pred.pose,
            prior=(self.pose0, self.cov0),
            Q=pred.odometry_covariance,
            calibrated=self.calibration is not None,
            calibration_prior=prior_c,
        )
        stamps = {X(n): float(n)}
        for lk in self.builder.line_key_of.values():
            stamps[lk] = float(n)  # renewed: a wall never leaves the window
        if self.calibration is not None:
            stamps[CALIBRATION_KEY] = float(n)  # renewed: c never leaves the window
        self.smoother.update(sf.graph, sf.values, stamps)
        self.pose = self.smoother.calculateEstimatePose2(X(n))
        if self.calibration is None:
            self.P = np.asarray(self.smoother.marginalCovariance(X(n)), dtype=float)
        else:
            self.calibration = np.asarray(self.smoother.calculateEstimateVector(CALIBRATION_KEY))
            self.joint_P = joint_pose_calibration(self.smoother.getISAM2(), X(n))
            self.P = self.joint_P[:3, :3].copy()
        leaving = n - int(self.lag)  # marginalized at the next update
        if leaving >= 0 and leaving % self.block == 0:
            # This pose and the next block − 1, all still in the window (block ≤ lag + 1).
            for k in range(leaving, leaving + self.block):
                self._smoothed.append(np.concatenate(self._estimate(k), axis=None))
        return StepUpdate(self.pose, self.P, pred, sf)

    def _estimate(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        pose = pose_to_array(self.smoother.calculateEstimatePose2(X(k)))
        return pose, np.asarray(self.smoother.marginalCovariance(X(k)), dtype=float)

    def finish(self) -> Trajectory:
        """The fixed-lag smoothed trajectory (see the module docstring)."""
        window = [
            np.concatenate(self._estimate(k), axis=None)
            for k in range(len(self._smoothed), self._n)
        ]
        rows = np.concatenate([self._smoothed.array(), np.array(window).reshape(-1, 12)])
        return self._trajectory(rows[:, :3].copy(), rows[:, 3:])
