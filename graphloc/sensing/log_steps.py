"""From a run log's tables to the steps the estimators take: sweeps, increments, truth.

**Sweeps.** A step is one sweep. With a ``sweep`` column in ``pings.csv`` the sweeps are
delimited explicitly (consecutive integers, in time order); without it, a sweep is the
pings between two stops, i.e. a run of consecutive pings with no odometry row between
them that moves the robot (by more than :data:`MOTION_EPS`; a stop's rows do not). A
sweep's time ``t_k`` is its first ping's.

**Increments.** Step ``k ≥ 1`` gets the odometry rows with ``t_{k−1} < t ≤ t_k``, composed
in order. Increment rows ``(Δ_i, Σ_i)`` (Pose2 between consecutive poses, covariance in
GTSAM's Pose2 tangent at the increment) compose as

    Δ = Δ_a ⊕ Δ_b,    Σ = Ad(Δ_b⁻¹) Σ_a Ad(Δ_b⁻¹)ᵀ + Σ_b;

a step of one row takes that row as it is (so a simulated run's increments come back bit
for bit). Wheel rows (cumulative distances of the right and left wheel) become one arc per
pair of consecutive rows, ``Δs = (d_R + d_L)/2``, ``Δθ = (d_R − d_L)/b``
(:func:`graphloc.world.motion.wheel_arc`), with covariance
``J diag(k_R |d_R|, k_L |d_L|) Jᵀ + k_slip (|d_R| + |d_L|)/2 · diag(1, 1, 0)``, the model
of :mod:`graphloc.world.motion`, composed as above.

**Sweeps taken while driving.** With ``[sweep] continuous`` in the manifest
(:mod:`graphloc.sensing.log_sweep`), step ``k``'s features are corrected as the simulator
corrects them (:func:`graphloc.sensing.moving.correct_sweep`): each ping's pose in the
frame of the sweep's middle is the odometry driven ``speed_mps · |t|`` of wheel travel
into the increment to the next step (``t > 0``) or short of the end of the one from the
previous step (``t < 0``), ``t`` the ping's time from the middle (``offset_s``), along the
row's wheel rolls (turn, straight, turn) if it has them, else its increment split so.

**Truth.** A sweep's true pose is the truth row nearest its time, which must lie within
:data:`TRUTH_MAX_GAP_S`.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from graphloc.config import EstimatorsConfig, OdometryConfig, SonarConfig, StartConfig
from graphloc.errors import GraphlocError
from graphloc.measurements import Feature, OdometryIncrement, StepData
from graphloc.sensing.log_sweep import SweepMotion
from graphloc.sensing.moving import correct_sweep
from graphloc.sensing.run_log import OdometryRows, Pings, RunLog
from graphloc.sensing.scan import Scan
from graphloc.sensing.simulation import SimulatedRun
from graphloc.world.as_built import WorldConfig
from graphloc.world.linemap import LineMap
from graphloc.world.motion import wheel_arc

__all__ = [
    "TRUTH_MAX_GAP_S",
    "LogScenario",
    "LoggedRun",
    "build_run",
    "compose_increments_cov",
    "log_map",
    "log_of_simulated",
    "motion_times",
    "ping_offsets",
    "sweep_bounds",
    "truth_at",
    "wheel_increment",
]

#: Largest time between a sweep and the truth row that gives its true pose, seconds.
TRUTH_MAX_GAP_S = 1.0
_COV_FLOOR = 1e-12  # added to a wheel increment's diagonal so a standstill stays invertible


@dataclass(frozen=True, eq=False)
class LogScenario:
    """What the estimators and the outputs read of a scenario, for a run from a log.

    Attributes
    ----------
    name, description
        The log's name and description.
    file
        The log's manifest (``log.toml``).
    map_path
        The map file the run is localized in.
    seed
        The seed of the simulation that wrote the log; 0 for recorded data.
    sonar, estimators
        The sonar's settings (extraction and noise) and the estimators'.
    world_map
        The map.
    path, odometry, faults
        ``None``: a log has no planned path, odometry model or injected faults.
    start
        What the estimators know of the start: the log's start pose (the default).
    world
        The world as the map has it (a log records what was sensed, not how it differs).
    """

    name: str
    file: Path | None
    map_path: Path | None
    seed: int
    sonar: SonarConfig
    estimators: EstimatorsConfig
    world_map: LineMap
    description: str = ""
    path: Any = None
    odometry: Any = None
    faults: Any = None
    start: StartConfig = field(default_factory=StartConfig)
    world: WorldConfig = field(default_factory=WorldConfig)


@dataclass(frozen=True, eq=False)
class LoggedRun:
    """A run read from a log, in the shape the runner takes (as a simulated run).

    Attributes
    ----------
    scenario
        The log's settings and map.
    steps
        One ``StepData`` per sweep; step 0 has no odometry.
    poses_true
        ``(n, 3)`` true poses ``[x_m, y_m, θ_rad]`` (world frame), ``None`` without truth.
    initial_pose
        ``(3,)`` the start pose the estimators are given.
    initial_covariance
        ``(3, 3)`` its covariance in the Pose2 body tangent.
    faults
        Always empty: a log carries what was sensed, not the faults behind it.
    """

    scenario: LogScenario
    steps: tuple[StepData, ...]
    poses_true: np.ndarray | None
    initial_pose: np.ndarray
    initial_covariance: np.ndarray
    faults: tuple = ()
    as_built: None = None  # a log records what was sensed, not how the world differs

    @property
    def distance_m(self) -> float:
        """Distance driven, from the odometry."""
        return sum(float(s.odometry.distance_m) for s in self.steps if s.odometry is not None)


def sweep_bounds(
    sweep: np.ndarray | None, ping_time_s: np.ndarray, odom_time_s: np.ndarray
) -> np.ndarray:
    """``(n_sweeps + 1,)`` row offsets of the sweeps in the ping table.

    Parameters
    ----------
    sweep
        The explicit sweep column (checked consecutive by the reader), or ``None``.
    ping_time_s, odom_time_s
        Non-decreasing times of the pings and of the odometry rows that move the robot
        (:func:`motion_times`).
    """
    if sweep is not None:
        cuts = np.flatnonzero(np.diff(sweep)) + 1
    else:
        # Pings i and i+1 are in different sweeps when the robot moved between them.
        moved = np.searchsorted(odom_time_s, ping_time_s, side="left")
        cuts = np.flatnonzero(np.diff(moved)) + 1
    return np.concatenate([[0], cuts, [len(ping_time_s)]]).astype(np.int64)


#: An odometry row moves the robot when it changes a coordinate by more than this (m, rad).
MOTION_EPS = 1e-9


def motion_times(o: OdometryRows) -> np.ndarray:
    """The times of the odometry rows that move the robot (a stop's rows do not)."""
    if o.form == "wheels":
        assert o.right_m is not None and o.left_m is not None
        moved = np.abs(np.diff(o.right_m, prepend=o.right_m[:1])) > MOTION_EPS
        moved |= np.abs(np.diff(o.left_m, prepend=o.left_m[:1])) > MOTION_EPS
    else:
        assert o.delta is not None
        moved = np.any(np.abs(o.delta) > MOTION_EPS, axis=1)
    return o.time_s[moved]


def compose_increments_cov(
    a: tuple[np.ndarray, np.ndarray], b: tuple[np.ndarray, np.ndarray]
) -> tuple[np.ndarray, np.ndarray]:
    """``(Δ_a ⊕ Δ_b, Ad(Δ_b⁻¹) Σ_a Ad(Δ_b⁻¹)ᵀ + Σ_b)`` of two ``(delta, covariance)`` pairs."""
    pa = gtsam.Pose2(*(float(v) for v in a[0]))
    pb = gtsam.Pose2(*(float(v) for v in b[0]))
    ad = pb.inverse().AdjointMap()
    p = pa.compose(pb)
    cov = ad @ a[1] @ ad.T + b[1]
    return np.array([p.x(), p.y(), p.theta()]), 0.5 * (cov + cov.T)


def wheel_increment(
    right_m: np.ndarray, left_m: np.ndarray, config: OdometryConfig
) -> OdometryIncrement:
    """The increment of consecutive cumulative wheel distances (one arc per pair of rows).

    Parameters
    ----------
    right_m, left_m
        ``(m,)`` cumulative distances of the right and left wheel, metres, ``m ≥ 1``.
    config
        ``wheelbase_m`` and the random-error rates ``k_*_m2_per_m`` (the systematic
        errors are not read: a recorded log's wheels are what they are).
    """
    delta, cov = np.zeros(3), np.zeros((3, 3))
    k = np.array([config.k_right_m2_per_m, config.k_left_m2_per_m])
    travel = 0.0
    for dr, dl in zip(np.diff(right_m).tolist(), np.diff(left_m).tolist(), strict=True):
        arc, J = wheel_arc(dr, dl, config.wheelbase_m)
        q = J @ np.diag(k * np.abs([dr, dl])) @ J.T
        slip = config.k_slip_m2_per_m * 0.5 * (abs(dr) + abs(dl))
        q[0, 0] += slip
        q[1, 1] += slip
        delta, cov = compose_increments_cov((delta, cov), (arc, q))
        travel += 0.5 * (dr + dl)
    return OdometryIncrement(delta, cov + _COV_FLOOR * np.eye(3), distance_m=abs(travel))


def truth_at(
    truth_time_s: np.ndarray, truth_poses: np.ndarray, sweep_time_s: np.ndarray, path: Path
) -> np.ndarray:
    """``(n, 3)`` the truth row nearest each sweep's time.

    Raises
    ------
    GraphlocError
        When a sweep is more than :data:`TRUTH_MAX_GAP_S` from every truth row.
    """
    j = np.clip(np.searchsorted(truth_time_s, sweep_time_s), 1, len(truth_time_s) - 1)
    if len(truth_time_s) == 1:
        j = np.zeros(len(sweep_time_s), dtype=np.int64)
    else:
        earlier = np.abs(sweep_time_s - truth_time_s[j - 1]) <= np.abs(
            truth_time_s[j] - sweep_time_s
        )
        j = np.where(earlier, j - 1, j)
    gap = np.abs(truth_time_s[j] - sweep_time_s)
    if np.any(gap > TRUTH_MAX_GAP_S):
        k = int(np.flatnonzero(gap > TRUTH_MAX_GAP_S)[0])
        raise GraphlocError(
            f"no true pose within {TRUTH_MAX_GAP_S} s of sweep {k} "
            f"(t = {float(sweep_time_s[k])!r} s)",
            path=path,
        )
    return truth_poses[j]


def scans_of(
    bounds: np.ndarray,
    bearing_rad: np.ndarray,
    range_m: np.ndarray,
    amplitude: np.ndarray,
    source: np.ndarray | None,
) -> list[Scan]:
    """One :class:`Scan` per sweep (rows ``bounds[k]:bounds[k+1]``; NaN range: no echo)."""
    kind = np.zeros(len(bearing_rad), dtype=np.int8) if source is None else source
    index = np.full(len(bearing_rad), -1, dtype=np.int32)
    return [
        Scan(
            bearing_rad[a:b].copy(),
            range_m[a:b].copy(),
            amplitude[a:b].copy(),
            kind[a:b].copy(),
            index[a:b].copy(),
        )
        for a, b in zip(bounds[:-1].tolist(), bounds[1:].tolist(), strict=True)
    ]


def _increments(log: RunLog, sweep_time_s: np.ndarray) -> list[OdometryIncrement]:
    """Step ``k``'s increment from the odometry rows with ``t_{k−1} < t ≤ t_k``."""
    o, path = log.odometry, _table_path(log, "odometry.csv")
    edges = np.searchsorted(o.time_s, sweep_time_s, side="right")
    out = []
    for k in range(1, len(sweep_time_s)):
        a, b = int(edges[k - 1]), int(edges[k])
        if o.form == "wheels":
            assert o.right_m is not None and o.left_m is not None and o.wheels is not None
            first = max(a - 1, 0)  # the wheels' reading at the previous sweep
            if b - first < 2:
                raise GraphlocError(
                    f"no wheel reading between sweep {k - 1} and sweep {k} "
                    f"(t = {float(sweep_time_s[k - 1])!r} to {float(sweep_time_s[k])!r} s)",
                    path=path,
                )
            out.append(wheel_increment(o.right_m[first:b], o.left_m[first:b], o.wheels))
            continue
        if b == a:
            raise GraphlocError(
                f"no odometry row between sweep {k - 1} and sweep {k} "
                f"(t = {float(sweep_time_s[k - 1])!r} to {float(sweep_time_s[k])!r} s)",
                path=path,
            )
        assert o.delta is not None and o.covariance is not None and o.distance_m is not None
        if b - a == 1:  # one row: as it is, bit for bit
            rolls = None if o.rolls_m is None else o.rolls_m[a].copy()
            out.append(
                OdometryIncrement(
                    o.delta[a].copy(),
                    o.covariance[a].copy(),
                    float(o.distance_m[a]),
                    wheel_rolls_m=rolls,
                )
            )
            continue
        acc = (o.delta[a].copy(), o.covariance[a].copy())
        for i in range(a + 1, b):
            acc = compose_increments_cov(acc, (o.delta[i], o.covariance[i]))
        out.append(OdometryIncrement(acc[0], acc[1], float(o.distance_m[a:b].sum())))
    return out


def _table_path(log: RunLog, name: str) -> Path:
    return Path(name) if log.file is None else log.file.parent / name


def _check_increments(increments: list[OdometryIncrement], path: Path) -> None:
    for k, inc in enumerate(increments, start=1):
        cov = inc.covariance
        if not (np.all(np.isfinite(cov)) and np.all(np.linalg.eigvalsh(cov) > 0)):
            raise GraphlocError(
                f"the increment of step {k} has a covariance that is not positive definite",
                path=path,
            )


def ping_offsets(pings: Pings, bounds: np.ndarray) -> np.ndarray:
    """``(n,)`` each ping's time from its sweep's middle, seconds: the ``offset_s``
    column, else from halfway between the sweep's first and last ping."""
    if pings.offset_s is not None:
        return pings.offset_s
    t = pings.time_s
    middle = 0.5 * (t[bounds[:-1]] + t[bounds[1:] - 1])
    return t - np.repeat(middle, np.diff(bounds))


def _moving_sweep(
    log: RunLog, scan: Scan, times: np.ndarray, k: int, increments: list[OdometryIncrement]
) -> tuple[Scan, tuple[Feature, ...]]:
    """Sweep ``k`` taken while driving, with its ping times (from the middle, seconds),
    and its corrected features."""
    assert log.moving is not None
    scan = dataclasses.replace(scan, time_s=times)
    before = increments[k - 1] if k > 0 else None
    after = increments[k] if k < len(increments) else None
    features = correct_sweep(
        scan,
        log.sonar,
        times,
        before,
        after,
        log.moving.speed_mps,
        log.moving.wheelbase_m,
    )
    return scan, features


def log_map(log: RunLog, map_file: str | Path | None = None) -> tuple[LineMap, Path]:
    """The map a log is localized in, and its file: the one given, else the log's own.

    Raises
    ------
    GraphlocError
        When none is given and the log names none (``log.toml``, field ``map``), or the
        map file is bad.
    """
    from graphloc.world.map_io import load_map

    if map_file is None and log.map_file is None:
        raise GraphlocError(
            "the log names no map (no 'map' in log.toml): give one (--map MAP)",
            path=log.file,
            field="map",
        )
    path = Path(map_file if map_file is not None else log.map_file)
    return load_map(path), path


def build_run(
    log: RunLog,
    world_map: LineMap,
    map_path: Path | None,
    estimators: EstimatorsConfig | None = None,
) -> LoggedRun:
    """The steps of a log, features extracted, in the shape the runner takes.

    Parameters
    ----------
    log
        The run log.
    world_map, map_path
        The map to localize in, and its file.
    estimators
        Estimator settings (default: the log's, else the defaults).
    """
    from graphloc.sensing.features import extract_features  # the sonar stack loads on use

    p = log.pings
    bounds = sweep_bounds(p.sweep, p.time_s, motion_times(log.odometry))
    sweep_time = p.time_s[bounds[:-1]]
    increments = _increments(log, sweep_time)
    _check_increments(increments, _table_path(log, "odometry.csv"))
    truth = None
    if log.truth_poses is not None and log.truth_time_s is not None:
        truth = truth_at(
            log.truth_time_s, log.truth_poses, sweep_time, _table_path(log, "truth.tum")
        )
        truth.setflags(write=False)
    steps = []
    scans = scans_of(bounds, p.bearing_rad, p.range_m, p.amplitude, p.source)
    offsets = None if log.moving is None else np.asarray(ping_offsets(p, bounds), dtype=float)
    for k, scan in enumerate(scans):
        if offsets is None:
            features = tuple(extract_features(scan, log.sonar).features)
        else:
            times = offsets[bounds[k] : bounds[k + 1]].copy()
            scan, features = _moving_sweep(log, scan, times, k, increments)
        steps.append(
            StepData(
                index=k,
                odometry=None if k == 0 else increments[k - 1],
                features=features,
                pose_true=None if truth is None else truth[k],
                scan=scan,
            )
        )
    est = estimators or log.estimators or EstimatorsConfig()
    cov0 = est.initial_covariance if log.initial_covariance is None else log.initial_covariance
    scenario = LogScenario(
        name=log.name,
        file=log.file,
        map_path=map_path,
        seed=0 if log.seed is None else int(log.seed),
        sonar=log.sonar,
        estimators=est,
        world_map=world_map,
        description=log.description,
    )
    return LoggedRun(
        scenario, tuple(steps), truth, np.asarray(log.initial_pose, float), np.asarray(cov0, float)
    )


#: Simulated clock of a log written from a simulated run: sweep ``k`` starts at ``k`` s and
#: lasts half a second; the odometry row of step ``k`` is at ``k − 0.5`` s.
SWEEP_DURATION_S = 0.5


def log_of_simulated(run: SimulatedRun) -> RunLog:
    """The run log of a simulated run: its scans, increments and truth, exactly.

    Faults that act on the features (ghost walls, misclassification) are not in the pings
    and so not in the log; slips and kidnappings are (in the odometry and the truth).

    Raises
    ------
    GraphlocError
        For a run with a sonar dropout (a step without a sweep, which a log cannot hold).
    """
    sc = run.scenario
    dropped = [s.index for s in run.steps if s.scan is None]
    if dropped:
        raise GraphlocError(
            f"the run has no sonar sweep at step(s) {', '.join(map(str, dropped[:5]))} (a "
            "dropout); a run log holds a sweep at every step: switch faults.dropout_steps off",
            path=sc.file,
            field="faults.dropout_steps",
        )
    moving = sc.path.continuous and sc.path.deskew
    t, b, r, a, sw, src, offset = [], [], [], [], [], [], []
    for s in run.steps:
        scan = s.scan
        n = scan.n_bearings
        t.append(s.index + SWEEP_DURATION_S * np.arange(n) / n)
        b.append(scan.bearings_rad)
        r.append(scan.range_m)
        a.append(scan.amplitude)
        sw.append(np.full(n, s.index, dtype=np.int64))
        src.append(np.asarray(scan.source_kind, dtype=np.int8))
        if moving:
            offset.append(np.asarray(scan.time_s, dtype=float))
    pings = Pings(*(np.concatenate(x) for x in (t, b, r, a, sw, src)))
    incs = [s.odometry for s in run.steps[1:]]
    rolls = None
    if moving:
        pings = dataclasses.replace(pings, offset_s=np.concatenate(offset))
        if incs and all(i.wheel_rolls_m is not None for i in incs):
            rolls = np.array([i.wheel_rolls_m for i in incs], dtype=float).reshape(-1, 3, 2)
    odometry = OdometryRows(
        "increments",
        np.arange(1, len(run.steps), dtype=float) - SWEEP_DURATION_S,
        delta=np.array([i.delta for i in incs], dtype=float).reshape(-1, 3),
        covariance=np.array([i.covariance for i in incs], dtype=float).reshape(-1, 3, 3),
        distance_m=np.array([float(i.distance_m) for i in incs], dtype=float),
        rolls_m=rolls,
    )
    return RunLog(
        name=sc.name,
        description=sc.description,
        seed=sc.seed,
        sonar=sc.sonar,
        estimators=sc.estimators,
        initial_pose=np.asarray(run.initial_pose, dtype=float),
        initial_covariance=np.asarray(run.initial_covariance, dtype=float),
        pings=pings,
        odometry=odometry,
        map_file=sc.map_path,
        truth_time_s=np.arange(len(run.steps), dtype=float),
        truth_poses=np.asarray(run.poses_true, dtype=float),
        moving=SweepMotion(sc.path.speed_mps, sc.odometry.wheelbase_m) if moving else None,
    )
