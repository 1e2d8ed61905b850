r"""One benchmark row in this process: ``python -m graphloc.bench <row> <size> [<repeats>]``.

Prints :func:`graphloc.bench.measure_row`'s figures as one line of JSON; this is the child
process :func:`graphloc.bench.run_benchmark` starts for every row.
"""

from __future__ import annotations

import json
import sys

from graphloc.bench import measure_row

__all__: list[str] = []


def _child_main(argv: list[str]) -> int:
    row, size, repeats = argv[0], int(argv[1]), int(argv[2]) if len(argv) > 2 else 1
    print(json.dumps(measure_row(row, size, repeats)))
    return 0


if __name__ == "__main__":
    sys.exit(_child_main(sys.argv[1:]))
