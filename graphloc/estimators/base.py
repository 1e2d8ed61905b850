r"""What every estimator shares: its interface, its per-step output, its final output.

An estimator is stateful: :meth:`Estimator.initialize` with the first pose and its
covariance, then one :meth:`Estimator.step` per stop (``StepData``: the odometry increment
from the previous stop and the sweep's features), then :meth:`Estimator.finish` for the
trajectory. Covariances are always in GTSAM's Pose2 *body* tangent
(``x ⊕ δ = x · Expmap(δ)``), the frame ``ISAM2.marginalCovariance`` and ``Marginals``
use.

Prediction through an odometry increment ``u`` (a ``Pose2.between``, covariance ``Q`` in
the tangent at ``u``): ``x' = x · u``; a body perturbation ``δ`` of ``x`` moves ``x'`` by
``Ad(u⁻¹) δ``, so

.. math::

    P' = F P Fᵀ + Q, \qquad F = \mathrm{Ad}(u^{-1}),

which is exactly the marginal of the new pose in the linearized graph
``prior(x) + BetweenFactorPose2(x, x', u, Q)``.

Kidnap detection. Each step's innovation statistic is the median over its features of the
nearest candidate's squared Mahalanobis distance, gate or not (features without any
candidate, and invalid ones, are left out); a median ignores a minority of spurious
echoes. Multipath echoes can be the majority of a sweep, and they have a signature: a ghost
comes back at the bearing of a real wall but later. So a wall feature with a nearer wall
feature within three standard deviations of its bearing (and at least
``MULTIPATH_MIN_EXTRA_M`` nearer) is left out of the median too. A step with at least two
such features and a statistic above
``kidnap_nis_threshold`` is suspicious; ``kidnap_steps`` consecutive suspicious steps
declare a kidnapping at the last of them. Steps with fewer features neither extend nor
break the run.

Recovery. A suspicious step is re-associated once from the same predicted mean with the
odometry covariance inflated, ``Q' = Q + diag(σ_xy², σ_xy², σ_θ²)`` (``recovery_sigma_*``):
the prediction is not trusted after a wheel slip, so the gate widens to where the robot
may be. If that association matches features and is itself unsuspicious, the step uses it
and ``Q'`` — the EKF in its
prediction, the graphs in the step's ``BetweenFactorPose2`` — so all estimators make the same
step. The kidnap test always sees the un-inflated statistic.
"""

from __future__ import annotations

import abc
import math
import statistics
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from typing import TypeVar

import gtsam
import numpy as np

from factors.lines import predict_lines
from graphloc.association import Association, MatchStatus, associate, gate_threshold
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.errors import GraphlocError
from graphloc.measurements import (
    Feature,
    FeatureStack,
    OdometryIncrement,
    StepData,
    stack_features,
)
from graphloc.native import KERNELS

T = TypeVar("T")

__all__ = [
    "MULTIPATH_MIN_EXTRA_M",
    "Estimator",
    "KidnapMonitor",
    "RowBuffer",
    "StepEstimate",
    "Trajectory",
    "check_state",
    "measurement_arrays",
    "multipath_candidates",
    "odometry_covariance",
    "pose_to_array",
    "predict_pose",
    "with_deep_stack",
]


@dataclass(frozen=True)
class StepEstimate:
    """An estimator's online output after one step.

    Attributes
    ----------
    index
        The step's index (``StepData.index``).
    pose
        ``(3,)`` ``[x_m, y_m, θ_rad]`` world frame, the estimate of the newest pose.
    covariance
        ``(3, 3)`` its covariance in the Pose2 body tangent.
    n_accepted, n_gated, n_ambiguous
        Feature counts: matched, outside every gate (or no candidate), rejected as ambiguous.
    nis
        ``(n_accepted,)`` squared Mahalanobis distance of each match.
    associations
        The full association result (``None`` for dead reckoning).
    elapsed_s
        Wall time of the step, seconds (association and update).
    innovation_stat
        Median nearest-candidate ``d²`` over the features with a candidate (``nan`` with
        fewer than two).
    kidnap_detected
        True at the step a kidnapping is declared.
    recovered
        True when the step was re-associated with inflated odometry noise (see Recovery).
    odometry_covariance
        ``(3, 3)`` the odometry covariance the step used (``None`` at the first step).
    raw_association
        The association the kidnap test saw, from the un-inflated prediction: the same
        object as ``associations`` unless ``recovered`` (``None`` for dead reckoning).
    """

    index: int
    pose: np.ndarray
    covariance: np.ndarray
    n_accepted: int = 0
    n_gated: int = 0
    n_ambiguous: int = 0
    nis: np.ndarray = field(default_factory=lambda: np.zeros(0))
    associations: Association | None = field(default=None, repr=False)
    elapsed_s: float = 0.0
    innovation_stat: float = float("nan")
    kidnap_detected: bool = False
    recovered: bool = False
    odometry_covariance: np.ndarray | None = field(default=None, repr=False)
    raw_association: Association | None = field(default=None, repr=False)


@dataclass(frozen=True)
class Trajectory:
    """An estimator's final output.

    Attributes
    ----------
    name
        The estimator's name.
    indices
        ``(n,)`` step indices.
    poses
        ``(n, 3)`` ``[x_m, y_m, θ_rad]`` world frame (smoothed for the smoothers, the
        online estimates for the filters).
    covariances
        ``(n, 3, 3)`` Pose2 body-tangent covariances.
    kidnap_steps
        Step indices at which a kidnapping was declared.
    map_lines
        ``(n_walls, 2)`` ``[α_W, ρ_W]`` of every wall after refinement when the map lines
        were variables (the map's own lines for walls never seen); ``None`` otherwise.
    """

    name: str
    indices: np.ndarray
    poses: np.ndarray
    covariances: np.ndarray
    kidnap_steps: tuple[int, ...] = ()
    map_lines: np.ndarray | None = None


#: Stack of the thread a whole-run solve runs in (reserved, touched only as deep as used).
SOLVE_STACK_BYTES = 1 << 30


#: ``threading.stack_size`` is process-wide: one setter at a time (dask runs trials in threads).
_STACK_LOCK = threading.Lock()


def with_deep_stack(fn: Callable[[], T]) -> T:
    """Run ``fn()`` in a thread with a ``SOLVE_STACK_BYTES`` stack and return its result.

    GTSAM recurses along the elimination tree when it eliminates or frees a whole graph,
    one frame per pose on a chain: a run of 100,000 poses overflows the main thread's
    default 8 MB stack (the process dies, no exception). The online steps touch a few
    cliques and need none of this; the whole-run solves at ``finish`` do.

    Parameters
    ----------
    fn
        The solve, without arguments.

    Returns
    -------
    T
        What ``fn`` returned.

    Raises
    ------
    BaseException
        Whatever ``fn`` raised, re-raised in the calling thread. Where the system refuses
        a thread with that stack (an address-space limit), ``fn`` runs in the calling
        thread instead.
    """
    out: list[tuple[bool, object]] = []

    def target() -> None:
        try:
            out.append((True, fn()))
        except BaseException as exc:  # handed back to the caller
            out.append((False, exc))

    with _STACK_LOCK:
        try:
            old = threading.stack_size(SOLVE_STACK_BYTES)
        except (ValueError, RuntimeError):  # stack size not settable here
            return fn()
        try:
            # A daemon: a Ctrl-C in the caller does not wait for the solve to end.
            worker = threading.Thread(target=target, name="graphloc-solve", daemon=True)
            worker.start()
        except RuntimeError:  # the stack could not be reserved
            worker = None
        finally:
            threading.stack_size(old)
    if worker is None:
        return fn()
    worker.join()
    ok, value = out[0]
    if not ok:
        raise value
    return value  # type: ignore[return-value]


def pose_to_array(pose: gtsam.Pose2) -> np.ndarray:
    """``[x, y, θ]`` of a ``gtsam.Pose2``."""
    return np.array([pose.x(), pose.y(), pose.theta()])


def odometry_covariance(odometry: OdometryIncrement) -> np.ndarray:
    """The increment's covariance, symmetrized and checked.

    Raises
    ------
    GraphlocError
        If it is not finite or not positive definite.
    """
    Q = np.asarray(odometry.covariance, dtype=float).reshape(3, 3)
    Q = 0.5 * (Q + Q.T)
    # A sum is finite only if every term is (or an overflow, as bad): two calls, not four.
    if not (math.isfinite(float(Q.sum())) and math.isfinite(float(np.sum(odometry.delta)))):
        raise GraphlocError("odometry increment or its covariance is not finite", field="odometry")
    if not _positive_definite_3x3(Q):
        raise GraphlocError(
            "odometry covariance is not positive definite", field="odometry.covariance"
        )
    return Q


def _positive_definite_3x3(P: np.ndarray, symmetrize: bool = False) -> bool:
    """Sylvester's criterion on a symmetric 3x3 (leading principal minors > 0).

    ``symmetrize``: test ``(P + Pᵀ)/2`` (its lower triangle is read too).
    """
    (a, b, c), (b2, d, e), (c2, e2, f) = P.tolist()
    if symmetrize:
        b, c, e = 0.5 * (b + b2), 0.5 * (c + c2), 0.5 * (e + e2)
    m2 = a * d - b * b
    det = a * (d * f - e * e) - b * (b * f - e * c) + c * (b * e - d * c)
    return a > 0.0 and m2 > 0.0 and det > 0.0


def predict_pose(
    pose: gtsam.Pose2, P: np.ndarray, odometry: OdometryIncrement, Q: np.ndarray | None = None
) -> tuple[gtsam.Pose2, np.ndarray]:
    """Compose a pose with an odometry increment: ``x' = x · u``, ``P' = F P Fᵀ + Q``.

    Parameters
    ----------
    pose
        Current pose, world frame.
    P
        ``(3, 3)`` its covariance, body tangent.
    odometry
        The measured increment and its covariance.
    Q
        Covariance to use instead of the increment's own (already checked).

    Returns
    -------
    pose_pred : gtsam.Pose2
    P_pred : numpy.ndarray
        ``(3, 3)`` body tangent at ``pose_pred``.
    """
    u = odometry.pose
    F = u.inverse().AdjointMap()
    P_pred = F @ P @ F.T + (odometry_covariance(odometry) if Q is None else Q)
    return pose.compose(u), 0.5 * (P_pred + P_pred.T)


def check_state(
    pose: gtsam.Pose2 | np.ndarray, P: np.ndarray, index: int, estimator: str | None = None
) -> None:
    """Refuse a state with a non-finite entry or a covariance that is not positive definite.

    Parameters
    ----------
    pose, P
        The state: pose (world frame) and its body-tangent covariance.
    index
        The step, for the message.
    estimator
        The estimator's name: the error's field is ``estimators.<name>``
        (``estimators`` without it).

    Raises
    ------
    GraphlocError
        Naming the estimator and the step; the run stops rather than continue on a
        broken state.
    """
    xyt = pose_to_array(pose) if isinstance(pose, gtsam.Pose2) else np.asarray(pose)
    P = np.asarray(P, dtype=float)
    field = "estimators" if estimator is None else f"estimators.{estimator}"
    if not (math.isfinite(float(xyt.sum())) and math.isfinite(float(P.sum()))):
        raise GraphlocError(f"estimate became non-finite at step {index}", field=field)
    if P.shape != (3, 3) or not _positive_definite_3x3(P, symmetrize=True):
        raise GraphlocError(
            f"pose covariance stopped being positive definite at step {index}", field=field
        )


def measurement_arrays(
    association: Association,
    features: Sequence[Feature] | FeatureStack,
    world_map,
    C_line: np.ndarray | None = None,
    pose: gtsam.Pose2 | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The matched measurements as arrays for the stacked model.

    Parameters
    ----------
    association
        The step's association.
    features
        The step's features, or their ``FeatureStack`` (``StepData.feature_stack``: no
        re-stacking).
    world_map
        The ``LineMap``.
    C_line, pose
        With a map-line covariance, each line's covariance gains ``J_z_line C_W J_z_lineᵀ``
        evaluated at ``pose`` (eq. 5; used by the filter, which keeps the map out of its
        state).

    Returns
    -------
    wall_idx, lines (k, 2), z (k, 2), cov (k, 2, 2), corners (m, 2), z_c (m, 2), cov_c (m, 2, 2)
    """
    stack = features if isinstance(features, FeatureStack) else stack_features(features)
    w = association.is_wall
    rows_w, rows_c = association.stack_rows[w], association.stack_rows[~w]
    wall_idx = association.map_index[w]
    lines = world_map.lines[wall_idx]
    z, cov = stack.z[rows_w], stack.covariance[rows_w]
    if C_line is not None and len(wall_idx):
        _, _, J_line = predict_lines(pose.x(), pose.y(), pose.theta(), lines)
        cov = cov + J_line @ C_line @ J_line.transpose(0, 2, 1)
    pts = world_map.corner_points[association.map_index[~w]].reshape(-1, 2)
    return wall_idx, lines, z, cov, pts, stack.z[rows_c], stack.covariance[rows_c]


class RowBuffer:
    """A growable ``(n, width)`` float array: compact per-step records for long runs."""

    def __init__(self, width: int):
        self._a = np.empty((256, width))
        self._n = 0

    def __len__(self) -> int:
        return self._n

    def append(self, row: np.ndarray) -> None:
        """Append one row (any shape with ``width`` elements)."""
        if self._n == len(self._a):
            self._a = np.concatenate([self._a, np.empty_like(self._a)])
        # ndarray.ravel is a view for the usual contiguous row (np.ravel is a Python wrapper).
        self._a[self._n] = row.ravel() if isinstance(row, np.ndarray) else np.ravel(row)
        self._n += 1

    def array(self) -> np.ndarray:
        """A copy of the rows so far, ``(n, width)``."""
        return self._a[: self._n].copy()

    def clear(self) -> None:
        """Forget every row."""
        self._n = 0


#: A wall feature this much farther than another at its bearing may be a multipath ghost.
MULTIPATH_MIN_EXTRA_M = 0.1


def multipath_candidates(features: Sequence[Feature] | FeatureStack) -> np.ndarray:
    """``(n,)`` bool: wall features with a nearer wall feature at about their bearing.

    "About" is within three standard deviations of the farther feature's bearing (from
    its covariance); "nearer" is by at least ``MULTIPATH_MIN_EXTRA_M``. Invalid features
    (see ``FeatureStack.invalid``) take part neither way.

    Parameters
    ----------
    features
        The step's features (feature order out), or their ``FeatureStack``.
    """
    stack = features if isinstance(features, FeatureStack) else stack_features(features)
    out = np.zeros(len(stack), dtype=bool)
    nw = stack.n_walls
    if nw < 2:
        return out
    if KERNELS is not None:
        rows = np.empty(len(stack), dtype=bool)
        KERNELS.multipath(stack.z, stack.covariance, stack.invalid, nw, MULTIPATH_MIN_EXTRA_M, rows)
        out[stack.order] = rows
        return out
    z = stack.z[:nw]
    tol = 3.0 * np.sqrt(stack.covariance[:nw, 0, 0])
    # [i, j]: bearing of j relative to i, wrapped to [-π, π); j nearer than i.
    dphi = np.abs(np.remainder(z[None, :, 0] - z[:, None, 0] + np.pi, 2 * np.pi) - np.pi)
    hit = (dphi < tol[:, None]) & (z[None, :, 1] < z[:, None, 1] - MULTIPATH_MIN_EXTRA_M)
    np.fill_diagonal(hit, False)
    bad = stack.invalid[:nw]
    if bad.any():
        hit[bad, :] = False
        hit[:, bad] = False
    out[stack.order[:nw]] = hit.any(axis=1)
    return out


class KidnapMonitor:
    """Consecutive-step innovation test (see the module docstring).

    Parameters
    ----------
    threshold
        Median nearest-candidate ``d²`` above which a step is suspicious.
    steps
        Consecutive suspicious steps that declare a kidnapping.
    """

    def __init__(self, threshold: float, steps: int):
        self.threshold = float(threshold)
        self.steps = int(steps)
        self.run = 0
        self.detected: list[int] = []
        self._ghost_of: tuple[object, np.ndarray] | None = None
        self._stat_of: tuple[object, object, float] | None = None

    def statistic(
        self, association: Association | None, features: Sequence[Feature] | FeatureStack = ()
    ) -> float:
        """Median nearest-candidate ``d²`` over the features that have a candidate.

        Invalid features and features without any candidate (``nearest_d2 = inf``) say
        nothing about how far the prediction is off, and would drag an even-sized median
        to ``inf``: they are left out; with the step's ``features`` (or their
        ``FeatureStack``) given, so are the multipath candidates. ``nan`` with fewer than
        two features left.
        """
        if association is None:
            return float("nan")
        # One step asks up to three times about the same association and features.
        memo = self._stat_of
        if memo is not None and memo[0] is association and memo[1] is features:
            return memo[2]
        values = association.nearest_d2
        if len(features) == len(values) and len(values) > 1:
            if self._ghost_of is None or self._ghost_of[0] is not features:
                self._ghost_of = (features, multipath_candidates(features))
            values = values[~self._ghost_of[1]]
        d2 = values[np.isfinite(values)].tolist()
        # statistics.median on a short list: a tenth of np.median's cost on 8 values.
        stat = statistics.median(d2) if len(d2) >= 2 else float("nan")
        self._stat_of = (association, features, stat)
        return stat

    def suspicious(
        self, association: Association | None, features: Sequence[Feature] | FeatureStack = ()
    ) -> bool:
        """Whether the step's statistic is over the threshold."""
        return self.statistic(association, features) > self.threshold

    def observe(
        self,
        association: Association | None,
        index: int,
        features: Sequence[Feature] | FeatureStack = (),
    ) -> tuple[float, bool]:
        """Feed one step; returns ``(innovation_stat, kidnap_declared_now)``."""
        stat = self.statistic(association, features)
        if math.isnan(stat):
            return stat, False
        if stat > self.threshold:
            self.run += 1
            if self.run == self.steps:
                self.detected.append(index)
                return stat, True
        else:
            self.run = 0
        return stat, False


class Estimator(abc.ABC):
    """A localizer over the known map.

    Parameters
    ----------
    world_map
        The ``LineMap``.
    config
        Estimator settings.
    sonar
        Sonar settings (its range bounds the visible walls).
    """

    name: str = "estimator"

    def __init__(self, world_map, config: EstimatorsConfig, sonar: SonarConfig | None = None):
        self.world_map = world_map
        self.config = config
        self.sonar = sonar if sonar is not None else SonarConfig()
        self.gate_d2 = gate_threshold(config.gate_probability)
        self.C_line = None if config.map_line_known else config.map_line_covariance
        self.kidnap = KidnapMonitor(config.kidnap_nis_threshold, config.kidnap_steps)
        s_xy, s_th = config.recovery_sigma_xy_m, math.radians(config.recovery_sigma_theta_deg)
        self.recovery_boost = np.diag([s_xy**2, s_xy**2, s_th**2]) if s_xy > 0 else None
        self._raw_association: Association | None = None
        self._recovered = False
        self._Q: np.ndarray | None = None
        self._initialized = False
        self._n = 0  # steps taken
        self._rows = RowBuffer(13)  # per step: index, pose (3), covariance (9)

    def initialize(self, pose0: gtsam.Pose2, cov0: np.ndarray) -> None:
        """Set the first pose (world frame) and its covariance (body tangent)."""
        cov0 = np.asarray(cov0, dtype=float).reshape(3, 3)
        check_state(pose0, cov0, 0, self.name)
        self.pose0 = gtsam.Pose2(pose0.x(), pose0.y(), pose0.theta())
        self.cov0 = 0.5 * (cov0 + cov0.T)
        self._initialized = True
        self._n = 0
        self._rows.clear()
        self.kidnap = KidnapMonitor(self.config.kidnap_nis_threshold, self.config.kidnap_steps)
        self._reset()

    def step(self, data: StepData) -> StepEstimate:
        """Process one stop: predict from its odometry, associate and fuse its features."""
        if not self._initialized:
            raise RuntimeError(f"{self.name}: initialize() before step()")
        if (data.odometry is None) != (self._n == 0):
            raise ValueError(
                f"{self.name}: step {data.index} odometry must be None exactly at the first step"
            )
        t0 = time.perf_counter()
        self._raw_association, self._recovered, self._Q = None, False, None
        pose, P, assoc = self._step(data)
        xyt = pose_to_array(pose)
        check_state(xyt, P, data.index, self.name)
        raw = self._raw_association if self._raw_association is not None else assoc
        stat, kidnapped = self.kidnap.observe(raw, data.index, data.feature_stack)
        elapsed = time.perf_counter() - t0
        self._n += 1
        self._rows.append(np.concatenate(((data.index,), xyt, P), axis=None))
        if assoc is None:
            return StepEstimate(data.index, xyt, P, elapsed_s=elapsed, odometry_covariance=self._Q)
        counts = np.bincount(assoc.status, minlength=4)
        return StepEstimate(
            data.index,
            xyt,
            P,
            n_accepted=assoc.n_accepted,
            n_gated=int(counts[MatchStatus.GATED] + counts[MatchStatus.INVALID]),
            n_ambiguous=int(counts[MatchStatus.AMBIGUOUS]),
            nis=assoc.nis,
            associations=assoc,
            elapsed_s=elapsed,
            innovation_stat=stat,
            kidnap_detected=kidnapped,
            recovered=self._recovered,
            odometry_covariance=self._Q,
            raw_association=raw,
        )

    def finish(self) -> Trajectory:
        """The trajectory (default: the online estimates)."""
        return self._online_trajectory()

    def _online_trajectory(self) -> Trajectory:
        rows = self._rows.array()
        return self._trajectory(rows[:, 1:4].copy(), rows[:, 4:].copy())

    def _trajectory(
        self, poses: np.ndarray, covariances: np.ndarray, map_lines: np.ndarray | None = None
    ) -> Trajectory:
        """This run's :class:`Trajectory` from ``(n, 3)`` poses and body-tangent covariances."""
        return Trajectory(
            self.name,
            self.step_indices(),
            poses,
            covariances.reshape(-1, 3, 3),
            tuple(self.kidnap.detected),
            map_lines,
        )

    def step_indices(self) -> np.ndarray:
        """``(n,)`` the indices of the steps taken."""
        return self._rows.array()[:, 0].astype(int)

    def associate(self, data: StepData, pose: gtsam.Pose2, P: np.ndarray) -> Association:
        """Associate the step's features from a predicted pose and covariance."""
        return associate(
            data.feature_stack,
            pose,
            P,
            self.world_map,
            gate_d2=self.gate_d2,
            ambiguity_margin=self.config.ambiguity_margin,
            max_range_m=self.sonar.max_range_m,
            visibility_margin_m=self.config.visibility_margin_m,
            C_line=self.C_line,
        )

    def predict_and_associate(
        self, data: StepData, pose: gtsam.Pose2, P: np.ndarray
    ) -> tuple[gtsam.Pose2, np.ndarray, Association]:
        """Predict through the step's odometry and associate, with recovery (see above).

        Parameters
        ----------
        data
            The step (its odometry ``None`` at the first step: no prediction).
        pose, P
            The previous estimate and its body-tangent covariance.

        Returns
        -------
        pose_pred, P_pred, association
            The odometry covariance used is left in ``self._Q`` for the graph's factor.
        """
        if data.odometry is None:
            return pose, P, self.associate(data, pose, P)
        Q = odometry_covariance(data.odometry)
        pose_pred, P_pred = predict_pose(pose, P, data.odometry, Q)
        assoc = self.associate(data, pose_pred, P_pred)
        self._Q = Q
        stack = data.feature_stack
        if self.recovery_boost is not None and self.kidnap.suspicious(assoc, stack):
            P_wide = P_pred + self.recovery_boost
            wide = self.associate(data, pose_pred, P_wide)
            if wide.n_accepted and not self.kidnap.suspicious(wide, stack):
                self._raw_association, self._recovered = assoc, True
                self._Q = Q + self.recovery_boost
                return pose_pred, P_wide, wide
        return pose_pred, P_pred, assoc

    @abc.abstractmethod
    def _reset(self) -> None:
        """Start a new run from ``self.pose0``, ``self.cov0``."""

    @abc.abstractmethod
    def _step(self, data: StepData) -> tuple[gtsam.Pose2, np.ndarray, Association | None]:
        """One step: the new pose, its body-tangent covariance, the association used."""
