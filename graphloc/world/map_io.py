"""The map file format: reading, checking and writing a line map as TOML.

A map file (DESIGN §5) holds an optional ``name`` (default: the file's stem) and one
``[[walls]]`` table per wall segment::

    name = "corridor"

    [[walls]]
    start = [0.0, 0.0]      # [x_m, y_m], world frame
    end = [10.0, 0.0]
    reflectivity = 0.9      # optional, in (0, 1]
    sigma_rho_m = 0.05      # optional: how well this wall's line is known (see below)
    sigma_alpha_deg = 1.0

**How well the map is known.** The top-level ``sigma_rho_m`` and ``sigma_alpha_deg`` give
the standard deviations of every wall line's ``ρ`` (metres) and ``α`` (degrees); a wall's own
keys override them. They are the prior of the estimators that refine the map
(``*_refine``; ``estimators.map_sigma_*`` overrides the file); the known-map estimators
ignore them. ``sigma_rho_m`` in ``[1e-06, 100]``, ``sigma_alpha_deg`` in ``[1e-06, 90]``.
A refined map marks a wall that was never seen with ``seen = false``.

A map that knows its walls only approximately (one imported from an occupancy grid) may
say how well at the top level: ``sigma_rho_m`` and ``sigma_alpha_deg``, both ``>= 0`` and
both zero or both positive (the standard deviations of a wall line's ``ρ`` and ``α``).
:func:`load_map` checks them; :func:`load_map_uncertainty` reads them.

:func:`load_map` checks what a user can get wrong (unknown keys, missing or mistyped
endpoints, NaN, zero-length or duplicate walls, no walls) and raises
:class:`~graphloc.errors.GraphlocError` naming the file and the field; the geometry is
:class:`graphloc.world.linemap.LineMap`. :func:`map_to_toml` writes the same format back, at
full float precision, and :func:`read_toml` is the TOML reader scenario files share.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import stat
import tomllib
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from graphloc.config import MAX_COORD_M
from graphloc.config_loader import section_from_table
from graphloc.errors import FieldError, GraphlocError, shown

if TYPE_CHECKING:
    from graphloc.world.linemap import LineMap

__all__ = [
    "MAX_FILE_BYTES",
    "WallSpec",
    "file_kind",
    "load_map",
    "load_map_uncertainty",
    "map_to_toml",
    "read_toml",
]

_MIN_WALL_M = 1e-6  # shorter walls are an input error
_MAP_KEYS = ("name", "sigma_rho_m", "sigma_alpha_deg", "walls")
_SIGMA_RANGES = {"sigma_rho_m": (1e-6, 100.0), "sigma_alpha_deg": (1e-6, 90.0)}


def read_toml(path: str | Path, *, field: str | None = None) -> dict[str, Any]:
    """Read a TOML file, turning a missing file or a syntax error into GraphlocError.

    Parameters
    ----------
    path
        The file to read.
    field
        Field to name if the file is missing (the key that pointed at it, e.g. ``map``).

    Returns
    -------
    dict
        The parsed document.

    Raises
    ------
    GraphlocError
        If the file does not exist, cannot be read, or is not valid TOML (the message
        carries the line and column).
    """
    path = Path(path)
    if "\x00" in str(path):
        raise GraphlocError(
            "a file name cannot hold a NUL character", path=_printable(path), field=field
        )
    _check_regular_file(path, field)
    try:
        raw = path.read_bytes()
    except FileNotFoundError:
        raise GraphlocError("file not found", path=path, field=field) from None
    except OSError as err:
        raise GraphlocError(f"cannot read file ({err.strerror})", path=path, field=field) from None
    try:
        return tomllib.loads(raw.decode("utf-8"))
    except UnicodeDecodeError as err:
        raise GraphlocError(f"not UTF-8 text ({err.reason})", path=path) from None
    except tomllib.TOMLDecodeError as err:
        raise GraphlocError(f"invalid TOML: {err}", path=path) from None
    except RecursionError:  # the parser recurses once per level of nested arrays or tables
        raise GraphlocError("invalid TOML: arrays or tables nested too deeply", path=path) from None


#: Largest TOML file graphloc reads (a 100,000-wall map is about 6 MB).
MAX_FILE_BYTES = 256 * 1024 * 1024


def _printable(path: Path) -> str:
    return str(path).replace("\x00", "\\0")


def file_kind(path: Path) -> str | None:
    """What ``path`` is when it is not a regular file to read (``None`` when it is one).

    ``"not found"``, ``"a folder"``, ``"a named pipe (FIFO)"``, ``"a character device"``
    (``/dev/null``), ``"a block device"``, ``"a socket"``, or ``"unreadable (reason)"``;
    a file larger than :data:`MAX_FILE_BYTES` is ``"too large (n bytes)"``.
    """
    try:
        st = path.stat()
    except FileNotFoundError:
        return "not found"
    except OSError as err:
        return f"unreadable ({err.strerror})"
    kinds = (
        (stat.S_ISDIR, "a folder"),
        (stat.S_ISFIFO, "a named pipe (FIFO)"),
        (stat.S_ISCHR, "a character device"),
        (stat.S_ISBLK, "a block device"),
        (stat.S_ISSOCK, "a socket"),
    )
    for test, kind in kinds:
        if test(st.st_mode):
            return kind
    if st.st_size > MAX_FILE_BYTES:
        return f"too large ({st.st_size:,} bytes, at most {MAX_FILE_BYTES:,})"
    return None


def _check_regular_file(path: Path, field: str | None) -> None:
    """Refuse what is not a regular file, saying what it is (a FIFO would block the read)."""
    kind = file_kind(path)
    if kind == "not found":
        raise GraphlocError("file not found", path=path, field=field)
    if kind is not None:
        raise GraphlocError(
            kind if kind.startswith(("unreadable", "too large")) else f"is {kind}, not a file",
            path=path,
            field=field,
        )


@dataclasses.dataclass(frozen=True)
class WallSpec:
    """One ``[[walls]]`` table of a map file, as written (validated on construction).

    Attributes
    ----------
    start, end
        Segment endpoints ``[x_m, y_m]`` in the world frame (required), each coordinate in
        ``[-1e6, 1e6]`` metres.
    reflectivity
        Reflection coefficient Cr in (0, 1]; omitted: the sonar's default applies.
    sigma_rho_m, sigma_alpha_deg
        How well the wall's line is known (overriding the file's top-level values);
        ``sigma_rho_m`` in ``[1e-06, 100]``, ``sigma_alpha_deg`` in ``[1e-06, 90]``.
    seen
        ``false`` in a refined map: the wall was never seen (informational).
    """

    start: tuple[float, float] | None = None
    end: tuple[float, float] | None = None
    reflectivity: float | None = None
    sigma_rho_m: float | None = None
    sigma_alpha_deg: float | None = None
    seen: bool | None = None

    def __post_init__(self) -> None:
        if self.start is None:
            raise FieldError("start", "missing (give [x, y] in metres)")
        if self.end is None:
            raise FieldError("end", "missing (give [x, y] in metres)")
        for name in ("start", "end"):
            for k, v in enumerate(getattr(self, name)):
                if not -MAX_COORD_M <= v <= MAX_COORD_M:
                    raise FieldError(
                        f"{name}[{k}]", f"must lie in [{-MAX_COORD_M:g}, {MAX_COORD_M:g}], got {v}"
                    )
        if math.hypot(self.end[0] - self.start[0], self.end[1] - self.start[1]) < _MIN_WALL_M:
            raise FieldError("end", f"zero-length wall (end equals start {list(self.start)})")
        if self.reflectivity is not None and not 0.0 < self.reflectivity <= 1.0:
            raise FieldError("reflectivity", f"must lie in (0, 1], got {self.reflectivity}")
        for name, (lo, hi) in _SIGMA_RANGES.items():
            value = getattr(self, name)
            if value is not None and not lo <= value <= hi:
                raise FieldError(name, f"must lie in [{lo:g}, {hi:g}], got {shown(value)}")


def load_map(path: str | Path) -> LineMap:
    """Load a map from its TOML file (DESIGN §5: ``name`` and ``[[walls]]`` tables).

    Parameters
    ----------
    path
        The map file.

    Returns
    -------
    LineMap
        The validated map.

    Raises
    ------
    GraphlocError
        Naming the file and the field: missing file, bad TOML, an unknown key (with the
        closest known one), a missing ``start``/``end``, a wrong type, NaN or infinity, a
        zero-length or duplicate wall, no walls, a reflectivity outside (0, 1].
    """
    # Imported here: graphloc.world.linemap re-exports this module's names at its top.
    from graphloc.world.linemap import LineMap

    path = Path(path)
    doc = read_toml(path)
    for key in doc:
        if key not in _MAP_KEYS:
            close = difflib.get_close_matches(key, _MAP_KEYS, n=1, cutoff=0.5)
            known = ", ".join(_MAP_KEYS)
            hint = f" (did you mean {close[0]!r}?)" if close else f" (known: {known})"
            raise GraphlocError(f"unknown key{hint}", path=path, field=key)
    name = doc.get("name", path.stem)
    if not isinstance(name, str) or not name.strip():
        raise GraphlocError(
            f"must be a non-empty string, got {shown(name)}", path=path, field="name"
        )
    top_sigma = _top_sigmas(doc, path)
    if "walls" not in doc:
        raise GraphlocError("missing (add [[walls]] tables)", path=path, field="walls")
    walls = doc["walls"]
    if not isinstance(walls, list) or not all(isinstance(w, dict) for w in walls):
        raise GraphlocError("must be an array of tables ([[walls]])", path=path, field="walls")
    if not walls:
        raise GraphlocError("the map has no walls", path=path, field="walls")
    specs = [
        section_from_table(WallSpec, w, path=path, section=f"walls[{i}]")
        for i, w in enumerate(walls)
    ]
    seen: dict[tuple[float, ...], int] = {}
    for i, s in enumerate(specs):
        # Duplicate in either direction; rounding to well below the join tolerance.
        a, b = tuple(round(v, 7) for v in s.start), tuple(round(v, 7) for v in s.end)
        key = a + b if a <= b else b + a
        if key in seen:
            raise GraphlocError(
                f"duplicates walls[{seen[key]}] ({list(s.start)} to {list(s.end)})",
                path=path,
                field=f"walls[{i}]",
            )
        seen[key] = i
    return LineMap.from_segments(
        name,
        [(s.start, s.end) for s in specs],
        reflectivity=[s.reflectivity for s in specs],
        line_sigma=_line_sigmas(specs, top_sigma),
    )


def _top_sigmas(doc: dict[str, Any], path: Path) -> dict[str, float]:
    """The file's top-level ``sigma_rho_m`` / ``sigma_alpha_deg``, range-checked."""
    out = {}
    for name, (lo, hi) in _SIGMA_RANGES.items():
        if name not in doc:
            continue
        v = doc[name]
        if isinstance(v, bool) or not isinstance(v, int | float) or not lo <= v <= hi:
            raise GraphlocError(
                f"must be a number in [{lo:g}, {hi:g}], got {shown(v)}", path=path, field=name
            )
        out[name] = float(v)
    return out


def _line_sigmas(specs: list[WallSpec], top: dict[str, float]) -> np.ndarray | None:
    """``(n, 2)`` ``[σ_α_rad, σ_ρ_m]`` per wall (NaN: not stated), ``None`` if none stated."""
    rows = []
    for s in specs:
        rho = s.sigma_rho_m if s.sigma_rho_m is not None else top.get("sigma_rho_m")
        deg = s.sigma_alpha_deg if s.sigma_alpha_deg is not None else top.get("sigma_alpha_deg")
        rows.append(
            [math.nan if deg is None else math.radians(deg), math.nan if rho is None else rho]
        )
    out = np.array(rows, dtype=float).reshape(-1, 2)
    return None if np.isnan(out).all() else out


def load_map_uncertainty(path: str | Path) -> tuple[float, float]:
    """How well a map file knows its walls overall: ``(sigma_rho_m, sigma_alpha_deg)``.

    The file's top-level values (each wall may override them); ``(0.0, 0.0)`` where the
    file states none (exact walls).

    Raises
    ------
    GraphlocError
        For a value out of its range, naming the file and the key.
    """
    path = Path(path)
    top = _top_sigmas(read_toml(path), path)
    return top.get("sigma_rho_m", 0.0), top.get("sigma_alpha_deg", 0.0)


def map_to_toml(world_map: LineMap, *, seen: np.ndarray | None = None) -> str:
    """The map as TOML text in the format :func:`load_map` reads (full float precision).

    Each wall's ``sigma_rho_m`` / ``sigma_alpha_deg`` are written where
    ``world_map.line_sigma`` states them; with ``seen`` (``(n,)`` bool), each wall never
    seen gets ``seen = false``.
    """
    out = [f"name = {_toml_str(world_map.name)}", ""]
    sig = world_map.line_sigma
    for k, w in enumerate(world_map.walls):
        out.append("[[walls]]")
        out.append(f"start = [{float(w.start[0])!r}, {float(w.start[1])!r}]")
        out.append(f"end = [{float(w.end[0])!r}, {float(w.end[1])!r}]")
        if w.reflectivity is not None:
            out.append(f"reflectivity = {float(w.reflectivity)!r}")
        if sig is not None and np.isfinite(sig[k, 1]):
            out.append(f"sigma_rho_m = {float(sig[k, 1])!r}")
        if sig is not None and np.isfinite(sig[k, 0]):
            out.append(f"sigma_alpha_deg = {math.degrees(float(sig[k, 0]))!r}")
        if seen is not None and not seen[k]:
            out.append("seen = false")
        out.append("")
    return "\n".join(out)


def _toml_str(s: str) -> str:
    escaped = s.replace("\\", "\\\\").replace('"', '\\"').replace("\n", "\\n")
    return f'"{escaped}"'
