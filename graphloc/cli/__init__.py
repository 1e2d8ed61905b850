"""The ``graphloc`` command line: parse, call the library, report.

Subcommands (each a thin wrapper over one library function):

- ``graphloc run [SCENARIO]``: :func:`graphloc.runner.run`, then
  :meth:`~graphloc.runner.RunResult.write`; ``graphloc run --log LOG``:
  :func:`graphloc.runner.run_from_log`, then the same;
- ``graphloc simulate [SCENARIO] --out LOG``: :func:`graphloc.runner.simulate`, then
  :meth:`~graphloc.sensing.run_log.RunLog.write`;
- ``graphloc compare [SCENARIO]``: :func:`graphloc.comparison.compare_scenario`
  (:func:`graphloc.comparison.compare`, then the files);
- ``graphloc import-bag BAG --out LOG``: :func:`graphloc.sensing.bag_import.import_bag`;
- ``graphloc export-bag RUN --out BAG``: :func:`graphloc.outputs.bag_export.export_run_folder`;
- ``graphloc replay RUN.rrd``: :func:`graphloc.outputs.replay.replay`;
- ``graphloc bench [--quick] [--out FILE]``: :func:`graphloc.bench.run_benchmark`;
- ``graphloc calibrate [SCENARIO] [--trials N] [--out FILE]``:
  :func:`graphloc.sensing.calibration.calibrate` (``--log LOG [--map MAP]``:
  :func:`graphloc.sensing.log_calibration.calibrate_logs`), then
  :meth:`~graphloc.sensing.calibration.SonarCalibration.write`.
- ``graphloc map import|show|export``: :func:`graphloc.world.map_import.import_map`,
  :func:`graphloc.outputs.map_render.draw_map_png`,
  :func:`graphloc.outputs.map_render.rasterize_map`.

A user error (:class:`~graphloc.errors.GraphlocError`, a bad argument, an OS error on a
file) prints one line, ``graphloc: error: <message>``, on stderr and exits with status 2;
never a traceback. Set ``GRAPHLOC_DEBUG=1`` to see the traceback of an unexpected failure.

Signals: Ctrl-C (SIGINT), SIGTERM and SIGHUP are handled alike, from the first moment
(the package imports its heavy parts only on use): what is being written is finished or
removed, a comparison first saves the trials that finished, one line is printed and the
exit status is 128 + the signal's number (130 for Ctrl-C). A closed stdout (``| head``)
ends graphloc quietly with 141, as SIGPIPE would.

Any locale: what the terminal's encoding cannot show is printed in ASCII (``ε`` as
``e``), never an encoding error.
"""

from __future__ import annotations

import _signal  # the builtin beneath signal: no import time of its own
import sys

_pending: list[int] = []
if sys.argv[:1] == ["-m"]:  # pragma: no cover - python -m graphloc.cli, being located
    # From the first line on, a signal is noted (not raised mid-import); main acts on it.
    for _name in ("SIGINT", "SIGTERM", "SIGHUP"):
        if hasattr(_signal, _name):
            _signal.signal(getattr(_signal, _name), lambda s, _f: _pending.append(s))

import argparse  # noqa: E402
import codecs  # noqa: E402
import contextlib  # noqa: E402
import os  # noqa: E402
import signal  # noqa: E402
import traceback  # noqa: E402
from collections.abc import Callable, Sequence  # noqa: E402
from pathlib import Path  # noqa: E402
from typing import Any  # noqa: E402

from graphloc._version import __version__  # noqa: E402
from graphloc.cli.arguments import (  # noqa: E402
    Parser,
    UsageError,
    add_scenario,
    address,
    jobs,
    non_negative_int,
    path,
    positive_int,
    progress_bar,
)
from graphloc.cli.data import DATA_COMMANDS  # noqa: E402
from graphloc.errors import GraphlocError  # noqa: E402

__all__ = ["build_parser", "main"]

EXIT_OK = 0
EXIT_FAILURE = 1
EXIT_USAGE = 2
EXIT_INTERRUPTED = 130
EXIT_BROKEN_PIPE = 128 + 13  # as a process ended by SIGPIPE


class _Terminated(KeyboardInterrupt):
    """SIGTERM or SIGHUP, raised where Ctrl-C's KeyboardInterrupt would be."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum


#: The first ending signal received (SIGINT, SIGTERM, SIGHUP), for the exit status.
_received: list[int] = []


def _on_signal(signum: int, _frame: Any) -> None:
    _received.append(signum)
    raise _Terminated(signum)


def _on_interrupt(signum: int, _frame: Any) -> None:
    _received.append(signum)
    raise KeyboardInterrupt


def _install_signal_handlers() -> dict[int, Any]:
    """Handle SIGINT, SIGTERM and SIGHUP; the handlers they had before."""
    previous = {signal.SIGINT: signal.signal(signal.SIGINT, _on_interrupt)}
    for name in ("SIGTERM", "SIGHUP"):
        if hasattr(signal, name):
            signum = getattr(signal, name)
            previous[signum] = signal.signal(signum, _on_signal)
    return previous


def _interrupted_status() -> int:
    signum = _received[0] if _received else signal.SIGINT
    return 128 + int(signum)


# Symbols of the outputs, and their ASCII spelling for a terminal that cannot show them.
_ASCII = {
    "ε": "e",
    "θ": "th",
    "σ": "sigma",
    "χ": "chi",
    "²": "2",
    "³": "3",
    "√": "sqrt",
    "±": "+/-",
    "≤": "<=",
    "≥": ">=",
    "×": "x",
    "·": ".",
    "‖": "|",
    "–": "-",
    "—": "-",
    "→": "->",
    "°": " deg",
    "µ": "u",
    "μ": "u",
}


def _ascii_fallback(err: UnicodeError) -> tuple[str, int]:
    if not isinstance(err, UnicodeEncodeError):
        raise err
    bad = err.object[err.start : err.end]
    text = "".join(
        _ASCII.get(c) or (f"\\x{ord(c) - 0xDC00:02x}" if 0xDC80 <= ord(c) <= 0xDCFF else "?")
        for c in bad
    )
    return text, err.end


codecs.register_error("graphloc-ascii", _ascii_fallback)


def _make_streams_safe() -> None:
    """Print whatever the terminal's encoding can show; the rest in ASCII."""
    for stream in (sys.stdout, sys.stderr):
        reconfigure = getattr(stream, "reconfigure", None)
        if reconfigure is not None:
            try:
                reconfigure(errors="graphloc-ascii")
            except (ValueError, OSError):  # a closed or detached stream
                pass


def _cmd_run(args: argparse.Namespace) -> int:
    from graphloc.atomic import folder_lock
    from graphloc.estimators import check_name
    from graphloc.outputs.run_folder import check_run_folder
    from graphloc.runner import resolve_scenario, run

    check_name(args.estimator, field="--estimator")
    if args.log is not None:
        return _run_log(args)
    if args.map is not None:
        raise GraphlocError("--map goes with --log (a scenario names its own map)", field="--map")
    scenario = resolve_scenario(args.scenario)
    seed = scenario.seed if args.seed is None else args.seed
    out = args.out or Path("runs") / f"{scenario.name}-{args.estimator}-{seed}"
    out = check_run_folder(out, field="--out")
    # Held from the start: a second run into the same folder is refused at once.
    with folder_lock(out, field="--out"):
        with progress_bar(not args.quiet, f"{scenario.name} {args.estimator}") as bar:
            result = run(scenario, args.estimator, seed, record=not args.no_rerun, progress=bar)
        files = result.write(out, timing=not args.no_timing)
    print(result.table)
    if not args.quiet:
        print(f"\nwrote {out}/: {', '.join(sorted(files))}")
    return EXIT_OK


def _run_log(args: argparse.Namespace) -> int:
    from graphloc.atomic import ensure_writable_dir
    from graphloc.runner import run_from_log
    from graphloc.sensing.run_log import read_run_log

    if args.scenario is not None:
        raise GraphlocError("give a SCENARIO or --log LOG, not both", field="--log")
    if args.seed is not None:
        raise GraphlocError("a log is one recorded run: it takes no --seed", field="--seed")
    log = read_run_log(args.log)
    seed = 0 if log.seed is None else log.seed
    out = args.out or Path("runs") / f"{log.name}-{args.estimator}-{seed}"
    out = ensure_writable_dir(out, field="--out")
    with progress_bar(not args.quiet, f"{log.name} {args.estimator}") as bar:
        result = run_from_log(
            log, args.estimator, map_file=args.map, record=not args.no_rerun, progress=bar
        )
    files = result.write(out, timing=not args.no_timing)
    print(result.table)
    if not args.quiet:
        print(f"\nwrote {out}/: {', '.join(sorted(files))}")
    return EXIT_OK


def _cmd_simulate(args: argparse.Namespace) -> int:
    from graphloc.atomic import ensure_writable_dir
    from graphloc.runner import simulate
    from graphloc.sensing.log_steps import log_of_simulated

    out = ensure_writable_dir(args.out, field="--out")
    log = log_of_simulated(simulate(args.scenario, args.seed))
    files = log.write(out)
    if not args.quiet:
        print(
            f"wrote {out}/: {', '.join(sorted(files))} ({len(log.pings):,} pings, "
            f"{int(log.pings.sweep[-1]) + 1 if log.pings.sweep is not None else 0} sweeps)"
        )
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
        extra_estimators=("mcl",) if args.with_mcl else (),
    )
    if not args.quiet:
        print(format_comparison_summary(result.comparison, result.out_dir))
    if result.interrupted:
        print(
            f"graphloc: interrupted; kept {result.comparison.trials_completed} finished "
            f"trial(s) in {result.out_dir}",
            file=sys.stderr,
        )
        return _interrupted_status()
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


def _cmd_calibrate(args: argparse.Namespace) -> int:
    from graphloc.atomic import ensure_writable_dir
    from graphloc.cli.data import calibration_of_arguments

    cal, simulated = calibration_of_arguments(args)
    out = args.out or Path(f"{cal.scenario.split(', ')[0]}-sonar-noise.toml")
    if out.is_dir():
        raise GraphlocError("the output path is a folder, not a file", path=out, field="--out")
    ensure_writable_dir(out.parent if str(out.parent) else Path("."), field="--out")
    cal.write(out)
    for label, fit in (("walls", cal.walls), ("corners", cal.corners)):
        print(
            f"{label:8s} sigma_phi = {fit.sigma_bearing_deg:.3f} deg, "
            f"sigma_r = {fit.sigma_range_m:.4f} m  ({fit.n_residuals} features, "
            f"outliers {100 * fit.outlier_fraction:.1f} %)"
        )
    if not args.quiet:
        if simulated is not None:
            source = (
                f"{cal.scenario}: {cal.trials} runs, {cal.n_stops} stops; simulated with "
                f"sigma_phi = {simulated.sonar.sigma_bearing_deg:g} deg, "
                f"sigma_r = {simulated.sonar.sigma_range_m:g} m"
            )
        else:
            source = f"{cal.trials} run log(s) ({cal.scenario}), {cal.n_stops} stops"
        print(f"\n{source}\nwrote {out}")
    return EXIT_OK


def _add_calibrate(sub: Any) -> None:
    cal = sub.add_parser(
        "calibrate", help="fit the sonar noise (walls, corners) by maximum likelihood, write TOML"
    )
    add_scenario(cal)
    cal.add_argument("--trials", type=positive_int, metavar="N", help="simulated runs (default 10)")
    cal.add_argument(
        "--log",
        type=Path,
        action="append",
        metavar="LOG",
        help="fit from a run log folder with truth.tum instead of simulated runs "
        "(repeat for several)",
    )
    cal.add_argument(
        "--map", type=Path, metavar="MAP", help="with --log: the map file (default: the log's)"
    )
    cal.add_argument(
        "--seed",
        type=non_negative_int,
        metavar="N",
        help="seed of the first run (default: the scenario's)",
    )
    cal.add_argument(
        "--out",
        type=Path,
        metavar="FILE",
        help="the TOML file (default: <scenario>-sonar-noise.toml)",
    )
    cal.add_argument("--quiet", "-q", action="store_true", help="print the fits only")
    cal.set_defaults(handler=_cmd_calibrate)


def _add_run(sub: Any) -> None:
    run = sub.add_parser("run", help="localize one simulated run, write recording and summary")
    add_scenario(run)
    run.add_argument(
        "--estimator",
        default="isam2",
        metavar="NAME",
        help="odometry, ekf, isam2 (default), batch, fixed_lag, mcl, or one that refines the "
        "map: ekf_refine, isam2_refine, batch_refine, fixed_lag_refine",
    )
    run.add_argument(
        "--seed",
        type=non_negative_int,
        metavar="N",
        help="seed of the run (default: the scenario's)",
    )
    run.add_argument(
        "--out",
        type=path,
        metavar="DIR",
        help="output folder (default: runs/<scenario>-<estimator>-<seed>)",
    )
    run.add_argument(
        "--log",
        type=Path,
        metavar="LOG",
        help="localize a run log folder (graphloc simulate --out, graphloc import-bag) "
        "instead of simulating a scenario",
    )
    run.add_argument(
        "--map", type=Path, metavar="MAP", help="with --log: the map file (default: the log's)"
    )
    run.add_argument("--no-rerun", action="store_true", help="do not write run.rrd")
    run.add_argument(
        "--no-timing",
        action="store_true",
        help="leave wall times out of summary.json (byte-reproducible)",
    )
    run.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no file list")
    run.set_defaults(handler=_cmd_run)


def _add_simulate(sub: Any) -> None:
    sim = sub.add_parser("simulate", help="simulate one run of a scenario, write it as a run log")
    add_scenario(sim)
    sim.add_argument(
        "--seed",
        type=non_negative_int,
        metavar="N",
        help="seed of the run (default: the scenario's)",
    )
    sim.add_argument("--out", type=Path, required=True, metavar="LOG", help="the log folder")
    sim.add_argument("--quiet", "-q", action="store_true", help="no file list")
    sim.set_defaults(handler=_cmd_simulate)


def _add_compare(sub: Any) -> None:
    cmp_ = sub.add_parser("compare", help="Monte Carlo comparison of every estimator")
    add_scenario(cmp_)
    cmp_.add_argument(
        "--trials",
        type=positive_int,
        default=20,
        metavar="N",
        help="Monte Carlo trials (default 20)",
    )
    cmp_.add_argument(
        "--jobs",
        type=jobs,
        default=1,
        metavar="J",
        help="parallel workers, -1 for every core (default 1)",
    )
    cmp_.add_argument(
        "--seed",
        type=non_negative_int,
        metavar="N",
        help="seed of the first trial (default: the scenario's)",
    )
    cmp_.add_argument(
        "--out",
        type=path,
        metavar="DIR",
        help="output folder (default: runs/<scenario>-compare-<seed>)",
    )
    cmp_.add_argument(
        "--scheduler",
        type=address,
        metavar="ADDR",
        help="dask.distributed scheduler address (needs graphloc[distributed])",
    )
    cmp_.add_argument(
        "--resume", action="store_true", help="keep the finished trials already in DIR"
    )
    cmp_.add_argument(
        "--with-mcl", action="store_true", help="run the particle filter mcl beside the others"
    )
    cmp_.add_argument("--quiet", "-q", action="store_true", help="no progress bar, no summary")
    cmp_.set_defaults(handler=_cmd_compare)


def _add_replay(sub: Any) -> None:
    rep = sub.add_parser("replay", help="open a recording in the Rerun viewer, or screenshot it")
    rep.add_argument("recording", type=path, metavar="RUN.rrd", help="a run's recording")
    rep.add_argument(
        "--screenshot", type=path, metavar="PNG", help="render headless to this PNG and exit"
    )
    rep.add_argument(
        "--step",
        type=non_negative_int,
        metavar="K",
        help="step to show (default: the recording's featured step, else the last)",
    )
    rep.set_defaults(handler=_cmd_replay)


def _add_bench(sub: Any) -> None:
    bench = sub.add_parser("bench", help="time every stage beside GTSAM's floor, write JSON")
    bench.add_argument("--quick", action="store_true", help="a reduced set, under a minute")
    bench.add_argument(
        "--out", type=path, default=Path("bench.json"), help="JSON file (default bench.json)"
    )
    bench.add_argument("--quiet", "-q", action="store_true", help="no per-row progress")
    bench.set_defaults(handler=_cmd_bench)


def build_parser() -> argparse.ArgumentParser:
    """The argument parser (its subcommands: run, simulate, compare, replay, bench, ...)."""
    parser = Parser(
        prog="graphloc",
        description="Line-map robot localization from a rotary sonar and odometry on GTSAM.",
    )
    parser.add_argument("--version", action="version", version=f"graphloc {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", parser_class=Parser)
    sub.required = True
    for add in (
        _add_run,
        _add_simulate,
        _add_compare,
        _add_replay,
        _add_bench,
        _add_calibrate,
        *DATA_COMMANDS,
    ):
        add(sub)
    return parser


def _fail(message: str, code: int = EXIT_USAGE) -> int:
    # One line, whatever the message holds.
    print(f"graphloc: error: {' '.join(str(message).split())}", file=sys.stderr)
    return code


def main(argv: Sequence[str] | None = None) -> int:
    """Run the command line; returns the exit status (the console script exits with it)."""
    _received.clear()
    previous: dict[int, Any] = {}
    try:
        previous = _install_signal_handlers()
        if _pending:
            _received.append(_pending[0])
            raise KeyboardInterrupt
        _make_streams_safe()
        return _dispatch(argv)
    except KeyboardInterrupt:
        # Here also when the signal came while the error of another was being reported.
        return _report_interrupt()
    except BrokenPipeError:
        return _quiet_broken_pipe()
    finally:
        for signum, handler in previous.items():
            with contextlib.suppress(ValueError, TypeError):
                signal.signal(signum, handler)


def _dispatch(argv: Sequence[str] | None) -> int:
    try:
        args = build_parser().parse_args(argv)
        handler: Callable[[argparse.Namespace], int] = args.handler
        status = handler(args)
        sys.stdout.flush()  # a closed pipe is found here, not at exit
        return status
    except UsageError as err:
        return _fail(str(err))
    except GraphlocError as err:
        return _fail(str(err))
    except KeyboardInterrupt:
        return _report_interrupt()
    except BrokenPipeError:
        return _quiet_broken_pipe()
    except OSError as err:
        where = f"{err.filename}: " if getattr(err, "filename", None) else ""
        return _fail(f"{where}{err.strerror or err}")
    except Exception as err:  # a bug, not user input: still one line unless debugging
        if _received:  # an interrupt that reached us in another form (a failed import)
            return _report_interrupt()
        if os.environ.get("GRAPHLOC_DEBUG"):
            traceback.print_exc()
        return _fail(
            f"internal error: {type(err).__name__}: {err} (GRAPHLOC_DEBUG=1 shows the traceback)",
            EXIT_FAILURE,
        )


def _report_interrupt() -> int:
    signum = _received[0] if _received else signal.SIGINT
    name = signal.Signals(signum).name
    with _suppress_output_errors():
        print(f"graphloc: interrupted ({name})", file=sys.stderr, flush=True)
    return 128 + int(signum)


def _quiet_broken_pipe() -> int:
    # Point stdout at /dev/null so that the interpreter's last flush fails no more.
    with _suppress_output_errors():
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
    return EXIT_BROKEN_PIPE


def _suppress_output_errors() -> contextlib.AbstractContextManager[None]:
    """Swallow the errors of a stream that is gone, and a further interrupt."""
    return contextlib.suppress(OSError, ValueError, KeyboardInterrupt)
