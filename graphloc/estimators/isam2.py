r"""Incremental smoothing: one iSAM2 update per step over the pose graph.

Per step ``n``: predict ``x̂⁻ = x̂_{n−1} · u`` with ``P⁻ = F P_{n−1} Fᵀ + Q`` (``P_{n−1}`` the
marginal of the previous pose), associate the features from ``(x̂⁻, P⁻)`` (re-associating
a suspicious step with inflated odometry noise, see :mod:`graphloc.estimators.base`), then
hand ``ISAM2.update`` a fresh graph of only the new factors (the odometry
``BetweenFactorPose2`` and the step's sonar factors — built-in line priors and/or one
stacked custom factor, see :mod:`graphloc.estimators.graph`) and only the new value
``X(n) = x̂⁻``. The online output is the estimate of ``X(n)`` and its marginal covariance
(body tangent); the earlier poses are smoothed as a by-product.

Cost. GTSAM 4.3's ``ISAM2.update`` does work that grows with the number of poses even on
a chain with no loop closures (measured here: about 0.02 ms per update at 100 poses,
0.3 ms at 10,000 with warm caches, two to three times that when the step's Python work
runs between updates). For unbounded runs use :mod:`graphloc.estimators.fixed_lag`, whose
update stays flat.

Relinearization: a variable is relinearized when its tangent update exceeds
``relinearize_threshold``, checked every ``relinearize_skip`` updates. :meth:`finish` sets
the threshold to zero and adds forced-relinearization updates with no new factors until
the solution stops moving, so the final trajectory is the converged optimum of the same
graph a batch solver sees.

``isam.getLinearizationPoint()`` is held for the object's life: GTSAM then hands the
Python sonar factors a reference to the linearization point instead of a fresh copy of the
whole ``Values`` on every callback.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.lines import wrap_angle
from graphloc.association import Association
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.estimators.base import Estimator, Trajectory, pose_to_array
from graphloc.estimators.graph import StepGraphBuilder, X
from graphloc.measurements import StepData

__all__ = ["Isam2Estimator", "isam2_params"]

#: Forced-relinearization updates at most, at :meth:`Isam2Estimator.finish`.
FINAL_UPDATES = 10
#: ... stopping once no pose coordinate moves by more than this,
FINAL_TOLERANCE = 1e-10
#: ... or once the moves, below this, stop shrinking (rounding).
FINAL_FLOOR = 1e-5


def isam2_params(config: EstimatorsConfig) -> gtsam.ISAM2Params:
    """ISAM2 parameters from the estimator settings."""
    params = gtsam.ISAM2Params()
    params.setRelinearizeThreshold(config.relinearize_threshold)
    params.relinearizeSkip = config.relinearize_skip
    params.setFactorization("CHOLESKY")
    params.cacheLinearizedFactors = True
    params.findUnusedFactorSlots = False
    params.enablePartialRelinearizationCheck = False
    params.evaluateNonlinearError = False
    return params


class Isam2Estimator(Estimator):
    """iSAM2 over odometry and stacked sonar factors."""

    name = "isam2"

    def __init__(self, world_map, config: EstimatorsConfig, sonar: SonarConfig | None = None):
        super().__init__(world_map, config, sonar)
        self.params = isam2_params(config)

    def _reset(self) -> None:
        self.isam = gtsam.ISAM2(self.params)
        # Held on purpose: see the module docstring (no Values copy per callback).
        self._lp = self.isam.getLinearizationPoint()
        self.builder = StepGraphBuilder(self.world_map, self.config)
        self.pose = self.pose0
        self.P = self.cov0.copy()

    def _step(self, data: StepData) -> tuple[gtsam.Pose2, np.ndarray, Association]:
        n = self._n
        prev = (self.pose0, self.cov0) if n == 0 else (self.pose, self.P)
        pose_pred, _, assoc = self.predict_and_associate(data, *prev)
        sf = self.builder.build(n, data, assoc, pose_pred, prior=(self.pose0, self.cov0), Q=self._Q)
        self.isam.update(sf.graph, sf.values)
        self.pose = self.isam.calculateEstimatePose2(X(n))
        self.P = np.asarray(self.isam.marginalCovariance(X(n)), dtype=float)
        return self.pose, self.P, assoc

    def converge(self) -> int:
        """Forced-relinearization updates until the poses stop moving; returns how many."""
        # Lower the threshold for good (params() is a live reference): every variable
        # whose update is not exactly zero is relinearized from here on.
        self.isam.params().setRelinearizeThreshold(0.0)
        upd = gtsam.ISAM2UpdateParams()
        upd.force_relinearize = True
        empty_graph, empty_values = gtsam.NonlinearFactorGraph(), gtsam.Values()
        before = self._pose_array(self.isam.calculateBestEstimate())
        moved_before = np.inf
        for i in range(FINAL_UPDATES):
            self.isam.update(empty_graph, empty_values, upd)
            after = self._pose_array(self.isam.calculateBestEstimate())
            d = after - before
            d[:, 2] = wrap_angle(d[:, 2])
            moved = float(np.max(np.abs(d)))
            # Converged, or down to rounding: a step that no longer halves the last one.
            if moved < FINAL_TOLERANCE or (moved < FINAL_FLOOR and moved > 0.5 * moved_before):
                return i + 1
            before, moved_before = after, moved
        return FINAL_UPDATES

    def _pose_array(self, values: gtsam.Values) -> np.ndarray:
        return np.array([pose_to_array(values.atPose2(X(i))) for i in range(self._n)])

    def finish(self) -> Trajectory:
        """The smoothed trajectory: converged estimate and marginal covariances."""
        if self._n == 0:
            return self._online_trajectory()
        self.converge()
        est = self.isam.calculateBestEstimate()
        poses = self._pose_array(est)
        covs = np.array([self.isam.marginalCovariance(X(i)) for i in range(self._n)])
        return self._trajectory(poses, covs, self.builder.refined_lines(est))
