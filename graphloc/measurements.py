"""The data that flows between the pipeline's steps.

Frozen dataclasses only; no behaviour beyond small conversions. Frames and units are in
the names: everything the sonar reports is in the sensor frame {S} = robot frame {R};
odometry increments are in the frame of the previous pose (a ``Pose2.between``).
"""

from __future__ import annotations

from dataclasses import dataclass, field
from enum import StrEnum

import gtsam
import numpy as np

__all__ = ["Feature", "FeatureKind", "OdometryIncrement", "StepData"]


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
    """

    delta: np.ndarray
    covariance: np.ndarray
    distance_m: float = 0.0

    @property
    def pose(self) -> gtsam.Pose2:
        """The increment as a ``gtsam.Pose2``."""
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
        The raw sweep (``graphloc.sonar.Scan``), kept for logging; ``None`` if dropped.
    """

    index: int
    odometry: OdometryIncrement | None
    features: tuple[Feature, ...]
    pose_true: np.ndarray | None = None
    scan: object | None = field(default=None, repr=False)
