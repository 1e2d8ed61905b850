"""Human-readable output: the terminal table of a run and the Markdown report of a comparison.

The source paper's Table 1 gives the end-point error of its corridor run: odometry only
εx = 0.631 m, line-based EKF εx = 0.035 m (εy and εθ are not printed in the paper). Both
renderings put graphloc's figures beside those. Formatting only; no computation beyond
unit conversion (headings are shown in degrees, at the edge).
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from typing import Any

from graphloc.evaluation.run_summary import RunSummary

__all__ = ["PAPER_TABLE1", "format_run_table", "markdown_report"]

#: The source paper's Table 1 (end-point error of the corridor run), metres.
PAPER_TABLE1: dict[str, dict[str, float | None]] = {
    "odometry": {"x_m": 0.631, "y_m": None, "theta_rad": None},
    "ekf": {"x_m": 0.035, "y_m": None, "theta_rad": None},
}

_LABELS = {
    "odometry": "odometry only",
    "ekf": "EKF (lines)",
    "isam2": "iSAM2",
    "batch": "batch smoothing",
    "fixed_lag": "fixed-lag smoother",
    "isam2_online": "iSAM2 (online)",
    "fixed_lag_online": "fixed-lag (online)",
}

_CHECKS = {
    "odometry_end_x_within_2x_of_paper": "odometry-only εx (median) within a factor of two of "
    f"the paper's {PAPER_TABLE1['odometry']['x_m']} m",
    "ekf_end_x_at_or_below_paper": "EKF εx (median) at or below the paper's "
    f"{PAPER_TABLE1['ekf']['x_m']} m",
    "isam2_online_no_worse_than_ekf": "iSAM2 online end position error (median) no worse "
    "than the EKF's (to 0.1 mm)",
    "batch_ate_below_1cm": "batch smoothing ATE (median) below 1 cm",
}


def _label(name: str) -> str:
    return _LABELS.get(name, name)


def _num(value: Any, digits: int = 3) -> str:
    if value is None or (isinstance(value, float) and not math.isfinite(value)):
        return "—"
    return f"{value:.{digits}f}"


def _deg(value: Any) -> Any:
    return None if value is None else math.degrees(value)


def format_run_table(summary: RunSummary) -> str:
    """The paper's Table 1 for one run, as fixed-width text for the terminal.

    Parameters
    ----------
    summary
        The run's figures (what ``summary.json`` holds).
    """
    head = (
        f"{summary.scenario}  seed {summary.seed}  {summary.steps} steps  "
        f"{summary.distance_m:.1f} m"
    )
    cols = ("", "εx [m]", "εy [m]", "εθ [deg]", "ATE [m]", "NEES")
    rows = [
        (
            _label(name),
            _num(est.end_error.x_m),
            _num(est.end_error.y_m),
            _num(_deg(est.end_error.theta_rad), 2),
            _num(est.ate_rmse_m),
            _num(est.nees_mean, 2),
        )
        for name, est in summary.estimators.items()
    ]
    for name, paper in PAPER_TABLE1.items():
        rows.append((f"paper: {_label(name)}", _num(paper["x_m"]), "—", "—", "—", "—"))
    return "\n".join([head, *_fixed_width(cols, rows), *_run_notes(summary)])


def _fixed_width(cols: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    """A header, a rule and the rows: the first column left-aligned, the others right."""
    widths = [max(len(r[i]) for r in [cols, *rows]) for i in range(len(cols))]

    def line(r: Sequence[str]) -> str:
        return "  ".join(
            r[i].ljust(widths[i]) if i == 0 else r[i].rjust(widths[i]) for i in range(len(r))
        )

    return [line(cols), "  ".join("-" * w for w in widths), *(line(r) for r in rows)]


def _run_notes(summary: RunSummary) -> list[str]:
    """What went wrong during the run, so that the table is never read without it."""
    notes = []
    for f in summary.faults:
        span = f"{f.step}" if f.end_step == f.step else f"{f.step}–{f.end_step}"
        notes.append(f"fault at step {span}: {f.kind}: {f.detail}")
    for name, est in summary.estimators.items():
        if est.kidnap_steps:
            steps = ", ".join(str(k) for k in est.kidnap_steps)
            notes.append(f"{_label(name)} declared a kidnapping at step {steps}")
    return notes


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def markdown_report(results: Mapping[str, Any], figures: Sequence[str] = ()) -> str:
    """The comparison report (``report.md``) from ``results.json``'s content.

    Parameters
    ----------
    results
        The aggregated comparison results.
    figures
        File names of figures beside the report, embedded in order.
    """
    n = results["trials_completed"]
    lines = [
        f"# graphloc comparison: {results['scenario']}",
        "",
        f"{n} Monte Carlo trial(s) of {results['trials_requested']} requested "
        f"(seeds {results['seeds'][0] if results['seeds'] else '—'}…), "
        f"{results['steps']} steps, about {results['distance_m']:.1f} m per run. "
        "Every estimator sees the same simulated runs.",
        "",
    ]
    if n < results["trials_requested"]:
        lines += [
            f"**Interrupted:** {n} of {results['trials_requested']} trials finished; "
            "the figures below use those.",
            "",
        ]
    est = results["estimators"]
    lines += [
        "## End-point error (the paper's Table 1)",
        "",
        "Median over trials of the absolute end-point error; the paper's single run beside it.",
        "",
    ]
    rows = []
    for name, r in est.items():
        e = r["end_error"]
        paper = PAPER_TABLE1.get(name, {})
        rows.append(
            [
                _label(name),
                _num(e["x_m"]["median"]),
                _num(paper.get("x_m")),
                _num(e["y_m"]["median"]),
                _num(_deg(e["theta_rad"]["median"]), 2),
            ]
        )
    lines += _md_table(["estimator", "εx [m]", "paper εx [m]", "εy [m]", "εθ [deg]"], rows)
    lines += [
        "",
        "## Accuracy over the trials",
        "",
        "Position end error ‖(εx, εy)‖ and ATE (RMSE of the position over all poses, "
        "no alignment), in metres.",
        "",
    ]
    rows = []
    for name, r in est.items():
        p, a = r["end_error"]["position_m"], r["ate_rmse_m"]
        rows.append(
            [_label(name)]
            + [_num(p[k]) for k in ("median", "mean", "p95")]
            + [_num(a[k], 4) for k in ("median", "mean", "p95")]
        )
    crb = results.get("cramer_rao_batch")
    if crb:
        e, a = crb["end_m"], crb["ate_rmse_m"]
        rows.append(
            ["Cramér–Rao bound (batch)"]
            + [_num(e[k]) for k in ("median", "mean", "p95")]
            + [_num(a[k], 4) for k in ("median", "mean", "p95")]
        )
    lines += _md_table(
        ["estimator", "end median", "end mean", "end p95", "ATE median", "ATE mean", "ATE p95"],
        rows,
    )
    if crb:
        lines += [
            "",
            "The Cramér–Rao bound row is the RMS position error no estimator beats on average, "
            "from batch smoothing's information matrix at the true poses (per run, then over "
            "runs).",
        ]
    lines += [
        "",
        "## Consistency",
        "",
        "Pose NEES (3 dof). The trials are independent, the steps of one trial are not, so "
        "the test is made across trials. At each step the NEES averaged over the "
        f"{n} trial(s) should lie in the two-sided 95 % χ² band of a mean of {n} values "
        "(per-step band); a consistent estimator has at least the listed fraction of its "
        "steps in that band with probability 99 %, counting its correlated steps as "
        "K_eff independent ones (K_eff from the correlation of steps across trials). "
        "The NEES averaged over trials and steps should lie in the 99 % band of a mean of "
        "trials × K_eff values. The result is a pass iff both hold.",
        "",
    ]
    rows = []
    for name, r in est.items():
        nees = r["nees"]
        band, mband = nees["band_95"], nees["mean_band"]
        rows.append(
            [
                _label(name),
                _num(nees["mean"], 2),
                f"[{_num(mband[0], 2)}, {_num(mband[1], 2)}]",
                f"[{_num(band[0], 2)}, {_num(band[1], 2)}]",
                _num(100.0 * nees["steps_in_band"], 0) + " %",
                _num(100.0 * nees["steps_in_band_min"], 0) + " %",
                _num(nees["effective_steps"], 1),
                "pass" if nees["pass"] else "fail",
            ]
        )
    lines += _md_table(
        [
            "estimator",
            "mean NEES",
            "99 % band of the mean",
            "per-step band",
            "steps in band",
            "needed",
            "K_eff",
            "result",
        ],
        rows,
    )
    lines += ["", "## Time", "", "Wall time per online step and for the final solve, ms.", ""]
    rows = []
    for name, r in est.items():
        t = r["step_ms"]
        rows.append(
            [
                _label(name),
                _num(t["median"], 3),
                _num(t["p99"], 3),
                _num(r["finish_ms"]["median"], 1),
            ]
        )
    lines += _md_table(["estimator", "step median", "step p99", "finish median"], rows)
    f = results.get("features", {})
    if f:
        lines += [
            "",
            "## Features",
            "",
            f"Per run on average: {_num(f['extracted_per_run'], 1)} extracted, "
            f"{_num(f['associated_per_run'], 1)} associated, "
            f"{_num(f['gated_out_per_run'], 1)} gated out (by the primary line estimator). "
            f"Walls classified as walls: {_num(100 * f['wall_rate'], 1)} %; corners as corners: "
            f"{_num(100 * f['corner_rate'], 1)} % (the paper: 80–90 % and about 80 %).",
        ]
    if results.get("faults"):
        lines += ["", "## Injected faults", "", "As injected in the first trial:", ""]
        lines += [f"- step {f['step']}: {f['kind']}: {f['detail']}" for f in results["faults"]]
    alarms = {name: r["kidnap_trials"] for name, r in est.items() if r.get("kidnap_trials")}
    if alarms:
        lines += ["", "## Kidnapping alarms", ""]
        lines += [
            f"- {_label(name)}: declared a kidnapping in {k} of {n} trial(s)"
            for name, k in alarms.items()
        ]
    checks = results.get("checks", {})
    if checks:
        lines += ["", "## Claims", ""]
        for key, ok in checks.items():
            mark = "—" if ok is None else ("yes" if ok else "**no**")
            lines.append(f"- {_CHECKS.get(key, key)}: {mark}")
    if figures:
        lines += ["", "## Figures", ""]
        lines += [f"![{name}]({name})" for name in figures]
    return "\n".join(lines) + "\n"
