"""The tables of a run log: ``pings.csv``, ``odometry.csv`` and ``truth.tum``, read and written.

Each CSV file has a header row of column names that carry their unit (``time_s``,
``bearing_rad``, ``range_m``); the unit of each quantity must be the one the manifest
(``log.toml``'s ``[units]``) declares, and values in other units of the manifest's choice
(``deg``, ``mm``) are converted to radians and metres here, at the edge. Every failure is
a :class:`~graphloc.errors.GraphlocError` naming the file, the line (``line 7``, counted
from 1 with the header as line 1) and the column.

Floats are written with ``repr`` (the shortest text that reads back to the same double), so
a log written and read again holds the same numbers bit for bit.

**Exact headings in TUM.** A TUM line stores a heading as the quaternion
``qz = sin(θ/2), qw = cos(θ/2)``, and ``2 atan2(qz, qw)`` need not give back the very same
double ``θ``. :func:`format_truth` moves ``qz`` and ``qw`` by a few units in the last place
(the quaternion stays unit to 1e-16) until it does, so the file is plain TUM for ``evo``
and still carries the truth exactly (every heading but those below about 1e-300 rad, whose
half is subnormal).
"""

from __future__ import annotations

import csv
import math
from collections.abc import Iterable, Iterator, Sequence
from pathlib import Path

import numpy as np

from factors import wrap_angle
from graphloc.errors import GraphlocError

__all__ = [
    "ANGLE_UNITS",
    "LENGTH_UNITS",
    "TIME_UNITS",
    "Table",
    "format_csv",
    "format_truth",
    "read_csv_table",
    "read_truth",
    "tum_rows",
]

#: Units a manifest may declare, and the factor to the internal unit (s, m, rad).
TIME_UNITS = {"s": 1.0, "ms": 1e-3, "us": 1e-6, "ns": 1e-9}
LENGTH_UNITS = {"m": 1.0, "cm": 1e-2, "mm": 1e-3}
ANGLE_UNITS = {"rad": 1.0, "deg": math.pi / 180.0}
_KNOWN_SUFFIXES = {**TIME_UNITS, **LENGTH_UNITS, **ANGLE_UNITS}

#: Units in the last place that :func:`format_truth` may move ``qz`` and ``qw``.
_ULP_SEARCH = 16


class Table:
    """Parsed columns of one CSV file, by the column's base name (``range`` for ``range_m``).

    Attributes
    ----------
    path
        The file.
    columns
        Each requested column as a float64 array, converted to s, m or rad.
    text
        Each requested text column as a list of strings.
    lines
        ``(n,)`` the file line of each row (for error messages).
    """

    def __init__(
        self,
        path: Path,
        columns: dict[str, np.ndarray],
        text: dict[str, list[str]],
        lines: np.ndarray,
    ) -> None:
        self.path = path
        self.columns = columns
        self.text = text
        self.lines = lines

    def __len__(self) -> int:
        return int(self.lines.shape[0])

    def fail(self, row: int, column: str, message: str) -> GraphlocError:
        """The error for row ``row`` (0-based) of column ``column``."""
        return GraphlocError(message, path=self.path, field=f"line {self.lines[row]}: {column}")


def _header_index(
    path: Path,
    header: Sequence[str],
    numeric: dict[str, tuple[str, dict[str, float], str] | None],
    text: Sequence[str],
    required: Iterable[str],
) -> tuple[dict[str, tuple[int, float, str]], dict[str, int]]:
    """Where each wanted column is, its unit factor and its full name; unit checks."""
    names = [h.strip() for h in header]
    found: dict[str, tuple[int, float, str]] = {}
    for base, spec in numeric.items():
        for i, name in enumerate(names):
            stem, _, unit = name.rpartition("_")
            if spec is None:
                if name == base:
                    found[base] = (i, 1.0, name)
                continue
            kind, units, declared = spec
            if stem == base and unit in _KNOWN_SUFFIXES:
                if unit != declared:
                    raise GraphlocError(
                        f"the column is in {unit} but log.toml declares units.{kind} = "
                        f"{declared!r}",
                        path=path,
                        field=f"line 1: {name}",
                    )
                found[base] = (i, units[unit], name)
    where_text = {t: names.index(t) for t in text if t in names}
    for base in required:
        if base in found or base in where_text:
            continue
        spec = numeric.get(base)
        want = base if spec is None else f"{base}_{spec[2]}"
        raise GraphlocError(
            f"missing column (the header has: {', '.join(names) or 'nothing'})",
            path=path,
            field=f"line 1: {want}",
        )
    return found, where_text


def read_csv_table(
    path: Path,
    numeric: dict[str, tuple[str, dict[str, float], str] | None],
    *,
    text: Sequence[str] = (),
    required: Iterable[str],
    allow_inf: Sequence[str] = (),
) -> Table:
    """Read a CSV file with a header row into float columns (and a few text columns).

    Parameters
    ----------
    path
        The file.
    numeric
        Per wanted numeric column, by base name: ``(quantity, units, declared unit)``
        (the column is ``<base>_<unit>`` and its unit must be the declared one), or
        ``None`` for a unitless column named ``<base>``.
    text
        Text columns to keep as strings.
    required
        Base names that must be present.
    allow_inf
        Columns where ``inf`` (and ``-inf``) may appear; NaN is refused everywhere.

    Raises
    ------
    GraphlocError
        A missing file or column, a unit that is not the manifest's, a row of the wrong
        length, a value that is not a number, NaN, or infinity outside ``allow_inf``.
    """
    try:
        with path.open(newline="", encoding="utf-8") as fh:
            rows = list(csv.reader(fh))
    except FileNotFoundError:
        raise GraphlocError("missing from the run log", path=path) from None
    except (OSError, UnicodeDecodeError, csv.Error) as err:
        raise GraphlocError(f"cannot read the file ({err})", path=path) from None
    if not rows:
        raise GraphlocError("empty file: the first line is the header", path=path, field="line 1")
    found, where_text = _header_index(path, rows[0], numeric, text, required)
    width = len(rows[0])
    body = [(n, r) for n, r in enumerate(rows[1:], start=2) if r and any(c.strip() for c in r)]
    for n, r in body:
        if len(r) != width:
            raise GraphlocError(
                f"has {len(r)} fields, the header {width}", path=path, field=f"line {n}"
            )
    lines = np.array([n for n, _ in body], dtype=np.int64)
    columns: dict[str, np.ndarray] = {}
    for base, (i, factor, name) in found.items():
        cells = [r[i] for _, r in body]
        try:
            values = np.array(cells, dtype=float)
        except ValueError:
            values = np.empty(len(cells))
            for k, c in enumerate(cells):
                try:
                    values[k] = float(c)
                except ValueError:
                    raise GraphlocError(
                        f"not a number: {c!r}", path=path, field=f"line {lines[k]}: {name}"
                    ) from None
        bad = np.isnan(values) | (np.isinf(values) if base not in allow_inf else False)
        if bad.any():
            k = int(np.flatnonzero(bad)[0])
            what = "NaN" if math.isnan(values[k]) else "infinite"
            raise GraphlocError(
                f"{what} value {cells[k].strip()!r}", path=path, field=f"line {lines[k]}: {name}"
            )
        columns[base] = values if factor == 1.0 else values * factor
    strings = {t: [r[i].strip() for _, r in body] for t, i in where_text.items()}
    return Table(path, columns, strings, lines)


def format_csv(header: Sequence[str], columns: Sequence[Sequence[object]]) -> str:
    """CSV text: the header, then one row per index of the columns (floats by ``repr``)."""
    out = [",".join(header)]
    for row in zip(*columns, strict=True):
        out.append(",".join(repr(v) if isinstance(v, float) else str(v) for v in row))
    return "\n".join(out) + "\n"


def _exact_quaternion(theta: float) -> tuple[float, float]:
    """``(qz, qw)`` of a heading, nudged so that ``wrap(2 atan2(qz, qw))`` is ``θ`` exactly."""
    qz, qw = math.sin(0.5 * theta), math.cos(0.5 * theta)
    if float(wrap_angle(2.0 * math.atan2(qz, qw))) == theta:
        return qz, qw
    for k in range(1, _ULP_SEARCH + 1):
        for dz, dw in ((k, 0), (-k, 0), (0, k), (0, -k), (k, k), (-k, -k), (k, -k), (-k, k)):
            z = qz + dz * math.ulp(qz)
            w = qw + dw * math.ulp(qw)
            if float(wrap_angle(2.0 * math.atan2(z, w))) == theta:
                return z, w
    return qz, qw  # not reached for wrapped headings; the nearest quaternion otherwise


def format_truth(times_s: np.ndarray, poses_world: np.ndarray) -> str:
    """TUM text of the true poses at full precision (``t x y z qx qy qz qw``, z = 0).

    Parameters
    ----------
    times_s
        ``(n,)`` seconds.
    poses_world
        ``(n, 3)`` ``[x_m, y_m, θ_rad]``, world frame; θ in ``(−π, π]``.
    """
    lines = ["# t x y z qx qy qz qw  (graphloc run log: truth, world frame)"]
    for t, (x, y, th) in zip(times_s.tolist(), np.asarray(poses_world).tolist(), strict=True):
        qz, qw = _exact_quaternion(float(wrap_angle(th)))
        lines.append(f"{t!r} {x!r} {y!r} 0.0 0.0 0.0 {qz!r} {qw!r}")
    return "\n".join(lines) + "\n"


def tum_rows(text: str, path: Path, *, commas: bool = False) -> Iterator[tuple[int, list[float]]]:
    """The data lines of a TUM file: ``(line number, [t, x, y, z, qx, qy, qz, qw])``.

    Blank lines and ``#`` comments are skipped; ``commas`` also takes ``,`` as a separator.

    Raises
    ------
    GraphlocError
        A line that is not 8 finite numbers, naming the file and the line.
    """
    for number, line in enumerate(text.splitlines(), start=1):
        body = line.split("#", 1)[0].strip()
        if not body:
            continue
        try:
            values = [float(v) for v in (body.replace(",", " ") if commas else body).split()]
        except ValueError:
            raise GraphlocError(
                "not a number in a TUM line", path=path, field=f"line {number}"
            ) from None
        if len(values) != 8:
            raise GraphlocError(
                f"expected 8 values 't x y z qx qy qz qw', got {len(values)}",
                path=path,
                field=f"line {number}",
            )
        if not all(math.isfinite(v) for v in values):
            raise GraphlocError("NaN or infinity in a TUM line", path=path, field=f"line {number}")
        yield number, values


def read_truth(path: Path, time_factor: float = 1.0) -> tuple[np.ndarray, np.ndarray]:
    """Read ``truth.tum``: ``(n,)`` times (s) and ``(n, 3)`` poses ``[x_m, y_m, θ_rad]``.

    Raises
    ------
    GraphlocError
        A line that is not 8 finite numbers, or times that go backwards (naming the line).
    """
    try:
        text = path.read_text(encoding="utf-8")
    except (OSError, UnicodeDecodeError) as err:
        raise GraphlocError(f"cannot read the file ({err})", path=path) from None
    times: list[float] = []
    poses: list[tuple[float, float, float]] = []
    for number, values in tum_rows(text, path):
        t = values[0] * time_factor
        if times and t < times[-1]:
            raise GraphlocError(
                f"time goes backwards ({values[0]!r} after a later one)",
                path=path,
                field=f"line {number}: t",
            )
        times.append(t)
        qz, qw = values[6], values[7]
        poses.append((values[1], values[2], float(wrap_angle(2.0 * math.atan2(qz, qw)))))
    if not times:
        raise GraphlocError("holds no pose", path=path)
    return np.asarray(times), np.asarray(poses, dtype=float).reshape(-1, 3)
