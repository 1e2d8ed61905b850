"""Regenerate the README's pictures in docs/ from the bundled paper corridor.

    python tools/make_docs_figures.py [--trials N] [--out docs]

Writes ``docs/replay.png`` (the replay screenshot at the recording's featured step, made
headless; skipped with a message when this machine cannot render) and
``docs/paths_estimated.png`` and ``docs/path_error_estimated.png`` (from a small
comparison). Takes about half a minute.
"""

from __future__ import annotations

import argparse
import shutil
import sys
import tempfile
from pathlib import Path

from graphloc import compare
from graphloc.errors import GraphlocError
from graphloc.outputs.replay import replay
from graphloc.outputs.viewer import rendering_available
from graphloc.runner import run

FIGURES = ("paths_estimated.png", "path_error_estimated.png")


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--trials", type=int, default=4, help="comparison trials (default 4)")
    parser.add_argument("--out", type=Path, default=Path(__file__).parents[1] / "docs")
    args = parser.parse_args(argv)
    args.out.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="graphloc-docs-") as tmp:
        work = Path(tmp)
        result = run("corridor", "isam2")
        result.write(work / "run", timing=False)
        ok, why = rendering_available()
        if ok:
            replay(work / "run" / "run.rrd", screenshot=args.out / "replay.png")
            print(f"wrote {args.out / 'replay.png'}")
        else:
            print(f"skipped replay.png: {why}", file=sys.stderr)
        files = compare("corridor", trials=args.trials).write(work / "compare")
        for name in FIGURES:
            shutil.copyfile(files[name], args.out / name)
            print(f"wrote {args.out / name}")
    return 0


if __name__ == "__main__":
    try:
        sys.exit(main())
    except GraphlocError as err:
        print(f"graphloc: error: {err}", file=sys.stderr)
        sys.exit(2)
