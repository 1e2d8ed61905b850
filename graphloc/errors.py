"""The one exception type for errors a user can cause.

Every bad map, bad scenario, missing file or impossible setting raises
:class:`GraphlocError` with the file and the field named, so the CLI can print a single
line and exit with status 2.
"""

from __future__ import annotations

from pathlib import Path

__all__ = ["FieldError", "GraphlocError"]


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
