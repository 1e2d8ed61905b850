"""Linearization cost of the line factors vs GTSAM built-in factors.

Times ``graph.linearize(values)`` (median of repeated batches) for one pose measured by k map
lines, as: one stacked CustomFactor, k unary line CustomFactors, k built-in
``BearingRangeFactor2D`` (with k landmark variables) and k built-in ``PriorFactorPose2``, and
prints the cost per measurement. Also the pure model call the stacked factor makes, and the
floor: one CustomFactor whose callback returns constants (the pybind round trip alone).

Usage: ``python tools/bench_factors.py [--k 8] [--reps 25] [--inner 200]``
"""

from __future__ import annotations

import argparse
import math
import statistics
import time
from collections.abc import Callable

import gtsam
import numpy as np

from factors import (
    line_factor,
    predict_line,
    sqrt_information,
    stacked_error_and_jacobian,
    stacked_line_factor,
)

__all__ = ["main"]


def _median_seconds(
    fns: dict[str, Callable[[], object]], reps: int, inner: int
) -> dict[str, float]:
    """Median seconds per call of each function; variants interleaved so load drifts hit all."""
    times: dict[str, list[float]] = {name: [] for name in fns}
    for _ in range(reps):
        for name, fn in fns.items():
            t0 = time.perf_counter()
            for _ in range(inner):
                fn()
            times[name].append((time.perf_counter() - t0) / inner)
    return {name: statistics.median(t) for name, t in times.items()}


def main(argv: list[str] | None = None) -> None:
    """Build the graphs, time them, print one line per variant."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--k", type=int, default=8, help="measurements per pose")
    ap.add_argument("--reps", type=int, default=25, help="timed batches (median taken)")
    ap.add_argument("--inner", type=int, default=200, help="linearizations per batch")
    args = ap.parse_args(argv)
    k = args.k
    rng = np.random.default_rng(0)
    x = gtsam.symbol("x", 0)
    pose = gtsam.Pose2(0.3, -0.2, 0.4)
    lines = np.column_stack([rng.uniform(-math.pi, math.pi, k), rng.uniform(1.0, 6.0, k)])
    z = np.array([predict_line(pose, ln)[0] for ln in lines]) + rng.normal(0, 0.01, (k, 2))
    cov = np.diag([math.radians(3.0) ** 2, 0.03**2])
    covs = np.repeat(cov[None], k, axis=0)
    noise = gtsam.noiseModel.Gaussian.Covariance(cov)

    values = gtsam.Values()
    values.insert(x, pose)
    graphs: dict[str, gtsam.NonlinearFactorGraph] = {}

    g = gtsam.NonlinearFactorGraph()
    g.add(stacked_line_factor(x, lines, z, covs))
    graphs["stacked CustomFactor (1 factor)"] = g
    g = gtsam.NonlinearFactorGraph()
    g.add(stacked_line_factor(x, lines, z, covs, kernel="huber"))
    graphs["stacked CustomFactor, Huber"] = g
    g = gtsam.NonlinearFactorGraph()
    for i in range(k):
        g.add(line_factor(x, lines[i], z[i], noise))
    graphs[f"{k} unary line CustomFactors"] = g

    e_const, J_const = np.zeros(2 * k), np.zeros((2 * k, 3))

    def constant(this: gtsam.CustomFactor, v: gtsam.Values, H: list | None) -> np.ndarray:
        if H is not None:
            H[0] = J_const
        return e_const

    g = gtsam.NonlinearFactorGraph()
    g.add(gtsam.CustomFactor(gtsam.noiseModel.Unit.Create(2 * k), [x], constant))
    graphs["floor: 1 CustomFactor, constant callback"] = g

    br_values = gtsam.Values(values)
    g = gtsam.NonlinearFactorGraph()
    br_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([math.radians(3.0), 0.03]))
    for i in range(k):
        lk = gtsam.symbol("l", i)
        br_values.insert(lk, rng.uniform(-5, 5, 2))
        g.add(gtsam.BearingRangeFactor2D(x, lk, gtsam.Rot2(0.1 * i), 2.0 + i, br_noise))
    graphs[f"{k} built-in BearingRangeFactor2D"] = g
    g = gtsam.NonlinearFactorGraph()
    prior_noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.1, 0.1, 0.05]))
    for i in range(k):
        g.add(gtsam.PriorFactorPose2(x, gtsam.Pose2(0.01 * i, 0.0, 0.0), prior_noise))
    graphs[f"{k} built-in PriorFactorPose2"] = g

    fns: dict[str, Callable[[], object]] = {
        name: (lambda g=g, v=(br_values if "BearingRange" in name else values): g.linearize(v))
        for name, g in graphs.items()
    }
    S = sqrt_information(covs)
    pure = "pure stacked_error_and_jacobian (no GTSAM)"
    fns[pure] = lambda: stacked_error_and_jacobian(pose, lines, z, S)
    med = _median_seconds(fns, args.reps, args.inner)
    print(f"graph.linearize(values), one pose, k = {k} measurements")
    print(f"median over {args.reps} interleaved batches of {args.inner} calls")
    for name, t in med.items():
        print(f"  {name:44s} {t * 1e6:9.2f} us/call  {t / k * 1e6:8.2f} us/measurement")
    base = med[f"{k} built-in PriorFactorPose2"]
    print("per-measurement cost relative to PriorFactorPose2:")
    for name, t in med.items():
        print(f"  {name:44s} {t / base:6.2f}x")


if __name__ == "__main__":
    main()
