r"""Performance benchmark: per-step and total costs of every stage, with GTSAM's C++ floor.

Every row is measured in its own Python process (:func:`measure_row` there, launched by
:func:`run_benchmark`), so its peak resident memory (``ru_maxrss``) is its own; the
process's import of numpy + gtsam (about 80 MB) is part of every figure.

Workloads.

- ``corridor``: the bundled paper corridor through the full pipeline (sonar simulation,
  feature extraction, association, estimator).
- ``loop``: long synthetic runs for scale. A regular octagonal room (apothem 7.4 m); the
  robot drives a circle of radius 2.5 m around the centre in 0.5 m steps, lap after lap,
  with a 12 m sonar range. All 8 walls are visible from every stop (their perpendicular
  feet lie on the segments): 8 wall measurements per step drawn from the model itself
  (``factors.predict_lines`` plus ``N(0, R)``), odometry increments perturbed by
  ``N(0, Q)`` in the ``BetweenFactorPose2`` tangent. Steps are generated lazily, one at a
  time, outside the timed region, so 100,000 steps cost neither minutes of simulation nor
  their memory.

Rows (``ROWS``): the sonar sweep and extraction; the linearization of one step's line
measurements (stacked custom factor, built-in priors, and built-in ``PriorFactorPose2``
per measurement as the floor); the EKF, iSAM2 and fixed-lag step (median, 99th percentile,
medians of the first and last 10 % of steps); batch smoothing (its causal iSAM2 pass plus the
final solve); ``graphloc run`` end to end; and where an online step's time goes. The floor
rows feed GTSAM the graphs ours builds (same poses, same measurements, the true
associations): one ``BetweenFactorPose2`` per step and the step's lines as one
``PoseTranslationPrior2D`` and one ``PoseRotationPrior2D`` (:mod:`factors.line_priors`),
built outside the timed region, then the same ``update``, estimate and marginal covariance
calls in a loop that does nothing else. The ratio ours/floor is what the Python layer
(association, factor construction, bookkeeping) costs on top of GTSAM.
"""

from __future__ import annotations

import dataclasses
import json
import math
import os
import resource
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from typing import Any

import gtsam
import numpy as np

from factors.lines import normalize_line, predict_lines
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.linemap import LineMap
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement, StepData

__all__ = [
    "LOOP_RADIUS_M",
    "LOOP_STEP_M",
    "ROWS",
    "TARGETS",
    "BenchPlan",
    "benchmark_plan",
    "check_targets",
    "format_markdown",
    "format_table",
    "loop_map",
    "loop_steps",
    "loop_truth",
    "measure_row",
    "run_benchmark",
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


# --------------------------------------------------------------------------- measuring


def _rss_mb() -> float:
    # Linux reports ru_maxrss in KiB.
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def _step_stats(t_s: np.ndarray) -> dict[str, float]:
    t = np.asarray(t_s, dtype=float) * 1e3
    k = max(1, len(t) // 10)
    first, last = float(np.median(t[:k])), float(np.median(t[-k:]))
    return {
        "median_ms": float(np.median(t)),
        "p99_ms": float(np.percentile(t, 99)),
        "first10_ms": first,
        "last10_ms": last,
        "growth": last / first if first > 0 else float("nan"),
        "total_s": float(t.sum() / 1e3),
        # Growth per pose already in the graph: the first and last 10 % are 0.9 n apart.
        "slope_ns_per_pose": (last - first) * 1e6 / (0.9 * len(t)) if len(t) >= 10 else 0.0,
    }


def _initial_covariance(config: EstimatorsConfig) -> np.ndarray:
    s_xy, s_th = config.initial_sigma_xy_m, math.radians(config.initial_sigma_theta_deg)
    return np.diag([s_xy**2, s_xy**2, s_th**2])


def _time_estimator(
    name: str, world, steps, config: EstimatorsConfig, sonar: SonarConfig, pose0: np.ndarray
) -> tuple[np.ndarray, Any]:
    from graphloc import estimators

    est = estimators.create(name, world, config, sonar=sonar)
    est.initialize(gtsam.Pose2(*pose0), _initial_covariance(config))
    clock = time.perf_counter
    times = []
    for data in steps:
        t0 = clock()
        est.step(data)
        times.append(clock() - t0)
    return np.asarray(times), est


def _loop_config(line_factor_form: str = "auto") -> tuple[EstimatorsConfig, SonarConfig]:
    return EstimatorsConfig(line_factor_form=line_factor_form), SonarConfig(
        max_range_m=LOOP_RANGE_M
    )


def row_online(
    estimator: str,
    n_steps: int,
    line_factor_form: str = "auto",
    segment_steps: int | None = None,
) -> dict[str, Any]:
    """Per-step time of an online estimator on ``n_steps`` of the loop workload.

    ``segment_steps``: iSAM2's ``isam2_segment_steps`` (default the config's; 0 one tree).
    """
    config, sonar = _loop_config(line_factor_form)
    if segment_steps is not None:
        config = dataclasses.replace(config, isam2_segment_steps=segment_steps)
    t, _ = _time_estimator(estimator, loop_map(), loop_steps(n_steps), config, sonar, loop_truth(0))
    return _step_stats(t)


class _TimedProxy:
    """Forwards to a GTSAM solver object, adding the wall time of every call to a clock."""

    def __init__(self, target: Any, acc: list[float]):
        self._target, self._acc = target, acc

    def __getattr__(self, name: str) -> Any:
        attr = getattr(self._target, name)
        if not callable(attr):
            return attr
        acc = self._acc

        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return attr(*args, **kwargs)
            finally:
                acc[0] += time.perf_counter() - t0

        return timed


def row_breakdown(estimator: str, n_steps: int) -> dict[str, Any]:
    """Where an online step's time goes: association, factor building, GTSAM calls, rest.

    The estimator's ``associate`` and its graph builder's ``build`` are wrapped, and its
    GTSAM solver (``isam`` / ``smoother``) is replaced by a forwarding proxy that times every
    call; "rest" is the step's total minus those (prediction, checks, bookkeeping).
    """
    from graphloc import estimators

    config, sonar = _loop_config()
    est = estimators.create(estimator, loop_map(), config, sonar=sonar)
    est.initialize(gtsam.Pose2(*loop_truth(0)), _initial_covariance(config))
    acc = {"associate": [0.0], "build": [0.0], "gtsam": [0.0]}

    def wrap(fn: Callable[..., Any], clock: list[float]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                clock[0] += time.perf_counter() - t0

        return timed

    est.associate = wrap(est.associate, acc["associate"])
    est.builder.build = wrap(est.builder.build, acc["build"])
    attr = "isam" if hasattr(est, "isam") else "smoother"
    setattr(est, attr, _TimedProxy(getattr(est, attr), acc["gtsam"]))
    if hasattr(est, "_new_isam"):  # a segment handoff makes a new ISAM2: time it too
        new_isam = est._new_isam

        def new_timed_isam() -> None:
            new_isam()
            est.isam = _TimedProxy(est.isam, acc["gtsam"])

        est._new_isam = new_timed_isam
    parts: dict[str, list[float]] = {k: [] for k in (*acc, "rest", "total")}
    for data in loop_steps(n_steps):
        for clock in acc.values():
            clock[0] = 0.0
        t0 = time.perf_counter()
        est.step(data)
        total = time.perf_counter() - t0
        for k, clock in acc.items():
            parts[k].append(clock[0])
        parts["rest"].append(total - sum(c[0] for c in acc.values()))
        parts["total"].append(total)
    return {f"{k}_ms": float(np.median(v)) * 1e3 for k, v in parts.items()}


def row_batch(n_steps: int, line_factor_form: str = "auto") -> dict[str, Any]:
    """Batch smoothing of ``n_steps`` loop poses: the causal pass, then the final solve."""
    config, sonar = _loop_config(line_factor_form)
    t, est = _time_estimator("batch", loop_map(), loop_steps(n_steps), config, sonar, loop_truth(0))
    t0 = time.perf_counter()
    est.finish()
    solve = time.perf_counter() - t0
    return {"pass_s": float(t.sum()), "solve_s": solve, "total_s": float(t.sum()) + solve}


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


def _key(i: int) -> int:
    return gtsam.symbol("x", i)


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

    config, _ = _loop_config()
    params = isam2_params(config)
    seg = config.isam2_segment_steps if segment_steps is None else segment_steps
    lines = np.asarray(loop_map().lines, dtype=float)
    if kind == "isam2":
        solver = gtsam.ISAM2(params)
    elif kind == "fixed_lag":
        solver = gtsam.IncrementalFixedLagSmoother(float(config.fixed_lag_steps), params)
    else:
        raise ValueError(f"no floor for {kind!r}")
    pose = gtsam.Pose2(*loop_truth(0))
    P = _initial_covariance(config)
    cov0 = gtsam.noiseModel.Gaussian.Covariance(P)
    clock = time.perf_counter
    times = np.empty(n_steps)
    for n, data in enumerate(loop_steps(n_steps)):
        guess = pose if n == 0 else pose.compose(data.odometry.pose)
        g = _collapsed_step_graph(n, data, lines, np.array([guess.x(), guess.y()]), _key)
        if n == 0:
            g.add(gtsam.PriorFactorPose2(_key(0), pose, cov0))
        v = gtsam.Values()
        v.insert(_key(n), guess)
        stamps = {_key(n): float(n)}
        t0 = clock()
        if kind == "isam2":
            if seg and n and n % seg == 0:
                solver = gtsam.ISAM2(params)
                prior = gtsam.noiseModel.Gaussian.Covariance(P)
                g.add(gtsam.PriorFactorPose2(_key(n - 1), pose, prior))
                v.insert(_key(n - 1), pose)
            solver.update(g, v)
        else:
            solver.update(g, v, stamps)
        pose = solver.calculateEstimatePose2(_key(n))
        P = solver.marginalCovariance(_key(n))
        times[n] = clock() - t0
    return _step_stats(times)


def row_floor_ekf(n_steps: int) -> dict[str, Any]:
    """``gtsam.ExtendedKalmanFilterPose2`` on the loop: predict, update with the two priors."""
    config, _ = _loop_config()
    lines = np.asarray(loop_map().lines, dtype=float)
    pose = gtsam.Pose2(*loop_truth(0))
    ekf = gtsam.ExtendedKalmanFilterPose2(
        _key(0), pose, gtsam.noiseModel.Gaussian.Covariance(_initial_covariance(config))
    )
    clock = time.perf_counter
    times = np.empty(n_steps)
    for n, data in enumerate(loop_steps(n_steps)):
        g = _collapsed_step_graph(n, data, lines, np.array([pose.x(), pose.y()]), _key)
        factors = [g.at(i) for i in range(g.size())]
        t0 = clock()
        if n:
            ekf.predict(factors[0])
            factors = factors[1:]
        for f in factors:
            pose = ekf.update(f)
        times[n] = clock() - t0
    return _step_stats(times)


def row_floor_batch(n_steps: int) -> dict[str, Any]:
    """The loop graph solved by GTSAM's C++ Gauss–Newton, then every pose's marginal."""
    config, _ = _loop_config()
    lines = np.asarray(loop_map().lines, dtype=float)
    graph = gtsam.NonlinearFactorGraph()
    values = gtsam.Values()
    for n, data in enumerate(loop_steps(n_steps)):
        graph.push_back(_collapsed_step_graph(n, data, lines, data.pose_true, _key))
        values.insert(_key(n), gtsam.Pose2(*data.pose_true))
    graph.add(
        gtsam.PriorFactorPose2(
            _key(0),
            gtsam.Pose2(*loop_truth(0)),
            gtsam.noiseModel.Gaussian.Covariance(_initial_covariance(config)),
        )
    )
    t0 = time.perf_counter()
    params = gtsam.GaussNewtonParams()
    params.setRelativeErrorTol(1e-12)
    params.setAbsoluteErrorTol(1e-12)
    result = gtsam.GaussNewtonOptimizer(graph, values, params).optimize()
    marginals = gtsam.Marginals(graph, result)
    for i in range(n_steps):
        marginals.marginalCovariance(_key(i))
    return {"solve_s": time.perf_counter() - t0}


def row_sonar(n_calls: int) -> dict[str, Any]:
    """One corridor sweep simulated and its features extracted, per call."""
    from graphloc.scenario import default_scenario_path, load_scenario
    from graphloc.simulation import simulate_run
    from graphloc.sonar_eval import time_sonar

    sc = load_scenario(default_scenario_path())
    poses = simulate_run(sc).poses_true
    t = time_sonar(sc.world_map, poses, sc.sonar, np.random.default_rng(0), n_calls)
    return {"median_ms": t.median_s * 1e3, "p99_ms": t.p99_s * 1e3}


def row_linearize(n_calls: int, k: int = 8) -> dict[str, Any]:
    """``graph.linearize`` of one step's ``k`` line measurements, µs per measurement.

    ``stacked``: the stacked custom factor (one Python callback); ``priors``: the two
    built-in priors of :mod:`factors.line_priors`; ``floor``: ``k`` built-in
    ``PriorFactorPose2`` (one per measurement).
    """
    from factors import line_prior_factors, stacked_line_factor

    world = loop_map()
    data = next(iter(loop_steps(1)))
    lines = np.asarray(world.lines, dtype=float)[:k]
    z = np.array([f.z for f in data.features])[:k]
    cov = np.array([f.covariance for f in data.features])[:k]
    pose = gtsam.Pose2(*data.pose_true)
    values = gtsam.Values()
    values.insert(_key(0), pose)
    graphs = {name: gtsam.NonlinearFactorGraph() for name in ("stacked", "priors", "floor")}
    graphs["stacked"].add(stacked_line_factor(_key(0), lines, z, cov))
    for f in line_prior_factors(_key(0), lines, z, cov, pose):
        graphs["priors"].add(f)
    noise = gtsam.noiseModel.Diagonal.Sigmas(np.array([0.03, 0.03, SIGMA_PHI_RAD]))
    for _ in range(k):
        graphs["floor"].add(gtsam.PriorFactorPose2(_key(0), pose, noise))
    inner = 200
    samples: dict[str, list[float]] = {name: [] for name in graphs}
    for _ in range(max(1, n_calls // inner)):
        for name, g in graphs.items():  # interleaved, so load drifts hit all alike
            t0 = time.perf_counter()
            for _ in range(inner):
                g.linearize(values)
            samples[name].append((time.perf_counter() - t0) / inner)
    out = {f"{name}_us": statistics.median(s) * 1e6 / k for name, s in samples.items()}
    out["k"] = k
    return out


def _corridor():
    from graphloc.scenario import default_scenario_path, load_scenario
    from graphloc.simulation import simulate_run

    sc = load_scenario(default_scenario_path())
    run = simulate_run(sc)
    return sc, run


def row_corridor(estimator: str, repeats: int) -> dict[str, Any]:
    """Per-step time of an estimator on the corridor (full pipeline's features)."""
    sc, run = _corridor()
    stats = []
    for _ in range(repeats):
        t, _ = _time_estimator(
            estimator, sc.world_map, run.steps, sc.estimators, sc.sonar, run.poses_true[0]
        )
        stats.append(_step_stats(t))
    out = {k: statistics.median(s[k] for s in stats) for k in stats[0]}
    out["steps"] = len(run.steps)
    return out


def row_run(repeats: int) -> dict[str, Any]:
    """``graphloc run`` on the corridor, end to end: a fresh Python process each time."""
    walls = []
    code = "import sys; from graphloc.cli import main; sys.exit(main(sys.argv[1:]))"
    for _ in range(repeats):
        with tempfile.TemporaryDirectory() as out:
            t0 = time.perf_counter()
            subprocess.run(
                [sys.executable, "-c", code, "run", "--quiet", "--out", out],
                check=True,
                stdout=subprocess.DEVNULL,
            )
            walls.append(time.perf_counter() - t0)
    return {"wall_s": statistics.median(walls), "runs": repeats}


def _median_of(fn: Callable[[], dict[str, Any]], repeats: int) -> dict[str, Any]:
    runs = [fn() for _ in range(max(1, repeats))]
    return {k: statistics.median(r[k] for r in runs) for k in runs[0]}


#: Row name → function of (size, repeats) returning the measured figures.
ROWS: dict[str, Callable[[int, int], dict[str, Any]]] = {
    "sonar": lambda n, r: row_sonar(n),
    "linearize": lambda n, r: row_linearize(n),
    "run": lambda n, r: row_run(max(1, r)),
    "corridor_ekf": lambda n, r: row_corridor("ekf", r),
    "corridor_isam2": lambda n, r: row_corridor("isam2", r),
    "corridor_fixed_lag": lambda n, r: row_corridor("fixed_lag", r),
    "ekf": lambda n, r: _median_of(lambda: row_online("ekf", n), r),
    "isam2": lambda n, r: _median_of(lambda: row_online("isam2", n), r),
    "fixed_lag": lambda n, r: _median_of(lambda: row_online("fixed_lag", n), r),
    "isam2_stacked": lambda n, r: _median_of(lambda: row_online("isam2", n, "stacked"), r),
    "isam2_one_tree": lambda n, r: _median_of(lambda: row_online("isam2", n, "auto", 0), r),
    "batch": lambda n, r: _median_of(lambda: row_batch(n), r),
    "breakdown_isam2": lambda n, r: _median_of(lambda: row_breakdown("isam2", n), r),
    "breakdown_fixed_lag": lambda n, r: _median_of(lambda: row_breakdown("fixed_lag", n), r),
    "floor_ekf": lambda n, r: _median_of(lambda: row_floor_ekf(n), r),
    "floor_isam2": lambda n, r: _median_of(lambda: row_floor_online("isam2", n), r),
    "floor_isam2_one_tree": lambda n, r: _median_of(lambda: row_floor_online("isam2", n, 0), r),
    "floor_fixed_lag": lambda n, r: _median_of(lambda: row_floor_online("fixed_lag", n), r),
    "floor_batch": lambda n, r: _median_of(lambda: row_floor_batch(n), r),
}


def measure_row(row: str, size: int, repeats: int = 1) -> dict[str, Any]:
    """Measure one row in this process; adds its peak RSS (MB) and wall time.

    Parameters
    ----------
    row
        A key of :data:`ROWS`.
    size
        Steps (loop rows), calls (sonar, linearize), ignored by corridor rows and ``run``.
    repeats
        Independent repetitions; each figure is their median.
    """
    t0 = time.perf_counter()
    out = ROWS[row](size, repeats)
    out["rss_mb"] = _rss_mb()
    out["elapsed_s"] = time.perf_counter() - t0
    return out


def _measure_in_subprocess(row: str, size: int, repeats: int) -> dict[str, Any]:
    # A fresh process per row: its ru_maxrss is that row's peak, nothing carried over.
    proc = subprocess.run(
        [sys.executable, "-m", "graphloc.bench", row, str(size), str(repeats)],
        capture_output=True,
        text=True,
        env={**os.environ, "OPENBLAS_NUM_THREADS": os.environ.get("OPENBLAS_NUM_THREADS", "1")},
    )
    if proc.returncode != 0:
        tail = proc.stderr.strip().splitlines()[-1:] or ["(no output)"]
        return {"error": tail[0]}
    return json.loads(proc.stdout.strip().splitlines()[-1])


# --------------------------------------------------------------------------- the plan


@dataclass(frozen=True)
class BenchPlan:
    """What to measure: ``(row, size, repeats)`` entries in order, and notes."""

    entries: tuple[tuple[str, int, int], ...]
    notes: tuple[str, ...] = field(default_factory=tuple)


#: The online-step target covers iSAM2 runs up to this many steps (fixed_lag: any length).
ISAM2_MAX_STEPS = 10_000


def benchmark_plan(quick: bool = False) -> BenchPlan:
    """The rows of the full benchmark (a few minutes) or of ``--quick`` (under a minute)."""
    if quick:
        entries = [
            ("sonar", 300, 1),
            ("linearize", 2000, 1),
            ("corridor_ekf", 0, 3),
            ("corridor_isam2", 0, 3),
            ("corridor_fixed_lag", 0, 3),
            ("ekf", 1000, 1),
            ("floor_ekf", 1000, 1),
            ("isam2", 1000, 1),
            ("floor_isam2", 1000, 1),
            ("fixed_lag", 1000, 1),
            ("floor_fixed_lag", 1000, 1),
            ("batch", 1000, 1),
            ("floor_batch", 1000, 1),
            ("breakdown_isam2", 1000, 1),
            ("breakdown_fixed_lag", 1000, 1),
            ("run", 0, 1),
        ]
        return BenchPlan(tuple(entries), ("quick: 1,000-step loop rows only",))
    entries = [
        ("sonar", 3000, 1),
        ("linearize", 20000, 1),
        ("corridor_ekf", 0, 5),
        ("corridor_isam2", 0, 5),
        ("corridor_fixed_lag", 0, 5),
        ("run", 0, 5),
    ]
    for n in (1000, 10_000):
        entries += [("ekf", n, 3 if n == 1000 else 1), ("floor_ekf", n, 1)]
    for n in (1000, 10_000, 100_000):
        entries += [("isam2", n, 3 if n == 1000 else 1), ("floor_isam2", n, 1)]
    entries += [("isam2_one_tree", 10_000, 1), ("floor_isam2_one_tree", 10_000, 1)]
    entries += [("isam2_stacked", 1000, 1)]
    for n in (1000, 10_000, 100_000):
        entries += [("fixed_lag", n, 3 if n == 1000 else 1), ("floor_fixed_lag", n, 1)]
    for n in (1000, 10_000):
        entries += [("batch", n, 3 if n == 1000 else 1), ("floor_batch", n, 1)]
    entries += [("breakdown_isam2", 1000, 3), ("breakdown_fixed_lag", 1000, 3)]
    notes = (
        "isam2 keeps its Bayes tree to isam2_segment_steps poses (gtsam 4.3's update walks "
        "the whole tree); isam2_one_tree is the same estimator with one tree, for scale",
    )
    return BenchPlan(tuple(entries), notes)


# --------------------------------------------------------------------------- the table

#: ``(row, floor row)``: the floor measured beside each of ours.
_FLOOR_OF = {
    "ekf": "floor_ekf",
    "isam2": "floor_isam2",
    "isam2_one_tree": "floor_isam2_one_tree",
    "fixed_lag": "floor_fixed_lag",
}


def _machine() -> dict[str, Any]:
    from importlib.metadata import version

    cpu = "unknown"
    try:
        with open("/proc/cpuinfo", encoding="utf-8") as f:
            for line in f:
                if line.startswith("model name"):
                    cpu = line.split(":", 1)[1].strip()
                    break
    except OSError:
        pass
    from graphloc import native

    return {
        "cpu": cpu,
        "cores": os.cpu_count(),
        "python": sys.version.split()[0],
        "gtsam": version("gtsam"),
        "numpy": np.__version__,
        # Which per-step path the rows ran (their processes inherit this install and env).
        "per_step_path": "compiled" if native.available() else "python references",
    }


def run_benchmark(
    quick: bool = False, progress: Callable[[str, int, dict[str, Any]], None] | None = None
) -> dict[str, Any]:
    """Measure every row of the plan, each in a fresh process, and assemble the table.

    Parameters
    ----------
    quick
        The reduced plan (under a minute) instead of the full one (a few minutes).
    progress
        Called as ``progress(row, size, figures)`` after each row (the edge prints).

    Returns
    -------
    dict
        ``machine``, ``plan`` notes, ``raw`` (every measured row), ``table`` (ours beside
        the floor with the ratio) and ``targets`` (:func:`check_targets`).
    """
    plan = benchmark_plan(quick)
    raw: list[dict[str, Any]] = []
    for row, size, repeats in plan.entries:
        figures = _measure_in_subprocess(row, size, repeats)
        raw.append({"row": row, "size": size, "repeats": repeats, **figures})
        if progress is not None:
            progress(row, size, figures)
    notes = list(plan.notes)
    result = {"machine": _machine(), "quick": quick, "notes": notes, "raw": raw}
    result["table"] = _table(raw)
    result["targets"] = check_targets(raw)
    return result


def _find(raw: list[dict[str, Any]], row: str, size: int | None = None) -> dict[str, Any] | None:
    for r in raw:
        if r["row"] == row and (size is None or r["size"] == size) and "error" not in r:
            return r
    return None


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def _table(raw: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per measurement of ours: figures, the floor's, the ratio, peak RSS."""
    lines = []
    for r in raw:
        row, size = r["row"], r["size"]
        if row.startswith("floor_") or "error" in r:
            if "error" in r:
                lines.append({"what": row, "size": size, "error": r["error"]})
            continue
        size = int(r.get("steps", size))
        line: dict[str, Any] = {"what": row, "size": size, "rss_mb": r["rss_mb"]}
        if row == "sonar":
            line |= {"unit": "ms/scan", "median": r["median_ms"], "p99": r["p99_ms"]}
        elif row == "linearize":
            line |= {
                "unit": "us/measurement",
                "median": r["priors_us"],
                "stacked": r["stacked_us"],
                "floor": r["floor_us"],
            }
        elif row == "run":
            line |= {"unit": "s wall", "median": r["wall_s"]}
        elif row.startswith("breakdown_"):
            parts = ("associate", "build", "gtsam", "rest")
            line |= {
                "unit": "ms/step",
                "median": r["total_ms"],
                "parts": {k: r[f"{k}_ms"] for k in parts},
            }
        elif row == "batch":
            fl = _find(raw, "floor_batch", size)
            line |= {
                "unit": "s",
                "median": r["solve_s"],
                "pass_s": r["pass_s"],
                "floor": fl["solve_s"] if fl else None,
            }
        else:
            fl = _find(raw, _FLOOR_OF.get(row.replace("_stacked", ""), ""), size)
            line |= {
                "unit": "ms/step",
                "median": r["median_ms"],
                "p99": r["p99_ms"],
                "first10": r["first10_ms"],
                "last10": r["last10_ms"],
                "growth": r["growth"],
                "floor": fl["median_ms"] if fl else None,
                "floor_last10": fl["last10_ms"] if fl else None,
                "floor_rss_mb": fl["rss_mb"] if fl else None,
            }
        line["ratio"] = _ratio(line.get("median"), line.get("floor"))
        lines.append(line)
    return lines


#: The targets, as (name, limit) pairs; :func:`check_targets` evaluates them.
TARGETS: tuple[tuple[str, str], ...] = (
    ("graphloc run, corridor, end to end", "< 3 s wall"),
    ("sonar scan + extraction", "median < 1 ms"),
    ("line linearization per measurement", "<= 2x built-in PriorFactorPose2"),
    ("online step (isam2 <= 10,000, fixed_lag any)", "median < 0.25 ms, p99 < 1 ms"),
    ("online step vs EKF step, same run", "median < 3x"),
    ("fixed_lag flat to 100,000 steps", "last 10 % / first 10 % < 1.5"),
    ("batch, 10,000 poses, to convergence", "< 5 s"),
    ("fixed_lag at 100,000 steps, peak RSS", "< 500 MB"),
)


def check_targets(raw: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each target's measured value(s) and whether it is met (``None``: not measured)."""
    out: list[dict[str, Any]] = []

    def add(name: str, value: str, ok: bool | None) -> None:
        out.append({"target": name, "limit": dict(TARGETS)[name], "value": value, "ok": ok})

    r = _find(raw, "run")
    name = TARGETS[0][0]
    add(name, f"{r['wall_s']:.2f} s" if r else "-", r["wall_s"] < 3.0 if r else None)
    r = _find(raw, "sonar")
    name = TARGETS[1][0]
    add(name, f"{r['median_ms']:.3f} ms" if r else "-", r["median_ms"] < 1.0 if r else None)
    r = _find(raw, "linearize")
    if r:
        ratio = r["priors_us"] / r["floor_us"]
        add(
            TARGETS[2][0],
            f"{ratio:.2f}x (stacked {r['stacked_us'] / r['floor_us']:.1f}x)",
            ratio <= 2,
        )
    else:
        add(TARGETS[2][0], "-", None)
    online = [
        x
        for x in raw
        if "error" not in x
        and ((x["row"] == "isam2" and x["size"] <= ISAM2_MAX_STEPS) or x["row"] == "fixed_lag")
    ]
    oks, vals, ekf_oks, ekf_vals = [], [], [], []
    for x in online:
        vals.append(f"{x['row']} {x['size']:,}: {x['median_ms']:.3f}/{x['p99_ms']:.3f}")
        oks.append(x["median_ms"] < 0.25 and x["p99_ms"] < 1.0)
        # The EKF step is flat in the run length: without a row of the same length, the
        # closest one stands in (and the value says which).
        ekfs = [e for e in raw if e["row"] == "ekf" and "error" not in e]
        ekf = min(ekfs, key=lambda e: abs(math.log(e["size"] / x["size"])), default=None)
        if ekf:
            ratio = x["median_ms"] / ekf["median_ms"]
            vs = "" if ekf["size"] == x["size"] else f" (EKF at {ekf['size']:,})"
            ekf_vals.append(f"{x['row']} {x['size']:,}: {ratio:.2f}x{vs}")
            ekf_oks.append(ratio < 3.0)
    add(TARGETS[3][0], "; ".join(vals) or "-", all(oks) if oks else None)
    add(TARGETS[4][0], "; ".join(ekf_vals) or "-", all(ekf_oks) if ekf_oks else None)
    longest = max(
        (x for x in raw if x["row"] == "fixed_lag" and "error" not in x),
        key=lambda x: x["size"],
        default=None,
    )
    if longest is not None:
        add(
            TARGETS[5][0],
            f"{longest['growth']:.2f} at {longest['size']:,}",
            longest["growth"] < 1.5 if longest["size"] >= 100_000 else None,
        )
        add(
            TARGETS[7][0],
            f"{longest['rss_mb']:.0f} MB at {longest['size']:,}",
            longest["rss_mb"] < 500 if longest["size"] >= 100_000 else None,
        )
    else:
        add(TARGETS[5][0], "-", None)
        add(TARGETS[7][0], "-", None)
    r = _find(raw, "batch", 10_000)
    add(
        TARGETS[6][0],
        f"{r['solve_s']:.2f} s solve (+{r['pass_s']:.2f} s causal pass)" if r else "-",
        r["solve_s"] < 5.0 if r else None,
    )
    return sorted(out, key=lambda t: [n for n, _ in TARGETS].index(t["target"]))


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def format_table(result: dict[str, Any]) -> str:
    """The benchmark as plain text: the machine, one line per row, the targets."""
    m = result["machine"]
    out = [
        f"machine: {m['cpu']}, {m['cores']} cores; python {m['python']}, gtsam {m['gtsam']}, "
        f"numpy {m['numpy']}; per-step path: {m.get('per_step_path', '?')}",
        "",
        f"{'what':20s} {'size':>7s} {'unit':>14s} {'median':>8s} {'p99':>8s} {'first10%':>9s} "
        f"{'last10%':>8s} {'floor':>8s} {'ratio':>6s} {'RSS MB':>7s}",
    ]
    for t in result["table"]:
        if "error" in t:
            out.append(f"{t['what']:20s} {t['size']:>7,} failed: {t['error']}")
            continue
        first = t.get("first10")
        last = t.get("last10")
        if t["what"] == "linearize":
            first, last = None, None
        size = f"{t['size']:,}" if t["size"] else "-"
        out.append(
            f"{t['what']:20s} {size:>7s} {t['unit']:>14s} {_fmt(t.get('median')):>8s} "
            f"{_fmt(t.get('p99')):>8s} {_fmt(first):>9s} {_fmt(last):>8s} "
            f"{_fmt(t.get('floor')):>8s} {_fmt(t.get('ratio'), 2):>6s} {t['rss_mb']:>7.0f}"
        )
        if t["what"] == "linearize":
            out.append(f"{'':20s} {'':>7s} {'':>14s} stacked custom factor: {t['stacked']:.3f}")
        if "parts" in t:
            parts = ", ".join(f"{k} {v:.3f}" for k, v in t["parts"].items())
            out.append(f"{'':20s} {'':>7s} {'':>14s} medians: {parts}")
        if t["what"] == "batch":
            out.append(
                f"{'':20s} {'':>7s} {'':>14s} causal (iSAM2) pass before it: {t['pass_s']:.2f} s"
            )
    out += ["", "targets:"]
    for t in result["targets"]:
        mark = {True: "met", False: "MISSED", None: "n/a"}[t["ok"]]
        out.append(f"  [{mark:6s}] {t['target']} ({t['limit']}): {t['value']}")
    for note in result["notes"]:
        out.append(f"note: {note}")
    return "\n".join(out)


def format_markdown(result: dict[str, Any]) -> str:
    """The table as Markdown (the README's Performance section is pasted from this)."""
    m = result["machine"]
    out = [
        f"Machine: {m['cpu']}, {m['cores']} cores; Python {m['python']}, gtsam {m['gtsam']}, "
        f"numpy {m['numpy']}; per-step path: {m.get('per_step_path', '?')}.",
        "",
        "| row | size | unit | median | p99 | first 10 % | last 10 % | floor | ours/floor "
        "| peak RSS MB |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for t in result["table"]:
        if "error" in t:
            out.append(f"| {t['what']} | {t['size']:,} | failed: {t['error']} ||||||||")
            continue
        lin = t["what"] == "linearize"
        cells = [
            t["what"] + (f" (stacked custom factor: {t['stacked']:.2f})" if lin else ""),
            f"{t['size']:,}" if t["size"] else "-",
            t["unit"],
            _fmt(t.get("median")),
            _fmt(t.get("p99")),
            _fmt(None if lin else t.get("first10")),
            _fmt(None if lin else t.get("last10")),
            _fmt(t.get("floor")),
            _fmt(t.get("ratio"), 2),
            f"{t['rss_mb']:.0f}",
        ]
        if t["what"] == "batch":
            cells[0] = f"batch solve (after a {t['pass_s']:.2f} s causal pass)"
        if "parts" in t:
            cells[0] += " (" + ", ".join(f"{k} {v:.3f}" for k, v in t["parts"].items()) + ")"
        out.append("| " + " | ".join(cells) + " |")
    out += ["", "| target | limit | measured | |", "| --- | --- | --- | --- |"]
    for t in result["targets"]:
        mark = {True: "met", False: "missed", None: "n/a"}[t["ok"]]
        out.append(f"| {t['target']} | {t['limit']} | {t['value']} | {mark} |")
    return "\n".join(out)


def _child_main(argv: list[str]) -> int:
    row, size, repeats = argv[0], int(argv[1]), int(argv[2]) if len(argv) > 2 else 1
    print(json.dumps(measure_row(row, size, repeats)))
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
