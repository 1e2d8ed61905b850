r"""The benchmark's table and its rendering: ours beside the floor, as text and as Markdown.

:func:`assemble_result` turns the measured rows into a :class:`BenchResult` (the table
and the judged targets, :mod:`graphloc.bench.targets`); :func:`format_table` and
:func:`format_markdown` render that object, the same one ``bench.json`` is written from.
"""

from __future__ import annotations

from typing import Any

from graphloc.bench.result import (
    BenchResult,
    MachineInfo,
    RowMeasurement,
    TableLine,
    TargetCheck,
    find_row,
)
from graphloc.bench.targets import YARDSTICK, check_targets, floor_of, yardstick

__all__ = ["assemble_result", "format_markdown", "format_table", "table_lines"]


def _large_map_label(raw: tuple[RowMeasurement, ...], r: RowMeasurement) -> str:
    """The large map's row with its load figures and the office step beside it."""
    office = find_row(raw, "office_isam2")
    vs = (
        f", {r['median_ms'] / office['median_ms']:.2f}x the office step; association "
        f"{r['associate_us']:.0f} us, office {office['associate_us']:.0f} us"
        if office
        else ""
    )
    return f"{r.row} (load {r['load_s']:.2f} s, {r['load_rss_mb']:.0f} MB{vs})"


def _calibrating_label(raw: tuple[RowMeasurement, ...], r: RowMeasurement) -> str:
    """The calibrating corridor row, with the plain step of the same run length beside it."""
    plain = find_row(raw, "corridor_isam2_laps", r.size)
    if plain is None and r.size == 1:
        plain = find_row(raw, "corridor_isam2", 0)
    vs = f", {r['median_ms'] / plain['median_ms']:.2f}x the plain step" if plain else ""
    return f"{r.row} (c carried across segments{vs})"


#: The global-localization rows: the unit of their median and what their label shows.
_GLOBAL_ROWS = {
    "global_sweep": ("ms/sweep", "{hypotheses:.0f} hypotheses of {candidates:,.0f} candidates"),
    "tracker_step": ("ms/step", "{hypotheses:.0f} hypotheses, {per_hypothesis_ms:.3f} ms each"),
    "mcl_step": ("ms/step", "{particles:,.0f} particles, {echoes:.0f} of {bearings:.0f} echo"),
}


def _global_line(r: RowMeasurement) -> TableLine:
    unit, label = _GLOBAL_ROWS[r.row]
    what = f"{r.row} ({label.format(**r.figures)})"
    size = int(r.figures.get("steps", r.figures.get("sweeps", r.size)))
    return TableLine(
        what, size, "global", unit, r["median_ms"], r["p99_ms"], rss_mb=r.figures.get("rss_mb")
    )


def _table_line(raw: tuple[RowMeasurement, ...], r: RowMeasurement) -> TableLine:
    row = r.row
    if row in _GLOBAL_ROWS:
        return _global_line(r)
    size = int(r.figures.get("steps", r.size))
    what = _large_map_label(raw, r) if row == "large_map_isam2" else row
    if row == "corridor_isam2_calibrating":
        what = _calibrating_label(raw, r)
    common: dict[str, Any] = {"what": what, "size": size, "rss_mb": r["rss_mb"]}
    fl = floor_of(raw, r)
    if row == "sonar":
        return TableLine(
            **common, kind="sonar", unit="ms/scan", median=r["median_ms"], p99=r["p99_ms"]
        )
    if row == "linearize":
        return TableLine(
            **common,
            kind="linearize",
            unit="us/measurement",
            median=r["priors_us"],
            stacked=r["stacked_us"],
            floor=r["floor_us"],
        )
    if row == "run":
        return TableLine(**common, kind="run", unit="s wall", median=r["wall_s"])
    if row.startswith("breakdown_"):
        parts = {k: r[f"{k}_ms"] for k in ("associate", "build", "gtsam", "rest")}
        return TableLine(
            **common, kind="breakdown", unit="ms/step", median=r["total_ms"], parts=parts
        )
    if row in ("batch", "batch_refine"):
        return TableLine(
            **common,
            kind="batch",
            unit="s",
            median=r["solve_s"],
            pass_s=r["pass_s"],
            floor=fl["solve_s"] if fl else None,
        )
    return TableLine(
        **common,
        kind="online",
        unit="ms/step",
        median=r["median_ms"],
        p99=r["p99_ms"],
        first10=r["first10_ms"],
        last10=r["last10_ms"],
        growth=r["growth"],
        floor=fl["median_ms"] if fl else None,
        floor_last10=fl["last10_ms"] if fl else None,
        floor_rss_mb=fl["rss_mb"] if fl else None,
    )


def table_lines(raw: tuple[RowMeasurement, ...]) -> tuple[TableLine, ...]:
    """One line per row of ours (the floors go beside them), or per failed row.

    Parameters
    ----------
    raw
        The measured rows, the floor rows among them.

    Returns
    -------
    tuple of TableLine
        In the order measured.
    """
    lines = []
    for r in raw:
        if r.error is not None:
            lines.append(TableLine(r.row, r.size, "error", error=r.error))
        elif not r.row.startswith("floor_"):
            lines.append(_table_line(raw, r))
    return tuple(lines)


def assemble_result(
    machine: MachineInfo,
    raw: tuple[RowMeasurement, ...],
    quick: bool = False,
    notes: tuple[str, ...] = (),
) -> BenchResult:
    """The benchmark's result from its measured rows: the table and the judged targets."""
    return BenchResult(machine, quick, notes, raw, table_lines(raw), check_targets(raw))


def _fmt(x: float | None, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _machine_line(m: MachineInfo) -> str:
    line = (
        f"{m.cpu}, {m.cores} cores; Python {m.python}, gtsam {m.gtsam}, "
        f"numpy {m.numpy}; per-step path: {m.per_step_path}"
    )
    if m.load_average is not None:
        line += (
            f"; load average {m.load_average.start:.2f} at the start, at most "
            f"{m.load_average.max_during:.2f} during the run (1-minute, its own rows included)"
        )
    return line


def _yardstick_line(result: BenchResult) -> str:
    """The machine's single-core speed, which the ratio targets divide out."""
    ms = yardstick(result.raw)
    row, size = YARDSTICK
    figure = f"{ms:.3f} ms/step" if ms is not None else "not measured"
    return f"GTSAM built-in floor ({row}), iSAM2 {size:,} loop steps: {figure}"


def _mark(t: TargetCheck, missed: str) -> str:
    return {True: "met", False: missed, None: "n/a"}[t.ok]


def _text_line(t: TableLine) -> list[str]:
    if t.kind == "error":
        return [f"{t.what:20s} {t.size:>7,} failed: {t.error}"]
    lin = t.kind == "linearize"
    first, last = (None, None) if lin else (t.first10, t.last10)
    size = f"{t.size:,}" if t.size else "-"
    out = [
        f"{t.what:20s} {size:>7s} {t.unit:>14s} {_fmt(t.median):>8s} "
        f"{_fmt(t.p99):>8s} {_fmt(first):>9s} {_fmt(last):>8s} "
        f"{_fmt(t.floor):>8s} {_fmt(t.ratio, 2):>6s} {t.rss_mb or 0.0:>7.0f}"
    ]
    pad = f"{'':20s} {'':>7s} {'':>14s}"
    if lin:
        out.append(f"{pad} stacked custom factor: {t.stacked:.3f}")
    if t.parts is not None:
        out.append(f"{pad} medians: " + ", ".join(f"{k} {v:.3f}" for k, v in t.parts.items()))
    if t.kind == "batch":
        out.append(f"{pad} causal (iSAM2) pass before it: {t.pass_s:.2f} s")
    return out


def format_table(result: BenchResult) -> str:
    """The benchmark as plain text: the machine and its yardstick, the rows, the targets."""
    out = [
        f"machine: {_machine_line(result.machine)}",
        f"yardstick: {_yardstick_line(result)}",
        "",
        f"{'what':20s} {'size':>7s} {'unit':>14s} {'median':>8s} {'p99':>8s} {'first10%':>9s} "
        f"{'last10%':>8s} {'floor':>8s} {'ratio':>6s} {'RSS MB':>7s}",
    ]
    for t in result.table:
        out += _text_line(t)
    out += ["", "targets (ratios of figures measured in this run; absolute figures beside):"]
    for t in result.targets:
        out.append(f"  [{_mark(t, 'MISSED'):6s}] {t.target} ({t.limit}): {t.value}")
    out += [f"note: {note}" for note in result.notes]
    return "\n".join(out)


def _markdown_cells(t: TableLine) -> list[str]:
    lin = t.kind == "linearize"
    name = t.what + (f" (stacked custom factor: {t.stacked:.2f})" if lin else "")
    if t.kind == "batch":
        name = f"batch solve (after a {t.pass_s:.2f} s causal pass)"
    if t.parts is not None:
        name += " (" + ", ".join(f"{k} {v:.3f}" for k, v in t.parts.items()) + ")"
    return [
        name,
        f"{t.size:,}" if t.size else "-",
        t.unit,
        _fmt(t.median),
        _fmt(t.p99),
        _fmt(None if lin else t.first10),
        _fmt(None if lin else t.last10),
        _fmt(t.floor),
        _fmt(t.ratio, 2),
        f"{t.rss_mb or 0.0:.0f}",
    ]


def format_markdown(result: BenchResult) -> str:
    """The table as Markdown (the README's Performance section is pasted from this)."""
    out = [
        f"Machine: {_machine_line(result.machine)}.",
        "",
        f"Yardstick: {_yardstick_line(result)}.",
        "",
        "| row | size | unit | median | p99 | first 10 % | last 10 % | floor | ours/floor "
        "| peak RSS MB |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for t in result.table:
        if t.kind == "error":
            out.append(f"| {t.what} | {t.size:,} | failed: {t.error} ||||||||")
        else:
            out.append("| " + " | ".join(_markdown_cells(t)) + " |")
    out += ["", "| target | limit | measured | |", "| --- | --- | --- | --- |"]
    for t in result.targets:
        out.append(f"| {t.target} | {t.limit} | {t.value} | {_mark(t, 'missed')} |")
    return "\n".join(out)
