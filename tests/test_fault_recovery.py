"""Injected faults on the paper's corridor: every estimator rides them out and says so.

One corridor run per fault scenario (``datasets/scenarios/faults_*.toml``: gating and the
Huber kernel on), fed to the EKF, iSAM2, fixed-lag and batch estimators. For dropout,
ghost walls, misclassification and wheel slip: no non-finite state, and the online
position error back under 5 cm within 10 steps of the fault's last step. A kidnapping is
declared after ``kidnap_steps`` suspicious steps and reported at that step.
"""

from __future__ import annotations

import dataclasses
import functools
import json
import math

import numpy as np
import pytest

from graphloc import estimators, runner
from graphloc.comparison import run_trial
from graphloc.config import FaultsConfig
from graphloc.config_loader import section_from_table
from graphloc.errors import GraphlocError
from graphloc.evaluation.aggregation import aggregate
from graphloc.evaluation.run_summary import RunSummary
from graphloc.measurements import Feature, FeatureKind, StepData
from graphloc.outputs.report import format_run_table, markdown_report
from graphloc.runner import simulate
from graphloc.sensing.faults import apply_faults
from graphloc.world.scenario import bundled_datasets_dir, load_scenario

SCENARIOS = bundled_datasets_dir() / "scenarios"
NAMES = ("ekf", "isam2", "fixed_lag", "batch")
RECOVERING = ("dropout", "ghost", "misclassification", "slip")
TARGET_M = 0.05
TARGET_STEPS = 10


@dataclasses.dataclass(frozen=True)
class Outcome:
    scenario: object
    run: object
    steps: dict  # name -> list[StepEstimate]
    final: dict  # name -> Trajectory

    def errors(self, name: str) -> np.ndarray:
        poses = np.array([s.pose for s in self.steps[name]])
        return np.hypot(*(poses[:, :2] - self.run.poses_true[:, :2]).T)


@functools.cache
def outcome(fault: str) -> Outcome:
    """Simulate ``faults_<fault>.toml`` once and drive every estimator over it."""
    sc = load_scenario(SCENARIOS / f"faults_{fault}.toml")
    run = simulate(sc, sc.seed)
    steps, final = {}, {}
    for name in NAMES:
        est = estimators.create(name, sc.world_map, sc.estimators, sonar=sc.sonar)
        est.initialize(run.initial_pose, sc.estimators.initial_covariance)
        steps[name] = [est.step(s) for s in run.steps]
        final[name] = est.finish()
    return Outcome(sc, run, steps, final)


def _event(o: Outcome, kind: str):
    (ev,) = [e for e in o.run.faults if e.kind == kind]
    return ev


@pytest.mark.parametrize("fault", [*RECOVERING, "kidnap"])
def test_every_estimator_keeps_running_with_finite_states(fault):
    o = outcome(fault)
    n = len(o.run.steps)
    assert _event(o, fault).step >= 1
    for name in NAMES:
        assert len(o.steps[name]) == n
        for s in o.steps[name]:
            assert np.isfinite(s.pose).all() and np.isfinite(s.covariance).all(), (name, s.index)
            assert np.all(np.linalg.eigvalsh(s.covariance) > 0), (name, s.index)
        assert (
            np.isfinite(o.final[name].poses).all() and np.isfinite(o.final[name].covariances).all()
        )


@pytest.mark.parametrize("name", NAMES)
@pytest.mark.parametrize("fault", RECOVERING)
def test_position_error_back_under_5cm_within_10_steps(fault, name):
    o = outcome(fault)
    ev = _event(o, fault)
    err = o.errors(name)
    after = err[ev.end_step + 1 :]
    back = np.flatnonzero(after < TARGET_M)
    assert back.size, f"{name} never returns under 5 cm after the {fault}: {after.max():.3f} m"
    k = int(back[0]) + 1
    assert k <= TARGET_STEPS, f"{name} back under 5 cm only {k} steps after the {fault}"
    # ... and stays localized afterwards, not only touching the target once.
    assert np.median(err[ev.end_step + k : ev.end_step + k + TARGET_STEPS]) < TARGET_M
    assert not o.final[name].kidnap_steps, f"false kidnap alarm on the {fault}"


def test_dropout_blinds_the_sonar_and_the_covariance_grows_then_shrinks():
    o = outcome("dropout")
    ev = _event(o, "dropout")
    span = range(ev.step, ev.end_step + 1)
    assert all(not o.run.steps[i].features and o.run.steps[i].scan is None for i in span)
    for name in NAMES:
        s = o.steps[name]
        assert all(s[i].n_accepted == 0 for i in span)
        trace = np.array([np.trace(x.covariance) for x in s])
        assert np.all(np.diff(trace[ev.step - 1 : ev.end_step + 1]) > 0), name
        assert trace[ev.end_step + 1] < 0.5 * trace[ev.end_step], name
        # The fault did matter: driving blind the error grew past the target.
        assert o.errors(name)[span].max() > 2 * TARGET_M


@pytest.mark.parametrize("fault", ["ghost", "misclassification"])
def test_corrupted_features_are_rejected_by_the_gate(fault):
    o = outcome(fault)
    ev = _event(o, fault)
    for name in NAMES:
        n_bad = n_bad_matched = 0
        for data, est in zip(o.run.steps[ev.step : ev.end_step + 1],
                             o.steps[name][ev.step : ev.end_step + 1], strict=True):  # fmt: skip
            matched = {m.feature_index for m in est.associations.matches}
            for j, f in enumerate(data.features):
                bad = f.true_kind is None if fault == "ghost" else f.true_kind not in (None, f.kind)
                n_bad += bad
                n_bad_matched += bad and j in matched
        assert n_bad >= 10, "the fault injected too little to test"
        assert n_bad_matched <= 0.1 * n_bad, (name, n_bad_matched, n_bad)


def test_wheel_slip_is_recovered_at_its_step_and_needs_the_recovery():
    o = outcome("slip")
    ev = _event(o, "slip")
    for name in NAMES:
        assert [s.index for s in o.steps[name] if s.recovered] == [ev.step], name
    # Without the re-association the slipped step's features gate out and the filter is lost.
    sc = o.scenario.with_overrides(
        estimators={"recovery_sigma_xy_m": 0.0, "recovery_sigma_theta_deg": 0.0}
    )
    ekf = estimators.create("ekf", sc.world_map, sc.estimators, sonar=sc.sonar)
    ekf.initialize(o.run.initial_pose, sc.estimators.initial_covariance)
    poses = np.array([ekf.step(s).pose for s in o.run.steps])
    err = np.hypot(*(poses[:, :2] - o.run.poses_true[:, :2]).T)
    assert err[ev.end_step + 1 : ev.end_step + 1 + TARGET_STEPS].min() > 0.2


@pytest.mark.parametrize("name", NAMES)
def test_kidnapping_is_declared_after_the_configured_run_of_suspicious_steps(name):
    o = outcome("kidnap")
    ev = _event(o, "kidnap")
    need = o.scenario.estimators.kidnap_steps
    steps = o.steps[name]
    declared = [s.index for s in steps if s.kidnap_detected]
    assert declared and declared[0] == ev.step + need - 1
    thr = o.scenario.estimators.kidnap_nis_threshold
    assert all(s.innovation_stat > thr for s in steps[ev.step : declared[0] + 1])
    assert not any(s.kidnap_detected for s in steps[: ev.step])
    assert o.final[name].kidnap_steps[0] == declared[0]


@pytest.mark.parametrize("fault", [*RECOVERING, "kidnap"])
def test_summary_and_table_say_what_happened(fault, tmp_path):
    sc = load_scenario(SCENARIOS / f"faults_{fault}.toml")
    res = runner.run(sc, "ekf", record=False)
    res.write(tmp_path, timing=False)
    summary = json.loads((tmp_path / "summary.json").read_text())
    (ev,) = summary["faults"]
    o = outcome(fault)
    want = _event(o, fault)
    assert (ev["kind"], ev["step"], ev["end_step"]) == (fault, want.step, want.end_step)
    assert ev["detail"] == want.detail
    table = format_run_table(RunSummary.from_dict(summary))
    assert f"{fault}: {want.detail}" in table and table == res.table
    kidnaps = summary["estimators"]["ekf"].get("kidnap_steps", [])
    if fault == "kidnap":
        assert kidnaps == [s.index for s in o.steps["ekf"] if s.kidnap_detected]
        assert f"declared a kidnapping at step {kidnaps[0]}" in table
    else:
        assert kidnaps == []


# ---- the [faults] spans of ghost walls and misclassification


def _clean_run(n: int = 10) -> tuple[StepData, ...]:
    z, cov = np.array([0.5, 1.0]), np.eye(2) * 1e-3
    wall = Feature(FeatureKind.WALL, z, cov, true_kind=FeatureKind.WALL)
    return tuple(StepData(i, None, (wall,), np.array([float(i), 0.0, 0.0])) for i in range(n))


@pytest.mark.parametrize(
    ("table", "span"),
    [
        ({"ghost_rate": 5.0, "ghost_start_step": 3, "ghost_end_step": 5}, (3, 5)),
        ({"ghost_rate": 5.0, "ghost_start_step": 7}, (7, 9)),
        ({"ghost_rate": 5.0, "ghost_start_step": 8, "ghost_end_step": 50}, (8, 9)),
        (
            {
                "misclassification_rate": 1.0,
                "misclassification_start_step": 2,
                "misclassification_end_step": 4,
            },
            (2, 4),
        ),
        ({"misclassification_rate": 1.0}, (1, 9)),
    ],
)
def test_rate_faults_touch_exactly_their_span(table, span):
    faults = section_from_table(FaultsConfig, table, path="s.toml", section="faults")
    out, events = apply_faults(
        _clean_run(), faults, np.random.default_rng(0), sigma_bearing_rad=0.05, sigma_range_m=0.03
    )

    def seen(s: StepData) -> list:
        return [(f.kind, f.z.tolist()) for f in s.features]

    touched = [i for i, s in enumerate(out) if seen(s) != seen(_clean_run()[i])]
    assert touched == list(range(span[0], span[1] + 1))
    (ev,) = events
    assert (ev.step, ev.end_step) == span and f"stops {span[0]}–{span[1]}" in ev.detail


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"ghost_start_step": 0}, "faults.ghost_start_step"),
        ({"ghost_start_step": 5, "ghost_end_step": 4}, "faults.ghost_end_step"),
        ({"misclassification_end_step": -3}, "faults.misclassification_end_step"),
        ({"misclassification_start_step": 1.5}, "faults.misclassification_start_step"),
        ({"ghost_end": 4}, "faults.ghost_end"),
    ],
)
def test_bad_fault_spans_name_the_field(table, field):
    with pytest.raises(GraphlocError) as info:
        section_from_table(FaultsConfig, table, path="s.toml", section="faults")
    assert info.value.field == field and "s.toml" in str(info.value)


def test_comparison_results_and_report_count_the_kidnapping_alarms():
    sc = load_scenario(SCENARIOS / "faults_kidnap.toml")
    record = run_trial(sc, 0, sc.seed, names=("odometry", "ekf"))
    assert record["estimators"]["ekf"]["kidnap_steps"] == [
        s.index for s in outcome("kidnap").steps["ekf"] if s.kidnap_detected
    ]
    assert "kidnap_steps" not in record["estimators"]["odometry"]
    results = aggregate([record], sc.name, 1)
    assert results.estimators["ekf"].kidnap_trials == 1
    assert results.estimators["odometry"].kidnap_trials == 0
    report = markdown_report(results)
    assert "## Injected faults" in report and "kidnap: robot carried 5 stops" in report
    assert "EKF, graphloc (walls and corners): declared a kidnapping in 1 of 1 trial(s)" in report
    assert "odometry only: declared" not in report


def test_the_recording_logs_the_fault_and_the_detection_at_their_steps(tmp_path):
    from rerun.chunk import RrdReader

    from graphloc.outputs import entities

    sc = load_scenario(SCENARIOS / "faults_kidnap.toml")
    runner.run(sc, "ekf").write(tmp_path, timing=False)
    events = []
    for chunk in RrdReader(tmp_path / "run.rrd").stream().to_chunks():
        if chunk.entity_path == "/" + entities.EVENTS:
            batch = chunk.to_record_batch()
            col = {n: batch.column(i).to_pylist() for i, n in enumerate(batch.schema.names)}
            events += [(s, t[0]) for s, t in zip(col["step"], col["TextLog:text"], strict=True)]
    ev = _event(outcome("kidnap"), "kidnap")
    declared = [s.index for s in outcome("kidnap").steps["ekf"] if s.kidnap_detected]
    assert (ev.step, f"fault at step {ev.step}: kidnap: {ev.detail}") in events
    for k in declared:
        assert (k, f"step {k}: ekf detected a kidnapping") in events


# ---- multipath and slips beyond the recovery's reach


def test_multipath_candidates_are_farther_echoes_at_a_nearer_walls_bearing():
    from graphloc.estimators.kidnap import multipath_candidates

    R = np.diag([math.radians(3.0) ** 2, 0.03**2])
    wall = Feature(FeatureKind.WALL, np.array([0.50, 1.0]), R)
    ghost = Feature(FeatureKind.WALL, np.array([0.52, 2.1]), R)  # same bearing, 1.1 m later
    other = Feature(FeatureKind.WALL, np.array([2.00, 2.1]), R)  # another bearing: a real wall
    corner = Feature(FeatureKind.CORNER, np.array([1.0, 1.0]), np.eye(2) * 1e-3)
    assert multipath_candidates((wall, ghost, other, corner)).tolist() == [
        False, True, False, False
    ]  # fmt: skip
    assert multipath_candidates((ghost, wall)).tolist() == [True, False]


def test_multipath_echoes_raise_no_kidnapping_alarm():
    sc = load_scenario(SCENARIOS / "faults_ghost.toml").with_overrides(
        faults={"ghost_rate": 3.0, "ghost_start_step": 1, "ghost_end_step": -1}
    )
    run = simulate(sc, sc.seed)
    (ev,) = run.faults
    assert ev.kind == "ghost" and "ghost walls added" in ev.detail
    for name in ("ekf", "isam2"):
        est = estimators.create(name, sc.world_map, sc.estimators, sonar=sc.sonar)
        est.initialize(run.initial_pose, sc.estimators.initial_covariance)
        outs = [est.step(s) for s in run.steps]
        assert not any(o.kidnap_detected for o in outs), name
        err = np.hypot(*(np.array([o.pose[:2] for o in outs]) - run.poses_true[:, :2]).T)
        assert err.max() < TARGET_M, (name, err.max())


def test_a_slip_beyond_the_recoverys_reach_is_declared_a_kidnapping(recwarn):
    sc = load_scenario(SCENARIOS / "faults_slip.toml").with_overrides(
        faults={"slip_m": 1.0, "slip_rad": 0.3}  # beyond recovery_sigma_* (0.2 m, 10°)
    )
    run = simulate(sc, sc.seed)
    (ev,) = run.faults
    est = estimators.create("ekf", sc.world_map, sc.estimators, sonar=sc.sonar)
    est.initialize(run.initial_pose, sc.estimators.initial_covariance)
    outs = [est.step(s) for s in run.steps]
    assert all(np.isfinite(o.pose).all() for o in outs)
    declared = [o.index for o in outs if o.kidnap_detected]
    need = sc.estimators.kidnap_steps
    assert declared and declared[0] == ev.step + need - 1
    assert not [w for w in recwarn if issubclass(w.category, RuntimeWarning)]
