"""Time the estimators: per-step cost of the online ones, total cost of batch smoothing.

Two workloads:

- ``corridor``: the bundled paper corridor (``graphloc.sensing.simulation.simulate_run``), the
  real pipeline's features (about 5 per stop, walls and corners);
- ``octagon``: a synthetic run of N stops inside a regular octagonal room, where all 8
  walls are visible from every stop: 8 wall measurements per step drawn from the model
  itself (``factors.predict_lines`` plus N(0, R)), odometry perturbed by N(0, Q).

For each online estimator the median and 99th percentile of ``StepEstimate.elapsed_s``
(association plus update), the medians of the first and last 10 % of steps (growth), and
the median time of the association alone; for batch the total ``finish()`` time. Peak RSS
is the process's, after each row (the octagon steps are generated as they are consumed,
so a long run's RSS is the estimator's own, plus the interpreter's). Prints a table;
``--json PATH`` also writes it.

    python tools/bench_estimators.py                 # corridor + octagon 1,000 steps
    python tools/bench_estimators.py --steps 1000 10000 --long 100000
"""

from __future__ import annotations

import argparse
import json
import math
import resource
import time
from collections.abc import Iterator

import gtsam
import numpy as np

from factors.lines import normalize_line, predict_lines
from graphloc import estimators
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement, StepData
from graphloc.world.linemap import LineMap

SIGMA_PHI = math.radians(3.0)
SIGMA_R = 0.03
Q = np.diag([0.02**2, 0.01**2, math.radians(1.0) ** 2])


def octagon_map(apothem_m: float = 4.0) -> LineMap:
    """A regular octagon centred at (10, 10), walls counter-clockwise."""
    r = apothem_m / math.cos(math.pi / 8)
    pts = [
        (
            10 + r * math.cos(math.pi / 8 + k * math.pi / 4),
            10 + r * math.sin(math.pi / 8 + k * math.pi / 4),
        )
        for k in range(8)
    ]
    return LineMap.from_segments("octagon", [[pts[k], pts[(k + 1) % 8]] for k in range(8)])


def octagon_steps(n_steps: int, world: LineMap, seed: int = 0) -> Iterator[StepData]:
    """Stops on a 1 m circle at the room's centre, 8 wall features each, model-exact noise.

    A generator: a long run is never held in memory, so peak RSS is the estimator's.
    """
    rng = np.random.default_rng(seed)
    R = np.diag([SIGMA_PHI**2, SIGMA_R**2])
    prev = None
    for k in range(n_steps):
        t = k * (2 * math.pi / 12)
        truth = np.array([10 + math.cos(t), 10 + math.sin(t), t + math.pi / 2])
        pose = gtsam.Pose2(*truth)
        odo = None
        if prev is not None:
            u = prev.between(pose).compose(gtsam.Pose2(*rng.multivariate_normal(np.zeros(3), Q)))
            odo = OdometryIncrement(np.array([u.x(), u.y(), u.theta()]), Q.copy(), 0.52)
        z, _, _ = predict_lines(truth[0], truth[1], truth[2], world.lines)
        z = normalize_line(z + rng.multivariate_normal(np.zeros(2), R, size=len(z)))
        feats = tuple(Feature(FeatureKind.WALL, zi, R) for zi in z)
        yield StepData(k, odo, feats, truth)
        prev = pose


def octagon_run(n_steps: int, seed: int = 0) -> tuple[LineMap, Iterator[StepData], np.ndarray]:
    """The octagon map, its steps (a generator) and the start pose."""
    world = octagon_map()
    return world, octagon_steps(n_steps, world, seed), np.array([10.0 + 1.0, 10.0, math.pi / 2])


def corridor_run(seed: int = 0):
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import default_scenario_path, load_scenario

    sc = load_scenario(default_scenario_path())
    run = simulate_run(sc, seed=seed)
    return sc, list(run.steps), np.asarray(run.poses_true[0], dtype=float)


def rss_mb() -> float:
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def time_online(name, world, steps, pose0, cfg, sonar):
    est = estimators.create(name, world, cfg, sonar=sonar)
    assoc_times: list[float] = []
    inner = est._associate

    def timed_associate(*args, **kwargs):
        t0 = time.perf_counter()
        out = inner(*args, **kwargs)
        assoc_times.append(time.perf_counter() - t0)
        return out

    est._associate = timed_associate
    est.initialize(pose0, cfg.initial_covariance)
    el = np.fromiter((est.step(s).elapsed_s for s in steps), dtype=float) * 1e3
    t0 = time.perf_counter()
    est.finish()
    finish_s = time.perf_counter() - t0
    k = max(1, len(el) // 10)
    return {
        "estimator": name,
        "steps": len(el),
        "median_ms": float(np.median(el)),
        "p99_ms": float(np.percentile(el, 99)),
        "first10_ms": float(np.median(el[:k])),
        "last10_ms": float(np.median(el[-k:])),
        "assoc_ms": float(np.median(assoc_times) * 1e3) if assoc_times else 0.0,
        "finish_s": finish_s,
        "rss_mb": rss_mb(),
    }


def print_rows(title, rows):
    print(f"\n{title}")
    print(
        f"{'estimator':10s} {'steps':>7s} {'median':>8s} {'p99':>8s} {'first10%':>9s} "
        f"{'last10%':>8s} {'assoc':>7s} {'finish_s':>9s} {'rss_MB':>7s}"
    )
    for r in rows:
        print(
            f"{r['estimator']:10s} {r['steps']:7d} {r['median_ms']:8.3f} {r['p99_ms']:8.3f} "
            f"{r['first10_ms']:9.3f} {r['last10_ms']:8.3f} {r['assoc_ms']:7.3f} "
            f"{r['finish_s']:9.3f} {r['rss_mb']:7.0f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, nargs="*", default=[1000], help="octagon run lengths")
    ap.add_argument("--long", type=int, default=0, help="fixed_lag only, this many steps")
    ap.add_argument("--no-corridor", action="store_true")
    ap.add_argument("--json", help="also write the rows here")
    args = ap.parse_args()
    out: dict[str, list] = {}
    online = ["odometry", "ekf", "isam2", "fixed_lag", "batch"]
    if not args.no_corridor:
        sc, steps, pose0 = corridor_run()
        rows = [time_online(n, sc.world_map, steps, pose0, sc.estimators, sc.sonar) for n in online]
        out["corridor"] = rows
        print_rows(f"corridor ({len(steps)} steps; ms per step, batch: its finish)", rows)
    for n_steps in args.steps:
        cfg, sonar = EstimatorsConfig(), SonarConfig()
        names = online if n_steps <= 10_000 else ["ekf", "fixed_lag"]
        rows = []
        for n in names:
            world, steps, pose0 = octagon_run(n_steps)
            rows.append(time_online(n, world, steps, pose0, cfg, sonar))
        out[f"octagon_{n_steps}"] = rows
        print_rows(f"octagon, 8 lines per step, {n_steps} steps", rows)
    if args.long:
        world, steps, pose0 = octagon_run(args.long)
        rows = [time_online("fixed_lag", world, steps, pose0, EstimatorsConfig(), SonarConfig())]
        out[f"octagon_{args.long}"] = rows
        print_rows(f"octagon, fixed_lag only, {args.long} steps", rows)
    if args.json:
        with open(args.json, "w", encoding="utf-8") as f:
            json.dump(out, f, indent=2)


if __name__ == "__main__":
    main()
