r"""GTSAM's floor beside our rows: the loop graphs, built-in factors, GTSAM calls only.

The floor rows feed GTSAM the graphs ours builds (same poses, same measurements, the true
associations): one ``BetweenFactorPose2`` per step and the step's lines as one
``PoseTranslationPrior2D`` and one ``PoseRotationPrior2D`` (:mod:`factors.line_priors`),
built outside the timed region, then the same ``update``, estimate and marginal covariance
calls in a loop that does nothing else. The ratio ours/floor is what the Python layer
(association, factor construction, bookkeeping) costs on top of GTSAM.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np

from graphloc.bench.measure import loop_config, pose_key, step_stats
from graphloc.estimators.deep_stack import with_deep_stack
from graphloc.estimators.shared_last import poses_first_ordering
from graphloc.measurements import StepData
from graphloc.sensing.synthetic import octagon_loop_poses, octagon_loop_steps, octagon_map

__all__ = ["row_floor_batch", "row_floor_ekf", "row_floor_online", "solve_loop_graph"]


def _collapsed_step_graph(
    n: int, data: StepData, lines: np.ndarray, pose_side: np.ndarray, key: Callable[[int], int]
) -> gtsam.NonlinearFactorGraph:
    """Built-in factors of loop step ``n``: its odometry and its collapsed line priors."""
    from factors.line_priors import line_prior_factors

    g = gtsam.NonlinearFactorGraph()
    if n:
        g.add(
            gtsam.BetweenFactorPose2(
                key(n - 1),
                key(n),
                data.odometry.pose,
                gtsam.noiseModel.Gaussian.Covariance(data.odometry.covariance),
            )
        )
    z = np.array([f.z for f in data.features])
    cov = np.array([f.covariance for f in data.features])
    for f in line_prior_factors(key(n), lines, z, cov, pose_side):
        g.add(f)
    return g


def row_floor_online(kind: str, n_steps: int, segment_steps: int | None = None) -> dict[str, Any]:
    """The loop graphs in iSAM2 / the fixed-lag smoother, built-in factors, GTSAM calls only.

    Per step the graph (one ``BetweenFactorPose2``, the step's lines as one
    ``PoseTranslationPrior2D`` and one ``PoseRotationPrior2D``) is built outside the timed
    region from the true associations; the timed region is what GTSAM does for an online
    estimate: ``update``, the newest pose's estimate and its marginal covariance. iSAM2 is
    segmented as ours is (``segment_steps``, default the config's
    ``isam2_segment_steps``; 0: one tree): at a handoff a fresh ISAM2 starts from a prior
    on the previous pose (its estimate and marginal), inside the timed region.
    """
    from graphloc.estimators.isam2 import isam2_params

    config, _ = loop_config()
    params = isam2_params(config)
    seg = config.isam2_segment_steps if segment_steps is None else segment_steps
    lines = np.asarray(octagon_map().lines, dtype=float)
    if kind == "isam2":
        solver = gtsam.ISAM2(params)
    elif kind == "fixed_lag":
        solver = gtsam.IncrementalFixedLagSmoother(float(config.fixed_lag_steps), params)
    else:
        raise ValueError(f"no floor for {kind!r}")
    pose = gtsam.Pose2(*octagon_loop_poses(0))
    P = config.initial_covariance
    cov0 = gtsam.noiseModel.Gaussian.Covariance(P)
    clock = time.perf_counter
    times = np.empty(n_steps)
    for n, data in enumerate(octagon_loop_steps(n_steps)):
        guess = pose if n == 0 else pose.compose(data.odometry.pose)
        g = _collapsed_step_graph(n, data, lines, np.array([guess.x(), guess.y()]), pose_key)
        if n == 0:
            g.add(gtsam.PriorFactorPose2(pose_key(0), pose, cov0))
        v = gtsam.Values()
        v.insert(pose_key(n), guess)
        stamps = {pose_key(n): float(n)}
        t0 = clock()
        if kind == "isam2":
            if seg and n and n % seg == 0:
                solver = gtsam.ISAM2(params)
                prior = gtsam.noiseModel.Gaussian.Covariance(P)
                g.add(gtsam.PriorFactorPose2(pose_key(n - 1), pose, prior))
                v.insert(pose_key(n - 1), pose)
            solver.update(g, v)
        else:
            solver.update(g, v, stamps)
        pose = solver.calculateEstimatePose2(pose_key(n))
        P = solver.marginalCovariance(pose_key(n))
        times[n] = clock() - t0
    return step_stats(times)


def row_floor_ekf(n_steps: int) -> dict[str, Any]:
    """``gtsam.ExtendedKalmanFilterPose2`` on the loop: predict, update with the two priors."""
    config, _ = loop_config()
    lines = np.asarray(octagon_map().lines, dtype=float)
    pose = gtsam.Pose2(*octagon_loop_poses(0))
    ekf = gtsam.ExtendedKalmanFilterPose2(
        pose_key(0), pose, gtsam.noiseModel.Gaussian.Covariance(config.initial_covariance)
    )
    clock = time.perf_counter
    times = np.empty(n_steps)
    for n, data in enumerate(octagon_loop_steps(n_steps)):
        g = _collapsed_step_graph(n, data, lines, np.array([pose.x(), pose.y()]), pose_key)
        factors = [g.at(i) for i in range(g.size())]
        t0 = clock()
        if n:
            ekf.predict(factors[0])
            factors = factors[1:]
        for f in factors:
            pose = ekf.update(f)
        times[n] = clock() - t0
    return step_stats(times)


def row_floor_batch(n_steps: int) -> dict[str, Any]:
    """The loop graph solved by GTSAM's C++ Gauss–Newton, then every pose's marginal."""
    config, _ = loop_config()
    lines = np.asarray(octagon_map().lines, dtype=float)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for n, data in enumerate(octagon_loop_steps(n_steps)):
        graph.push_back(_collapsed_step_graph(n, data, lines, data.pose_true, pose_key))
        values.insert(pose_key(n), gtsam.Pose2(*data.pose_true))
    return {"solve_s": solve_loop_graph(graph, values, config, n_steps)}


def solve_loop_graph(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    config: Any,
    n_steps: int,
    extra_keys: tuple[int, ...] = (),
) -> float:
    """Seconds GTSAM takes to solve a loop graph and read its marginals.

    The first pose's prior is added, then the timed part: C++ Gauss–Newton to convergence
    and the marginal of every pose (and of ``extra_keys``). Without ``extra_keys`` (a
    chain) GTSAM's defaults: COLAMD and ``gtsam.Marginals``. With them (variables every
    pose is linked to) the ordering ours uses, the poses first (cyclic reduction) and
    ``extra_keys`` last (:mod:`graphloc.estimators.shared_last`): COLAMD's ordering of
    that graph alone costs more than its elimination. The marginals are then read from
    one multifrontal elimination, in that ordering, of the graph linearized at the
    optimum (``GaussianBayesTree.marginalCovariance``, as ``gtsam.Marginals`` does on its
    own tree), in a thread with a deep stack (:mod:`graphloc.estimators.deep_stack`), as
    ours.
    """
    graph.add(
        gtsam.PriorFactorPose2(
            pose_key(0),
            gtsam.Pose2(*octagon_loop_poses(0)),
            gtsam.noiseModel.Gaussian.Covariance(config.initial_covariance),
        )
    )
    if extra_keys:
        return with_deep_stack(lambda: _solve_shared_last(graph, values, n_steps, extra_keys))
    t0 = time.perf_counter()
    params = gtsam.GaussNewtonParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(1e-12)
    result = gtsam.GaussNewtonOptimizer(graph, values, params).optimize()
    marginals = gtsam.Marginals(graph, result)
    for i in range(n_steps):
        marginals.marginalCovariance(pose_key(i))
    return time.perf_counter() - t0


def _solve_shared_last(
    graph: gtsam.NonlinearFactorGraph,
    values: gtsam.Values,
    n_steps: int,
    extra_keys: tuple[int, ...],
) -> float:
    """:func:`solve_loop_graph`'s timed part with the poses first, ``extra_keys`` last."""
    t0 = time.perf_counter()
    ordering = poses_first_ordering([pose_key(i) for i in range(n_steps)], list(extra_keys))
    params = gtsam.GaussNewtonParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(1e-12)
    params.setOrdering(ordering)
    result = gtsam.GaussNewtonOptimizer(graph, values, params).optimize()
    tree = graph.linearize(result).eliminateMultifrontal(ordering)
    for i in range(n_steps):
        tree.marginalCovariance(pose_key(i))
    for key in extra_keys:
        tree.marginalCovariance(key)
    seconds = time.perf_counter() - t0
    del tree  # freed here, in the deep stack, untimed
    return seconds
