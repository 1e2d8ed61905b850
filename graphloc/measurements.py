"""The data that flows between the pipeline's steps.

Frozen dataclasses only; no behaviour beyond small conversions. Frames and units are in
the names: everything the sonar reports is in the sensor frame {S} = robot frame {R};
odometry increments are in the frame of the previous pose (a ``Pose2.between``).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from enum import StrEnum
from functools import cached_property

import gtsam
import numpy as np

from graphloc.native import COMPILED

__all__ = [
    "Feature",
    "FeatureKind",
    "FeatureStack",
    "OdometryIncrement",
    "StepData",
    "as_stack",
    "invalid_features",
    "stack_features",
]


class FeatureKind(StrEnum):
    """Reflector class: a wall echoes once (N = 1), a concave corner twice (N = 2)."""

    WALL = "wall"
    CORNER = "corner"


@dataclass(frozen=True)
class OdometryIncrement:
    """Measured motion between two stops.

    Attributes
    ----------
    delta
        ``[dx_m, dy_m, dtheta_rad]``: the previous pose's ``between`` the new pose, as
        measured by the wheel encoders (body frame of the previous pose).
    covariance
        3x3 covariance of ``delta`` in GTSAM's Pose2 tangent at the increment, the order
        ``[dx, dy, dθ]`` (the noise a ``BetweenFactorPose2`` takes).
    distance_m
        Distance travelled by the robot's centre (for reporting).
    calibration_jacobian
        ``J_e``, 3x3: how ``delta`` (in the same tangent as ``covariance``) moves with the
        robot's wheel-radius and wheelbase scale errors ``c = [e_R, e_L, e_b]`` at 0
        (``graphloc.world.motion``); what an odometry factor on ``c`` needs. ``None``: the
        increment says nothing about ``c``.
    calibration_covariance
        3x3 prior covariance of ``c`` (``diag(σ_r², σ_r², σ_b²)`` from the odometry's
        calibration sigmas), ``None`` when unknown.
    random_covariance
        3x3 covariance of the random error alone: ``covariance`` without the term the
        calibration sigmas add to it (``J_e Σ_c J_eᵀ``), the noise of an odometry factor
        that estimates ``c``. ``None``: the same as ``covariance``.
    wheel_rolls_m
        ``(3, 2)`` the encoders' readings ``[[d̃_R, d̃_L]] × (turn, straight, turn)``,
        metres, when the odometry reports how it drove the step (simulated runs): what a
        sweep taken while driving interpolates (``graphloc.sensing.moving``). ``None``:
        unknown.
    """

    delta: np.ndarray
    covariance: np.ndarray
    distance_m: float = 0.0
    calibration_jacobian: np.ndarray | None = None
    calibration_covariance: np.ndarray | None = None
    random_covariance: np.ndarray | None = None
    wheel_rolls_m: np.ndarray | None = None

    @cached_property
    def pose(self) -> gtsam.Pose2:
        """The increment as a ``gtsam.Pose2`` (made once; every estimator reads it)."""
        return gtsam.Pose2(float(self.delta[0]), float(self.delta[1]), float(self.delta[2]))


@dataclass(frozen=True)
class Feature:
    """One feature extracted from a sonar sweep.

    Attributes
    ----------
    kind
        The class the extractor assigned (may be wrong: compare with ``true_kind``).
    z
        Wall: ``[phi_rad, range_m]``, azimuth of the wall's normal and perpendicular range
        in the sensor frame (directly comparable to the predicted line ``h(zW, x)``).
        Corner: ``[x_m, y_m]``, the corner's position in the sensor frame.
    covariance
        2x2 covariance of ``z`` (wall: ``diag(σφ², σr²)``, the paper's eq. 11).
    bearing_rad
        Refined bearing of the echo's amplitude peak, sensor frame.
    range_m
        Range of the echo at its peak.
    amplitude
        Echo amplitude at the peak (receiver units, same scale as ``A0``).
    n_reflections
        The paper's eq. 7 estimate of N before rounding (1 wall, 2 corner).
    true_kind
        Simulator ground truth of the reflector's class, ``None`` for spurious echoes or
        real data.
    """

    kind: FeatureKind
    z: np.ndarray
    covariance: np.ndarray
    bearing_rad: float = 0.0
    range_m: float = 0.0
    amplitude: float = 0.0
    n_reflections: float = float("nan")
    true_kind: FeatureKind | None = None


@dataclass(frozen=True)
class FeatureStack:
    """A step's features as arrays, walls first: what association and the factors read.

    Attributes
    ----------
    order
        ``(n,)`` feature index (into the step's tuple) of each row: the wall features in
        feature order, then the corner features in feature order.
    n_walls
        Rows ``0 … n_walls − 1`` are walls, the rest corners.
    z
        ``(n, 2)`` measurements (wall ``[φ_rad, r_m]``, corner ``[x_m, y_m]``, sensor frame).
    covariance
        ``(n, 2, 2)`` their covariances.
    invalid
        ``(n,)`` rows whose measurement is not a finite 2-vector or whose covariance is not
        a finite, symmetric, positive-definite 2x2 matrix; their ``z`` and ``covariance``
        are placeholders (0 and the identity) that nothing may use.
    """

    order: np.ndarray
    n_walls: int
    z: np.ndarray
    covariance: np.ndarray
    invalid: np.ndarray

    def __len__(self) -> int:
        return int(self.order.shape[0])


def _feature_arrays(
    features: Sequence[Feature], rows: list[int]
) -> tuple[np.ndarray, np.ndarray, bool | np.ndarray]:
    """``z (n, 2)``, ``R (n, 2, 2)`` and a per-row shape mask (True where shapes are right)."""
    try:
        z = np.array([features[i].z for i in rows], dtype=float).reshape(-1, 2)
        R = np.array([features[i].covariance for i in rows], dtype=float).reshape(-1, 2, 2)
        if z.shape[0] == len(rows) and R.shape[0] == len(rows):
            return z, R, True
    except ValueError:
        pass
    # Rare: some feature has the wrong shape; sort them one by one.
    zs = [np.asarray(features[i].z, dtype=float) for i in rows]
    Rs = [np.asarray(features[i].covariance, dtype=float) for i in rows]
    ok = np.array([a.shape == (2,) and c.shape == (2, 2) for a, c in zip(zs, Rs, strict=True)])
    z = np.array([a if g else np.zeros(2) for a, g in zip(zs, ok, strict=True)]).reshape(-1, 2)
    R = np.array([c if g else np.eye(2) for c, g in zip(Rs, ok, strict=True)]).reshape(-1, 2, 2)
    return z, R, ok.astype(bool)


def invalid_features(z: np.ndarray, R: np.ndarray) -> np.ndarray:
    """Rows whose ``z`` is not finite or whose ``R`` is not finite SPD (the reference test).

    Positive definite for a 2x2 is ``R₀₀ > 0`` and ``det R > 0``; symmetric up to rounding
    (``|R₀₁ − R₁₀| ≤ 10⁻⁹ tr R``). A zero or negative variance would give the feature
    infinite weight in an update. ``graphloc.native``'s ``check_features`` computes the
    same in one call.

    Parameters
    ----------
    z
        ``(n, 2)`` measurements.
    R
        ``(n, 2, 2)`` their covariances.

    Returns
    -------
    numpy.ndarray
        ``(n,)`` bool, True where the row is invalid.
    """
    R4 = R.reshape(-1, 4)
    a, b, c, d = R4.T
    with np.errstate(invalid="ignore", over="ignore"):  # such rows fail the finite test
        ok = (a > 0.0) & (a * d - b * c > 0.0) & (np.abs(b - c) <= 1e-9 * (a + d))
    ok &= np.isfinite(z).all(axis=1) & np.isfinite(R4).all(axis=1)
    return ~ok


def as_stack(features: Sequence[Feature] | FeatureStack) -> FeatureStack:
    """``features`` as a :class:`FeatureStack`: a stack as it is, a sequence stacked.

    Parameters
    ----------
    features
        A step's features, or their stack (``StepData.feature_stack``).
    """
    return features if isinstance(features, FeatureStack) else stack_features(features)


def stack_features(features: Sequence[Feature]) -> FeatureStack:
    """Stack and check a step's features once (see :class:`FeatureStack`).

    Parameters
    ----------
    features
        The step's features.

    Returns
    -------
    FeatureStack
    """
    walls = [i for i, f in enumerate(features) if f.kind is FeatureKind.WALL]
    rows = walls + [i for i, f in enumerate(features) if f.kind is not FeatureKind.WALL]
    z, R, shape_ok = _feature_arrays(features, rows)
    if COMPILED is not None and shape_ok is True:
        invalid = np.empty(len(rows), dtype=bool)
        COMPILED.check_features(z, R, invalid)
    else:
        invalid = invalid_features(z, R) | ~np.asarray(shape_ok)
    if invalid.any():
        z[invalid], R[invalid] = 0.0, np.eye(2)
    return FeatureStack(np.array(rows, dtype=int), len(walls), z, R, invalid)


@dataclass(frozen=True)
class StepData:
    """Everything one stop-and-go step produces.

    Attributes
    ----------
    index
        Step number, 0 for the start pose (whose odometry is ``None``).
    odometry
        Measured motion from the previous stop, ``None`` at step 0.
    features
        Features extracted from this stop's sweep.
    pose_true
        Ground-truth pose ``[x_m, y_m, theta_rad]`` in the world frame (simulation only).
    scan
        The raw sweep (``graphloc.sensing.scan.Scan``), kept for logging; ``None`` if dropped.
    """

    index: int
    odometry: OdometryIncrement | None
    features: tuple[Feature, ...]
    pose_true: np.ndarray | None = None
    scan: object | None = field(default=None, repr=False)

    @cached_property
    def feature_stack(self) -> FeatureStack:
        """The features as arrays, stacked and checked once per step (every estimator reads it)."""
        return stack_features(self.features)
