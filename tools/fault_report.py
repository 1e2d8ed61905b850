"""Print how each estimator rides out each injected fault on the corridor.

For every fault scenario (default: the bundled ``datasets/scenarios/faults_*.toml``) one
run is simulated and fed to the EKF, iSAM2, fixed-lag and batch estimators. Per fault and
estimator, from the online estimates (the newest pose at each step, what a robot acts
on):

- ``max during``: the largest position error from the fault's first to its last step;
- ``back <5cm``: steps after the fault's last step until the error is under 5 cm again
  (the target is at most 10), ``never`` if it does not return;
- ``after``: the largest error over the 10 steps that follow the return;
- ``smoothed``: the largest error of the final trajectory (smoothed for the smoothers);
- for a kidnapping, the step it was declared at and the delay after the kidnapping;
- any kidnapping alarm raised for another fault (a false alarm) and any non-finite state.

Usage::

    python tools/fault_report.py [SCENARIO.toml ...] [--seed N] [--seeds K]
        [--kernel huber] [--set faults.dropout_steps=15 ...]

With ``--seeds K`` each scenario is run for K seeds and summarized: in how many the target
was met, the worst error during the fault, the worst recovery, the kidnapping alarms.
"""

from __future__ import annotations

import argparse
import sys
import tomllib
from pathlib import Path

import numpy as np

from graphloc.errors import GraphlocError
from graphloc.runner import localize_many, simulate
from graphloc.world.scenario import bundled_datasets_dir, load_scenario

__all__ = ["main", "recovery_steps"]

NAMES = ("ekf", "isam2", "fixed_lag", "batch")
TARGET_M = 0.05
TARGET_STEPS = 10


def recovery_steps(
    errors_m: np.ndarray, end_step: int, threshold_m: float = TARGET_M
) -> int | None:
    """Steps after ``end_step`` until the error is under ``threshold_m`` (``None``: never)."""
    after = np.asarray(errors_m)[end_step + 1 :]
    below = np.flatnonzero(after < threshold_m)
    return int(below[0]) + 1 if below.size else None


def _overrides(items: list[str]) -> dict[str, dict]:
    out: dict[str, dict] = {}
    for item in items:
        key, sep, text = item.partition("=")
        section, dot, field = key.partition(".")
        if not (sep and dot):
            raise SystemExit(f"--set wants section.key=value, got {item!r}")
        out.setdefault(section, {})[field] = tomllib.loads(f"v = {text}")["v"]
    return out


def _scenario(path: Path, kernel: str | None, sets: dict[str, dict]):
    sc = load_scenario(path)
    changes = {k: dict(v) for k, v in sets.items()}
    if kernel is not None:
        changes.setdefault("estimators", {})["robust_kernel"] = kernel
    return sc.with_overrides(**changes) if changes else sc


def _summary(path: Path, first: int | None, n: int, kernel: str | None, sets) -> None:
    """Targets over ``n`` seeds: how many met, the worst figures."""
    sc = _scenario(path, kernel, sets)
    first = sc.seed if first is None else first
    rows: dict[str, list[tuple]] = {name: [] for name in NAMES}
    for seed in range(first, first + n):
        run = simulate(sc, seed)
        runs = localize_many(run, list(NAMES))
        kidnap = next((e for e in run.faults if e.kind == "kidnap"), None)
        ev = kidnap or (run.faults[0] if run.faults else None)
        for name in NAMES:
            r = runs[name]
            err = np.hypot(*(r.online_poses[:, :2] - run.poses_true[:, :2]).T)
            finite = bool(np.isfinite(r.online_poses).all())
            if kidnap is not None:
                det = [k for k in r.kidnap_steps if k >= kidnap.step]
                false = len([k for k in r.kidnap_steps if k < kidnap.step])
                rows[name].append((det[0] - kidnap.step if det else None, false, finite))
            else:
                hi = ev.end_step if ev else len(err) - 1
                k = recovery_steps(err, hi) if hi < len(err) - 1 else 0
                rows[name].append(
                    (float(err[ev.step : hi + 1].max()), k, len(r.kidnap_steps), finite)
                )
    print(f"{sc.name}, seeds {first}..{first + n - 1}, kernel {sc.estimators.robust_kernel}")
    for name, rs in rows.items():
        finite = all(r[-1] for r in rs)
        if kidnap is not None:
            delays = [r[0] for r in rs if r[0] is not None]
            print(
                f"  {name:<9} declared in {len(delays)}/{n} seeds, "
                f"{min(delays, default='-')}–{max(delays, default='-')} steps after the kidnap; "
                f"earlier false alarms in {sum(1 for r in rs if r[1])}/{n}"
                + ("" if finite else "  NON-FINITE STATE")
            )
            continue
        ok = [r for r in rs if r[1] is not None and r[1] <= TARGET_STEPS]
        worst_k = max((r[1] for r in rs if r[1] is not None), default=None)
        never = sum(1 for r in rs if r[1] is None)
        print(
            f"  {name:<9} target met in {len(ok)}/{n} seeds; max during ≤ "
            f"{max(r[0] for r in rs):.3f} m (median {np.median([r[0] for r in rs]):.3f}); "
            f"back <5cm within {worst_k} steps at worst"
            + (f", never in {never}" if never else "")
            + f"; kidnap alarms in {sum(1 for r in rs if r[2])}/{n}"
            + ("" if finite else "  NON-FINITE STATE")
        )


def _report(path: Path, seed: int | None, kernel: str | None, sets: dict[str, dict]) -> None:
    sc = _scenario(path, kernel, sets)
    seed = sc.seed if seed is None else seed
    run = simulate(sc, seed)
    truth = run.poses_true
    runs = localize_many(run, list(NAMES))
    events = run.faults
    head = "; ".join(f"{e.kind} {e.step}–{e.end_step} ({e.detail})" for e in events) or "none"
    print(f"{sc.name} seed {seed} kernel {sc.estimators.robust_kernel}: {head}")
    kidnap = next((e for e in events if e.kind == "kidnap"), None)
    for name in NAMES:
        r = runs[name]
        finite = bool(np.isfinite(r.online_poses).all() and np.isfinite(r.poses).all())
        err = np.hypot(*(r.online_poses[:, :2] - truth[:, :2]).T)
        smoothed = float(np.hypot(*(r.poses[:, :2] - truth[:, :2]).T).max())
        cells = [f"  {name:<9}"]
        if kidnap is not None:
            det = [k for k in r.kidnap_steps if k >= kidnap.step]
            first = det[0] if det else None
            cells.append(
                f"kidnap at {kidnap.step}: declared at {first}"
                + (f" (+{first - kidnap.step} steps)" if first is not None else " (missed)")
            )
            cells.append(
                f"error after {err[kidnap.step :].min():.3f}–{err[kidnap.step :].max():.3f} m"
            )
            k = recovery_steps(err, kidnap.step)
            cells.append("relocalized" if k is not None else "not relocalized")
            false = [k for k in r.kidnap_steps if k < kidnap.step]
        else:
            ev = events[0] if events else None
            lo, hi = (ev.step, ev.end_step) if ev else (0, len(err) - 1)
            k = recovery_steps(err, hi)
            after = err[hi + k : hi + k + TARGET_STEPS] if k is not None else np.array([])
            ok = k is not None and k <= TARGET_STEPS
            cells.append(f"max during {err[lo : hi + 1].max():.3f} m")
            if hi >= len(err) - 1:
                cells.append("back <5cm   n/a (the fault lasts to the end)")
            else:
                verdict = "ok" if ok else "MISS"
                cells.append(f"back <5cm {'never' if k is None else k:>5} {verdict}")
                cells.append(f"after {after.max():.3f} m" if after.size else "after  -")
            false = list(r.kidnap_steps)
        cells.append(f"smoothed max {smoothed:.3f} m")
        if false:
            cells.append(f"kidnap alarms {false}")
        if not finite:
            cells.append("NON-FINITE STATE")
        print("  ".join(cells))


def main(argv: list[str] | None = None) -> int:
    """Print the recovery figures of every fault scenario."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenarios", nargs="*", type=Path)
    parser.add_argument("--seed", type=int, help="seed (default: each scenario's)")
    parser.add_argument("--kernel", choices=("none", "huber", "cauchy"), help="robust kernel")
    parser.add_argument("--set", action="append", default=[], metavar="SECTION.KEY=VALUE")
    parser.add_argument(
        "--seeds", type=int, default=1, metavar="N", help="summarize over N seeds from --seed"
    )
    args = parser.parse_args(argv)
    paths = args.scenarios or sorted((bundled_datasets_dir() / "scenarios").glob("faults_*.toml"))
    print(f"position error targets: back under {TARGET_M * 100:.0f} cm within {TARGET_STEPS} steps")
    try:
        for path in paths:
            if args.seeds > 1:
                _summary(path, args.seed, args.seeds, args.kernel, _overrides(args.set))
            else:
                _report(path, args.seed, args.kernel, _overrides(args.set))
    except GraphlocError as err:
        print(f"fault_report: error: {err}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
