"""Print the sonar's measured figures on a scenario (default: the paper's corridor).

Both classifiers' confusion matrices and per-class rates, the wall-feature error against
the truth (plain std and ML fit) beside the configured σφ, σr, and the time to simulate
and extract one sweep.

Usage: ``python tools/sonar_report.py [scenario.toml] [--repeats 10] [--seed 1]``
"""

from __future__ import annotations

import argparse
import math

import numpy as np

from graphloc.evaluation.sonar_eval import evaluate_sonar, time_sonar
from graphloc.sensing.simulation import simulate_run
from graphloc.world.scenario import default_scenario_path, load_scenario

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the evaluation and print it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default=str(default_scenario_path()))
    parser.add_argument("--repeats", type=int, default=10, help="sweeps per stop")
    parser.add_argument("--seed", type=int, default=1)
    parser.add_argument("--calls", type=int, default=2000, help="timed sweeps")
    args = parser.parse_args(argv)

    scenario = load_scenario(args.scenario)
    poses = simulate_run(scenario).poses_true
    rng = np.random.default_rng(args.seed)
    ev = evaluate_sonar(scenario.world_map, poses, scenario.sonar, rng, repeats=args.repeats)
    print(
        f"scenario {scenario.name}: {len(poses)} stops x {args.repeats} sweeps = "
        f"{ev.n_sweeps} sweeps, {ev.n_features} features"
    )
    print()
    print("classification (rows: true wall, true corner; columns: assigned wall, corner)")
    for name, cm in ev.confusion.items():
        m = cm["matrix"]
        print(
            f"  {name:8s} [[{m[0][0]:6d} {m[0][1]:6d}]  walls   correct {cm['wall_correct']:.1%}"
            f" of {cm['n_walls']}"
        )
        print(
            f"  {'':8s}  [{m[1][0]:6d} {m[1][1]:6d}]]  corners correct "
            f"{cm['corner_correct']:.1%} of {cm['n_corners']}"
        )
    print()
    print("wall-feature error vs truth h(zW, x_true)       bearing        range")
    print(
        f"  configured sigma                          {math.degrees(ev.sigma_bearing_rad):8.3f} deg"
        f"  {ev.sigma_range_m:8.4f} m"
    )
    print(
        f"  ML fit (outliers {ev.fit.outlier_fraction:.2%} of {ev.fit.n_residuals})"
        f"{'':9s}{ev.fit.sigma_bearing_deg:8.3f} deg  {ev.fit.sigma_range_m:8.4f} m"
    )
    print(
        f"  plain std                                 {math.degrees(ev.std_bearing_rad):8.3f} deg"
        f"  {ev.std_range_m:8.4f} m"
    )
    print(
        f"  mean (bias)                               {math.degrees(ev.mean_bearing_rad):8.3f} deg"
        f"  {ev.mean_range_m:8.4f} m"
    )
    print()
    t = time_sonar(scenario.world_map, poses, scenario.sonar, rng, n_calls=args.calls)
    print(
        f"simulate_scan + extract_features: median {t.median_s * 1e3:.3f} ms, "
        f"p90 {t.p90_s * 1e3:.3f} ms, p99 {t.p99_s * 1e3:.3f} ms ({t.n_calls} sweeps)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
