"""ATE of the line estimators when the robot sweeps while driving, against stop-and-go.

    python tools/sweep_while_moving.py [--seeds K] [--scenario NAME] [--speed M/S] [--sweep S]

Runs the same path and seeds three ways: stop-and-go (the default), continuous with every
feature corrected for the motion (``[path] continuous = true``), and continuous without
the correction (``deskew = false``), and prints, per estimator, the median and mean ATE
over the seeds and the ratios to stop-and-go.
"""

from __future__ import annotations

import argparse
import statistics

import graphloc
from graphloc.evaluation.metrics import ate_rmse
from graphloc.runner import resolve_scenario

ESTIMATORS = ("ekf", "isam2", "batch", "fixed_lag")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--seeds", type=int, default=10)
    parser.add_argument("--scenario", default="corridor")
    parser.add_argument("--speed", type=float, default=0.3)
    parser.add_argument("--sweep", type=float, default=2.0)
    args = parser.parse_args()
    base = resolve_scenario(args.scenario)
    modes = {
        "stop-and-go": {},
        "continuous, corrected": {
            "continuous": True,
            "speed_mps": args.speed,
            "sweep_s": args.sweep,
        },
        "continuous, uncorrected": {
            "continuous": True,
            "speed_mps": args.speed,
            "sweep_s": args.sweep,
            "deskew": False,
        },
    }
    ates: dict[str, dict[str, list[float]]] = {m: {e: [] for e in ESTIMATORS} for m in modes}
    for i in range(args.seeds):
        seed = base.seed + i
        for mode, path in modes.items():
            scenario = base.with_overrides(path=path) if path else base
            run = graphloc.simulate(scenario, seed=seed)
            for name in ESTIMATORS:
                loc = graphloc.localize(run, name)
                ates[mode][name].append(ate_rmse(loc.poses, run.poses_true))
    print(
        f"{base.name}, seeds {base.seed}-{base.seed + args.seeds - 1}, "
        f"{args.speed} m/s, {args.sweep} s sweeps: ATE (m), median / mean over the seeds"
    )
    print(f"{'':26}" + "".join(f"{e:>22}" for e in ESTIMATORS))
    for mode in modes:
        cells = []
        for e in ESTIMATORS:
            med, mean = statistics.median(ates[mode][e]), statistics.fmean(ates[mode][e])
            ratio = med / statistics.median(ates["stop-and-go"][e])
            cells.append(f" {med:.4f} / {mean:.4f} ({ratio:.2f}x)")
        print(f"{mode:26}" + "".join(f"{c:>22}" for c in cells))


if __name__ == "__main__":
    main()
