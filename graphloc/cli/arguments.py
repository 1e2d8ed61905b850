"""The command line's argument types, its parser class and the options subcommands share.

Each type refuses a bad value with the one line argparse prints as the option's error.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path
from typing import Any, NoReturn

__all__ = [
    "Parser",
    "UsageError",
    "add_scenario",
    "address",
    "finite_float",
    "jobs",
    "non_negative_float",
    "non_negative_int",
    "path",
    "positive_float",
    "positive_int",
    "progress_bar",
]


class UsageError(Exception):
    """An argument the parser refused."""


class Parser(argparse.ArgumentParser):
    # argparse prints the usage and exits on its own; graphloc wants one line and exit 2.
    def error(self, message: str) -> NoReturn:
        raise UsageError(message)


def non_negative_int(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value < 0:
        raise argparse.ArgumentTypeError(f"must be >= 0, got {value}")
    return value


def positive_int(text: str) -> int:
    value = non_negative_int(text)
    if value < 1:
        raise argparse.ArgumentTypeError(f"must be >= 1, got {value}")
    return value


def path(text: str) -> Path:
    # Path("") is ".": an empty option would silently mean the current folder.
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty")
    return Path(text)


def address(text: str) -> str:
    if not text.strip():
        raise argparse.ArgumentTypeError("must not be empty (leave the option out to run here)")
    return text


def jobs(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be an integer, got {text!r}") from None
    if value == 0 or value < -1:
        raise argparse.ArgumentTypeError(f"must be >= 1 or -1 (every core), got {value}")
    return value


def positive_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if not value > 0 or value == float("inf"):
        raise argparse.ArgumentTypeError(f"must be a finite number > 0, got {text}")
    return value


def non_negative_float(text: str) -> float:
    if text.strip() in ("0", "0.0"):
        return 0.0
    return positive_float(text)


def finite_float(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"must be a number, got {text!r}") from None
    if value != value or abs(value) == float("inf"):
        raise argparse.ArgumentTypeError(f"must be finite, got {text}")
    return value


def add_scenario(parser: argparse.ArgumentParser) -> None:
    parser.add_argument(
        "scenario",
        nargs="?",
        type=path,
        metavar="SCENARIO",
        help="scenario TOML file or bundled name (default: the bundled paper corridor)",
    )


def progress_bar(enabled: bool, desc: str) -> Any:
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
