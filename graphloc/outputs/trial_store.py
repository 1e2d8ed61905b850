"""The resumable trial store of a comparison: ``trials.jsonl``.

Each finished trial is appended the moment it completes, one JSON object a line, flushed
and fsynced (:func:`append`), with the :func:`fingerprint` of the configuration that ran
it. :func:`load_finished` reads back the trials of one configuration and one set of
seeds: a crash while appending leaves a last line cut short, which is dropped (that trial
runs again), and lines of another configuration are passed over. :class:`TrialStore` holds
one comparison's file and is what :func:`graphloc.comparison.compare` stores its trials in.
"""

from __future__ import annotations

import hashlib
import json
import os
import sys
from collections.abc import Collection, Mapping
from pathlib import Path
from typing import Any

from graphloc._version import __version__
from graphloc.atomic import write_text

__all__ = ["TrialStore", "append", "fingerprint", "load_finished"]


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


def _is_int(value: Any) -> bool:
    return isinstance(value, int) and not isinstance(value, bool)


def _is_record(rec: dict[str, Any]) -> bool:
    """Whether ``rec`` has the top-level keys and types of a trial record.

    Those are what :func:`graphloc.comparison.run_trial` writes.
    """
    return (
        _is_int(rec.get("trial"))
        and _is_int(rec.get("seed"))
        and _is_int(rec.get("steps"))
        and isinstance(rec.get("distance_m"), (int, float))
        and not isinstance(rec.get("distance_m"), bool)
        and isinstance(rec.get("estimators"), dict)
        and all(isinstance(b, dict) for b in rec["estimators"].values())
        and isinstance(rec.get("features"), dict)
    )


def load_finished(path: Path, fingerprint: str, seeds: set[int]) -> dict[int, dict]:
    """The trials in ``path`` that one configuration finished for the given seeds.

    The file's cut last line, if any, is mended first (see the module docstring). Lines
    that cannot be read as a trial record are skipped and counted on stderr.

    Parameters
    ----------
    path
        The ``trials.jsonl`` file; a missing one holds no trial.
    fingerprint
        The configuration's :func:`fingerprint`; records of another are passed over.
    seeds
        The seeds wanted; records of other seeds are passed over.

    Returns
    -------
    dict[int, dict]
        The records by trial index.
    """
    done: dict[int, dict] = {}
    if not path.is_file():
        return done
    dropped = int(_mend_tail(path))
    for line in path.read_text(encoding="utf-8").splitlines():
        try:
            rec = json.loads(line)
        except json.JSONDecodeError:
            dropped += 1  # a line cut by a crash: that trial simply runs again
            continue
        if not isinstance(rec, dict):
            dropped += 1
            continue
        if rec.get("config") != fingerprint:
            continue  # another configuration's trial
        if not _is_record(rec):
            dropped += 1  # valid JSON but not a trial record: treated like a cut line
            continue
        if rec["seed"] in seeds:
            done[rec["trial"]] = rec
    if dropped:
        print(
            f"graphloc: {path}: skipped {dropped} unreadable line(s) (a trial cut by a crash "
            "runs again)",
            file=sys.stderr,
        )
    return done


def append(path: Path, record: dict[str, Any]) -> None:
    """Append ``record`` to ``path`` as one JSON line, flushed and fsynced.

    Parameters
    ----------
    path
        The ``trials.jsonl`` file.
    record
        The trial's record, with its configuration's :func:`fingerprint` under ``config``.
    """
    with open(path, "a", encoding="utf-8") as f:
        f.write(json.dumps(record, allow_nan=False) + "\n")
        f.flush()
        os.fsync(f.fileno())


class TrialStore:
    """One comparison's ``trials.jsonl``: the trials finished earlier, and each new one.

    Parameters
    ----------
    path
        The ``trials.jsonl`` file.
    resume
        Keep the trials already in the file that the same configuration ran for the same
        seeds (:func:`load_finished`); without it the file is emptied at :meth:`start`.
    """

    def __init__(self, path: str | Path, resume: bool = False) -> None:
        self.path = Path(path)
        self.resume = resume
        self._fingerprint: str | None = None

    def start(self, config: Mapping[str, Any], seeds: Collection[int]) -> dict[int, dict]:
        """Begin storing the trials of ``config`` over ``seeds``.

        Parameters
        ----------
        config
            The settings that decide a trial's outcome (JSON-ready), for the
            :func:`fingerprint` each stored trial carries under ``config``.
        seeds
            The seeds of the comparison's trials.

        Returns
        -------
        dict[int, dict]
            The trials already finished, by trial index (none unless resuming).
        """
        self._fingerprint = fingerprint(config)
        if self.resume:
            return load_finished(self.path, self._fingerprint, set(seeds))
        write_text(self.path, "")
        return {}

    def append(self, record: Mapping[str, Any]) -> None:
        """Store one finished trial's record (see :func:`append`)."""
        if self._fingerprint is None:
            raise RuntimeError("TrialStore.append before start")
        append(self.path, {**record, "config": self._fingerprint})
