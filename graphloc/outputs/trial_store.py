"""The resumable trial store of a comparison: ``trials.jsonl``.

Each finished trial is appended the moment it completes, one JSON object a line, flushed
and fsynced (:func:`append`), with the :func:`fingerprint` of the configuration that ran
it. A file holds one comparison: one configuration, and the seeds ``first_seed + trial``.

:func:`load_finished` reads the trials back for a resume. A crash while appending leaves
a last line cut short, which is dropped (that trial runs again). Every line is checked
completely against the record's schema (:data:`RECORD_SCHEMA`, what
:func:`graphloc.comparison.run_trial` writes): a line that is not UTF-8, not JSON, holds a
NaN or an infinity, misses a field or holds ``null`` where a number belongs, repeats a
trial, or does not belong to the file's comparison is skipped, and the skipped lines are
counted on stderr with the first reason. A file that holds another comparison (another
scenario, other settings, another first seed, another graphloc version) is not resumed:
:class:`~graphloc.errors.GraphlocError`. :class:`TrialStore` holds one comparison's file
and is what :func:`graphloc.comparison.compare` stores its trials in.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from graphloc._version import __version__
from graphloc.atomic import deferred_signals, write_text
from graphloc.errors import GraphlocError
from graphloc.estimators import ESTIMATOR_NAMES, REFINING_NAMES

__all__ = ["RECORD_SCHEMA", "TrialStore", "append", "check_record", "fingerprint", "load_finished"]

_NUMBER = {"type": "number"}
_NUMBER_OR_NULL = {"type": ["number", "null"]}  # null: a figure that was not finite
_COUNT = {"type": "integer", "minimum": 0}


def _object(properties: Mapping[str, Any], optional: tuple[str, ...] = ()) -> dict[str, Any]:
    return {
        "type": "object",
        "properties": dict(properties),
        "required": [k for k in properties if k not in optional],
    }


_ESTIMATOR_BLOCK = _object(
    {
        "end_error": _object({"x_m": _NUMBER, "y_m": _NUMBER, "theta_rad": _NUMBER}),
        "ate_rmse_m": _NUMBER,
        "nees_mean": _NUMBER_OR_NULL,
        "position_error_m": {"type": "array", "items": _NUMBER, "minItems": 1},
        "nees": {"type": "array", "items": _NUMBER_OR_NULL, "minItems": 1},
        "step_ms": _object({"median": _NUMBER, "p99": _NUMBER}),
        "finish_ms": _NUMBER,
        "kidnap_steps": {"type": "array", "items": _COUNT},
    },
    optional=("kidnap_steps",),
)

#: The JSON Schema (2020-12) of one trial's record, as :func:`graphloc.comparison.run_trial`
#: writes it (``config``: the configuration's :func:`fingerprint`). ``null`` stands only
#: where a figure can fail to be finite (a NEES of a singular covariance) or be undefined
#: (a classification rate of no true features).
RECORD_SCHEMA: dict[str, Any] = _object(
    {
        "trial": _COUNT,
        "seed": _COUNT,
        "steps": {"type": "integer", "minimum": 1},
        "distance_m": _NUMBER,
        "estimators": {
            "type": "object",
            # The known-map estimators; the refining ones only run where the map is uncertain.
            "required": [n for n in ESTIMATOR_NAMES if n not in REFINING_NAMES],
            "additionalProperties": _ESTIMATOR_BLOCK,
        },
        "cramer_rao_batch": _object({"ate_rmse_m": _NUMBER, "end_m": _NUMBER}),
        "faults": {
            "type": "array",
            "items": _object(
                {
                    "step": _COUNT,
                    "end_step": _COUNT,
                    "kind": {"type": "string"},
                    "detail": {"type": "string"},
                }
            ),
        },
        "features": _object(
            {
                **{
                    k: _COUNT
                    for k in (
                        "extracted",
                        "walls",
                        "corners",
                        "associated",
                        "gated_out",
                        "ambiguous",
                        "spurious",
                    )
                },
                "classification": _object(
                    {
                        "true_walls": _COUNT,
                        "true_corners": _COUNT,
                        "wall_rate": _NUMBER_OR_NULL,
                        "corner_rate": _NUMBER_OR_NULL,
                    }
                ),
            }
        ),
        "paths": {"type": "object"},
        "config": {"type": "string"},
    },
    optional=("cramer_rao_batch", "faults", "paths"),
)


def fingerprint(config: Mapping[str, Any]) -> str:
    """The key that tells one configuration's trials from another's.

    Parameters
    ----------
    config
        The comparison's settings (JSON-ready), without what does not change the trials.

    Returns
    -------
    str
        16 hexadecimal digits of the SHA-256 of ``config`` and the graphloc version.
    """
    text = json.dumps({"config": dict(config), "version": __version__}, sort_keys=True)
    return hashlib.sha256(text.encode()).hexdigest()[:16]


def _validator() -> Any:
    global _VALIDATOR
    if _VALIDATOR is None:
        from jsonschema import Draft202012Validator

        _VALIDATOR = Draft202012Validator(RECORD_SCHEMA)
    return _VALIDATOR


_VALIDATOR: Any = None


def _no_constant(name: str) -> float:
    raise ValueError(f"{name} is not a number JSON allows")


def check_record(line: bytes) -> dict[str, Any]:
    """One line of ``trials.jsonl`` as a trial record, checked completely.

    Parameters
    ----------
    line
        The line's bytes, without its newline.

    Returns
    -------
    dict
        The record.

    Raises
    ------
    ValueError
        Saying what does not conform: not UTF-8, not JSON, a NaN or infinity, a field
        missing or of the wrong type (named by its dotted path), per-step series whose
        length is not the record's ``steps``.
    """
    try:
        text = line.decode("utf-8")
    except UnicodeDecodeError:
        raise ValueError("not UTF-8") from None
    try:
        rec = json.loads(text, parse_constant=_no_constant)
    except json.JSONDecodeError:
        raise ValueError("not JSON (cut short?)") from None
    from jsonschema.exceptions import best_match

    error = best_match(_validator().iter_errors(rec))
    if error is not None:
        where = ".".join(str(p) for p in error.absolute_path) or "the record"
        raise ValueError(f"{where}: {error.message}")
    for name, block in rec["estimators"].items():
        for key in ("position_error_m", "nees"):
            if len(block[key]) != rec["steps"]:
                raise ValueError(
                    f"estimators.{name}.{key}: {len(block[key])} values for {rec['steps']} steps"
                )
    return rec


def _mend_tail(path: Path) -> bool:
    """End ``path`` with a newline so that the next record starts a line of its own.

    A crash while appending leaves the last line without its newline: a complete record
    gets the newline, a cut one is truncated away. True if a cut record was dropped.
    """
    data = path.read_bytes()
    if not data or data.endswith(b"\n"):
        return False
    start = data.rfind(b"\n") + 1
    try:
        json.loads(data[start:])
        cut = False
    except (json.JSONDecodeError, UnicodeDecodeError):
        cut = True
    with open(path, "r+b") as f:
        if cut:
            f.truncate(start)
        else:
            f.seek(0, os.SEEK_END)
            f.write(b"\n")
        f.flush()
        os.fsync(f.fileno())
    return cut


@dataclass
class _Skipped:
    count: int = 0
    first: str = ""

    def add(self, number: int, reason: str) -> None:
        self.count += 1
        if not self.first:
            self.first = f"line {number}: {reason}"


def _refuse(path: Path, why: str) -> GraphlocError:
    return GraphlocError(
        f"holds another comparison ({why}); resume it with its own settings, or run "
        "without --resume to replace it",
        path=path,
        field="--resume",
    )


def load_finished(path: Path, fingerprint: str, first_seed: int, trials: int) -> dict[int, dict]:
    """The trials in ``path`` of the comparison asked for, to resume it.

    The file's cut last line, if any, is mended first (see the module docstring). Lines
    that do not conform are skipped and counted on stderr.

    Parameters
    ----------
    path
        The ``trials.jsonl`` file; a missing one holds no trial.
    fingerprint
        The configuration's :func:`fingerprint`.
    first_seed
        The seed of trial 0 (trial ``i`` has seed ``first_seed + i``).
    trials
        The number of trials asked for; records of later trials are left in the file.

    Returns
    -------
    dict[int, dict]
        The records by trial index.

    Raises
    ------
    GraphlocError
        When the file's comparison (that of its first record) is not the one asked for.
    """
    done: dict[int, dict] = {}
    if not path.is_file():
        return done
    skipped = _Skipped(count=int(_mend_tail(path)), first="the last line: cut short")
    if not skipped.count:
        skipped.first = ""
    owner: tuple[str, int] | None = None
    with open(path, "rb") as f:
        for number, raw in enumerate(f, start=1):
            try:
                rec = check_record(raw.rstrip(b"\n"))
            except ValueError as err:
                skipped.add(number, str(err))
                continue
            this = (rec["config"], rec["seed"] - rec["trial"])
            if owner is None:
                owner = this
                _check_owner(path, owner, fingerprint, first_seed)
            if this != owner:
                skipped.add(number, f"trial {rec['trial']} is not of the file's comparison")
            elif rec["trial"] in done:
                skipped.add(number, f"trial {rec['trial']} repeated")
            elif rec["trial"] < trials:
                done[rec["trial"]] = rec
    if skipped.count:
        print(
            f"graphloc: {path}: skipped {skipped.count} unreadable line(s), their trials run "
            f"again ({skipped.first})",
            file=sys.stderr,
        )
    return done


def _check_owner(path: Path, owner: tuple[str, int], fingerprint: str, first_seed: int) -> None:
    config, seed = owner
    if config != fingerprint:
        raise _refuse(path, "another scenario, other settings or another graphloc version")
    if seed != first_seed:
        raise _refuse(path, f"its first seed is {seed}, not {first_seed}")


def append(path: Path, record: Mapping[str, Any]) -> None:
    """Append ``record`` to ``path`` as one JSON line, flushed and fsynced.

    An interrupt waits until the line is whole (:func:`graphloc.atomic.deferred_signals`).

    Parameters
    ----------
    path
        The ``trials.jsonl`` file.
    record
        The trial's record, with its configuration's :func:`fingerprint` under ``config``.
    """
    line = json.dumps(dict(record), allow_nan=False) + "\n"
    with deferred_signals(), open(path, "a", encoding="utf-8") as f:
        f.write(line)
        f.flush()
        os.fsync(f.fileno())


class TrialStore:
    """One comparison's ``trials.jsonl``: the trials finished earlier, and each new one.

    Parameters
    ----------
    path
        The ``trials.jsonl`` file.
    resume
        Keep the trials already in the file (:func:`load_finished`); without it the file
        is emptied at :meth:`start`.
    derived
        Names of the files beside it that are drawn from the trials (the results, the
        report): a new comparison removes the previous one's at :meth:`start`, so that
        the folder never shows one comparison's trials with another's results.
    """

    def __init__(
        self, path: str | Path, resume: bool = False, derived: tuple[str, ...] = ()
    ) -> None:
        self.path = Path(path)
        self.resume = resume
        self.derived = derived
        self._fingerprint: str | None = None

    def start(self, config: Mapping[str, Any], first_seed: int, trials: int) -> dict[int, dict]:
        """Begin storing the trials of ``config``, seeds ``first_seed + i`` for ``i < trials``.

        Parameters
        ----------
        config
            The settings that decide a trial's outcome (JSON-ready), for the
            :func:`fingerprint` each stored trial carries under ``config``.
        first_seed
            The seed of trial 0.
        trials
            The number of trials.

        Returns
        -------
        dict[int, dict]
            The trials already finished, by trial index (none unless resuming).

        Raises
        ------
        GraphlocError
            When resuming a file that holds another comparison.
        """
        self._fingerprint = fingerprint(config)
        if self.resume:
            return load_finished(self.path, self._fingerprint, first_seed, trials)
        with deferred_signals():
            write_text(self.path, "")
            for name in self.derived:
                (self.path.parent / name).unlink(missing_ok=True)
        return {}

    def append(self, record: Mapping[str, Any]) -> None:
        """Store one finished trial's record (see :func:`append`)."""
        if self._fingerprint is None:
            raise RuntimeError("TrialStore.append before start")
        append(self.path, {**record, "config": self._fingerprint})
