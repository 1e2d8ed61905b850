r"""Incremental smoothing: one iSAM2 update per step over the pose graph.

Per step ``n``: predict ``x̂⁻ = x̂_{n−1} · u`` with ``P⁻ = F P_{n−1} Fᵀ + Q`` (``P_{n−1}`` the
marginal of the previous pose), associate the features from ``(x̂⁻, P⁻)`` (re-associating
a suspicious step with inflated odometry noise, see :mod:`graphloc.estimators.base`), then
hand ``ISAM2.update`` a fresh graph of only the new factors (the odometry
``BetweenFactorPose2`` and the step's sonar factors — built-in line priors and/or one
stacked custom factor, see :mod:`graphloc.estimators.graph`) and only the new value
``X(n) = x̂⁻``. The online output is the estimate of ``X(n)`` and its marginal covariance
(body tangent); the earlier poses are smoothed as a by-product.

Cost. GTSAM 4.3's ``ISAM2.update`` is O(N) in the number of poses even on a chain: the
freshly eliminated top of the tree is a temporary ``BayesTree`` whose roots adopt every
orphan subtree, and its destructor walks every clique reachable from them — the whole
tree — on every update, so an update's cost grows linearly with the poses in the tree (the
figures are in the README's Performance section).

Segments. So with a known map the live tree is bounded: every ``isam2_segment_steps = S``
steps (at step ``n > 0`` with ``n mod S = 0``) the current ISAM2 is archived (its estimate
kept, the object dropped) and a fresh one starts from a ``PriorFactorPose2`` on ``X(n−1)``
plus the step's usual new factors; the live tree never holds more than ``S + 1`` poses.
The prior is the old tree's marginal of ``X(n−1)``: mean the online estimate ``x̂``,
covariance ``P`` (body tangent at the old linearization point ``θ₀``, where ``X(n−1)``
starts again), corrected for the prior's Jacobian at ``θ₀`` so that it linearizes to
``‖δ − Local(θ₀, x̂)‖²_P`` exactly. On a chain that marginal carries everything the older
factors say about the later poses, so the new tree holds the same linearized system as a
single tree would, and the online estimates and marginals are the one tree's: exactly for
a linear model; here to the level at which one tree itself reacts to rounding (a 1e-14
nudge of one pose moves a later estimate by up to 4e-8 m), measured 1e-9 on the corridor
and 3e-8 m on the 300-step loop. They part only where the one tree would relinearize an
older pose, which the archived part no longer is. A handoff step's extra work (mostly
freeing the old tree) is in ``S``, never in ``N``.
Every step's factors (never the handoff priors) are kept, and
:meth:`Isam2Estimator.finish` solves them in one fresh ISAM2 started from each pose's
latest estimate: the final trajectory is the full-smoothing optimum, as with one tree.
``S = 0``: one tree for the whole run.

Shared variables. With map lines as variables (a line links poses far apart) or the
odometry's calibration ``c`` as a state (``calibrate_odometry``: ``c`` is in every odometry
factor) the graph is not a chain, and a prior on one pose does not summarize the past. The
old poses are then linked to the future only through the separator ``{X(n−1)}`` ∪ the live
lines ∪ ``c``, so the new segment starts from the old tree's **joint** marginal of those
keys: ``N(δ̂, Σ)`` on the tangent at their linearization point ``θ₀`` (``δ̂`` iSAM2's
delta, ``Σ`` from ``jointMarginalCovariance``), one ``HessianFactor`` of information
``Σ⁻¹`` held at ``θ₀`` by a ``LinearContainerFactor``, the variables starting again at
``θ₀``. At ``θ₀`` the new tree holds the one tree's linear system with the older poses
eliminated, so without relinearization the online estimates and marginals are the one
tree's to rounding; where the one tree would later relinearize an older factor (a line
moving far after the handoff) the segments keep its old linearization (lines and ``c``
are vector spaces: the held factor is exact in them at any point; the pose part is first
order). With ``c`` the online state handed from step to step is the joint marginal of the
newest pose and ``c`` (``jointMarginalCovariance``), which the next prediction propagates.

Relinearization: a variable is relinearized when its tangent update exceeds
``relinearize_threshold``, checked every ``relinearize_skip`` updates. :meth:`finish` sets
the threshold to zero and adds forced-relinearization updates with no new factors until
the solution stops moving, so the final trajectory is the converged optimum of the same
graph a batch solver sees.

``isam.getLinearizationPoint()`` is held for the ISAM2 object's life (re-taken for each new
segment's object): GTSAM then hands the Python sonar factors a reference to the
linearization point instead of a fresh copy of the whole ``Values`` on every callback.
"""

from __future__ import annotations

import gtsam
import numpy as np

from factors.lines import wrap_angle
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.estimators.base import Estimator, StepUpdate, Trajectory
from graphloc.estimators.deep_stack import with_deep_stack
from graphloc.estimators.graph import CALIBRATION_KEY, StepGraphBuilder, X
from graphloc.estimators.prediction import pose_to_array
from graphloc.measurements import StepData

__all__ = ["Isam2Estimator", "isam2_params", "joint_pose_calibration"]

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


def joint_pose_calibration(isam: gtsam.ISAM2, key: int) -> np.ndarray:
    """``(6, 6)`` joint marginal covariance of a pose (body tangent) and the calibration."""
    jm = isam.jointMarginalCovariance([key, CALIBRATION_KEY])
    c = CALIBRATION_KEY
    return np.block([[jm.at(key, key), jm.at(key, c)], [jm.at(c, key), jm.at(c, c)]])


class Isam2Estimator(Estimator):
    """iSAM2 over odometry and stacked sonar factors, in segments with a known map.

    Attributes
    ----------
    segment_steps
        Steps per segment (``config.isam2_segment_steps``): 0 is one tree for the whole run.
    """

    name = "isam2"

    def __init__(self, world_map, config: EstimatorsConfig, sonar: SonarConfig | None = None):
        super().__init__(world_map, config, sonar)
        self.params = isam2_params(config)
        self.segment_steps = config.isam2_segment_steps

    def _reset(self) -> None:
        self._new_isam()
        self.builder = StepGraphBuilder(self.world_map, self.config)
        self.pose = self.pose0
        self.P = self.cov0.copy()
        # Segments only: every step's factors, and the archived segments' estimates of
        # their poses (a boundary pose belongs to the newer segment), for finish().
        self._graph = gtsam.NonlinearFactorGraph()
        self._archived: list[gtsam.Values] = []  # since the last full solve

    def _new_isam(self) -> None:
        self.isam = gtsam.ISAM2(self.params)
        # Held on purpose: see the module docstring (no Values copy per callback).
        self._lp = self.isam.getLinearizationPoint()

    def _step(self, data: StepData) -> StepUpdate:
        n = self._n
        prior_c = self._start_calibration(data)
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
        S = self.segment_steps
        if S:
            self._graph.push_back(sf.graph)
        if S and n % S == 0 and n > 0:
            self._start_segment(n, sf.graph, sf.values)
        else:
            self.isam.update(sf.graph, sf.values)
        self.pose = self.isam.calculateEstimatePose2(X(n))
        if self.calibration is None:
            self.P = np.asarray(self.isam.marginalCovariance(X(n)), dtype=float)
        else:
            self.calibration = np.asarray(self.isam.calculateEstimateVector(CALIBRATION_KEY))
            self.joint_P = joint_pose_calibration(self.isam, X(n))
            self.P = self.joint_P[:3, :3].copy()
        return StepUpdate(self.pose, self.P, pred, sf)

    def _start_calibration(self, data: StepData) -> np.ndarray | None:
        """At the step ``c`` becomes a state: its prior, and ``[x, c]`` uncorrelated."""
        prior_c = self._calibration_prior(data)
        if prior_c is not None:
            self.calibration = np.zeros(3)
            self.joint_P = np.zeros((6, 6))
            self.joint_P[:3, :3], self.joint_P[3:, 3:] = self.P, prior_c
        return prior_c

    def _start_segment(
        self, n: int, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values
    ) -> None:
        """Archive the live tree and start a fresh one at step ``n`` from ``X(n−1)``'s state.

        Work proportional to the segment, never to the run: the old tree's estimate
        (one vector per pose) is kept, the old ISAM2 is dropped.

        Parameters
        ----------
        n
            The step starting the segment (``n > 0``).
        graph, values
            The step's new factors and the initial value of ``X(n)`` (the builder's).
        """
        key = X(n - 1)
        shared = self._shared_keys()
        # The old tree's linear system holds X(n−1) as δ in the tangent at its
        # linearization point θ₀, with marginal N(δ̂, P) (δ̂ = Local(θ₀, x̂), P = self.P).
        theta0 = self._lp.atPose2(key)
        seeded = gtsam.NonlinearFactorGraph()
        init = gtsam.Values()
        if shared:
            seeded.add(self._joint_marginal_factor([key, *shared]))
            for k in shared:
                init.insert(k, self._lp.atVector(k))
        est = self.isam.calculateEstimate()
        for k in (key, *shared):
            est.erase(k)  # the new segment owns the boundary pose and the shared variables
        self._archived.append(est)  # merged at finish(): no insert into a growing map now
        if not shared:
            # PriorFactorPose2(x̂, Σ) linearized at θ₀ is ‖J δ − δ̂‖²_Σ, J = dLog at x̂⁻¹θ₀
            # (and J δ̂ = δ̂): Σ = J P Jᵀ makes it ‖δ − δ̂‖²_P, the old tree's marginal
            # exactly, so the new tree starts from the same linearized system as one tree.
            J = gtsam.Pose2.LogmapDerivative(self.pose.between(theta0))
            noise = gtsam.noiseModel.Gaussian.Covariance(J @ self.P @ J.T)
            seeded.add(gtsam.PriorFactorPose2(key, self.pose, noise))
        self._new_isam()
        seeded.push_back(graph)
        init.insert(key, theta0)
        init.insert(values)
        self.isam.update(seeded, init)

    def _shared_keys(self) -> list[int]:
        """The old tree's variables other than poses: the live line variables and ``c``."""
        keys = [k for k in self.builder.line_key_of.values() if self._lp.exists(k)]
        if self._lp.exists(CALIBRATION_KEY):
            keys.append(CALIBRATION_KEY)
        return keys

    def _joint_marginal_factor(self, keys: list[int]) -> gtsam.LinearContainerFactor:
        """The old tree's joint marginal of ``keys`` as one Gaussian factor at ``θ₀``.

        ``N(δ̂, Σ)`` on the tangent at the linearization point (``δ̂`` iSAM2's delta, ``Σ``
        its joint marginal covariance): the information form ``½ δᵀΛδ − ηᵀδ``, ``Λ = Σ⁻¹``,
        ``η = Λ δ̂``, in one ``HessianFactor`` on all keys (summed from per-key and per-pair
        blocks), held at ``θ₀`` by a ``LinearContainerFactor``: at ``θ₀`` the new tree's
        linear system is the old one's with the older poses eliminated, exactly.
        """
        jm = self.isam.jointMarginalCovariance(keys)
        cov = np.block([[jm.at(a, b) for b in keys] for a in keys])
        delta = self.isam.getDelta()
        mean = np.concatenate([delta.at(k) for k in keys])
        info = np.linalg.inv(0.5 * (cov + cov.T))
        info = 0.5 * (info + info.T)
        eta = info @ mean
        edges = np.cumsum([0, *(delta.at(k).size for k in keys)])
        blocks = gtsam.GaussianFactorGraph()
        for i, a in enumerate(keys):
            si = slice(edges[i], edges[i + 1])
            f_i = float(mean @ eta) if i == 0 else 0.0  # error 0 at the mean
            blocks.add(gtsam.HessianFactor(a, info[si, si], eta[si], f_i))
            for j in range(i + 1, len(keys)):
                sj = slice(edges[j], edges[j + 1])
                zi, zj = np.zeros((si.stop - si.start,) * 2), np.zeros((sj.stop - sj.start,) * 2)
                blocks.add(
                    gtsam.HessianFactor(
                        a, keys[j], zi, info[si, sj], np.zeros(len(zi)), zj, np.zeros(len(zj)), 0.0
                    )
                )
        point = gtsam.Values()
        for k in keys:
            if k == keys[0]:
                point.insert(k, self._lp.atPose2(k))
            else:
                point.insert(k, self._lp.atVector(k))
        return gtsam.LinearContainerFactor(gtsam.HessianFactor(blocks), point)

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
        """The smoothed trajectory: converged estimate and marginal covariances.

        After one or more segment handoffs, the whole graph (every step's factors, no
        handoff prior) is first loaded into one fresh ISAM2, initialized at each pose's
        latest estimate, so the result is the optimum of the same graph as with one tree.
        """
        if self._n == 0:
            return self._online_trajectory()
        return with_deep_stack(self._finish)

    def _finish(self) -> Trajectory:
        if self._archived:
            init = self.isam.calculateEstimate()
            for est in self._archived:
                init.insert(est)
            self._new_isam()
            self.isam.update(self._graph, init)
            # One tree now holds the whole run: a second finish() only re-converges it.
            self._archived = []
        self.converge()
        est = self.isam.calculateBestEstimate()
        poses = self._pose_array(est)
        covs = np.array([self.isam.marginalCovariance(X(i)) for i in range(self._n)])
        calibration = None
        if est.exists(CALIBRATION_KEY):
            cov_c = self.isam.marginalCovariance(CALIBRATION_KEY)
            calibration = (est.atVector(CALIBRATION_KEY), cov_c)
        return self._trajectory(poses, covs, self.builder.refined_lines(est), calibration)
