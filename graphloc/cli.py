"""The ``graphloc`` command line: parse, call the library, report.

Subcommands (each a thin wrapper over one library function):

- ``graphloc run [SCENARIO]``: :func:`graphloc.runner.run`, then
  :meth:`~graphloc.runner.RunResult.write`;
- ``graphloc compare [SCENARIO]``: :func:`graphloc.comparison.compare_scenario`
  (:func:`graphloc.comparison.compare`, then the files);
- ``graphloc replay RUN.rrd``: :func:`graphloc.outputs.replay.replay`;
- ``graphloc bench [--quick] [--out FILE]``: :func:`graphloc.bench.run_benchmark`.

A user error (:class:`~graphloc.errors.GraphlocError`, a bad argument, an OS error on a
file) prints one line, ``graphloc: error: <message>``, on stderr and exits with status 2;
never a traceback. An interrupt exits with 130 (a comparison first saves what finished).
Set ``GRAPHLOC_DEBUG=1`` to see the traceback of an unexpected failure.
"""

from __future__ import annotations

import argparse
import os
import sys
import traceback
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any, NoReturn

from graphloc._version import __version__
from graphloc.errors import GraphlocError

__all__ = ["build_parser", "main"]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130


class _UsageError(Exception):
    """An argument the parser refused."""


class _Parser(argparse.ArgumentParser):
    # argparse prints the usage and exits on its own; graphloc wants one line and exit 2.
    def error(self, message: str) -> NoReturn:
        raise _UsageError(message)


def _non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def _positive_int(text: str) -> int:
    value = _non_negative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def _jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value == 0 or value < -1:
        raise argparse.ArgumentTypeError(f"must be >= 1 or -1 (every core), got {value}")
    return value


def _progress_bar(enabled: bool, desc: str) -> Any:
    """A tqdm bar on stderr, shown only on a terminal (the run sets its total)."""
    from tqdm import tqdm

    return tqdm(
        desc=desc,
        unit="step",
        file=sys.stderr,
        disable=not (enabled and sys.stderr.isatty()),
        leave=False,
        dynamic_ncols=True,
    )


def _cmd_run(args: argparse.Namespace) -> int:
    from graphloc.atomic import ensure_writable_dir
    from graphloc.estimators import check_name
    from graphloc.runner import resolve_scenario, run

    check_name(args.estimator, field="--estimator")
    scenario = resolve_scenario(args.scenario)
    seed = scenario.seed if args.seed is None else args.seed
    out = args.out or Path("runs") / f"{scenario.name}-{args.estimator}-{seed}"
    out = ensure_writable_dir(out, field="--out")
    with _progress_bar(not args.quiet, f"{scenario.name} {args.estimator}") as bar:
        result = run(scenario, args.estimator, seed, record=not args.no_rerun, progress=bar)
    files = result.write(out, timing=not args.no_timing)
    print(result.table)
    if not args.quiet:
        print(f"\nwrote {out}/: {', '.join(sorted(files))}")
    return EXIT_OK


def _cmd_compare(args: argparse.Namespace) -> int:
    from graphloc.comparison import compare_scenario
    from graphloc.outputs.report import format_comparison_summary

    result = compare_scenario(
        args.scenario,
        trials=args.trials,
        jobs=args.jobs,
        out_dir=args.out,
        scheduler=args.scheduler,
        seed=args.seed,
        progress=not args.quiet,
        resume=args.resume,
    )
    if not args.quiet:
        print(format_comparison_summary(result.comparison, result.out_dir))
    if result.interrupted:
        print(
            f"graphloc: interrupted; kept {result.comparison.trials_completed} finished "
            f"trial(s) in {result.out_dir}",
            file=sys.stderr,
        )
        return EXIT_INTERRUPTED
    return EXIT_OK


def _cmd_replay(args: argparse.Namespace) -> int:
    from graphloc.outputs.replay import replay

    out = replay(args.recording, screenshot=args.screenshot, step=args.step)
    if out is not None:
        print(out)
    return EXIT_OK


def _cmd_bench(args: argparse.Namespace) -> int:
    import json

    from graphloc.atomic import ensure_writable_dir, write_text
    from graphloc.bench import RowMeasurement, format_table, run_benchmark

    if args.out.is_dir():
        raise GraphlocError("the output path is a folder, not a file", path=args.out, field="--out")
    ensure_writable_dir(args.out.parent if str(args.out.parent) else Path("."), field="--out")

    def progress(row: RowMeasurement) -> None:
        if not args.quiet:
            status = row.error or f"{row.figures.get('elapsed_s', 0.0):.1f} s"
            print(f"  {row.row} {row.size:,}: {status}", file=sys.stderr, flush=True)

    result = run_benchmark(quick=args.quick, progress=progress)
    write_text(args.out, json.dumps(result.to_dict(), indent=2) + "\n")
    print(format_table(result))
    if not args.quiet:
        print(f"\nwrote {args.out}")
    return EXIT_OK


def _add_run(sub: Any) -> None:
    run = sub.add_parser("run", help="localize one simulated run, write recording and summary")
    _add_scenario(run)
    run.add_argument(
        "--estimator",
        default="isam2",
        metavar="NAME",
        help="odometry, ekf, isam2 (default), batch, fixed_lag, or one that refines the map: "
        "ekf_refine, isam2_refine, batch_refine, fixed_lag_refine",
    )
    run.add_argument(
        "--seed",
        type=_non_negative_int,
        metavar="N",
        help="seed of the run (default: the scenario's)",
    )
    run.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="output folder (default: runs/<scenario>-<estimator>-<seed>)",
    )
    run.add_argument("--no-rerun", action="store_true", help="do not write run.rrd")
    run.add_argument(
        "--no-timing",
        action="store_true",
        help="leave wall times out of summary.json (byte-reproducible)",
    )
    run.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no file list")
    run.set_defaults(handler=_cmd_run)


def _add_scenario(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        nargs="?",
        type=Path,
        metavar="SCENARIO",
        help="scenario TOML file or bundled name (default: the bundled paper corridor)",
    )


def _add_compare(sub: Any) -> None:
    cmp_ = sub.add_parser("compare", help="Monte Carlo comparison of every estimator")
    _add_scenario(cmp_)
    cmp_.add_argument(
        "--trials",
        type=_positive_int,
        default=20,
        metavar="N",
        help="Monte Carlo trials (default 20)",
    )
    cmp_.add_argument(
        "--jobs",
        type=_jobs,
        default=1,
        metavar="J",
        help="parallel workers, -1 for every core (default 1)",
    )
    cmp_.add_argument(
        "--seed",
        type=_non_negative_int,
        metavar="N",
        help="seed of the first trial (default: the scenario's)",
    )
    cmp_.add_argument(
        "--out",
        type=Path,
        metavar="DIR",
        help="output folder (default: runs/<scenario>-compare-<seed>)",
    )
    cmp_.add_argument(
        "--scheduler",
        metavar="ADDR",
        help="dask.distributed scheduler address (needs graphloc[distributed])",
    )
    cmp_.add_argument(
        "--resume", action="store_true", help="keep the finished trials already in DIR"
    )
    cmp_.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary")
    cmp_.set_defaults(handler=_cmd_compare)


def _add_replay(sub: Any) -> None:
    rep = sub.add_parser("replay", help="open a recording in the Rerun viewer, or screenshot it")
    rep.add_argument("recording", type=Path, metavar="RUN.rrd", help="a run's recording")
    rep.add_argument(
        "--screenshot", type=Path, metavar="PNG", help="render headless to this PNG and exit"
    )
    rep.add_argument(
        "--step",
        type=_non_negative_int,
        metavar="K",
        help="step to show (default: the recording's featured step, else the last)",
    )
    rep.set_defaults(handler=_cmd_replay)


def _add_bench(sub: Any) -> None:
    bench = sub.add_parser("bench", help="time every stage beside GTSAM's floor, write JSON")
    bench.add_argument("--quick", action="store_true", help="a reduced set, under a minute")
    bench.add_argument(
        "--out", type=Path, default=Path("bench.json"), help="JSON file (default bench.json)"
    )
    bench.add_argument("--quiet", "-q", action="store_true", help="no per-row progress")
    bench.set_defaults(handler=_cmd_bench)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (subcommands ``run``, ``compare``, ``replay``, ``bench``)."""
    parser = _Parser(
        prog="graphloc",
        description="Line-map robot localization from a rotary sonar and odometry on GTSAM.",
    )
    parser.add_argument("--version", action="version", version=f"graphloc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=_Parser)
    sub.required = True
    for add in (_add_run, _add_compare, _add_replay, _add_bench):
        add(sub)
    return parser


def _fail(message: str, code: int = EXIT_USAGE) -> int:
    # One line, whatever the message holds.
    print(f"graphloc: error: {' '.join(str(message).split())}", file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (the console script exits with it)."""
    parser = build_parser()
    try:
        args = parser.parse_args(argv)
        handler: Callable[[argparse.Namespace], int] = args.handler
        return handler(args)
    except _UsageError as err:
        return _fail(str(err))
    except GraphlocError as err:
        return _fail(str(err))
    except KeyboardInterrupt:
        print("graphloc: interrupted", file=sys.stderr)
        return EXIT_INTERRUPTED
    except OSError as err:
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        return _fail(f"{where}{err.strerror or err}")
    except Exception as err:  # a bug, not user input: still one line unless debugging
        if os.environ.get("GRAPHLOC_DEBUG"):
            traceback.print_exc()
        return _fail(
            f"internal error: {type(err).__name__}: {err} (GRAPHLOC_DEBUG=1 shows the traceback)",
            EXIT_FAILURE,
        )


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
