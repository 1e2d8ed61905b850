r"""Full batch smoothing: the whole pose graph solved at once, then its marginals.

Associations come from a causal pass: during the run the batch estimator is iSAM2
(:class:`~graphloc.estimators.isam2.Isam2Estimator`, segments and recovery included),
whose online estimates are its online output, and it keeps every step's new factors, the
very objects iSAM2 was given (:mod:`graphloc.estimators.graph`, built once). So the batch
graph is, factor for factor, the graph iSAM2 holds, and the two final trajectories agree
to convergence on any run; an EKF pass would flip the odd gate decision near the
threshold (its predictions differ from iSAM2's by the relinearization of earlier poses)
and change the graph. iSAM2's online estimates are the initial values; its smoothed
solution is not used.

:meth:`BatchEstimator.finish` runs Gauss–Newton on a Python-held ``Values``: linearize
``A δ = b`` at ``θ``, solve by sparse elimination (one ordering computed once), set
``θ ← θ ⊕ δ``, until ``max |δ| < tolerance`` or the error stops decreasing. If a step
raises the error, it is halved (backtracking), so the loop never climbs. Without a robust
kernel the error is read from each linearization (``½‖b‖²``), so no extra pass over the
Python factors is needed. With one, ``½‖b‖²`` is the reweighted ``½ Σ wᵢ‖eᵢ‖²`` at each
point's own weights, which the reweighted steps need not decrease: an outlier's
``½ w n² = ½ n² / (1 + n²/k²)`` (Cauchy) grows as the inliers pull the estimate away from
it, and judged by it a step of the refining smoother on the as-built office was halved ten
times, iteration after iteration, until the cap, centimetres from the optimum. The steps
are then judged by the graph's nonlinear error, the kernels' loss ``Σ ρ(nᵢ)`` (GTSAM's
``Robust`` noise models report it, and so does the stacked factor,
:mod:`factors.line_factors`), which each reweighted step decreases (for Huber and Cauchy
``ρ(√s)`` is concave in ``s``, so the weighted quadratic majorizes the loss).
Then ``gtsam.Marginals`` at the optimum gives each pose's covariance in the body tangent.

The ordering is COLAMD's on the known map's chain. With variables shared by many poses
(the walls' lines of the refining smoother, the odometry's calibration ``c``) it is the
poses first (in cyclic-reduction order), then the shared variables, and the marginals
come from one elimination of the last linearization (at the optimum) in that ordering
(:mod:`graphloc.estimators.shared_last`): COLAMD's ordering of such a graph, and
``gtsam.Marginals``' own linearization and ordering, would cost more than the solve.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence

import gtsam
import numpy as np

from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.errors import GraphlocError
from graphloc.estimators.base import StepUpdate, Trajectory
from graphloc.estimators.deep_stack import with_deep_stack
from graphloc.estimators.graph import CALIBRATION_KEY, StepGraphBuilder, X
from graphloc.estimators.isam2 import Isam2Estimator
from graphloc.estimators.prediction import pose_to_array
from graphloc.estimators.shared_last import GraphMarginals, poses_first_ordering, shared_keys
from graphloc.measurements import StepData

__all__ = ["BatchEstimator", "cramer_rao_bound", "gauss_newton"]

MAX_ITERATIONS = 50
TOLERANCE = 1e-10
#: Updates below this are rounding once the error has stopped decreasing.
FLOOR = 1e-6
#: Validation gate of the associations at the true poses in :func:`cramer_rao_bound`.
BOUND_GATE_PROBABILITY = 1.0 - 1e-6


def gauss_newton(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    max_iterations: int = MAX_ITERATIONS,
    tolerance: float = TOLERANCE,
    floor: float = FLOOR,
    robust: bool = False,
    ordering: gtsam.Ordering | None = None,
) -> tuple[gtsam.Values, int]:
    """Gauss–Newton with backtracking on a Python-held ``Values``.

    Parameters
    ----------
    graph
        The nonlinear factor graph.
    values
        Initial values (not modified).
    max_iterations
        Iteration cap.
    tolerance
        Stop when the largest tangent update component is below this, or when the error
        stops decreasing (relative ``1e-12``) with updates below ``floor`` (rounding).
    floor
        Largest update that counts as rounding once the error has stopped decreasing.
    robust
        The graph has robust kernels: judge the steps by ``graph.error`` (the kernels'
        loss) instead of the linearization's reweighted ``½‖b‖²`` (see the module notes).
    ordering
        The elimination ordering; default COLAMD's, computed once.

    Returns
    -------
    values : gtsam.Values
        The optimum.
    iterations : int
        Iterations taken.
    """
    values, iterations, _ = _gauss_newton(
        graph, values, max_iterations, tolerance, floor, robust, ordering
    )
    return values, iterations


def _gauss_newton(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    max_iterations: int,
    tolerance: float,
    floor: float,
    robust: bool,
    ordering: gtsam.Ordering | None,
) -> tuple[gtsam.Values, int, gtsam.GaussianFactorGraph]:
    """:func:`gauss_newton`, and the graph linearized at the optimum it returns."""
    if ordering is None:
        ordering = gtsam.Ordering.ColamdNonlinearFactorGraph(graph)
    lin = graph.linearize(values)
    delta = lin.optimize(ordering)
    zero = delta.scale(0.0)

    def error(v: gtsam.Values, v_lin: gtsam.GaussianFactorGraph) -> float:
        # ½‖b‖² is the nonlinear error without a callback, unless kernels reweight b.
        return graph.error(v) if robust else v_lin.error(zero)

    err = error(values, lin)
    for it in range(1, max_iterations + 1):
        dv = delta.vector()
        step = float(np.max(np.abs(dv))) if dv.size else 0.0
        scale = 1.0
        while True:
            trial = values.retract(delta if scale == 1.0 else delta.scale(scale))
            trial_lin = graph.linearize(trial)
            trial_err = error(trial, trial_lin)
            if trial_err <= err * (1.0 + 1e-12) or scale < 1e-3:
                break
            scale *= 0.5  # backtrack: a Gauss–Newton step that raises the error is halved
        decrease = err - trial_err
        values, lin, err = trial, trial_lin, trial_err
        moved = step * scale
        if moved < tolerance or (moved < floor and decrease <= 1e-12 * max(err, 1.0)):
            return values, it, lin
        delta = lin.optimize(ordering)
    return values, max_iterations, lin


class BatchEstimator(Isam2Estimator):
    """Offline smoothing of the whole run; online, it is iSAM2 (see the module docstring).

    Attributes
    ----------
    graph
        Every step's factors, the very objects iSAM2 was given (no segment handoff prior).
    values
        The initial values: each pose at iSAM2's online estimate, each line variable at
        its map line.
    iterations
        Gauss–Newton iterations of the last :meth:`finish`.
    marginals
        The marginals at the optimum of the last :meth:`finish` (``None`` before):
        ``gtsam.Marginals``, or with shared variables (lines, ``c``) a
        :class:`~graphloc.estimators.shared_last.GraphMarginals`; both answer
        ``marginalCovariance(key)``.
    """

    name = "batch"
    #: Updates that count as rounding once the error stops decreasing (``gauss_newton``).
    floor = FLOOR

    def __init__(self, world_map, config: EstimatorsConfig, sonar: SonarConfig | None = None):
        super().__init__(world_map, config, sonar)
        self.iterations = 0
        self.marginals: gtsam.Marginals | GraphMarginals | None = None

    def _reset(self) -> None:
        super()._reset()
        self.graph = gtsam.NonlinearFactorGraph()
        self.values = gtsam.Values()

    def _step(self, data: StepData) -> StepUpdate:
        update = super()._step(data)
        self.graph.push_back(update.factors.graph)
        self.values.insert(update.factors.values)
        # Gauss–Newton starts the pose at the online estimate as the step reports it
        # ([x, y, θ]), not at the prediction iSAM2 was given.
        self.values.update(X(self._n), gtsam.Pose2(*pose_to_array(update.pose).tolist()))
        if self.calibration is not None:
            self.values.update(CALIBRATION_KEY, np.asarray(self.calibration, dtype=float))
        return update

    def finish(self) -> Trajectory:
        """Gauss–Newton to convergence over the whole graph, then marginal covariances."""
        if self._n == 0:
            return self._online_trajectory()
        return with_deep_stack(self._smooth)

    def _smooth(self) -> Trajectory:
        robust = self.config.robust_kernel != "none"
        pose_keys = [X(i) for i in range(self._n)]
        shared = shared_keys(self.values, set(pose_keys))
        # Lines or c link every pose: poses first, them last (graphloc.estimators.shared_last);
        # the known map's chain keeps COLAMD's ordering and GTSAM's marginals.
        ordering = poses_first_ordering(pose_keys, shared) if shared else None
        self.values, self.iterations, linear = _gauss_newton(
            self.graph, self.values, MAX_ITERATIONS, TOLERANCE, self.floor, robust, ordering
        )
        calibration = None
        try:
            if ordering is None:
                marginals = gtsam.Marginals(self.graph, self.values)
            else:
                # The last linearization is at the optimum: the marginals' own.
                marginals = GraphMarginals.from_linear(linear, ordering)
            self.marginals = marginals
            covs = np.array([marginals.marginalCovariance(key) for key in pose_keys])
            if self.values.exists(CALIBRATION_KEY):
                calibration = (
                    self.values.atVector(CALIBRATION_KEY),
                    marginals.marginalCovariance(CALIBRATION_KEY),
                )
        except (RuntimeError, np.linalg.LinAlgError) as exc:
            raise GraphlocError(
                f"batch marginals failed in the final solve: {exc}", field="estimators.batch"
            ) from None
        poses = np.array([pose_to_array(self.values.atPose2(X(i))) for i in range(self._n)])
        if not (np.isfinite(poses).all() and np.isfinite(covs).all()):
            raise GraphlocError(
                "batch solution is not finite in the final solve", field="estimators.batch"
            )
        return self._trajectory(poses, covs, self.builder.refined_lines(self.values), calibration)


def cramer_rao_bound(
    world_map,
    config: EstimatorsConfig,
    steps: Sequence[StepData],
    poses_true: np.ndarray,
    cov0: np.ndarray,
    sonar: SonarConfig | None = None,
    line_covariances: np.ndarray | None = None,
    calibration_true: np.ndarray | None = None,
) -> np.ndarray:
    r"""Cramér–Rao bound of batch smoothing on one run: each pose's covariance at the truth.

    The graph batch smoothing solves, linearized at the *true* poses (so the data's noise
    does not enter the Jacobians; with noiseless data they are exactly the CRB's), and
    its marginal covariances ``P_k = [(JᵀΣ⁻¹J)⁻¹]_{kk}`` (body tangent). Each step's
    features are associated at its true pose, with no pose uncertainty and a gate of
    ``BOUND_GATE_PROBABILITY`` on the sensor noise alone (so that no true feature is
    lost; the estimators' 0.99 gate would drop one in a hundred at the truth), the
    odometry factors carry the increments' own covariances, and robust kernels are left
    out: the bound is that of the Gaussian model (a kernel only lowers the information).
    No unbiased estimator beats it: ``E‖p̂_k − p_k‖² ≥ tr P_k^{xy}``.

    With ``config.calibrate_odometry`` the graph is the one the estimators solve then: the
    calibration ``c`` a variable with its prior ``Σ_c`` (from the first increment that
    carries one), the odometry factors on ``(X(n−1), X(n), c)`` with the random error's
    covariance alone, linearized at the true ``c``. Marginalizing ``c`` out of the
    information ``[[A, B], [Bᵀ, D + Σ_c⁻¹]]`` gives the poses
    ``A⁻¹ + A⁻¹B (Σ_c⁻¹ + D − BᵀA⁻¹B)⁻¹ BᵀA⁻¹``: the bound without ``c`` (the same graph,
    odometry factors on the poses alone) plus a positive semi-definite term at most
    ``A⁻¹B Σ_c BᵀA⁻¹``, which vanishes with ``Σ_c``.

    Parameters
    ----------
    world_map
        The ``LineMap``.
    config
        Estimator settings (gate, map-line prior, visibility).
    steps
        The run's steps (features and odometry).
    poses_true
        ``(n, 3)`` true world poses ``[x_m, y_m, θ_rad]``, one per step.
    cov0
        Covariance of the prior on the first pose (body tangent).
    sonar
        Sonar settings (range of the candidate walls).
    line_covariances
        ``(n_walls, 2, 2)`` the walls' prior covariances, with the map uncertain in
        ``config``: the bound of the smoother that refines the map (the line variables and
        their prior in the information, corners on both walls' lines).
    calibration_true
        ``(3,)`` the true ``c = [e_R, e_L, e_b]`` (dimensionless scale errors), the
        linearization point of ``c`` with ``config.calibrate_odometry``; default 0.

    Returns
    -------
    numpy.ndarray
        ``(n, 3, 3)`` body-tangent covariances; the predicted position RMSE over the run
        is ``sqrt(mean_k tr P_k[:2, :2])``.
    """
    gaussian = dataclasses.replace(config, robust_kernel="none")
    probe = BatchEstimator(
        world_map, dataclasses.replace(gaussian, gate_probability=BOUND_GATE_PROBABILITY), sonar
    )
    builder = StepGraphBuilder(
        world_map, gaussian, line_covariances, corners_on_lines=line_covariances is not None
    )
    truth = np.asarray(poses_true, dtype=float).reshape(-1, 3)
    cov0 = np.asarray(cov0, dtype=float).reshape(3, 3)
    c_true = np.zeros(3) if calibration_true is None else np.asarray(calibration_true, float)
    graph, values = _bound_graph(
        probe, builder, steps, truth, cov0, bool(config.calibrate_odometry), c_true
    )
    try:
        return _pose_covariances(graph, values, len(truth))
    except (RuntimeError, np.linalg.LinAlgError) as exc:
        raise GraphlocError(
            f"Cramér–Rao bound: information matrix singular ({exc})", field="estimators"
        ) from None


def _pose_covariances(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, n: int
) -> np.ndarray:
    """``(n, 3, 3)`` the marginal covariances of ``X(0)`` … ``X(n−1)`` at ``values``, as the
    solve reads them: with shared variables, poses first and them last; else
    ``gtsam.Marginals``."""
    pose_keys = [X(i) for i in range(n)]
    shared = shared_keys(values, set(pose_keys))
    if shared:
        ordering = poses_first_ordering(pose_keys, shared)
        linear = graph.linearize(values)
        marginals = with_deep_stack(lambda: GraphMarginals.from_linear(linear, ordering))
    else:
        marginals = gtsam.Marginals(graph, values)
    return np.array([marginals.marginalCovariance(key) for key in pose_keys])


def _bound_graph(
    probe: BatchEstimator,
    builder: StepGraphBuilder,
    steps: Sequence[StepData],
    truth: np.ndarray,
    cov0: np.ndarray,
    calibrated: bool,
    c_true: np.ndarray,
) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
    """The bound's graph and its values at the truth (see :func:`cramer_rao_bound`)."""
    exact = np.eye(3) * 1e-12  # the pose is known: the gate sees the sensor noise alone
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for n, (data, xyt) in enumerate(zip(steps, truth, strict=True)):
        pose = gtsam.Pose2(*xyt)
        assoc = probe._associate(data, pose, exact)
        c_prior = None
        if calibrated and not values.exists(CALIBRATION_KEY):
            c_prior = _calibration_prior(data)
        sf = builder.build(
            n,
            data,
            assoc,
            pose,
            prior=(pose, cov0),
            calibrated=calibrated,
            calibration_prior=c_prior,
        )
        graph.push_back(sf.graph)
        values.insert(sf.values)
        if c_prior is not None:
            values.update(CALIBRATION_KEY, c_true.reshape(3))
    return graph, values


def _calibration_prior(data: StepData) -> np.ndarray | None:
    """``Σ_c`` of the step's increment (symmetrized) when it carries a calibration
    Jacobian and prior, else ``None``: where the estimators create ``c``."""
    odo = data.odometry
    if odo is None or odo.calibration_jacobian is None or odo.calibration_covariance is None:
        return None
    prior = np.asarray(odo.calibration_covariance, dtype=float).reshape(3, 3)
    return 0.5 * (prior + prior.T)
