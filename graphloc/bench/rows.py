r"""Our benchmark rows: each stage timed as ``graphloc`` runs it, and how a row is measured.

Workloads: ``corridor``, the bundled paper corridor through the full pipeline (sonar
simulation, feature extraction, association, estimator); ``loop``, long synthetic runs for
scale (the octagon loop of :mod:`graphloc.sensing.synthetic`).

Rows: the sonar sweep and extraction; the linearization of one step's line measurements
(stacked custom factor, built-in priors, and built-in ``PriorFactorPose2`` per measurement
as the floor); the EKF, iSAM2 and fixed-lag step (median, 99th percentile, medians of the
first and last 10 % of steps); batch smoothing (its causal iSAM2 pass plus the final
solve); ``graphloc run`` end to end; where an online step's time goes; and the corridor
driven several laps, with and without the odometry's calibration as a state. GTSAM's floor
beside them is :mod:`graphloc.bench.floor`.
"""

from __future__ import annotations

import dataclasses
import statistics
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from typing import Any

import gtsam
import numpy as np

from graphloc.bench.measure import loop_config, pose_key, step_stats
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.sensing.synthetic import octagon_loop_poses, octagon_loop_steps, octagon_map

__all__ = [
    "row_batch",
    "row_breakdown",
    "row_corridor",
    "row_corridor_laps",
    "row_linearize",
    "row_map_steps",
    "row_online",
    "row_run",
    "row_sonar",
]


def _time_estimator(
    name: str, world, steps, config: EstimatorsConfig, sonar: SonarConfig, pose0: np.ndarray
) -> tuple[np.ndarray, Any]:
    from graphloc import estimators

    est = estimators.create(name, world, config, sonar=sonar)
    est.initialize(pose0, config.initial_covariance)
    clock = time.perf_counter
    times = []
    for data in steps:
        t0 = clock()
        est.step(data)
        times.append(clock() - t0)
    return np.asarray(times), est


def row_online(
    estimator: str,
    n_steps: int,
    line_factor_form: str = "auto",
    segment_steps: int | None = None,
) -> dict[str, Any]:
    """Per-step time of an online estimator on ``n_steps`` of the loop workload.

    ``segment_steps``: iSAM2's ``isam2_segment_steps`` (default the config's; 0 one tree).
    """
    config, sonar = loop_config(line_factor_form)
    if segment_steps is not None:
        config = dataclasses.replace(config, isam2_segment_steps=segment_steps)
    t, _ = _time_estimator(
        estimator, octagon_map(), octagon_loop_steps(n_steps), config, sonar, octagon_loop_poses(0)
    )
    return step_stats(t)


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

    The estimator's ``_associate`` and its graph builder's ``build`` are wrapped, and its
    GTSAM solver (``isam`` / ``smoother``) is replaced by a forwarding proxy that times every
    call; "rest" is the step's total minus those (prediction, checks, bookkeeping).
    """
    from graphloc import estimators

    config, sonar = loop_config()
    est = estimators.create(estimator, octagon_map(), config, sonar=sonar)
    est.initialize(octagon_loop_poses(0), config.initial_covariance)
    acc = {"associate": [0.0], "build": [0.0], "gtsam": [0.0]}

    def wrap(fn: Callable[..., Any], clock: list[float]) -> Callable[..., Any]:
        def timed(*args: Any, **kwargs: Any) -> Any:
            t0 = time.perf_counter()
            try:
                return fn(*args, **kwargs)
            finally:
                clock[0] += time.perf_counter() - t0

        return timed

    est._associate = wrap(est._associate, acc["associate"])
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
    for data in octagon_loop_steps(n_steps):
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


def row_batch(
    n_steps: int, line_factor_form: str = "auto", estimator: str = "batch"
) -> dict[str, Any]:
    """Batch smoothing of ``n_steps`` loop poses: the causal pass, then the final solve.

    ``estimator``: ``"batch"``, or ``"batch_refine"`` (the loop's 8 walls as variables).
    """
    config, sonar = loop_config(line_factor_form)
    t, est = _time_estimator(
        estimator, octagon_map(), octagon_loop_steps(n_steps), config, sonar, octagon_loop_poses(0)
    )
    t0 = time.perf_counter()
    est.finish()
    solve = time.perf_counter() - t0
    return {"pass_s": float(t.sum()), "solve_s": solve, "total_s": float(t.sum()) + solve}


def row_sonar(n_calls: int) -> dict[str, Any]:
    """One corridor sweep simulated and its features extracted, per call."""
    from graphloc.evaluation.sonar_eval import time_sonar
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import default_scenario_path, load_scenario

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

    world = octagon_map()
    data = next(iter(octagon_loop_steps(1)))
    lines = np.asarray(world.lines, dtype=float)[:k]
    z = np.array([f.z for f in data.features])[:k]
    cov = np.array([f.covariance for f in data.features])[:k]
    pose = gtsam.Pose2(*data.pose_true)
    values = gtsam.Values()
    values.insert(pose_key(0), pose)
    graphs = {name: gtsam.NonlinearFactorGraph() for name in ("stacked", "priors", "floor")}
    graphs["stacked"].add(stacked_line_factor(pose_key(0), lines, z, cov))
    for f in line_prior_factors(pose_key(0), lines, z, cov, pose):
        graphs["priors"].add(f)
    _, sonar = loop_config()
    sigmas = np.array([sonar.sigma_range_m, sonar.sigma_range_m, sonar.sigma_bearing_rad])
    noise = gtsam.noiseModel.Diagonal.Sigmas(sigmas)
    for _ in range(k):
        graphs["floor"].add(gtsam.PriorFactorPose2(pose_key(0), pose, noise))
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
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import default_scenario_path, load_scenario

    sc = load_scenario(default_scenario_path())
    run = simulate_run(sc)
    return sc, run


def _scenario_steps(estimator: str, sc: Any, run: Any, repeats: int) -> dict[str, Any]:
    """Per-step time figures of ``estimator`` on a simulated run, median over ``repeats``."""
    stats = []
    for _ in range(repeats):
        t, _ = _time_estimator(
            estimator, sc.world_map, run.steps, sc.estimators, sc.sonar, run.poses_true[0]
        )
        stats.append(step_stats(t))
    out = {k: statistics.median(s[k] for s in stats) for k in stats[0]}
    out["steps"] = len(run.steps)
    return out


def row_corridor(estimator: str, repeats: int) -> dict[str, Any]:
    """Per-step time of an estimator on the corridor (full pipeline's features)."""
    sc, run = _corridor()
    return _scenario_steps(estimator, sc, run, repeats)


#: The calibration prior of the calibrating corridor rows: wheel radius, wheelbase
#: (dimensionless scale errors), the figures the README's calibration table uses.
CALIBRATION_SIGMAS = (1e-4, 1e-3)


def row_corridor_laps(
    estimator: str, laps: int, repeats: int, calibrate: bool = False
) -> dict[str, Any]:
    """Per-step time on the corridor driven ``laps`` times (full pipeline's features).

    ``calibrate``: ``estimators.calibrate_odometry`` on, with :data:`CALIBRATION_SIGMAS`
    as the prior of ``c``. The calibration links every odometry factor to one variable, so
    the graph is not a chain: each iSAM2 segment starts from the joint marginal of the
    last pose and ``c``, and the fixed-lag smoother keeps ``c`` in its window.
    """
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import default_scenario_path, load_scenario

    sc = load_scenario(default_scenario_path())
    sc = sc.with_overrides(path={"laps": max(1, laps)})
    if calibrate:
        sigma_r, sigma_b = CALIBRATION_SIGMAS
        sc = sc.with_overrides(
            odometry={"calibration_sigma_radius": sigma_r, "calibration_sigma_wheelbase": sigma_b},
            estimators={"calibrate_odometry": True},
        )
    run = simulate_run(sc)
    return _scenario_steps(estimator, sc, run, repeats)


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


#: Rooms a side of the large map's grid: 50 × 50 rooms are 10,000 walls.
LARGE_MAP_ROOMS = 50


def _large_map_scenario(folder: str) -> tuple[Any, float, float]:
    """A 10,000-wall floor (a grid of rooms) written as files, loaded as a user's would be.

    Returns the scenario, the seconds :func:`~graphloc.world.scenario.load_scenario` took
    and the process's peak RSS (MB) just after it.
    """
    import resource
    from pathlib import Path

    from graphloc.world.floorplan import room_centre, room_grid
    from graphloc.world.map_io import map_to_toml
    from graphloc.world.scenario import load_scenario

    n = LARGE_MAP_ROOMS
    Path(folder, "map.toml").write_text(map_to_toml(room_grid(n, n, name="large_map")))
    # Out along one row of rooms through their doors, back along the next row.
    (x0, y0), (x1, y1) = room_centre(n // 2 - 1, 0), room_centre(n // 2, n - 1)
    waypoints = [[x0, y0], [x1, y0], [x1, y1], [x0, y1], [x0, y0]]
    Path(folder, "scenario.toml").write_text(
        f'name = "large_map"\nmap = "map.toml"\nseed = 2007\n\n[path]\nwaypoints = {waypoints}\n'
    )
    t0 = time.perf_counter()
    sc = load_scenario(Path(folder, "scenario.toml"))
    load_s = time.perf_counter() - t0
    return sc, load_s, resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024.0


def row_map_steps(which: str, estimator: str, repeats: int) -> dict[str, Any]:
    """Per-step time of an estimator on the office floor or on a 10,000-wall floor.

    ``which``: ``"office"`` (the bundled scenario, 88 walls) or ``"large_map"`` (a grid of
    50 × 50 rooms joined by doors, written to a TOML file and loaded from it: ``load_s``
    and ``load_rss_mb`` are that load's time and the process's peak RSS after it).
    ``associate_us``: the median time of a step's association (candidates and gate), the
    part of a step that reads the map.
    """
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import bundled_datasets_dir, load_scenario

    with tempfile.TemporaryDirectory() as folder:
        if which == "large_map":
            sc, load_s, load_rss_mb = _large_map_scenario(folder)
        else:
            t0 = time.perf_counter()
            sc = load_scenario(bundled_datasets_dir() / "scenarios" / f"{which}.toml")
            load_s, load_rss_mb = time.perf_counter() - t0, None
    from graphloc import estimators

    run = simulate_run(sc)
    stats = []
    for _ in range(max(1, repeats)):
        est = estimators.create(estimator, sc.world_map, sc.estimators, sonar=sc.sonar)
        est.initialize(np.asarray(run.poses_true[0]), sc.estimators.initial_covariance)
        associate, spent = est._associate, []

        def timed(*args: Any, _associate: Any = associate, _spent: list = spent) -> Any:
            t0 = time.perf_counter()
            try:
                return _associate(*args)
            finally:
                _spent.append(time.perf_counter() - t0)

        est.associate = timed
        t = []
        for data in run.steps:
            t0 = time.perf_counter()
            est.step(data)
            t.append(time.perf_counter() - t0)
        stats.append(step_stats(np.asarray(t)) | {"associate_us": 1e6 * float(np.median(spent))})
    out = {k: statistics.median(s[k] for s in stats) for k in stats[0]}
    out |= {"steps": len(run.steps), "walls": len(sc.world_map.walls), "load_s": load_s}
    out["load_rss_mb"] = load_rss_mb
    return out
