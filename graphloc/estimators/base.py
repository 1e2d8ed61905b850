r"""What every estimator shares: its interface, its per-step output, its final output.

An estimator is stateful: :meth:`Estimator.initialize` with the first pose and its
covariance, then one :meth:`Estimator.step` per stop (``StepData``: the odometry increment
from the previous stop and the sweep's features), then :meth:`Estimator.finish` for the
trajectory. Poses go in and come out as numpy ``[x_m, y_m, θ_rad]`` arrays (world frame);
covariances are always ``(3, 3)`` arrays in GTSAM's Pose2 *body* tangent
(``x ⊕ δ = x · Expmap(δ)``), the frame ``ISAM2.marginalCovariance`` and ``Marginals``
use. GTSAM's own types stay inside the estimators.

The step contract. :meth:`Estimator.step` checks the step, calls the subclass's
``_step``, checks the new state and runs the kidnap test. A ``_step`` predicts and
associates through :meth:`Estimator._predict_and_associate`, which returns one
:class:`Prediction` (predicted pose and covariance, the odometry covariance the update
must use, the association, and the recovery's outcome), updates its state from it, and
returns one :class:`StepUpdate` (the new estimate and that prediction). Nothing passes
between the phases but these two values. The prediction's maths is in
:mod:`graphloc.estimators.prediction`, the kidnap test in :mod:`graphloc.estimators.kidnap`.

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
import dataclasses
import math
import time
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

import gtsam
import numpy as np
from numpy.typing import ArrayLike

from graphloc.association.gate import Association, associate, gate_threshold
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.errors import GraphlocError
from graphloc.estimators.kidnap import KidnapMonitor
from graphloc.estimators.prediction import (
    check_state,
    odometry_covariance,
    pose_to_array,
    predict_calibrated,
    predict_pose,
)
from graphloc.measurements import FeatureKind, StepData

if TYPE_CHECKING:
    from graphloc.estimators.graph import StepFactors

__all__ = [
    "Estimator",
    "Prediction",
    "RowBuffer",
    "StepEstimate",
    "StepUpdate",
    "Trajectory",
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
class Prediction:
    """One step's prediction through its odometry and the association made from it.

    Internal to the estimators (it holds a ``gtsam.Pose2``): what
    :meth:`Estimator._predict_and_associate` hands a subclass's update.

    Attributes
    ----------
    pose
        The predicted pose ``x̂⁻``, world frame (at the first step: the first pose).
    covariance
        ``(3, 3)`` its covariance ``P⁻``, body tangent; widened by the recovery boost when
        ``recovered`` (the EKF's predicted covariance).
    odometry_covariance
        ``(3, 3)`` the increment's covariance the update uses, ``Q`` or, when
        ``recovered``, ``Q'`` (the graphs' ``BetweenFactorPose2``); ``None`` at the first
        step.
    association
        The association the update fuses.
    recovered
        True when the step was re-associated with inflated odometry noise.
    raw_association
        The association of the un-inflated prediction, the one the kidnap test sees: the
        same object as ``association`` unless ``recovered``.
    joint_covariance
        ``(6, 6)`` covariance of the predicted ``[x, c]`` when the odometry's calibration
        ``c`` is a state (``covariance`` is its pose block), ``None`` otherwise.
    """

    pose: gtsam.Pose2
    covariance: np.ndarray
    odometry_covariance: np.ndarray | None
    association: Association
    recovered: bool
    raw_association: Association
    joint_covariance: np.ndarray | None = None


@dataclass(frozen=True)
class StepUpdate:
    """What a subclass's ``_step`` returns: the new estimate and the prediction it used.

    Internal to the estimators (it holds GTSAM types); :meth:`Estimator.step` turns it
    into the public :class:`StepEstimate`.

    Attributes
    ----------
    pose
        The estimate of the newest pose, world frame.
    covariance
        ``(3, 3)`` its covariance, body tangent.
    prediction
        The step's :class:`Prediction` (``None`` for dead reckoning, which associates
        nothing).
    factors
        The new factors and values the step gave a graph solver (``None`` for the filters).
    """

    pose: gtsam.Pose2
    covariance: np.ndarray
    prediction: Prediction | None
    factors: StepFactors | None = None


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
    calibration, calibration_covariance
        ``(3,)`` the estimate of the odometry's scale errors ``c = [e_R, e_L, e_b]`` and
        its ``(3, 3)`` covariance when they were states (``calibrate_odometry``), at the
        end of the run (smoothed for the smoothers); ``None`` otherwise.
    map_line_covariances
        ``(n_walls, 2, 2)`` marginal covariance of each wall's ``[α_rad, ρ_m]`` (the prior
        for walls never seen), for the estimators that refine the map; ``None`` otherwise.
    map_sightings
        ``(n_walls,)`` number of steps that measured each wall (directly or at one of its
        corners), for the estimators that
        refine the map; ``None`` otherwise.
    """

    name: str
    indices: np.ndarray
    poses: np.ndarray
    covariances: np.ndarray
    kidnap_steps: tuple[int, ...] = ()
    map_lines: np.ndarray | None = None
    calibration: np.ndarray | None = None
    calibration_covariance: np.ndarray | None = None
    map_line_covariances: np.ndarray | None = None
    map_sightings: np.ndarray | None = None


def _pose_array(pose_world: ArrayLike, estimator: str) -> np.ndarray:
    """``pose_world`` as a ``(3,)`` float array ``[x_m, y_m, θ_rad]``, or a ``TypeError``."""
    try:
        xyt = np.asarray(pose_world, dtype=float)
    except (TypeError, ValueError):
        xyt = None
    if xyt is None or xyt.shape != (3,):
        what = type(pose_world).__name__ + ("" if xyt is None else f" of shape {xyt.shape}")
        raise TypeError(
            f"{estimator}: a pose is [x_m, y_m, θ_rad] (three numbers, world frame), not {what}"
        )
    return xyt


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
        self._initialized = False
        self._n = 0  # steps taken
        self._rows = RowBuffer(13)  # per step: index, pose (3), covariance (9)

    def initialize(self, pose_world: ArrayLike, covariance: ArrayLike) -> None:
        """Start a run from the estimate of its first pose.

        Parameters
        ----------
        pose_world
            ``(3,)`` ``[x_m, y_m, θ_rad]``, world frame.
        covariance
            ``(3, 3)`` its covariance in the Pose2 body tangent.

        Raises
        ------
        TypeError
            On a pose that is not three numbers (a ``gtsam.Pose2`` among them).
        ValueError
            On a covariance that is not ``(3, 3)``.
        GraphlocError
            On a non-finite pose or covariance, or a covariance that is not positive
            definite (field ``estimators.<name>``).
        """
        xyt = _pose_array(pose_world, self.name)
        cov0 = np.asarray(covariance, dtype=float)
        if cov0.shape != (3, 3):
            raise ValueError(f"{self.name}: the first covariance is {cov0.shape}, not (3, 3)")
        check_state(xyt, cov0, 0, self.name)
        self.pose0 = gtsam.Pose2(*xyt.tolist())
        self.cov0 = 0.5 * (cov0 + cov0.T)
        self._initialized = True
        self._n = 0
        self._rows.clear()
        # The odometry's calibration c and the (6, 6) covariance of [newest pose, c], once
        # c is a state (calibrate_odometry, from the first increment that carries J_e).
        self.calibration: np.ndarray | None = None
        self.joint_P: np.ndarray | None = None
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
        if not self.config.use_corners and data.features:
            # Walls only (the paper's filter): the corners never reach the association.
            walls = tuple(f for f in data.features if f.kind is FeatureKind.WALL)
            data = dataclasses.replace(data, features=walls)
        t0 = time.perf_counter()
        update = self._step(data)
        xyt, P = pose_to_array(update.pose), update.covariance
        check_state(xyt, P, data.index, self.name)
        pred = update.prediction
        if pred is None:  # dead reckoning: no association, nothing for the kidnap test
            stat, kidnapped = math.nan, False
        else:
            stat, kidnapped = self.kidnap.observe(
                pred.raw_association, data.index, data.feature_stack
            )
        elapsed = time.perf_counter() - t0
        self._n += 1
        self._rows.append(np.concatenate(((data.index,), xyt, P), axis=None))
        if pred is None:
            return StepEstimate(data.index, xyt, P, elapsed_s=elapsed)
        assoc = pred.association
        return StepEstimate(
            data.index,
            xyt,
            P,
            n_accepted=assoc.n_accepted,
            n_gated=assoc.n_gated,
            n_ambiguous=assoc.n_ambiguous,
            nis=assoc.nis,
            associations=assoc,
            elapsed_s=elapsed,
            innovation_stat=stat,
            kidnap_detected=kidnapped,
            recovered=pred.recovered,
            odometry_covariance=pred.odometry_covariance,
            raw_association=pred.raw_association,
        )

    def finish(self) -> Trajectory:
        """The trajectory (default: the online estimates)."""
        return self._online_trajectory()

    def _online_trajectory(self) -> Trajectory:
        rows = self._rows.array()
        return self._trajectory(rows[:, 1:4].copy(), rows[:, 4:].copy())

    def _trajectory(
        self,
        poses: np.ndarray,
        covariances: np.ndarray,
        map_lines: np.ndarray | None = None,
        calibration: tuple[np.ndarray, np.ndarray] | None = None,
    ) -> Trajectory:
        """This run's :class:`Trajectory` from ``(n, 3)`` poses and body-tangent covariances.

        ``calibration``: the final ``(ĉ, covariance)`` (default: the online one, if any).
        """
        if calibration is None and self.calibration is not None:
            calibration = (self.calibration, self.joint_P[3:, 3:])
        c, c_cov = (None, None) if calibration is None else calibration
        return Trajectory(
            self.name,
            self.step_indices(),
            poses,
            covariances.reshape(-1, 3, 3),
            tuple(self.kidnap.detected),
            map_lines,
            None if c is None else np.array(c, dtype=float).reshape(3),
            None if c_cov is None else np.array(c_cov, dtype=float).reshape(3, 3),
        )

    def _calibration_prior(self, data: StepData) -> np.ndarray | None:
        """``Σ_c`` when this step starts estimating the calibration ``c``, else ``None``.

        That is the first step whose increment carries a calibration Jacobian and prior,
        with ``calibrate_odometry`` on and ``c`` not yet a state.

        Raises
        ------
        GraphlocError
            On a prior that is not a finite positive-definite 3x3 (a calibration sigma of 0).
        """
        odo = data.odometry
        if (
            not self.config.calibrate_odometry
            or self.calibration is not None
            or odo is None
            or odo.calibration_jacobian is None
            or odo.calibration_covariance is None
        ):
            return None
        prior = np.asarray(odo.calibration_covariance, dtype=float).reshape(3, 3)
        prior = 0.5 * (prior + prior.T)
        if not (np.isfinite(prior).all() and np.linalg.eigvalsh(prior).min() > 0.0):
            raise GraphlocError(
                "must be > 0 (with calibration_sigma_wheelbase) when "
                "estimators.calibrate_odometry is true: the calibration's prior needs both",
                field="odometry.calibration_sigma_radius",
            )
        return prior

    def step_indices(self) -> np.ndarray:
        """``(n,)`` the indices of the steps taken."""
        return self._rows.array()[:, 0].astype(int)

    def _associate(self, data: StepData, pose: gtsam.Pose2, P: np.ndarray) -> Association:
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

    def _predict_and_associate(
        self, data: StepData, pose: gtsam.Pose2, P: np.ndarray
    ) -> Prediction:
        """Predict through the step's odometry and associate, with recovery (see above).

        Parameters
        ----------
        data
            The step (its odometry ``None`` at the first step: no prediction).
        pose, P
            The previous estimate and its body-tangent covariance.
        """
        if data.odometry is None:
            assoc = self._associate(data, pose, P)
            return Prediction(pose, P, None, assoc, False, assoc)
        if self.calibration is not None:
            return self._predict_calibrated(data, pose)
        Q = odometry_covariance(data.odometry)
        pose_pred, P_pred = predict_pose(pose, P, data.odometry, Q)
        assoc = self._associate(data, pose_pred, P_pred)
        stack = data.feature_stack
        if self.recovery_boost is not None and self.kidnap.suspicious(assoc, stack):
            P_wide = P_pred + self.recovery_boost
            wide = self._associate(data, pose_pred, P_wide)
            if wide.n_accepted and not self.kidnap.suspicious(wide, stack):
                return Prediction(pose_pred, P_wide, Q + self.recovery_boost, wide, True, assoc)
        return Prediction(pose_pred, P_pred, Q, assoc, False, assoc)

    def _predict_calibrated(self, data: StepData, pose: gtsam.Pose2) -> Prediction:
        """:meth:`_predict_and_associate` with ``[x, c]`` (``self.calibration``, ``joint_P``)."""
        Q = odometry_covariance(data.odometry, random_only=True)
        c, P6 = self.calibration, self.joint_P
        pose_pred, P6_pred = predict_calibrated(pose, c, P6, data.odometry, Q)
        assoc = self._associate(data, pose_pred, P6_pred[:3, :3])
        stack = data.feature_stack
        if self.recovery_boost is not None and self.kidnap.suspicious(assoc, stack):
            Q_wide = Q + self.recovery_boost
            _, P6_wide = predict_calibrated(pose, c, P6, data.odometry, Q_wide)
            wide = self._associate(data, pose_pred, P6_wide[:3, :3])
            if wide.n_accepted and not self.kidnap.suspicious(wide, stack):
                return Prediction(pose_pred, P6_wide[:3, :3], Q_wide, wide, True, assoc, P6_wide)
        return Prediction(pose_pred, P6_pred[:3, :3], Q, assoc, False, assoc, P6_pred)

    @abc.abstractmethod
    def _reset(self) -> None:
        """Start a new run from ``self.pose0``, ``self.cov0``."""

    @abc.abstractmethod
    def _step(self, data: StepData) -> StepUpdate:
        """One step: predict and associate, update the state, return the new estimate."""
