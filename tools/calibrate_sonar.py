"""Fit the sonar's wall-feature noise σφ, σr by maximum likelihood, as the paper did.

Simulates runs of a scenario (default: the paper's corridor), logs every stop's features
with the true pose, associates each wall feature with the true predicted line
``h(zW, x_true)`` of the map, and fits ``R = diag(σφ², σr²)`` by maximum likelihood
(``graphloc.sensing.calibration``). Prints the fitted values beside the configured ones.

With ``--log features.npz`` it fits a feature log instead (``graphloc.sensing.calibration`` format,
e.g. a real run with hand-measured poses) against the scenario's map; ``--save-log`` writes
the simulated log in that format.

Usage: ``python tools/calibrate_sonar.py [scenario.toml] [--runs 5] [--seed 1]
[--sigma-bearing-deg 3.0] [--sigma-range-m 0.03] [--log in.npz | --save-log out.npz]``
(the two overrides change the simulated sensor, to show that the fit recovers whatever it
is). A bad file exits with status 2 and one line on stderr.
"""

from __future__ import annotations

import argparse
import math
import sys

from graphloc.errors import GraphlocError
from graphloc.sensing.calibration import (
    fit_wall_noise,
    load_feature_log,
    save_feature_log,
    wall_residuals,
)
from graphloc.sensing.simulation import simulate_run
from graphloc.world.scenario import default_scenario_path, load_scenario

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Simulate, fit and print."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default=str(default_scenario_path()))
    parser.add_argument("--runs", type=int, default=5, help="simulated runs (seeds)")
    parser.add_argument("--seed", type=int, default=1, help="first seed")
    parser.add_argument("--sigma-bearing-deg", type=float, default=None)
    parser.add_argument("--sigma-range-m", type=float, default=None)
    parser.add_argument("--log", default=None, help="fit this feature log (.npz)")
    parser.add_argument("--save-log", default=None, help="write the simulated log (.npz)")
    args = parser.parse_args(argv)
    try:
        return _run(args)
    except GraphlocError as err:
        print(f"error: {err}", file=sys.stderr)
        return 2


def _run(args: argparse.Namespace) -> int:

    scenario = load_scenario(args.scenario)
    sonar = {}
    if args.sigma_bearing_deg is not None:
        sonar["sigma_bearing_deg"] = args.sigma_bearing_deg
    if args.sigma_range_m is not None:
        sonar["sigma_range_m"] = args.sigma_range_m
    if sonar:
        scenario = scenario.with_overrides(sonar=sonar)
    steps = []
    if args.log is not None:
        steps = load_feature_log(args.log)
        source = f"log {args.log}"
    else:
        for k in range(args.runs):
            steps.extend(simulate_run(scenario, seed=args.seed + k).steps)
        source = f"{args.runs} simulated runs"
        if args.save_log is not None:
            save_feature_log(args.save_log, steps)
    res = wall_residuals(steps, scenario.world_map, scenario.sonar.max_range_m)
    fit = fit_wall_noise(res)
    cfg = scenario.sonar
    print(
        f"{scenario.name}: {source}, {len(steps)} stops, "
        f"{fit.n_residuals} wall features associated with the truth"
    )
    print(f"{'':12s}{'configured':>12s}{'ML fit':>12s}{'ratio':>8s}")
    print(
        f"{'sigma_phi':12s}{cfg.sigma_bearing_deg:>10.3f}°{fit.sigma_bearing_deg:>11.3f}°"
        f"{fit.sigma_bearing_deg / cfg.sigma_bearing_deg:>8.3f}"
    )
    print(
        f"{'sigma_r':12s}{cfg.sigma_range_m:>10.4f} m{fit.sigma_range_m:>10.4f} m"
        f"{fit.sigma_range_m / cfg.sigma_range_m:>8.3f}"
    )
    print(f"outlier share {fit.outlier_fraction:.2%}, {fit.n_iterations} EM iterations")
    print(
        f"R = diag(({math.radians(fit.sigma_bearing_deg):.5f} rad)², ({fit.sigma_range_m:.4f} m)²)"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
