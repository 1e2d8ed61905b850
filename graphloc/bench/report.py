r"""The benchmark's table and targets: ours beside the floor, as text and as Markdown."""

from __future__ import annotations

import math
from typing import Any

__all__ = [
    "ISAM2_MAX_STEPS",
    "TARGETS",
    "check_targets",
    "format_markdown",
    "format_table",
    "table",
]

#: ``(row, floor row)``: the floor measured beside each of ours.
_FLOOR_OF = {
    "ekf": "floor_ekf",
    "isam2": "floor_isam2",
    "isam2_one_tree": "floor_isam2_one_tree",
    "fixed_lag": "floor_fixed_lag",
}

#: The online-step target covers iSAM2 runs up to this many steps (fixed_lag: any length).
ISAM2_MAX_STEPS = 10_000


def _find(raw: list[dict[str, Any]], row: str, size: int | None = None) -> dict[str, Any] | None:
    for r in raw:
        if r["row"] == row and (size is None or r["size"] == size) and "error" not in r:
            return r
    return None


def _ratio(a: float | None, b: float | None) -> float | None:
    return a / b if a is not None and b else None


def table(raw: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """One line per measurement of ours: figures, the floor's, the ratio, peak RSS.

    Parameters
    ----------
    raw
        The measured rows (``run_benchmark``'s ``raw``), the floor rows among them.

    Returns
    -------
    list of dict
        Per row of ours: ``what``, ``size``, ``unit``, ``median`` and the row's other
        figures, ``floor`` and ``ratio`` (ours / floor) where a floor was measured, or
        ``error``.
    """
    lines = []
    for r in raw:
        row, size = r["row"], r["size"]
        if row.startswith("floor_") or "error" in r:
            if "error" in r:
                lines.append({"what": row, "size": size, "error": r["error"]})
            continue
        size = int(r.get("steps", size))
        line: dict[str, Any] = {"what": row, "size": size, "rss_mb": r["rss_mb"]}
        if row == "sonar":
            line |= {"unit": "ms/scan", "median": r["median_ms"], "p99": r["p99_ms"]}
        elif row == "linearize":
            line |= {
                "unit": "us/measurement",
                "median": r["priors_us"],
                "stacked": r["stacked_us"],
                "floor": r["floor_us"],
            }
        elif row == "run":
            line |= {"unit": "s wall", "median": r["wall_s"]}
        elif row.startswith("breakdown_"):
            parts = ("associate", "build", "gtsam", "rest")
            line |= {
                "unit": "ms/step",
                "median": r["total_ms"],
                "parts": {k: r[f"{k}_ms"] for k in parts},
            }
        elif row == "batch":
            fl = _find(raw, "floor_batch", size)
            line |= {
                "unit": "s",
                "median": r["solve_s"],
                "pass_s": r["pass_s"],
                "floor": fl["solve_s"] if fl else None,
            }
        else:
            fl = _find(raw, _FLOOR_OF.get(row.replace("_stacked", ""), ""), size)
            line |= {
                "unit": "ms/step",
                "median": r["median_ms"],
                "p99": r["p99_ms"],
                "first10": r["first10_ms"],
                "last10": r["last10_ms"],
                "growth": r["growth"],
                "floor": fl["median_ms"] if fl else None,
                "floor_last10": fl["last10_ms"] if fl else None,
                "floor_rss_mb": fl["rss_mb"] if fl else None,
            }
        if row == "large_map_isam2":  # the load's figures and the office step beside it
            office = _find(raw, "office_isam2")
            vs = (
                f", {r['median_ms'] / office['median_ms']:.2f}x the office step; association "
                f"{r['associate_us']:.0f} us, office {office['associate_us']:.0f} us"
                if office
                else ""
            )
            line["what"] = f"{row} (load {r['load_s']:.2f} s, {r['load_rss_mb']:.0f} MB{vs})"
        line["ratio"] = _ratio(line.get("median"), line.get("floor"))
        lines.append(line)
    return lines


#: The targets, as (name, limit) pairs; :func:`check_targets` evaluates them.
TARGETS: tuple[tuple[str, str], ...] = (
    ("graphloc run, corridor, end to end", "< 3 s wall"),
    ("sonar scan + extraction", "median < 1 ms"),
    ("line linearization per measurement", "<= 2x built-in PriorFactorPose2"),
    ("online step (isam2 <= 10,000, fixed_lag any)", "median < 0.25 ms, p99 < 1 ms"),
    ("online step vs EKF step, same run", "median < 3x"),
    ("fixed_lag flat to 100,000 steps", "last 10 % / first 10 % < 1.5"),
    ("batch, 10,000 poses, to convergence", "< 5 s"),
    ("fixed_lag at 100,000 steps, peak RSS", "< 500 MB"),
)


def check_targets(raw: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """Each target's measured value(s) and whether it is met (``None``: not measured)."""
    out: list[dict[str, Any]] = []

    def add(name: str, value: str, ok: bool | None) -> None:
        out.append({"target": name, "limit": dict(TARGETS)[name], "value": value, "ok": ok})

    r = _find(raw, "run")
    name = TARGETS[0][0]
    add(name, f"{r['wall_s']:.2f} s" if r else "-", r["wall_s"] < 3.0 if r else None)
    r = _find(raw, "sonar")
    name = TARGETS[1][0]
    add(name, f"{r['median_ms']:.3f} ms" if r else "-", r["median_ms"] < 1.0 if r else None)
    r = _find(raw, "linearize")
    if r:
        ratio = r["priors_us"] / r["floor_us"]
        add(
            TARGETS[2][0],
            f"{ratio:.2f}x (stacked {r['stacked_us'] / r['floor_us']:.1f}x)",
            ratio <= 2,
        )
    else:
        add(TARGETS[2][0], "-", None)
    online = [
        x
        for x in raw
        if "error" not in x
        and ((x["row"] == "isam2" and x["size"] <= ISAM2_MAX_STEPS) or x["row"] == "fixed_lag")
    ]
    oks, vals, ekf_oks, ekf_vals = [], [], [], []
    for x in online:
        vals.append(f"{x['row']} {x['size']:,}: {x['median_ms']:.3f}/{x['p99_ms']:.3f}")
        oks.append(x["median_ms"] < 0.25 and x["p99_ms"] < 1.0)
        # The EKF step is flat in the run length: without a row of the same length, the
        # closest one stands in (and the value says which).
        ekfs = [e for e in raw if e["row"] == "ekf" and "error" not in e]
        ekf = min(ekfs, key=lambda e: abs(math.log(e["size"] / x["size"])), default=None)
        if ekf:
            ratio = x["median_ms"] / ekf["median_ms"]
            vs = "" if ekf["size"] == x["size"] else f" (EKF at {ekf['size']:,})"
            ekf_vals.append(f"{x['row']} {x['size']:,}: {ratio:.2f}x{vs}")
            ekf_oks.append(ratio < 3.0)
    add(TARGETS[3][0], "; ".join(vals) or "-", all(oks) if oks else None)
    add(TARGETS[4][0], "; ".join(ekf_vals) or "-", all(ekf_oks) if ekf_oks else None)
    longest = max(
        (x for x in raw if x["row"] == "fixed_lag" and "error" not in x),
        key=lambda x: x["size"],
        default=None,
    )
    if longest is not None:
        add(
            TARGETS[5][0],
            f"{longest['growth']:.2f} at {longest['size']:,}",
            longest["growth"] < 1.5 if longest["size"] >= 100_000 else None,
        )
        add(
            TARGETS[7][0],
            f"{longest['rss_mb']:.0f} MB at {longest['size']:,}",
            longest["rss_mb"] < 500 if longest["size"] >= 100_000 else None,
        )
    else:
        add(TARGETS[5][0], "-", None)
        add(TARGETS[7][0], "-", None)
    r = _find(raw, "batch", 10_000)
    add(
        TARGETS[6][0],
        f"{r['solve_s']:.2f} s solve (+{r['pass_s']:.2f} s causal pass)" if r else "-",
        r["solve_s"] < 5.0 if r else None,
    )
    return sorted(out, key=lambda t: [n for n, _ in TARGETS].index(t["target"]))


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "-"
    if isinstance(x, float):
        return f"{x:.{digits}f}"
    return str(x)


def _machine_line(m: dict[str, Any]) -> str:
    line = (
        f"{m['cpu']}, {m['cores']} cores; Python {m['python']}, gtsam {m['gtsam']}, "
        f"numpy {m['numpy']}; per-step path: {m.get('per_step_path', '?')}"
    )
    load = m.get("load_average")
    if load:
        # A 1-minute average: the benchmark's own row process counts toward it (up to 1).
        line += (
            f"; load average {load['start']:.2f} at the start, at most "
            f"{load['max_during']:.2f} during the run (1-minute, its own rows included)"
        )
    return line


def format_table(result: dict[str, Any]) -> str:
    """The benchmark as plain text: the machine, one line per row, the targets."""
    out = [
        f"machine: {_machine_line(result['machine'])}",
        "",
        f"{'what':20s} {'size':>7s} {'unit':>14s} {'median':>8s} {'p99':>8s} {'first10%':>9s} "
        f"{'last10%':>8s} {'floor':>8s} {'ratio':>6s} {'RSS MB':>7s}",
    ]
    for t in result["table"]:
        if "error" in t:
            out.append(f"{t['what']:20s} {t['size']:>7,} failed: {t['error']}")
            continue
        first = t.get("first10")
        last = t.get("last10")
        if t["what"] == "linearize":
            first, last = None, None
        size = f"{t['size']:,}" if t["size"] else "-"
        out.append(
            f"{t['what']:20s} {size:>7s} {t['unit']:>14s} {_fmt(t.get('median')):>8s} "
            f"{_fmt(t.get('p99')):>8s} {_fmt(first):>9s} {_fmt(last):>8s} "
            f"{_fmt(t.get('floor')):>8s} {_fmt(t.get('ratio'), 2):>6s} {t['rss_mb']:>7.0f}"
        )
        if t["what"] == "linearize":
            out.append(f"{'':20s} {'':>7s} {'':>14s} stacked custom factor: {t['stacked']:.3f}")
        if "parts" in t:
            parts = ", ".join(f"{k} {v:.3f}" for k, v in t["parts"].items())
            out.append(f"{'':20s} {'':>7s} {'':>14s} medians: {parts}")
        if t["what"] == "batch":
            out.append(
                f"{'':20s} {'':>7s} {'':>14s} causal (iSAM2) pass before it: {t['pass_s']:.2f} s"
            )
    out += ["", "targets:"]
    for t in result["targets"]:
        mark = {True: "met", False: "MISSED", None: "n/a"}[t["ok"]]
        out.append(f"  [{mark:6s}] {t['target']} ({t['limit']}): {t['value']}")
    for note in result["notes"]:
        out.append(f"note: {note}")
    return "\n".join(out)


def format_markdown(result: dict[str, Any]) -> str:
    """The table as Markdown (the README's Performance section is pasted from this)."""
    out = [
        f"Machine: {_machine_line(result['machine'])}.",
        "",
        "| row | size | unit | median | p99 | first 10 % | last 10 % | floor | ours/floor "
        "| peak RSS MB |",
        "| --- | ---: | --- | ---: | ---: | ---: | ---: | ---: | ---: | ---: |",
    ]
    for t in result["table"]:
        if "error" in t:
            out.append(f"| {t['what']} | {t['size']:,} | failed: {t['error']} ||||||||")
            continue
        lin = t["what"] == "linearize"
        cells = [
            t["what"] + (f" (stacked custom factor: {t['stacked']:.2f})" if lin else ""),
            f"{t['size']:,}" if t["size"] else "-",
            t["unit"],
            _fmt(t.get("median")),
            _fmt(t.get("p99")),
            _fmt(None if lin else t.get("first10")),
            _fmt(None if lin else t.get("last10")),
            _fmt(t.get("floor")),
            _fmt(t.get("ratio"), 2),
            f"{t['rss_mb']:.0f}",
        ]
        if t["what"] == "batch":
            cells[0] = f"batch solve (after a {t['pass_s']:.2f} s causal pass)"
        if "parts" in t:
            cells[0] += " (" + ", ".join(f"{k} {v:.3f}" for k, v in t["parts"].items()) + ")"
        out.append("| " + " | ".join(cells) + " |")
    out += ["", "| target | limit | measured | |", "| --- | --- | --- | --- |"]
    for t in result["targets"]:
        mark = {True: "met", False: "missed", None: "n/a"}[t["ok"]]
        out.append(f"| {t['target']} | {t['limit']} | {t['value']} | {mark} |")
    return "\n".join(out)
