"""The performance benchmark: print the table and write it as JSON.

Each row runs in its own process (peak memory per row); see :mod:`graphloc.bench` for the
workloads and the GTSAM floor measured beside each row. Also ``graphloc bench``.

Usage: ``python tools/bench.py [--quick] [--out bench.json]``
"""

from __future__ import annotations

import argparse
import json
import sys

from graphloc.bench import format_table, run_benchmark

__all__ = ["main"]


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print progress and the table, write the JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--quick", action="store_true", help="reduced set, under a minute")
    ap.add_argument("--out", default="bench.json", help="JSON output (default bench.json)")
    args = ap.parse_args(argv)

    def progress(row: str, size: int, figures: dict) -> None:
        status = figures.get("error") or f"{figures.get('elapsed_s', 0.0):.1f} s"
        print(f"  {row} {size:,}: {status}", file=sys.stderr, flush=True)

    result = run_benchmark(args.quick, progress)
    print(format_table(result))
    with open(args.out, "w", encoding="utf-8") as f:
        json.dump(result, f, indent=2)
    print(f"wrote {args.out}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
