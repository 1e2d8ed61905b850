"""Human-readable output: the terminal table of a run and the Markdown report of a comparison.

The source paper's Table 1 gives the end-point error of its corridor run: odometry only
εx = 0.631 m, line-based EKF εx = 0.035 m (εy and εθ are not printed in the paper;
:data:`graphloc.evaluation.aggregation.PAPER_TABLE1`). Every rendering puts
graphloc's figures beside those. Formatting only; no computation beyond unit conversion
(headings are shown in degrees, at the edge). A comparison is rendered from its
:class:`~graphloc.evaluation.comparison_results.ComparisonSummary`, the object
``results.json`` is written from.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Sequence
from pathlib import Path
from typing import Any

from graphloc.evaluation.aggregation import PAPER_TABLE1
from graphloc.evaluation.comparison_results import ComparisonSummary, TrialStats
from graphloc.evaluation.run_summary import RunSummary
from graphloc.outputs.scene import ELLIPSE_SCALE

__all__ = ["format_comparison_summary", "format_run_table", "markdown_report"]

_LABELS = {
    "odometry": "odometry only",
    "ekf": "EKF, graphloc (walls and corners)",
    "ekf_paper": "EKF, paper's model (lines only)",
    "isam2": "iSAM2",
    "batch": "batch smoothing",
    "fixed_lag": "fixed-lag smoother",
    "isam2_online": "iSAM2 (online)",
    "fixed_lag_online": "fixed-lag (online)",
    "isam2_refine": "iSAM2, map refined",
    "batch_refine": "batch, map refined",
    "fixed_lag_refine": "fixed-lag, map refined",
}

# A run's terminal table keeps its labels (its summary.md is byte-reproducible), and the
# paper's row stands for its line EKF once; only a comparison scores the paper's model.
_RUN_LABELS = {"ekf": "EKF (lines)"}
_REPORT_ONLY = ("ekf_paper",)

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
            _RUN_LABELS.get(name, _label(name)),
            _num(est.end_error.x_m),
            _num(est.end_error.y_m),
            _num(_deg(est.end_error.theta_rad), 2),
            _num(est.ate_rmse_m),
            _num(est.nees_mean, 2),
        )
        for name, est in summary.estimators.items()
    ]
    for name, paper in PAPER_TABLE1.items():
        if name not in _REPORT_ONLY:
            label = _RUN_LABELS.get(name, _label(name))
            rows.append((f"paper: {label}", _num(paper["x_m"]), "—", "—", "—", "—"))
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
        notes += _global_notes(_label(name), est.global_localization)
    return notes


def _global_notes(label: str, g: Any) -> list[str]:
    """How an estimator that started without a pose found it, as report notes."""
    if g is None:
        return []
    if g.localized_step is None:
        out = [f"{label} never declared itself localized"]
    else:
        out = [
            f"{label} localized at step {g.localized_step} "
            f"(error {g.error_at_localized_m:.3f} m)" + (", a false lock" if g.false_lock else "")
        ]
    for a, b in g.kidnaps:
        again = "not relocalized" if b is None else f"relocalized at step {b}"
        out.append(f"{label} lost at step {a}, {again}")
    return out


def _md_table(header: Sequence[str], rows: Sequence[Sequence[str]]) -> list[str]:
    lines = ["| " + " | ".join(header) + " |", "|" + "|".join(" --- " for _ in header) + "|"]
    lines += ["| " + " | ".join(r) + " |" for r in rows]
    return lines


def _stats_cells(s: TrialStats, digits: int) -> list[str]:
    return [_num(s.median, digits), _num(s.mean, digits), _num(s.p95, digits)]


def _pct(fraction: float | None, digits: int) -> str:
    return _num(None if fraction is None else 100.0 * fraction, digits)


def _report_head(s: ComparisonSummary) -> list[str]:
    n = s.trials_completed
    lines = [
        f"# graphloc comparison: {s.scenario}",
        "",
        f"{n} Monte Carlo trial(s) of {s.trials_requested} requested "
        f"(seeds {s.seeds[0] if s.seeds else '—'}…), "
        f"{s.steps} steps, about {s.distance_m:.1f} m per run. "
        "Every estimator sees the same simulated runs.",
        "",
    ]
    if n < s.trials_requested:
        lines += [
            f"**Interrupted:** {n} of {s.trials_requested} trials finished; "
            "the figures below use those.",
            "",
        ]
    return lines


def _end_error_section(s: ComparisonSummary) -> list[str]:
    lines = [
        "## End-point error (the paper's Table 1)",
        "",
        "Median over trials of the absolute end-point error; the paper's single run beside it.",
        "",
    ]
    paper = s.paper or {}
    rows = [
        [
            _label(name),
            _num(e.end_error.x_m.median),
            _num(paper.get(name, {}).get("x_m")),
            _num(e.end_error.y_m.median),
            _num(_deg(e.end_error.theta_rad.median), 2),
        ]
        for name, e in s.estimators.items()
    ]
    return lines + _md_table(["estimator", "εx [m]", "paper εx [m]", "εy [m]", "εθ [deg]"], rows)


def _map_section(s: ComparisonSummary) -> list[str]:
    """The given and the refined maps against the as-built world (when it differs)."""
    m = s.map
    if m is None:
        return []
    lines = [
        "",
        "## The map against the as-built world",
        "",
        f"Over the {m.walls_seen} of {m.walls} map walls seen from at least 5 stops (median "
        "over the trials): normal error, the larger distance between the true and the "
        "map's line at the true wall's two ends, in metres; angle error in degrees.",
        "",
    ]
    rows = [
        [
            label,
            _num(e.normal_m.median, 4),
            _num(e.normal_m.p95, 4),
            _num(e.angle_deg.median, 2),
            _num(e.angle_deg.p95, 2),
        ]
        for label, e in [("given map", m.given_error)]
        + [(_label(n), e) for n, e in m.refined_error.items()]
    ]
    header = ["map", "normal median", "normal p95", "angle median", "angle p95"]
    return lines + _md_table(header, rows)


def _accuracy_section(s: ComparisonSummary) -> list[str]:
    lines = [
        "",
        "## Accuracy over the trials",
        "",
        "Position end error ‖(εx, εy)‖ and ATE (RMSE of the position over all poses, "
        "no alignment), in metres.",
        "",
    ]
    rows = [
        [_label(name), *_stats_cells(e.end_error.position_m, 3), *_stats_cells(e.ate_rmse_m, 4)]
        for name, e in s.estimators.items()
    ]
    crb = s.cramer_rao_batch
    for label, bound in (("batch", crb), ("batch_refine", s.cramer_rao_batch_refine)):
        if bound is not None:
            cells = [*_stats_cells(bound.end_m, 3), *_stats_cells(bound.ate_rmse_m, 4)]
            rows.append([f"Cramér–Rao bound ({label})", *cells])
    lines += _md_table(
        ["estimator", "end median", "end mean", "end p95", "ATE median", "ATE mean", "ATE p95"],
        rows,
    )
    if crb is not None:
        lines += [
            "",
            "The Cramér–Rao bound row is the RMS position error no estimator beats on average, "
            "from batch smoothing's information matrix at the true poses (per run, then over "
            "runs).",
        ]
    g = s.refine_gain
    if g is not None and g.ate_ratio is not None and g.bound_ratio is not None:
        lines += [
            "",
            f"Refining the map: batch_refine's ATE median is {g.ate_ratio:.2f} × known-map "
            f"batch's; its Cramér–Rao bound (map prior included) is {g.bound_ratio:.2f} × "
            "batch's ATE median, the floor of that ratio (no unbiased smoother beats the "
            f"bound), and its ATE median is {_num(g.ate_over_bound, 2)} × the bound.",
        ]
    return lines


def _consistency_section(s: ComparisonSummary) -> list[str]:
    n = s.trials_completed
    lines = [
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
        "trials × K_eff values (band (mean)). The result is a pass iff both hold.",
        "",
    ]
    rows = []
    for name, e in s.estimators.items():
        nees = e.nees
        band, mband = nees.band_95, nees.mean_band
        rows.append(
            [
                _label(name),
                _num(nees.mean, 2),
                f"[{_num(mband[0], 2)}, {_num(mband[1], 2)}]",
                f"[{_num(band[0], 2)}, {_num(band[1], 2)}]",
                _pct(nees.steps_in_band, 0) + " %",
                _pct(nees.steps_in_band_min, 0) + " %",
                _num(nees.effective_steps, 1),
                "pass" if nees.passed else "fail",
            ]
        )
    header = ["estimator", "mean NEES", "band (mean)", "band (step)"]
    header += ["in band", "needed", "K_eff", "result"]
    return lines + _md_table(header, rows)


def _time_section(s: ComparisonSummary) -> list[str]:
    lines = ["", "## Time", "", "Wall time per online step and for the final solve, ms.", ""]
    rows = [
        [
            _label(name),
            _num(e.step_ms.median, 3),
            _num(e.step_ms.p99, 3),
            _num(e.finish_ms_median, 1),
        ]
        for name, e in s.estimators.items()
    ]
    return lines + _md_table(["estimator", "step median", "step p99", "finish median"], rows)


def _features_section(s: ComparisonSummary) -> list[str]:
    f = s.features
    if f is None:
        return []
    return [
        "",
        "## Features",
        "",
        f"Per run on average: {_num(f.extracted_per_run, 1)} extracted, "
        f"{_num(f.associated_per_run, 1)} associated, "
        f"{_num(f.gated_out_per_run, 1)} gated out (by the primary line estimator). "
        f"Walls classified as walls: {_pct(f.wall_rate, 1)} %; corners as corners: "
        f"{_pct(f.corner_rate, 1)} % (the paper: 80–90 % and about 80 %).",
    ]


def _faults_section(s: ComparisonSummary) -> list[str]:
    if not s.faults:
        return []
    lines = ["", "## Injected faults", "", "As injected in the first trial:", ""]
    return lines + [f"- step {ev.step}: {ev.kind}: {ev.detail}" for ev in s.faults]


def _alarms_section(s: ComparisonSummary) -> list[str]:
    alarms = {name: e.kidnap_trials for name, e in s.estimators.items() if e.kidnap_trials}
    if not alarms:
        return []
    lines = ["", "## Kidnapping alarms", ""]
    return lines + [
        f"- {_label(name)}: declared a kidnapping in {k} of {s.trials_completed} trial(s)"
        for name, k in alarms.items()
    ]


def _lost_section(s: ComparisonSummary) -> list[str]:
    lost = {name: e.lost_trials for name, e in s.estimators.items() if e.lost_trials}
    if not lost:
        return []
    lines = ["", "## Lost trials", "", "Trials whose end error exceeds 0.1 m or 3°:", ""]
    return lines + [f"- {_label(name)}: {k} of {s.trials_completed}" for name, k in lost.items()]


def _global_section(s: ComparisonSummary) -> list[str]:
    rows = [(n, e.global_localization) for n, e in s.estimators.items()]
    rows = [(n, g) for n, g in rows if g is not None]
    if not rows:
        return []
    lines = ["", "## Global localization", ""]
    lines += _md_table(
        ["estimator", "localized", "steps to localize (median, p95)", "false locks",
         "relocalized within 10 steps"],
        [
            [
                _label(n),
                _num(g.localized_fraction, 3),
                f"{_num(g.steps_to_localize_median, 1)}, {_num(g.steps_to_localize_p95, 1)}",
                str(g.false_locks),
                _num(g.relocalized_fraction, 3),
            ]
            for n, g in rows
        ],
    )  # fmt: skip
    lines += ["", "Lost score calibration (steps wrong: position error > 0.5 m):", ""]
    lines += _md_table(
        ["estimator", *(f"score ≤ {b.hi:g}" for b in rows[0][1].calibration)],
        [[_label(n), *(f"{b.wrong}/{b.steps}" for b in g.calibration)] for n, g in rows],
    )
    return lines


def _claims_section(s: ComparisonSummary) -> list[str]:
    if s.checks is None:
        return []
    lines = ["", "## Claims", ""]
    for key, ok in s.checks.to_dict().items():
        mark = "—" if ok is None else ("yes" if ok else "**no**")
        lines.append(f"- {_CHECKS.get(key, key)}: {mark}")
    return lines


_SECTIONS: tuple[Callable[[ComparisonSummary], list[str]], ...] = (
    _report_head,
    _end_error_section,
    _map_section,
    _accuracy_section,
    _consistency_section,
    _time_section,
    _features_section,
    _faults_section,
    _alarms_section,
    _lost_section,
    _global_section,
    _claims_section,
)


_CAPTIONS = {
    "paths_odometry.png": "Dead reckoning on the map (the paper's figure 2), its 3σ ellipses "
    "at true size.",
    "path_error_odometry.png": "Dead reckoning's error along and across the path against the "
    "distance travelled, with its ±3σ band: how the error grows.",
    "paths_estimated.png": "The line-based estimators on the map (the paper's figure 3); their "
    f"error from the true path and their 3σ ellipses are drawn × {ELLIPSE_SCALE:g}.",
    "path_error_estimated.png": "Their error along and across the path, in centimetres, inside "
    "their ±3σ bands: it stays bounded.",
    "error_vs_step.png": "Position error against step over all trials: median and 5–95 % spread.",
    "nees_vs_step.png": "Mean pose NEES against step with the 95 % χ² band.",
}


def markdown_report(summary: ComparisonSummary, figures: Sequence[str] = ()) -> str:
    """The comparison report (``report.md``).

    Parameters
    ----------
    summary
        The comparison's figures over its finished trials.
    figures
        File names of figures beside the report, embedded in order by relative links
        (the report renders on a code-hosting site as it is), each after its caption.
    """
    if summary.trials_completed == 0:
        return (
            f"# graphloc comparison: {summary.scenario}\n\nNo trial finished "
            f"(0 of {summary.trials_requested}); nothing to report yet.\n"
        )
    lines = [line for section in _SECTIONS for line in section(summary)]
    if figures:
        lines += ["", "## Figures", ""]
        for name in figures:
            caption = _CAPTIONS.get(name, "")
            lines += [*([caption] if caption else []), "", f"![{name}]({name})", ""]
        while lines[-1] == "":
            lines.pop()
    return "\n".join(lines) + "\n"


def format_comparison_summary(summary: ComparisonSummary, out_dir: str | Path) -> str:
    """The terminal summary of a comparison: one line per estimator.

    Parameters
    ----------
    summary
        The comparison's figures over its finished trials.
    out_dir
        The folder its files went to.
    """
    lines = [f"{summary.trials_completed} of {summary.trials_requested} trials: {out_dir}/"]
    for name, e in summary.estimators.items():
        lines.append(
            f"  {name:<17} εx median {_num(e.end_error.x_m.median, 4)} m  "
            f"ATE median {_num(e.ate_rmse_m.median, 4)} m  "
            f"NEES {_num(e.nees.mean, 2)} ({'pass' if e.nees.passed else 'fail'})"
        )
    return "\n".join(lines)
