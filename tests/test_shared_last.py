"""The poses-first ordering and the marginals walked back from one elimination.

Two orderings eliminate the same information matrix ``H``: their solutions and inverses
differ by rounding amplified by ``H``'s condition number, so the tolerances here are
``κ(H) · dim · ε`` (a backward-stable Cholesky's forward error bound), relative to the
solution's size or to ``σ_i σ_j``.
"""

from __future__ import annotations

import gtsam
import numpy as np
import pytest

from graphloc import estimators
from graphloc.bench.measure import loop_config
from graphloc.estimators.batch import FLOOR, TOLERANCE, gauss_newton
from graphloc.estimators.graph import X
from graphloc.estimators.shared_last import GraphMarginals, poses_first_ordering, shared_keys
from graphloc.sensing.synthetic import octagon_loop_poses, octagon_loop_steps, octagon_map

EPS = np.finfo(float).eps
N_STEPS = 60


@pytest.fixture(scope="module")
def refining_graph():
    """The batch_refine graph of a short loop (8 walls as variables) and its start."""
    config, sonar = loop_config()
    est = estimators.create("batch_refine", octagon_map(), config, sonar=sonar)
    est.initialize(octagon_loop_poses(0), config.initial_covariance)
    for data in octagon_loop_steps(N_STEPS):
        est.step(data)
    pose_keys = [X(i) for i in range(N_STEPS)]
    shared = shared_keys(est.values, set(pose_keys))
    return est.graph, gtsam.Values(est.values), pose_keys, shared


def _conditioning_tolerance(linear: gtsam.GaussianFactorGraph) -> float:
    H = linear.hessian()[0]
    return float(np.linalg.cond(H)) * len(H) * EPS


def _relative_to_sigmas(P: np.ndarray, P_ref: np.ndarray) -> float:
    s = np.sqrt(np.diag(P_ref))
    return float(np.max(np.abs(P - P_ref) / np.outer(s, s)))


def test_the_shared_variables_are_the_lines_and_come_last(refining_graph):
    _, _, pose_keys, shared = refining_graph
    assert [gtsam.Symbol(k).chr() for k in shared] == [ord("l")] * 8
    ordering = poses_first_ordering(pose_keys, shared)
    order = [ordering.at(i) for i in range(ordering.size())]
    assert sorted(order[:N_STEPS]) == sorted(pose_keys) and order[N_STEPS:] == shared
    # Cyclic reduction: every other pose first (X(0), X(2), …), then every other left.
    assert order[: N_STEPS // 2] == pose_keys[::2]
    assert order[N_STEPS // 2 : N_STEPS // 2 + N_STEPS // 4] == pose_keys[1::4]


def test_a_gauss_newton_step_in_the_poses_first_ordering_is_colamds(refining_graph):
    graph, values, pose_keys, shared = refining_graph
    linear = graph.linearize(values)
    colamd = linear.optimize(gtsam.Ordering.ColamdNonlinearFactorGraph(graph))
    ours = linear.optimize(poses_first_ordering(pose_keys, shared))
    tol = _conditioning_tolerance(linear)
    assert tol < 1e-4  # the bound says something: far below the step itself
    scale = np.max(np.abs(colamd.vector()))
    assert np.max(np.abs(ours.vector() - colamd.vector())) <= tol * scale


def test_the_solve_in_the_poses_first_ordering_is_the_colamd_solve(refining_graph):
    graph, values, pose_keys, shared = refining_graph
    ordering = poses_first_ordering(pose_keys, shared)
    ours, _ = gauss_newton(graph, values, ordering=ordering)
    colamd, _ = gauss_newton(graph, values)
    tol = _conditioning_tolerance(graph.linearize(ours))
    for key in pose_keys:
        a, b = ours.atPose2(key), colamd.atPose2(key)
        # Each stops within its last update (below FLOOR, or TOLERANCE) of the optimum.
        diff = np.abs(gtsam.Pose2.Logmap(b.between(a)))
        assert np.all(diff <= tol * max(1.0, np.hypot(b.x(), b.y())) + FLOOR + TOLERANCE)
    for key in shared:
        assert np.allclose(ours.atPoint2(key), colamd.atPoint2(key), rtol=0, atol=tol + FLOOR)


def test_the_marginals_are_gtsams(refining_graph):
    graph, values, pose_keys, shared = refining_graph
    linear = graph.linearize(values)
    ours = GraphMarginals.from_linear(linear, poses_first_ordering(pose_keys, shared))
    ref = gtsam.Marginals(graph, values)
    tol = _conditioning_tolerance(linear)
    for key in (*pose_keys, *shared):
        P = ours.marginalCovariance(key)
        assert np.array_equal(P, P.T)
        assert _relative_to_sigmas(P, ref.marginalCovariance(key)) <= tol


def test_the_walk_back_holds_on_any_sparse_graph():
    """Random factors on random variables of two sizes, in a random ordering: the parents
    of a conditional are any later variables, slots are freed and reused out of order."""
    rng = np.random.default_rng(3)
    dims = {k: int(rng.choice([2, 3])) for k in range(30)}
    g = gtsam.GaussianFactorGraph()
    model = gtsam.noiseModel.Unit.Create
    for k, d in dims.items():  # a weak prior on each: full rank
        g.add(gtsam.JacobianFactor(k, 0.1 * np.eye(d), np.zeros(d), model(d)))
    for _ in range(40):
        keys = sorted(rng.choice(30, size=int(rng.integers(2, 4)), replace=False).tolist())
        rows = 3
        blocks = [rng.normal(size=(rows, dims[k])) for k in keys]
        if len(keys) == 2:
            g.add(
                gtsam.JacobianFactor(keys[0], blocks[0], keys[1], blocks[1], np.zeros(3), model(3))
            )
        else:
            g.add(
                gtsam.JacobianFactor(
                    keys[0],
                    blocks[0],
                    keys[1],
                    blocks[1],
                    keys[2],
                    blocks[2],
                    np.zeros(3),
                    model(3),
                )
            )
    order = rng.permutation(30).tolist()
    ordering = gtsam.Ordering()
    for k in order:
        ordering.push_back(k)
    ours = GraphMarginals.from_linear(g, ordering)
    ref = gtsam.Marginals(g, gtsam.VectorValues(g.optimize()))
    tol = _conditioning_tolerance(g)
    for k in dims:
        assert _relative_to_sigmas(ours.marginalCovariance(k), ref.marginalCovariance(k)) <= tol
