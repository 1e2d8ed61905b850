r"""The benchmark's targets, each a ratio of figures measured in the same run.

An absolute time passes or fails with the machine; the ratio of two figures measured in
the same run (same machine, same load) means the same everywhere. Each speed target
compares ours with one of:

- its **floor**, the same graphs in GTSAM alone: ours / floor is what the Python layer adds;
- the **EKF step** on the same workload;
- the run's **own first 10 %** of steps (growth with the run's length);
- the **yardstick** (:data:`YARDSTICK`: GTSAM's floor over 1,000 iSAM2 loop steps, per
  step), for the stages with no floor of their own (the sonar sweep, ``graphloc run`` end
  to end, global localization): their time in yardstick steps takes the machine's
  single-core speed out.

Peak memory is not a speed and stays in MB. The absolute figures are printed beside each
ratio, as information.
"""

from __future__ import annotations

import math
from collections.abc import Callable

from graphloc.bench.result import RowMeasurement, TargetCheck, find_row

__all__ = [
    "BATCH_MAX_VS_FLOOR",
    "FIXED_LAG_MAX_GROWTH",
    "FIXED_LAG_MAX_RSS_MB",
    "GLOBAL_SWEEP_MAX_YARDSTICKS",
    "ISAM2_MAX_STEPS",
    "LARGE_MAP_LOAD_MAX_RSS_MB",
    "LARGE_MAP_LOAD_MAX_YARDSTICKS",
    "LARGE_MAP_MAX_VS_OFFICE",
    "LINEARIZE_MAX_VS_FLOOR",
    "MCL_STEP_MAX_YARDSTICKS",
    "ONLINE_MAX_VS_EKF",
    "ONLINE_MEDIAN_MAX_VS_FLOOR",
    "ONLINE_P99_MAX_VS_FLOOR",
    "RUN_MAX_YARDSTICKS",
    "SONAR_MAX_YARDSTICKS",
    "TARGETS",
    "TRACKER_STEP_MAX_YARDSTICKS",
    "YARDSTICK",
    "check_targets",
    "floor_of",
    "yardstick",
]

Raw = tuple[RowMeasurement, ...]

#: ``(row, size)`` of the yardstick: GTSAM's own iSAM2 on 1,000 loop steps.
YARDSTICK = ("floor_isam2", 1000)
#: The online-step target covers iSAM2 runs up to this many steps (fixed_lag: any length).
ISAM2_MAX_STEPS = 10_000

#: ``graphloc run`` on the corridor, wall time in yardstick steps.
RUN_MAX_YARDSTICKS = 75_000
#: One sonar sweep and its extraction, median, in yardstick steps.
SONAR_MAX_YARDSTICKS = 25.0
#: Line linearization per measurement, against one built-in ``PriorFactorPose2``.
LINEARIZE_MAX_VS_FLOOR = 2.0
#: Online step median, and its 99th percentile, against the floor's median step.
ONLINE_MEDIAN_MAX_VS_FLOOR = 6.5
ONLINE_P99_MAX_VS_FLOOR = 25.0
#: Online step median against the EKF's.
ONLINE_MAX_VS_EKF = 3.0
#: fixed_lag's last 10 % of steps against its first 10 %.
FIXED_LAG_MAX_GROWTH = 1.5
#: Batch's final solve of 10,000 poses against GTSAM's Gauss–Newton and marginals.
BATCH_MAX_VS_FLOOR = 8.0
#: fixed_lag's peak resident memory at 100,000 steps.
FIXED_LAG_MAX_RSS_MB = 500.0
#: An iSAM2 step on the 10,000-wall map against one on the office map, same run.
LARGE_MAP_MAX_VS_OFFICE = 2.0
#: Loading the 10,000-wall map: wall time in yardstick steps, and peak resident memory.
LARGE_MAP_LOAD_MAX_YARDSTICKS = 20_000
LARGE_MAP_LOAD_MAX_RSS_MB = 500.0
#: Global localization on the office floor, medians in yardstick steps: the hypotheses of
#: one sweep (50 ms at the README machine's 0.039 ms yardstick), one step of at most 20
#: tracked hypotheses (2 ms), one ``mcl`` step of 2,000 particles (20 ms).
GLOBAL_SWEEP_MAX_YARDSTICKS = 1250
TRACKER_STEP_MAX_YARDSTICKS = 50
MCL_STEP_MAX_YARDSTICKS = 500
#: The absolute medians those limits carry, ms, printed beside the measured figure.
_GLOBAL_ABSOLUTE_MS = {"global_sweep": 50.0, "tracker_step": 2.0, "mcl_step": 20.0}
_GLOBAL_SWEEP = "global localization, one office sweep"
_TRACKER_STEP = "tracked hypotheses step (<= 20), office"
_MCL_STEP = "mcl step, 2,000 particles, office"

#: The targets, as (name, limit) pairs; :func:`check_targets` evaluates them in this order.
TARGETS: tuple[tuple[str, str], ...] = (
    ("graphloc run, corridor, end to end", f"wall < {RUN_MAX_YARDSTICKS:,} yardstick steps"),
    ("sonar scan + extraction", f"median < {SONAR_MAX_YARDSTICKS:g} yardstick steps"),
    (
        "line linearization per measurement",
        f"<= {LINEARIZE_MAX_VS_FLOOR:g}x built-in PriorFactorPose2",
    ),
    (
        "online step (isam2 <= 10,000, fixed_lag any)",
        f"median < {ONLINE_MEDIAN_MAX_VS_FLOOR:g}x its floor, "
        f"p99 < {ONLINE_P99_MAX_VS_FLOOR:g}x its floor's median",
    ),
    ("online step vs EKF step, same run", f"median < {ONLINE_MAX_VS_EKF:g}x"),
    ("fixed_lag flat to 100,000 steps", f"last 10 % / first 10 % < {FIXED_LAG_MAX_GROWTH:g}"),
    ("batch, 10,000 poses, to convergence", f"solve < {BATCH_MAX_VS_FLOOR:g}x the floor's"),
    ("fixed_lag at 100,000 steps, peak RSS", f"< {FIXED_LAG_MAX_RSS_MB:g} MB"),
    (
        "10,000-wall map: step vs office step, load",
        f"median < {LARGE_MAP_MAX_VS_OFFICE:g}x; load < {LARGE_MAP_LOAD_MAX_YARDSTICKS:,} "
        f"yardstick steps and < {LARGE_MAP_LOAD_MAX_RSS_MB:g} MB",
    ),
    (
        "isam2_refine office step (walls as variables)",
        f"median < {ONLINE_MEDIAN_MAX_VS_FLOOR:g}x its floor",
    ),
    (
        "batch_refine, 10,000 poses and their walls, to convergence",
        f"solve < {BATCH_MAX_VS_FLOOR:g}x the floor's",
    ),
    (_GLOBAL_SWEEP, f"median < {GLOBAL_SWEEP_MAX_YARDSTICKS:,} yardstick steps"),
    (_TRACKER_STEP, f"median < {TRACKER_STEP_MAX_YARDSTICKS:,} yardstick steps"),
    (_MCL_STEP, f"median < {MCL_STEP_MAX_YARDSTICKS:,} yardstick steps"),
)
_LIMITS = dict(TARGETS)

#: Row of ours → its floor row (``isam2_stacked`` runs the same graphs as ``isam2``).
_FLOOR_OF = {
    "ekf": "floor_ekf",
    "isam2": "floor_isam2",
    "isam2_stacked": "floor_isam2",
    "isam2_one_tree": "floor_isam2_one_tree",
    "fixed_lag": "floor_fixed_lag",
    "batch": "floor_batch",
    "office_isam2_refine": "floor_office_isam2_refine",
    "batch_refine": "floor_batch_refine",
}


def floor_of(raw: Raw, r: RowMeasurement) -> RowMeasurement | None:
    """The floor measured beside row ``r`` (same size), or ``None``."""
    name = _FLOOR_OF.get(r.row)
    return find_row(raw, name, r.size) if name else None


def yardstick(raw: Raw) -> float | None:
    """The yardstick's median step, ms (``None`` where it was not measured)."""
    r = find_row(raw, *YARDSTICK)
    return r["median_ms"] if r else None


def _check(name: str, value: str, ok: bool | None) -> TargetCheck:
    return TargetCheck(name, _LIMITS[name], value, ok)


def _all(oks: list[bool | None]) -> bool | None:
    """Missed if any row misses; not judged if none was, or one could not be."""
    if False in oks:
        return False
    return None if not oks or None in oks else True


def _run(raw: Raw) -> TargetCheck:
    name, r, ys = TARGETS[0][0], find_row(raw, "run"), yardstick(raw)
    if r is None:
        return _check(name, "-", None)
    if ys is None:
        return _check(name, f"no yardstick ({r['wall_s']:.2f} s)", None)
    steps = r["wall_s"] * 1e3 / ys
    value = f"{steps:,.0f} yardstick steps ({r['wall_s']:.2f} s)"
    return _check(name, value, steps < RUN_MAX_YARDSTICKS)


def _sonar(raw: Raw) -> TargetCheck:
    name, r, ys = TARGETS[1][0], find_row(raw, "sonar"), yardstick(raw)
    if r is None:
        return _check(name, "-", None)
    if ys is None:
        return _check(name, f"no yardstick ({r['median_ms']:.3f} ms)", None)
    steps = r["median_ms"] / ys
    value = f"{steps:.1f} yardstick steps ({r['median_ms']:.3f} ms)"
    return _check(name, value, steps < SONAR_MAX_YARDSTICKS)


def _linearize(raw: Raw) -> TargetCheck:
    name, r = TARGETS[2][0], find_row(raw, "linearize")
    if r is None:
        return _check(name, "-", None)
    ratio = r["priors_us"] / r["floor_us"]
    value = (
        f"{ratio:.2f}x (stacked {r['stacked_us'] / r['floor_us']:.1f}x; "
        f"{r['priors_us']:.3f} us, floor {r['floor_us']:.3f} us)"
    )
    return _check(name, value, ratio <= LINEARIZE_MAX_VS_FLOOR)


def _online_rows(raw: Raw) -> list[RowMeasurement]:
    return [
        x
        for x in raw
        if x.error is None
        and ((x.row == "isam2" and x.size <= ISAM2_MAX_STEPS) or x.row == "fixed_lag")
    ]


def _online(raw: Raw) -> TargetCheck:
    vals: list[str] = []
    oks: list[bool | None] = []
    for x in _online_rows(raw):
        fl = floor_of(raw, x)
        label = f"{x.row} {x.size:,}"
        if fl is None:
            vals.append(f"{label}: no floor ({x['median_ms']:.3f}/{x['p99_ms']:.3f} ms)")
            oks.append(None)
            continue
        med, p99 = x["median_ms"] / fl["median_ms"], x["p99_ms"] / fl["median_ms"]
        vals.append(
            f"{label}: {med:.2f}x/{p99:.1f}x ({x['median_ms']:.3f}/{x['p99_ms']:.3f} ms, "
            f"floor {fl['median_ms']:.3f})"
        )
        oks.append(med < ONLINE_MEDIAN_MAX_VS_FLOOR and p99 < ONLINE_P99_MAX_VS_FLOOR)
    return _check(TARGETS[3][0], "; ".join(vals) or "-", _all(oks))


def _versus_ekf(raw: Raw) -> TargetCheck:
    ekfs = [e for e in raw if e.row == "ekf" and e.error is None]
    vals: list[str] = []
    oks: list[bool | None] = []
    for x in _online_rows(raw):
        # The EKF step is flat in the run length: without a row of the same length, the
        # closest one stands in (and the value says which).
        ekf = min(ekfs, key=lambda e: abs(math.log(e.size / x.size)), default=None)
        if ekf is None:
            continue
        ratio = x["median_ms"] / ekf["median_ms"]
        vs = "" if ekf.size == x.size else f", EKF at {ekf.size:,}"
        vals.append(
            f"{x.row} {x.size:,}: {ratio:.2f}x "
            f"({x['median_ms']:.3f} vs {ekf['median_ms']:.3f} ms{vs})"
        )
        oks.append(ratio < ONLINE_MAX_VS_EKF)
    return _check(TARGETS[4][0], "; ".join(vals) or "-", _all(oks))


def _longest_fixed_lag(raw: Raw) -> RowMeasurement | None:
    rows = [x for x in raw if x.row == "fixed_lag" and x.error is None]
    return max(rows, key=lambda x: x.size, default=None)


def _growth(raw: Raw) -> TargetCheck:
    name, r = TARGETS[5][0], _longest_fixed_lag(raw)
    if r is None:
        return _check(name, "-", None)
    value = f"{r['growth']:.2f} at {r.size:,} ({r['first10_ms']:.3f} then {r['last10_ms']:.3f} ms)"
    return _check(name, value, r["growth"] < FIXED_LAG_MAX_GROWTH if r.size >= 100_000 else None)


def _batch(raw: Raw, index: int = 6, row: str = "batch") -> TargetCheck:
    name, r = TARGETS[index][0], find_row(raw, row, 10_000)
    if r is None:
        return _check(name, "-", None)
    fl = floor_of(raw, r)
    after = f"after a {r['pass_s']:.2f} s causal pass"
    if fl is None:
        return _check(name, f"no floor (solve {r['solve_s']:.2f} s, {after})", None)
    ratio = r["solve_s"] / fl["solve_s"]
    value = f"{ratio:.2f}x (solve {r['solve_s']:.2f} s, floor {fl['solve_s']:.2f} s; {after})"
    return _check(name, value, ratio < BATCH_MAX_VS_FLOOR)


def _rss(raw: Raw) -> TargetCheck:
    name, r = TARGETS[7][0], _longest_fixed_lag(raw)
    if r is None:
        return _check(name, "-", None)
    ok = r["rss_mb"] < FIXED_LAG_MAX_RSS_MB if r.size >= 100_000 else None
    return _check(name, f"{r['rss_mb']:.0f} MB at {r.size:,}", ok)


def _large_map(raw: Raw) -> TargetCheck:
    name, ys = TARGETS[8][0], yardstick(raw)
    big, office = find_row(raw, "large_map_isam2"), find_row(raw, "office_isam2")
    if big is None or office is None:
        return _check(name, "-", None)
    ratio = big["median_ms"] / office["median_ms"]
    load_ys = big["load_s"] * 1e3 / ys if ys else math.nan
    value = (
        f"{ratio:.2f}x ({big['median_ms']:.3f} vs {office['median_ms']:.3f} ms); load "
        f"{load_ys:,.0f} yardstick steps ({big['load_s']:.2f} s), {big['load_rss_mb']:.0f} MB"
    )
    oks = [
        ratio < LARGE_MAP_MAX_VS_OFFICE,
        load_ys < LARGE_MAP_LOAD_MAX_YARDSTICKS if ys else None,
        big["load_rss_mb"] < LARGE_MAP_LOAD_MAX_RSS_MB,
    ]
    return _check(name, value, _all(oks))


def _office_refine(raw: Raw) -> TargetCheck:
    name, r = TARGETS[9][0], find_row(raw, "office_isam2_refine")
    if r is None:
        return _check(name, "-", None)
    fl = floor_of(raw, r)
    ms = f"{r['median_ms']:.3f}/{r['p99_ms']:.3f} ms"
    if fl is None:
        return _check(name, f"no floor ({ms})", None)
    ratio = r["median_ms"] / fl["median_ms"]
    value = f"{ratio:.2f}x ({ms}, floor {fl['median_ms']:.3f})"
    return _check(name, value, ratio < ONLINE_MEDIAN_MAX_VS_FLOOR)


def _batch_refine(raw: Raw) -> TargetCheck:
    return _batch(raw, 10, "batch_refine")


def _in_yardsticks(raw: Raw, name: str, row: str, limit: float) -> TargetCheck:
    """A median in yardstick steps, the absolute median and its absolute target beside."""
    r, ys = find_row(raw, row), yardstick(raw)
    if r is None:
        return _check(name, "-", None)
    ms, goal = r["median_ms"], _GLOBAL_ABSOLUTE_MS[row]
    if ys is None:
        return _check(name, f"no yardstick ({ms:.2f} ms; absolute target {goal:g} ms)", None)
    steps = ms / ys
    value = f"{steps:,.0f} yardstick steps ({ms:.2f} ms; absolute target {goal:g} ms)"
    return _check(name, value, steps < limit)


def _global_sweep(raw: Raw) -> TargetCheck:
    return _in_yardsticks(raw, _GLOBAL_SWEEP, "global_sweep", GLOBAL_SWEEP_MAX_YARDSTICKS)


def _tracker_step(raw: Raw) -> TargetCheck:
    return _in_yardsticks(raw, _TRACKER_STEP, "tracker_step", TRACKER_STEP_MAX_YARDSTICKS)


def _mcl_step(raw: Raw) -> TargetCheck:
    return _in_yardsticks(raw, _MCL_STEP, "mcl_step", MCL_STEP_MAX_YARDSTICKS)


#: One function per target, in the order of :data:`TARGETS`.
_CHECKS: tuple[Callable[[Raw], TargetCheck], ...] = (
    _run,
    _sonar,
    _linearize,
    _online,
    _versus_ekf,
    _growth,
    _batch,
    _rss,
    _large_map,
    _office_refine,
    _batch_refine,
    _global_sweep,
    _tracker_step,
    _mcl_step,
)


def check_targets(raw: Raw) -> tuple[TargetCheck, ...]:
    """Each target's measured value(s) and whether it is met (``None``: not measured).

    Parameters
    ----------
    raw
        Every measured row of the run, the floor rows among them.

    Returns
    -------
    tuple of TargetCheck
        In the order of :data:`TARGETS`.
    """
    return tuple(check(raw) for check in _CHECKS)
