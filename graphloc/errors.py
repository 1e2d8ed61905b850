"""The one exception type for errors a user can cause.

Every bad map, bad scenario, missing file or impossible setting raises
:class:`GraphlocError` with the file and the field named, so the CLI can print a single
line and exit with status 2.
"""

from __future__ import annotations

import datetime
import json
import math
from pathlib import Path
from typing import Any

__all__ = ["FieldError", "GraphlocError", "shown", "toml_type"]


class GraphlocError(Exception):
    """A user-facing error naming the file and the field at fault.

    Parameters
    ----------
    message
        What is wrong, in one line.
    path
        The file at fault, if any.
    field
        The field at fault, dotted (``sonar.beam_width_deg``, ``walls[3].end``), if any.
    """

    def __init__(self, message: str, *, path: str | Path | None = None, field: str | None = None):
        self.message = message
        self.path = None if path is None else Path(path)
        self.field = field
        super().__init__(str(self))

    def __str__(self) -> str:
        where = []
        if self.path is not None:
            where.append(str(self.path))
        if self.field:
            where.append(self.field)
        return ": ".join([*where, self.message])


class FieldError(ValueError):
    """Raised by a config section's validation; the loader adds the file.

    Parameters
    ----------
    field
        The field's name inside its section.
    message
        What is wrong with its value.
    """

    def __init__(self, field: str, message: str):
        self.field = field
        self.message = message
        super().__init__(f"{field}: {message}")


def shown(value: Any) -> str:
    """A value as a user writes it in a TOML file, for error messages (no Python reprs).

    Strings in double quotes with JSON escapes (control characters visible), booleans
    ``true``/``false``, dates and times in ISO 8601, ``nan`` and ``inf``, lists ``[...]``
    and tables ``{key = value}``; long text is cut at 60 characters.
    """
    if isinstance(value, bool):
        return "true" if value else "false"
    if isinstance(value, str):
        text = json.dumps(value, ensure_ascii=False)
        return text if len(text) <= 60 else text[:56] + '..."'
    if isinstance(value, float) and not math.isfinite(value):
        return "nan" if math.isnan(value) else ("inf" if value > 0 else "-inf")
    if isinstance(value, int | float):
        text = str(value)
        return text if len(text) <= 60 else f"{value:.6g}"
    if isinstance(value, datetime.date | datetime.time):
        return value.isoformat()
    if isinstance(value, list | tuple):
        text = "[" + ", ".join(shown(v) for v in value[:8]) + (", ...]" if len(value) > 8 else "]")
        return text
    if isinstance(value, dict):
        items = [f"{k} = {shown(v)}" for k, v in list(value.items())[:8]]
        return "{" + ", ".join(items) + (", ...}" if len(value) > 8 else "}")
    return str(value)


def toml_type(value: Any) -> str:
    """The TOML name of a parsed value's type (``string``, ``integer``, ``array``, ...)."""
    for tp, name in (
        (bool, "boolean"),
        (str, "string"),
        (int, "integer"),
        (float, "float"),
        (list, "array"),
        (tuple, "array"),
        (dict, "table"),
        (datetime.datetime, "date-time"),
        (datetime.date, "date"),
        (datetime.time, "time"),
    ):
        if isinstance(value, tp):
            return name
    return type(value).__name__
