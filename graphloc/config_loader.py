"""Typed TOML tables: a parsed table becomes a frozen dataclass, or an error naming the field.

:func:`section_from_table` builds any frozen dataclass (a configuration section, a map's
wall) from a parsed TOML table. Each value is converted to its field's annotation
(``float``, ``int``, ``bool``, ``str``, ``Literal[...]``, ``tuple[...]``, optional
types); what a user can get wrong is refused: unknown keys (naming the closest known
one), wrong types, NaN and infinity, magnitudes beyond :data:`MAX_MAGNITUDE`, and the
dataclass's own ranges (its ``__post_init__`` raises
:class:`~graphloc.errors.FieldError`). Every failure becomes a
:class:`~graphloc.errors.GraphlocError` naming the file and the dotted field.
:func:`config_to_dict` goes the other way, to a TOML/JSON-ready dict.
"""

from __future__ import annotations

import dataclasses
import difflib
import functools
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

from graphloc.errors import FieldError, GraphlocError, shown, toml_type

__all__ = [
    "MAX_MAGNITUDE",
    "config_to_dict",
    "section_from_table",
]

T = TypeVar("T")

#: Largest magnitude a number in a configuration file may have.
MAX_MAGNITUDE = 1e12


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(shown(a) for a in get_args(tp))
    if origin is tuple:
        return "a list"
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, field: str) -> Any:
    """Convert a TOML value to the annotated type, or raise FieldError."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return _convert(value, args[0], field)
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            close = difflib.get_close_matches(str(value), [str(a) for a in allowed], n=1)
            hint = f" (did you mean {shown(close[0])}?)" if close else ""
            raise FieldError(field, f"must be {_type_name(tp)}, got {shown(value)}{hint}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise FieldError(field, f"must be a list, got {toml_type(value)} {shown(value)}")
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{field}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise FieldError(field, f"must have {len(args)} elements, got {len(value)}")
        return tuple(
            _convert(v, a, f"{field}[{i}]")
            for i, (v, a) in enumerate(zip(value, args, strict=True))
        )
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FieldError(field, f"must be a number, got {toml_type(value)} {shown(value)}")
        if not math.isfinite(value):
            raise FieldError(field, f"must be finite, got {value}")
        if abs(value) > MAX_MAGNITUDE:
            # Squared into covariances, larger numbers overflow: no setting needs them.
            raise FieldError(field, f"must be at most {MAX_MAGNITUDE:g} in magnitude, got {value}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FieldError(field, f"must be an integer, got {toml_type(value)} {shown(value)}")
        if not -(2**63) <= value < 2**63:  # TOML's integers are 64-bit; the parser's are not
            raise FieldError(field, f"must be a 64-bit integer, got {shown(value)}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise FieldError(field, f"must be true or false, got {shown(value)}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise FieldError(field, f"must be a string, got {toml_type(value)} {shown(value)}")
        return value
    raise TypeError(f"unsupported config type {tp!r} for {field}")  # a bug, not user input


@functools.cache
def _fields_of(cls: type) -> tuple[dict[str, Any], list[str]]:
    """A dataclass's resolved annotations and its init fields (a map has thousands of walls)."""
    return get_type_hints(cls), [f.name for f in dataclasses.fields(cls) if f.init]


def section_from_table(cls: type[T], table: Any, *, path: str | Path, section: str) -> T:
    """Build config section ``cls`` from a TOML table, with defaults for missing keys.

    Parameters
    ----------
    cls
        A frozen config dataclass.
    table
        The parsed TOML table (a ``dict``), or ``None`` for all defaults.
    path
        The file the table came from, for error messages.
    section
        The table's name in the file (``"sonar"``), prefixed to field names in errors.

    Raises
    ------
    GraphlocError
        On an unknown key, a wrong type, a non-finite number or an out-of-range value.
    """
    table = {} if table is None else table
    prefix = f"{section}." if section else ""
    if not isinstance(table, Mapping):
        raise GraphlocError(
            f"must be a table, got {toml_type(table)} {shown(table)}",
            path=path,
            field=section or None,
        )
    hints, known = _fields_of(cls)
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise GraphlocError(f"unknown key{hint}", path=path, field=f"{prefix}{key}")
        try:
            kwargs[key] = _convert(value, hints[key], key)
        except FieldError as err:
            raise GraphlocError(err.message, path=path, field=f"{prefix}{err.field}") from None
    try:
        return cls(**kwargs)
    except FieldError as err:
        raise GraphlocError(err.message, path=path, field=f"{prefix}{err.field}") from None


def config_to_dict(section: Any) -> dict[str, Any]:
    """A config dataclass as a plain dict (TOML/JSON-ready: tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        return v

    return {f.name: plain(getattr(section, f.name)) for f in dataclasses.fields(section)}
