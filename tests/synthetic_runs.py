"""Synthetic runs whose noise model is exactly the estimators' model.

A rectangular room, a loop of poses inside it, odometry increments perturbed by
``N(0, Q)`` in the BetweenFactor's tangent, and for every visible wall (and optionally
every visible concave corner) the model's own prediction ``h(z_W, x_true)`` plus
``N(0, R)``. With ``noise=False`` every measurement is exact.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from factors.corners import corner_covariance_from_polar, predict_corners
from factors.lines import normalize_line, predict_lines, wrap_angle
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement, StepData
from graphloc.world.linemap import LineMap

SIGMA_PHI = math.radians(3.0)
SIGMA_R = 0.03
Q_DEFAULT = np.diag([0.02**2, 0.01**2, math.radians(1.0) ** 2])
MAX_RANGE = 8.0
R_WALL = np.diag([SIGMA_PHI**2, SIGMA_R**2])


def room_map() -> LineMap:
    """A 12 m x 8 m room, walls counter-clockwise, the origin outside every line."""
    c = [(1.0, 1.0), (13.0, 1.0), (13.0, 9.0), (1.0, 9.0)]
    return LineMap.from_segments("room", [[c[i], c[(i + 1) % 4]] for i in range(4)])


def loop_poses(n: int, start_theta: float = 0.3) -> np.ndarray:
    """``(n, 3)`` poses on an ellipse inside the room, heading along it."""
    t = start_theta + np.linspace(0.0, 2.0 * math.pi * n / 40.0, n)
    x = 7.0 + 3.5 * np.cos(t)
    y = 5.0 + 2.0 * np.sin(t)
    th = np.arctan2(2.0 * np.cos(t), -3.5 * np.sin(t))
    return np.stack([x, y, wrap_angle(th)], axis=1)


def _pose(p: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(p[0]), float(p[1]), float(p[2]))


def features_at(
    world_map: LineMap,
    pose_true: np.ndarray,
    rng: np.random.Generator | None,
    corners: bool = False,
) -> tuple[Feature, ...]:
    """Wall (and corner) features of every visible map entry, model-exact noise."""
    x, y, th = (float(v) for v in pose_true)
    R = np.diag([SIGMA_PHI**2, SIGMA_R**2])
    feats: list[Feature] = []
    vis = world_map.visible_walls(np.array([x, y]), MAX_RANGE)
    if vis.size:
        z, _, _ = predict_lines(x, y, th, world_map.lines[vis])
        for zi in z:
            if rng is not None:
                zi = zi + rng.multivariate_normal(np.zeros(2), R)
            zi = normalize_line(zi)
            feats.append(Feature(FeatureKind.WALL, zi, R.copy(), true_kind=FeatureKind.WALL))
    if corners:
        vc = world_map.visible_corners(np.array([x, y]), MAX_RANGE)
        if vc.size:
            zc, _, _ = predict_corners(x, y, th, world_map.corner_points[vc])
            for zi in zc:
                b, r = math.atan2(zi[1], zi[0]), math.hypot(zi[0], zi[1])
                C = corner_covariance_from_polar(b, r, SIGMA_PHI, SIGMA_R)
                if rng is not None:
                    zi = zi + rng.multivariate_normal(np.zeros(2), C)
                feats.append(Feature(FeatureKind.CORNER, zi, C, true_kind=FeatureKind.CORNER))
    return tuple(feats)


def synthetic_run(
    n_steps: int,
    rng: np.random.Generator | None,
    world_map: LineMap | None = None,
    Q: np.ndarray = Q_DEFAULT,
    cov0: np.ndarray | None = None,
    corners: bool = False,
) -> tuple[list[StepData], np.ndarray, np.ndarray, np.ndarray]:
    """Steps, true poses ``(n, 3)``, the initial estimate ``[x, y, θ]`` and its covariance.

    With ``rng`` ``None`` everything is noiseless and the initial estimate is the truth.
    """
    world_map = room_map() if world_map is None else world_map
    cov0 = np.diag([0.02**2, 0.02**2, math.radians(1.0) ** 2]) if cov0 is None else cov0
    truth = loop_poses(n_steps)
    pose0_true = _pose(truth[0])
    if rng is None:
        pose0 = pose0_true
    else:
        e0 = rng.multivariate_normal(np.zeros(3), cov0)
        pose0 = pose0_true.compose(gtsam.Pose2(*e0).inverse())  # Local(pose0, true) = e0
    steps = []
    for k in range(n_steps):
        odo = None
        if k:
            u_true = _pose(truth[k - 1]).between(_pose(truth[k]))
            u = u_true
            if rng is not None:
                e = rng.multivariate_normal(np.zeros(3), Q)
                u = u_true.compose(gtsam.Pose2(*e).inverse())  # Local(u, u_true) = e
            odo = OdometryIncrement(np.array([u.x(), u.y(), u.theta()]), Q.copy(), 0.0)
        steps.append(StepData(k, odo, features_at(world_map, truth[k], rng, corners), truth[k]))
    return steps, truth, np.array([pose0.x(), pose0.y(), pose0.theta()]), cov0
