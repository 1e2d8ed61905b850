r"""One benchmark row in this process: ``python -m graphloc.bench <row> <size> [<repeats>]``.

Prints :func:`graphloc.bench.measure_row`'s figures as one line of JSON; this is the child
process :func:`graphloc.bench.run_benchmark` starts for every row, and a way to time one
row alone.
"""

from __future__ import annotations

import argparse
import json
import sys

from graphloc.bench import ROWS, measure_row

__all__: list[str] = []


def _parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="python -m graphloc.bench",
        description="Measure one benchmark row and print its figures as one line of JSON.",
    )
    parser.add_argument(
        "row", choices=sorted(ROWS), metavar="ROW", help="one of: " + ", ".join(sorted(ROWS))
    )
    parser.add_argument(
        "size", type=int, help="the row's size (steps, sweeps or particles; 0: the row's own)"
    )
    parser.add_argument("repeats", type=int, nargs="?", default=1, help="repetitions (default 1)")
    return parser


def _child_main(argv: list[str]) -> int:
    parser = _parser()
    args = parser.parse_args(argv)
    if args.size < 0 or args.repeats < 1:
        parser.error("size must be at least 0 and repeats at least 1")
    print(json.dumps(measure_row(args.row, args.size, args.repeats)))
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
