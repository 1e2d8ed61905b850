r"""The ``loop`` workload: long synthetic runs for scale.

A regular octagonal room (apothem 7.4 m); the robot drives a circle of radius 2.5 m around
the centre in 0.5 m steps, lap after lap, with a 12 m sonar range. All 8 walls are visible
from every stop (their perpendicular feet lie on the segments): 8 wall measurements per
step drawn from the model itself (``factors.predict_lines`` plus ``N(0, R)``), odometry
increments perturbed by ``N(0, Q)`` in the ``BetweenFactorPose2`` tangent. Steps are
generated lazily, one at a time, outside the timed region, so 100,000 steps cost neither
minutes of simulation nor their memory.
"""

from __future__ import annotations

import math
from collections.abc import Iterator

import gtsam
import numpy as np

from factors.lines import normalize_line, predict_lines
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement, StepData
from graphloc.world.linemap import LineMap

__all__ = [
    "LOOP_RADIUS_M",
    "LOOP_RANGE_M",
    "LOOP_STEP_M",
    "Q_ODOMETRY",
    "ROOM_RADIUS_M",
    "R_WALL",
    "SIGMA_PHI_RAD",
    "SIGMA_R_M",
    "loop_config",
    "loop_map",
    "loop_steps",
    "loop_truth",
]

SIGMA_PHI_RAD = math.radians(3.0)
SIGMA_R_M = 0.03
R_WALL = np.diag([SIGMA_PHI_RAD**2, SIGMA_R_M**2])
Q_ODOMETRY = np.diag([0.02**2, 0.01**2, math.radians(1.0) ** 2])
#: The loop room's circumradius, the robot's circle and its step.
ROOM_RADIUS_M = 8.0
LOOP_RADIUS_M = 2.5
LOOP_STEP_M = 0.5
#: Sonar range in the loop room: every wall within reach from every stop.
LOOP_RANGE_M = 12.0


def loop_map() -> LineMap:
    """The regular octagonal room of the ``loop`` workload, centred at the origin."""
    pts = [
        (
            ROOM_RADIUS_M * math.cos(math.pi / 8 + k * math.pi / 4),
            ROOM_RADIUS_M * math.sin(math.pi / 8 + k * math.pi / 4),
        )
        for k in range(8)
    ]
    return LineMap.from_segments("loop", [[pts[k], pts[(k + 1) % 8]] for k in range(8)])


def loop_truth(n: int | np.ndarray) -> np.ndarray:
    """True pose(s) ``[x_m, y_m, θ_rad]`` of stop(s) ``n``: counter-clockwise on the circle."""
    phi = np.asarray(n, dtype=float) * (LOOP_STEP_M / LOOP_RADIUS_M)
    th = np.mod(phi + math.pi / 2 + math.pi, 2 * math.pi) - math.pi
    return np.stack([LOOP_RADIUS_M * np.cos(phi), LOOP_RADIUS_M * np.sin(phi), th], axis=-1)


def loop_steps(n_steps: int, seed: int = 0) -> Iterator[StepData]:
    """The ``loop`` workload's steps, generated one at a time (see the module docstring).

    Parameters
    ----------
    n_steps
        Number of stops.
    seed
        Seed of the one generator the noise comes from.

    Yields
    ------
    StepData
        Step ``n`` with its odometry (``None`` at ``n = 0``), 8 wall features and the truth.
    """
    world = loop_map()
    rng = np.random.default_rng(seed)
    lines = np.asarray(world.lines, dtype=float)
    sig = np.array([SIGMA_PHI_RAD, SIGMA_R_M])
    sig_q = np.sqrt(np.diag(Q_ODOMETRY))
    prev = None
    for n in range(n_steps):
        truth = loop_truth(n)
        pose = gtsam.Pose2(*truth)
        odo = None
        if prev is not None:
            u_true = prev.between(pose)
            u = u_true.compose(gtsam.Pose2(*(rng.standard_normal(3) * sig_q)).inverse())
            odo = OdometryIncrement(np.array([u.x(), u.y(), u.theta()]), Q_ODOMETRY, LOOP_STEP_M)
        z, _, _ = predict_lines(truth[0], truth[1], truth[2], lines, line_jacobian=False)
        z = normalize_line(z + rng.standard_normal(z.shape) * sig)
        feats = tuple(Feature(FeatureKind.WALL, zi, R_WALL, true_kind=FeatureKind.WALL) for zi in z)
        yield StepData(n, odo, feats, truth)
        prev = pose


def loop_config(line_factor_form: str = "auto") -> tuple[EstimatorsConfig, SonarConfig]:
    """Estimator and sonar settings of the loop runs: the defaults, the loop's sonar range."""
    return EstimatorsConfig(line_factor_form=line_factor_form), SonarConfig(
        max_range_m=LOOP_RANGE_M
    )
