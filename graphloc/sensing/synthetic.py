r"""Synthetic runs drawn from the estimators' own model: the data of the tests and the benchmark.

Where :mod:`graphloc.sensing.simulation` sweeps a simulated sonar and extracts features
from its echoes, this module skips the sonar: each measurement is the model's own
prediction at the true pose plus Gaussian noise of exactly the covariance the estimators
are told, so an estimator's errors on this data are its own, not the sensor model's.

Given true poses ``x_k`` (world frame, ``[x_m, y_m, θ_rad]``) and a map, step ``k`` holds:

- **odometry** (``k > 0``): the true increment ``u_k = x_{k−1}⁻¹ x_k`` perturbed in the
  ``BetweenFactorPose2`` tangent, ``ũ_k = u_k ⊕ Pose2(e)⁻¹`` with ``e ~ N(0, Q)`` (to first
  order ``Local(ũ_k, u_k) = e``), reported with covariance ``Q``
  (:data:`ODOMETRY_COVARIANCE`: 2 cm forward, 1 cm sideways, 1° per step, a step's
  uncertainty rather than the wheel model of :class:`graphloc.config.OdometryConfig`);
- **walls**: for every wall the sensor sees (the map's specular visibility test within the
  sonar's ``max_range_m``), ``z = h(z_W, x_k) + n``, ``n ~ N(0, R)``,
  ``R = diag(σφ², σr²)`` from :class:`graphloc.config.SonarConfig` (defaults σφ = 3°,
  σr = 0.03 m, paper eq. 11), then normalized to ``ρ ≥ 0``;
- **corners** (optional): for every visible concave corner ``c``,
  ``p = R(θ)ᵀ (c − t) + n``, ``n ~ N(0, C)``, ``C = J diag(σφ², σr²) Jᵀ`` the bearing and
  range noise carried to Cartesian coordinates at the true bearing and range.

Draws come from one ``numpy.random.Generator`` in step order (odometry, then walls, then
corners): the same seed gives the same run, bit for bit. Without a generator every
measurement is exact.

Two worlds come with it. The **room** (:func:`room_map`, :func:`synthetic_run`): a
12 m × 8 m rectangle, the robot on an ellipse (semi-axes 3.5 m and 2 m about (7, 5),
40 stops a lap) heading along it. The **octagon loop** (:func:`octagon_map`,
:func:`octagon_loop_steps`), for long runs: a regular octagon of circumradius 8 m, the robot
counter-clockwise on a circle of radius 2.5 m about its centre in 0.5 m steps, lap after
lap, with a 12 m sonar range (:data:`OCTAGON_SONAR`), so all 8 walls are seen from every
stop (their perpendicular feet lie on the segments); its steps are generated one at a
time, so a run of 100,000 steps is never held in memory.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Iterator
from typing import NamedTuple

import gtsam
import numpy as np

from factors.corners import corner_covariance_from_polar, predict_corners
from factors.lines import normalize_line, predict_lines, wrap_angle
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement, StepData
from graphloc.world.linemap import LineMap

__all__ = [
    "LOOP_RADIUS_M",
    "LOOP_STEP_M",
    "OCTAGON_CIRCUMRADIUS_M",
    "OCTAGON_SONAR",
    "ODOMETRY_COVARIANCE",
    "SyntheticRun",
    "model_features",
    "model_odometry",
    "model_steps",
    "octagon_loop_poses",
    "octagon_loop_steps",
    "octagon_map",
    "room_loop_poses",
    "room_map",
    "synthetic_run",
]

#: ``Q``: covariance of a synthetic odometry increment in its Pose2 tangent,
#: ``[dx_m, dy_m, dθ_rad]``, per step.
ODOMETRY_COVARIANCE = np.diag([0.02**2, 0.01**2, math.radians(1.0) ** 2])

#: The octagon's circumradius, the robot's circle about its centre and its step (arc), m.
OCTAGON_CIRCUMRADIUS_M = 8.0
LOOP_RADIUS_M = 2.5
LOOP_STEP_M = 0.5
#: The octagon loop's sonar: the defaults, with every wall within reach from every stop.
OCTAGON_SONAR = SonarConfig(max_range_m=12.0)


def _draw(rng: np.random.Generator, covariance: np.ndarray, shape: tuple[int, ...]) -> np.ndarray:
    """Samples of ``N(0, covariance)``, ``shape + (d,)``, from standard normals ``L n``."""
    chol = np.linalg.cholesky(covariance)
    return rng.standard_normal((*shape, len(covariance))) @ chol.T


def model_odometry(
    pose_from: gtsam.Pose2,
    pose_to: gtsam.Pose2,
    rng: np.random.Generator | None,
    covariance: np.ndarray = ODOMETRY_COVARIANCE,
) -> OdometryIncrement:
    """The measured increment between two true poses (see the module docstring).

    Parameters
    ----------
    pose_from, pose_to
        True poses of consecutive stops, world frame.
    rng
        Source of the noise; ``None``: the exact increment.
    covariance
        ``Q``, 3x3, in the increment's Pose2 tangent ``[dx_m, dy_m, dθ_rad]``.

    Returns
    -------
    OdometryIncrement
        ``ũ`` in the body frame of ``pose_from``, covariance ``Q``, the distance the
        straight line between the stops covers (m).
    """
    u = pose_from.between(pose_to)
    distance_m = math.hypot(u.x(), u.y())
    if rng is not None:
        u = u.compose(gtsam.Pose2(*_draw(rng, covariance, ())).inverse())
    return OdometryIncrement(np.array([u.x(), u.y(), u.theta()]), covariance, distance_m)


def model_features(
    world_map: LineMap,
    pose_true: np.ndarray,
    rng: np.random.Generator | None,
    sonar: SonarConfig | None = None,
    corners: bool = False,
    walls: np.ndarray | None = None,
) -> tuple[Feature, ...]:
    """Wall (and corner) features of the map entries seen from a true pose.

    Parameters
    ----------
    world_map
        The map the measurements come from.
    pose_true
        ``[x_m, y_m, θ_rad]``, world frame.
    rng
        Source of the noise; ``None``: exact measurements.
    sonar
        ``σφ``, ``σr`` and the range of the visibility test; default ``SonarConfig()``.
    corners
        Whether visible concave corners are measured too.
    walls
        Indices of the walls seen; ``None``: the map's visibility test at this pose (a
        caller whose walls are all visible from every stop skips it).

    Returns
    -------
    tuple of Feature
        Walls ``[φ_rad, r_m]`` in map order, then corners ``[x_m, y_m]`` (sensor frame),
        each with its covariance and its true kind.
    """
    sonar = SonarConfig() if sonar is None else sonar
    x, y, th = pose_true[0], pose_true[1], pose_true[2]
    if walls is None:
        walls = world_map.visible_walls(np.array([x, y]), sonar.max_range_m)
    feats: list[Feature] = []
    if len(walls):
        z, _, _ = predict_lines(x, y, th, world_map.lines[walls], line_jacobian=False)
        if rng is not None:
            sigma = np.array([sonar.sigma_bearing_rad, sonar.sigma_range_m])
            z = z + rng.standard_normal(z.shape) * sigma
        R = sonar.noise_covariance
        wall = FeatureKind.WALL
        feats += [Feature(wall, zi, R, true_kind=wall) for zi in normalize_line(z)]
    if corners:
        seen = world_map.visible_corners(np.array([x, y]), sonar.max_range_m)
        if seen.size:
            zc, _, _ = predict_corners(x, y, th, world_map.corner_points[seen])
            for zi in zc:
                bearing, range_m = math.atan2(zi[1], zi[0]), math.hypot(zi[0], zi[1])
                C = corner_covariance_from_polar(
                    bearing, range_m, sonar.sigma_bearing_rad, sonar.sigma_range_m
                )
                if rng is not None:
                    zi = zi + _draw(rng, C, ())
                feats.append(Feature(FeatureKind.CORNER, zi, C, true_kind=FeatureKind.CORNER))
    return tuple(feats)


def model_steps(
    world_map: LineMap,
    poses_true: Iterable[np.ndarray],
    rng: np.random.Generator | None,
    sonar: SonarConfig | None = None,
    odometry_covariance: np.ndarray = ODOMETRY_COVARIANCE,
    corners: bool = False,
    walls: np.ndarray | None = None,
) -> Iterator[StepData]:
    """The steps of a run along true poses, generated one at a time.

    Parameters
    ----------
    world_map
        The map the measurements come from.
    poses_true
        ``[x_m, y_m, θ_rad]`` of each stop, world frame (consumed lazily).
    rng
        Source of the noise; ``None``: exact measurements.
    sonar, corners, walls
        As :func:`model_features`.
    odometry_covariance
        ``Q`` of every increment (:func:`model_odometry`).

    Yields
    ------
    StepData
        Step ``k`` with its odometry (``None`` at ``k = 0``), its features and the truth.
    """
    sonar = SonarConfig() if sonar is None else sonar
    prev: gtsam.Pose2 | None = None
    for k, truth in enumerate(poses_true):
        pose = gtsam.Pose2(*truth)
        odo = None if prev is None else model_odometry(prev, pose, rng, odometry_covariance)
        feats = model_features(world_map, truth, rng, sonar, corners, walls)
        yield StepData(k, odo, feats, truth)
        prev = pose


def room_map() -> LineMap:
    """A 12 m x 8 m room, walls counter-clockwise, the origin outside every line."""
    c = [(1.0, 1.0), (13.0, 1.0), (13.0, 9.0), (1.0, 9.0)]
    return LineMap.from_segments("room", [[c[i], c[(i + 1) % 4]] for i in range(4)])


def room_loop_poses(n: int, start_theta: float = 0.3) -> np.ndarray:
    """``(n, 3)`` poses on the room's ellipse, heading along it (40 stops a lap).

    Parameters
    ----------
    n
        Number of stops.
    start_theta
        Ellipse parameter of the first stop, radians.
    """
    t = start_theta + np.linspace(0.0, 2.0 * math.pi * n / 40.0, n)
    x = 7.0 + 3.5 * np.cos(t)
    y = 5.0 + 2.0 * np.sin(t)
    th = np.arctan2(2.0 * np.cos(t), -3.5 * np.sin(t))
    return np.stack([x, y, wrap_angle(th)], axis=1)


class SyntheticRun(NamedTuple):
    """A synthetic run and where an estimator starts on it."""

    #: The steps, in order.
    steps: list[StepData]
    #: ``(n, 3)`` true poses, world frame.
    poses_true: np.ndarray
    #: ``(3,)`` the initial estimate ``[x_m, y_m, θ_rad]``: the first true pose moved by
    #: ``N(0, P0)`` in its tangent.
    pose0: np.ndarray
    #: ``P0``, 3x3, Pose2 body tangent.
    initial_covariance: np.ndarray


def synthetic_run(
    n_steps: int,
    rng: np.random.Generator | None,
    world_map: LineMap | None = None,
    odometry_covariance: np.ndarray = ODOMETRY_COVARIANCE,
    initial_covariance: np.ndarray | None = None,
    corners: bool = False,
    sonar: SonarConfig | None = None,
) -> SyntheticRun:
    """A run on the room's ellipse (:func:`room_loop_poses`) with model-exact noise.

    Parameters
    ----------
    n_steps
        Number of stops.
    rng
        Source of the noise (the initial error first, then the steps); ``None``:
        everything exact and the initial estimate is the truth.
    world_map
        The map the measurements come from; default :func:`room_map`.
    odometry_covariance
        ``Q`` of every increment.
    initial_covariance
        ``P0``; default ``EstimatorsConfig().initial_covariance``.
    corners
        Whether visible concave corners are measured too.
    sonar
        Measurement noise and range; default ``SonarConfig()``.

    Returns
    -------
    SyntheticRun
        Steps, true poses, initial estimate and its covariance.
    """
    world_map = room_map() if world_map is None else world_map
    if initial_covariance is None:
        initial_covariance = EstimatorsConfig().initial_covariance
    truth = room_loop_poses(n_steps)
    pose0 = gtsam.Pose2(*truth[0])
    if rng is not None:
        e0 = _draw(rng, initial_covariance, ())
        pose0 = pose0.compose(gtsam.Pose2(*e0).inverse())
    steps = list(model_steps(world_map, truth, rng, sonar, odometry_covariance, corners))
    x0 = np.array([pose0.x(), pose0.y(), pose0.theta()])
    return SyntheticRun(steps, truth, x0, initial_covariance)


def octagon_map() -> LineMap:
    """The regular octagon of the loop runs, centred at the origin, walls counter-clockwise."""
    pts = [
        (
            OCTAGON_CIRCUMRADIUS_M * math.cos(math.pi / 8 + k * math.pi / 4),
            OCTAGON_CIRCUMRADIUS_M * math.sin(math.pi / 8 + k * math.pi / 4),
        )
        for k in range(8)
    ]
    return LineMap.from_segments("loop", [[pts[k], pts[(k + 1) % 8]] for k in range(8)])


def octagon_loop_poses(n: int | np.ndarray) -> np.ndarray:
    """True pose(s) ``[x_m, y_m, θ_rad]`` of stop(s) ``n``: counter-clockwise on the circle."""
    phi = np.asarray(n, dtype=float) * (LOOP_STEP_M / LOOP_RADIUS_M)
    th = np.mod(phi + math.pi / 2 + math.pi, 2 * math.pi) - math.pi
    return np.stack([LOOP_RADIUS_M * np.cos(phi), LOOP_RADIUS_M * np.sin(phi), th], axis=-1)


def octagon_loop_steps(n_steps: int, seed: int = 0) -> Iterator[StepData]:
    """The octagon loop's steps, generated one at a time (see the module docstring).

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
    world = octagon_map()
    # Every wall is seen from every stop: the visibility test per stop would change nothing.
    every_wall = np.arange(len(world.walls))
    poses = (octagon_loop_poses(n) for n in range(n_steps))
    rng = np.random.default_rng(seed)
    return model_steps(world, poses, rng, OCTAGON_SONAR, walls=every_wall)
