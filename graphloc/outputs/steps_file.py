"""``steps.jsonl``: one JSON object per step of a run, and its reader.

The first line is a header: ``schema_version`` (1), ``estimators`` (their names, in the
order of the run) and ``fields`` (each per-estimator field and its unit, from
:data:`graphloc.evaluation.step_scores.STEP_FIELDS`). Every further line is one step,
``{"index": k, "estimators": {name: {field: value}}}``
(:class:`graphloc.evaluation.step_scores.StepScores`). The run folder writes it with the
rest of the run (:func:`graphloc.outputs.run_folder.write_run_folder`).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from graphloc.errors import GraphlocError
from graphloc.evaluation.step_scores import STEP_FIELDS, StepScores

__all__ = ["STEPS_SCHEMA_VERSION", "StepsFile", "read_steps", "steps_jsonl"]

STEPS_SCHEMA_VERSION = 1


def _header(names: Sequence[str]) -> dict[str, object]:
    return {
        "schema_version": STEPS_SCHEMA_VERSION,
        "estimators": list(names),
        "fields": {"index": "step index", **STEP_FIELDS},
    }


def steps_jsonl(names: Sequence[str], steps: Sequence[StepScores]) -> str:
    """The text of ``steps.jsonl``: the header line, then one line per step.

    Parameters
    ----------
    names
        The estimators, in the run's order.
    steps
        The run's per-step scores (:func:`graphloc.evaluation.step_scores.step_scores`).
    """
    lines = [_header(names)] + [s.to_dict() for s in steps]
    return "".join(json.dumps(d, allow_nan=False, ensure_ascii=False) + "\n" for d in lines)


@dataclass(frozen=True)
class StepsFile:
    """A ``steps.jsonl`` read back: the estimators' names, the field units and the steps."""

    estimators: tuple[str, ...]
    fields: dict[str, str]
    steps: tuple[StepScores, ...]

    def series(self, estimator: str, field: str) -> list[object]:
        """One field of one estimator over the steps, in order."""
        return [getattr(s.estimators[estimator], field) for s in self.steps]


def read_steps(path: str | Path) -> StepsFile:
    """Read a run folder's ``steps.jsonl``.

    Raises
    ------
    GraphlocError
        Naming the file (and the line) when it is not a ``steps.jsonl`` of this version.
    """
    path = Path(path)
    try:
        lines = path.read_text(encoding="utf-8").splitlines()
    except OSError as err:
        raise GraphlocError(f"cannot read ({err.strerror or err})", path=path) from None
    try:
        head = json.loads(lines[0]) if lines else None
        if not isinstance(head, dict) or head.get("schema_version") != STEPS_SCHEMA_VERSION:
            raise GraphlocError(
                f"line 1: not a steps.jsonl header of schema_version {STEPS_SCHEMA_VERSION}",
                path=path,
                field="schema_version",
            )
        steps = tuple(StepScores.from_dict(json.loads(line)) for line in lines[1:])
    except (ValueError, KeyError, TypeError) as err:
        raise GraphlocError(f"not a steps.jsonl ({err})", path=path) from None
    return StepsFile(tuple(head["estimators"]), dict(head["fields"]), steps)
