"""Time one simulated sonar sweep plus its feature extraction on the corridor map.

Cycles over the stops of the scenario's path (default: the paper's corridor) and prints
the median, p90 and p99 of ``simulate_scan`` + ``extract_features``.

Usage: ``python tools/bench_sonar.py [scenario.toml] [--calls 5000] [--seed 0]``
"""

from __future__ import annotations

import argparse

import numpy as np

from graphloc.evaluation.sonar_eval import time_sonar
from graphloc.sensing.simulation import simulate_run
from graphloc.world.scenario import default_scenario_path, load_scenario

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark and print it."""
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("scenario", nargs="?", default=str(default_scenario_path()))
    parser.add_argument("--calls", type=int, default=5000)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    scenario = load_scenario(args.scenario)
    poses = simulate_run(scenario).poses_true
    t = time_sonar(
        scenario.world_map, poses, scenario.sonar, np.random.default_rng(args.seed), args.calls
    )
    print(
        f"sonar sweep + extraction ({scenario.name}, {t.n_calls} sweeps over {len(poses)} stops): "
        f"median {t.median_s * 1e3:.3f} ms  p90 {t.p90_s * 1e3:.3f} ms  p99 {t.p99_s * 1e3:.3f} ms"
    )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
