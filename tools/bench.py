"""The performance benchmark: print the table and write it as JSON (``graphloc bench``).

Each row runs in its own process (peak memory per row); see :mod:`graphloc.bench.rows` and
:mod:`graphloc.sensing.synthetic` for the workloads, :mod:`graphloc.bench.floor` for the
GTSAM floor measured beside each row.

Usage: ``python tools/bench.py [--quick] [--out bench.json] [--quiet]``
"""

from __future__ import annotations

import sys

from graphloc.cli import main

if __name__ == "__main__":
    sys.exit(main(["bench", *sys.argv[1:]]))
