r"""GTSAM's floor beside the map-refining rows: the same graphs' shape in built-in factors.

GTSAM has no built-in factor of a pose and a line ``[α_W, ρ_W]``, so the floor keeps the
graph's shape — the same variables (a ``Pose2`` per step, a 2-vector per wall seen), the
same factor per measurement on the same keys and of the same dimension — with built-in
factors in C++: each wall measurement of step ``n`` is a ``BearingRangeFactor2D`` from
``X(n)`` to the wall's variable (a ``Point2`` at the wall's foot point ``ρ_W [cos α_W,
sin α_W]``, the bearing and range read at the true pose, so the graph is consistent), each
wall's first sighting adds a ``PriorFactorPoint2`` with the wall's prior covariance, and
the odometry is a ``BetweenFactorPose2``. A corner measurement (ours: one factor on the pose
and both walls' lines) is a ``BearingRangeFactor2D`` to its first wall's variable: GTSAM
has no built-in ternary factor of this kind, so the floor lacks the corner's link to its
second wall. The associations are ours (the office: those of one untimed run of
``isam2_refine``; the loop: every wall from every stop, as the workload is built).
The timed region is what GTSAM does: ``update``, the newest pose's estimate and marginal
(online; one tree: the office run is shorter than one segment), or Gauss–Newton to
convergence and every pose's marginal (batch; the poses eliminated first and the walls last,
as ours).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from typing import Any

import gtsam
import numpy as np

from graphloc.bench.floor import solve_loop_graph
from graphloc.bench.measure import loop_config, pose_key, step_stats
from graphloc.sensing.synthetic import octagon_loop_steps, octagon_map

__all__ = ["row_floor_batch_refine", "row_floor_office_isam2_refine"]


def _line_key(j: int) -> int:
    return gtsam.symbol("l", j)


def _foot_points(world_map) -> np.ndarray:
    """``(n_walls, 2)`` each wall's foot point ``ρ [cos α, sin α]``, world frame, metres."""
    lines = np.asarray(world_map.lines, dtype=float).reshape(-1, 2)
    return lines[:, 1:2] * np.stack([np.cos(lines[:, 0]), np.sin(lines[:, 0])], axis=1)


class _FloorGraphs:
    """Builds the floor's per-step graphs: odometry and one bearing-range per measurement."""

    def __init__(self, world_map, prior_covariances: np.ndarray):
        self.feet = _foot_points(world_map)
        self.prior_covariances = prior_covariances
        self.seen: set[int] = set()

    def step(
        self, n: int, odometry, pose_true: np.ndarray, walls: Sequence[int], covs: np.ndarray
    ) -> tuple[gtsam.NonlinearFactorGraph, gtsam.Values]:
        g, v = gtsam.NonlinearFactorGraph(), gtsam.Values()
        if n and odometry is not None:
            noise = gtsam.noiseModel.Gaussian.Covariance(odometry.covariance)
            g.add(gtsam.BetweenFactorPose2(pose_key(n - 1), pose_key(n), odometry.pose, noise))
        truth = gtsam.Pose2(*pose_true)
        for j, cov in zip(walls, covs, strict=True):
            foot = self.feet[j]
            if j not in self.seen:
                self.seen.add(j)
                prior = gtsam.noiseModel.Gaussian.Covariance(self.prior_covariances[j])
                g.add(gtsam.PriorFactorPoint2(_line_key(j), foot, prior))
                v.insert(_line_key(j), foot)
            g.add(
                gtsam.BearingRangeFactor2D(
                    pose_key(n),
                    _line_key(j),
                    truth.bearing(foot),
                    truth.range(foot),
                    gtsam.noiseModel.Gaussian.Covariance(np.asarray(cov, dtype=float)),
                )
            )
        return g, v


def _office_run() -> tuple[Any, Any, list[tuple[list[int], np.ndarray]], Any]:
    """The office scenario, its run, and each step's associated walls and covariances
    (a corner as its first wall), from one untimed ``isam2_refine`` run."""
    from graphloc import estimators
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import bundled_datasets_dir, load_scenario

    sc = load_scenario(bundled_datasets_dir() / "scenarios" / "office.toml")
    run = simulate_run(sc)
    est = estimators.create("isam2_refine", sc.world_map, sc.estimators, sonar=sc.sonar)
    est.initialize(np.asarray(run.poses_true[0]), sc.estimators.initial_covariance)
    measured = []
    for data in run.steps:
        a = est.step(data).associations
        if a is None or not a.n_accepted:
            measured.append(([], np.zeros((0, 2, 2))))
            continue
        walls = [
            int(m) if w else int(sc.world_map.corner_walls[m][0])
            for m, w in zip(a.map_index, a.is_wall, strict=True)
        ]
        covs = np.array([data.features[int(i)].covariance for i in a.feature_index])
        measured.append((walls, covs))
    return sc, run, measured, est


def row_floor_office_isam2_refine(repeats: int) -> dict[str, Any]:
    """The office run's refining graphs in one ISAM2, built-in factors, GTSAM calls only."""
    from graphloc.config import EstimatorsConfig
    from graphloc.estimators.isam2 import isam2_params

    sc, run, measured, est = _office_run()
    params = isam2_params(EstimatorsConfig())
    stats = []
    for _ in range(max(1, repeats)):
        graphs = _FloorGraphs(sc.world_map, est.prior_covariances)
        isam = gtsam.ISAM2(params)
        times = np.empty(len(run.steps))
        pose = gtsam.Pose2(*run.poses_true[0])
        for n, (data, (walls, covs)) in enumerate(zip(run.steps, measured, strict=True)):
            g, v = graphs.step(n, data.odometry, run.poses_true[n], walls, covs)
            if n == 0:
                cov0 = gtsam.noiseModel.Gaussian.Covariance(sc.estimators.initial_covariance)
                g.add(gtsam.PriorFactorPose2(pose_key(0), pose, cov0))
            v.insert(pose_key(n), pose if n == 0 else pose.compose(data.odometry.pose))
            t0 = time.perf_counter()
            isam.update(g, v)
            pose = isam.calculateEstimatePose2(pose_key(n))
            isam.marginalCovariance(pose_key(n))
            times[n] = time.perf_counter() - t0
        stats.append(step_stats(times))
    out = {k: float(np.median([s[k] for s in stats])) for k in stats[0]}
    out["steps"] = len(run.steps)
    return out


def row_floor_batch_refine(n_steps: int) -> dict[str, Any]:
    """The loop's refining graph (8 walls from every stop) solved by GTSAM's C++
    Gauss–Newton, then every pose's and every wall's marginal (the poses eliminated
    first, the walls last: :func:`graphloc.bench.floor.solve_loop_graph`)."""
    from graphloc.estimators.refine import map_prior_sigmas, prior_covariances

    config, _ = loop_config()
    world = octagon_map()
    sigmas = map_prior_sigmas(world, config)
    graphs = _FloorGraphs(world, prior_covariances(world, sigmas))
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    walls = list(range(len(world.walls)))
    for n, data in enumerate(octagon_loop_steps(n_steps)):
        covs = np.array([f.covariance for f in data.features])
        g, v = graphs.step(n, data.odometry, data.pose_true, walls, covs)
        graph.push_back(g)
        values.insert(v)
        values.insert(pose_key(n), gtsam.Pose2(*data.pose_true))
    lines = tuple(_line_key(j) for j in walls)
    return {"solve_s": solve_loop_graph(graph, values, config, n_steps, lines)}
