r"""The benchmark's result as data: the machine, every measured row, the table, the targets.

:func:`graphloc.bench.run_benchmark` returns a :class:`BenchResult`. ``bench.json`` is its
:meth:`BenchResult.to_dict` (with ``schema_version``), and the text and Markdown tables of
:mod:`graphloc.bench.report` are rendered from the same object: what is printed is what
is written.

A row of ours and its floor (the same graphs in GTSAM alone) share a size; ``ratio`` is
ours / floor, the cost the Python layer adds, which unlike the absolute times means the
same on any machine.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Any

__all__ = [
    "SCHEMA_VERSION",
    "BenchResult",
    "LoadAverage",
    "MachineInfo",
    "RowMeasurement",
    "TableLine",
    "TargetCheck",
    "find_row",
]

#: Version of the ``bench.json`` layout (:meth:`BenchResult.to_dict`).
SCHEMA_VERSION = 1


@dataclass(frozen=True)
class LoadAverage:
    """The machine's 1-minute load average at the start and at most during the run.

    A 1-minute average: the benchmark's own row process counts toward it (up to 1).
    """

    start: float
    max_during: float

    def to_dict(self) -> dict[str, float]:
        """``{"start", "max_during"}``."""
        return {"start": self.start, "max_during": self.max_during}


@dataclass(frozen=True)
class MachineInfo:
    """The machine and versions a benchmark ran on, and which per-step path it used.

    Attributes
    ----------
    cpu, cores
        CPU model name (``"unknown"`` where not reported) and logical core count.
    python, gtsam, numpy
        Versions.
    per_step_path
        ``"compiled"`` or ``"python references"`` (:mod:`graphloc.native`).
    load_average
        ``None`` where the system does not report it.
    """

    cpu: str
    cores: int | None
    python: str
    gtsam: str
    numpy: str
    per_step_path: str
    load_average: LoadAverage | None = None

    def to_dict(self) -> dict[str, Any]:
        """The fields as JSON values; ``load_average`` only where measured."""
        out: dict[str, Any] = {
            "cpu": self.cpu,
            "cores": self.cores,
            "python": self.python,
            "gtsam": self.gtsam,
            "numpy": self.numpy,
            "per_step_path": self.per_step_path,
        }
        if self.load_average is not None:
            out["load_average"] = self.load_average.to_dict()
        return out


@dataclass(frozen=True)
class RowMeasurement:
    """One row as its process measured it: ``figures`` by name, or the ``error`` it died of.

    Figures end in their unit (``median_ms``, ``solve_s``, ``floor_us``, ``rss_mb``).
    """

    row: str
    size: int
    repeats: int
    figures: Mapping[str, float] = field(default_factory=dict)
    error: str | None = None

    def __getitem__(self, name: str) -> float:
        return self.figures[name]

    def to_dict(self) -> dict[str, Any]:
        """``row``, ``size``, ``repeats`` and the figures (or ``error``), flat."""
        out: dict[str, Any] = {"row": self.row, "size": self.size, "repeats": self.repeats}
        out |= self.figures
        if self.error is not None:
            out["error"] = self.error
        return out


def find_row(
    raw: tuple[RowMeasurement, ...], row: str, size: int | None = None
) -> RowMeasurement | None:
    """The first successful measurement of ``row`` (of ``size``, if given), or ``None``."""
    for r in raw:
        if r.row == row and (size is None or r.size == size) and r.error is None:
            return r
    return None


#: The keys each kind of table line writes to ``bench.json``, after ``what`` and ``size``.
_KEYS: dict[str, tuple[str, ...]] = {
    "sonar": ("unit", "median", "p99"),
    "global": ("unit", "median", "p99"),
    "linearize": ("unit", "median", "stacked", "floor"),
    "run": ("unit", "median"),
    "breakdown": ("unit", "median", "parts"),
    "batch": ("unit", "median", "pass_s", "floor"),
    "online": (
        "unit",
        "median",
        "p99",
        "first10",
        "last10",
        "growth",
        "floor",
        "floor_last10",
        "floor_rss_mb",
    ),
}


@dataclass(frozen=True)
class TableLine:
    """One line of the table: a row of ours, its figures, its floor's, and the ratio.

    Attributes
    ----------
    what, size
        Row name and size (steps, calls; 0 where a row has none).
    kind
        ``"sonar"``, ``"linearize"``, ``"run"``, ``"breakdown"``, ``"batch"``,
        ``"online"``, ``"global"`` (a global-localization row) or ``"error"``: which
        figures the line carries.
    unit
        Unit of ``median`` and the per-step figures (``"ms/step"``, ``"s"``, ...).
    median, p99, first10, last10, growth
        The row's figures in ``unit`` (``growth``: last 10 % / first 10 %).
    floor, floor_last10, floor_rss_mb
        The floor's median (and last 10 %) in ``unit``, and its peak RSS, MB.
    stacked
        Linearize: the stacked custom factor, µs per measurement.
    pass_s
        Batch: the causal pass before the solve, s.
    parts
        Breakdown: median ms per step of each part.
    rss_mb
        Peak resident memory of the row's process, MB.
    error
        The row's failure, for ``kind == "error"``.
    """

    what: str
    size: int
    kind: str
    unit: str = ""
    median: float | None = None
    p99: float | None = None
    first10: float | None = None
    last10: float | None = None
    growth: float | None = None
    floor: float | None = None
    floor_last10: float | None = None
    floor_rss_mb: float | None = None
    stacked: float | None = None
    pass_s: float | None = None
    parts: Mapping[str, float] | None = None
    rss_mb: float | None = None
    error: str | None = None

    @property
    def ratio(self) -> float | None:
        """Ours / floor (``None`` without a floor)."""
        if self.median is None or not self.floor:
            return None
        return self.median / self.floor

    def to_dict(self) -> dict[str, Any]:
        """The line as ``bench.json`` holds it: the keys of its kind, then ``ratio``."""
        if self.kind == "error":
            return {"what": self.what, "size": self.size, "error": self.error}
        out: dict[str, Any] = {"what": self.what, "size": self.size, "rss_mb": self.rss_mb}
        for key in _KEYS[self.kind]:
            value = getattr(self, key)
            out[key] = dict(value) if key == "parts" else value
        out["ratio"] = self.ratio
        return out


@dataclass(frozen=True)
class TargetCheck:
    """One target: its limit, the measured value(s) as text, and whether it is met.

    ``ok`` is ``None`` where the plan did not measure what the target needs.
    """

    target: str
    limit: str
    value: str
    ok: bool | None

    def to_dict(self) -> dict[str, Any]:
        """``{"target", "limit", "value", "ok"}``."""
        return {"target": self.target, "limit": self.limit, "value": self.value, "ok": self.ok}


@dataclass(frozen=True)
class BenchResult:
    """A whole benchmark: machine, plan notes, every row, the table and the targets."""

    machine: MachineInfo
    quick: bool
    notes: tuple[str, ...]
    raw: tuple[RowMeasurement, ...]
    table: tuple[TableLine, ...]
    targets: tuple[TargetCheck, ...]

    def to_dict(self) -> dict[str, Any]:
        """``bench.json``: ``schema_version``, ``machine``, ``quick``, ``notes``, ``raw``,
        ``table`` and ``targets``."""
        return {
            "schema_version": SCHEMA_VERSION,
            "machine": self.machine.to_dict(),
            "quick": self.quick,
            "notes": list(self.notes),
            "raw": [r.to_dict() for r in self.raw],
            "table": [t.to_dict() for t in self.table],
            "targets": [t.to_dict() for t in self.targets],
        }
