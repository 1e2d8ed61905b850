"""Global localization: an unknown start found from the sweeps, never declared too early."""

from __future__ import annotations

import dataclasses
from pathlib import Path

import numpy as np
import pytest

from factors.lines import wrap_angle
from graphloc.config import StartConfig
from graphloc.evaluation.global_localization import (
    GlobalSummary,
    calibration_table,
    wrong_steps,
)
from graphloc.evaluation.run_summary import RunSummary
from graphloc.runner import localize_many, resolve_scenario, run, simulate
from graphloc.world.scenario import load_scenario

# A 10 m x 6 m room, empty: a half turn about its centre maps it onto itself, so every pose
# has a twin that explains every sweep as well.
ROOM = """name = "box"
[[walls]]
start = [0.0, 0.0]
end = [10.0, 0.0]
[[walls]]
start = [10.0, 0.0]
end = [10.0, 6.0]
[[walls]]
start = [10.0, 6.0]
end = [0.0, 6.0]
[[walls]]
start = [0.0, 6.0]
end = [0.0, 0.0]
"""

BOX_RUN = """name = "box_run"
map = "box.toml"
seed = 5
[path]
waypoints = [[2.0, 2.0], [8.0, 2.0], [8.0, 4.0]]
step_m = 1.0
[start]
known = false
"""


def _unknown(name: str):
    return resolve_scenario(name).with_overrides(start=StartConfig(known=False))


def test_office_unknown_start_is_found() -> None:
    sim = simulate(_unknown("office"), 4)
    loc = localize_many(sim, ["ekf"])["ekf"]
    g = GlobalSummary.of(loc.global_start, loc.online_poses, sim.poses_true)
    assert g.localized_step is not None
    assert g.error_at_localized_m < 0.5
    assert not g.false_lock
    assert len(loc.poses) == len(sim.steps)
    # Before the declaration the score says the estimate may be wrong; after, that it is not.
    assert g.lost_score[g.localized_step - 1] > 0.0
    assert max(g.lost_score[g.localized_step + 1 :]) < 0.5


def test_symmetric_room_is_never_declared(tmp_path: Path) -> None:
    (tmp_path / "box.toml").write_text(ROOM)
    (tmp_path / "run.toml").write_text(BOX_RUN)
    sim = simulate(load_scenario(tmp_path / "run.toml"))
    loc = localize_many(sim, ["ekf"])["ekf"]
    assert loc.global_start.localized_step is None
    assert np.all(np.asarray(loc.global_start.lost_score) >= 0.3)
    assert np.all(np.isfinite(loc.online_poses))


def _box_tracker(tmp_path: Path):
    """The symmetric room's run and a hypothesis tracker on its settings."""
    from graphloc.estimators.multi_hypothesis import HypothesisTracker

    (tmp_path / "box.toml").write_text(ROOM)
    (tmp_path / "run.toml").write_text(BOX_RUN)
    sim = simulate(load_scenario(tmp_path / "run.toml"))
    sc = sim.scenario
    return sim, HypothesisTracker(sc.world_map, sc.estimators, sc.sonar, sc.start)


def test_tracked_hypotheses_hold_both_twins(tmp_path: Path) -> None:
    sim, tracker = _box_tracker(tmp_path)
    for data in sim.steps[:4]:
        ts = tracker.step(data)
    truth = sim.poses_true[3]
    twin = np.array([10.0 - truth[0], 6.0 - truth[1], wrap_angle(truth[2] + np.pi)])

    def weight_near(p: np.ndarray) -> float:
        near = (np.hypot(*(ts.poses[:, :2] - p[:2]).T) < 0.5) & (
            np.abs(wrap_angle(ts.poses[:, 2] - p[2])) < 0.1
        )
        return float(ts.weights[near].sum())

    assert weight_near(truth) > 0.2
    assert weight_near(twin) > 0.2


def test_summary_json_carries_the_global_block(tmp_path: Path) -> None:
    result = run(_unknown("corridor_short"), "ekf", seed=2, record=False)
    result.write(tmp_path, timing=False)
    doc = RunSummary.from_dict(__import__("json").loads((tmp_path / "summary.json").read_text()))
    g = doc.estimators["ekf"].global_localization
    assert g == result.summary.estimators["ekf"].global_localization
    assert len(g.lost_score) == result.summary.steps
    assert all(0.0 <= s <= 1.0 for s in g.lost_score)


def test_relocalized_after_a_declared_kidnapping() -> None:
    sc = resolve_scenario("faults_kidnap").with_overrides(start=StartConfig(relocalize=True))
    sim = simulate(sc, 1)
    loc = localize_many(sim, ["ekf"])["ekf"]
    g = GlobalSummary.of(loc.global_start, loc.online_poses, sim.poses_true)
    assert g.localized_step == 0
    assert g.kidnaps and g.kidnaps[0][1] is not None
    declared, again = g.kidnaps[0]
    assert again - declared <= 10
    assert not g.false_lock
    assert not wrong_steps(loc.online_poses[again:], sim.poses_true[again:]).any()


def test_default_start_runs_as_before() -> None:
    sim = simulate("corridor_short", 3)
    loc = localize_many(sim, ["ekf"])["ekf"]
    assert loc.global_start is None


def test_calibration_table_counts_each_step_once() -> None:
    scores = [np.array([0.0, 0.005, 0.05, 0.3, 0.9]), np.array([0.01, 1.0])]
    wrong = [np.array([False, True, False, True, True]), np.array([False, False])]
    table = calibration_table(scores, wrong)
    assert sum(b.steps for b in table) == 7
    assert [(b.steps, b.wrong) for b in table] == [(3, 1), (1, 0), (1, 1), (2, 1)]


@pytest.mark.parametrize("bad", [0.4, 1.0, float("nan")])
def test_declare_weight_range(bad: float) -> None:
    from graphloc.errors import FieldError

    with pytest.raises(FieldError):
        StartConfig(declare_weight=bad)


@pytest.mark.parametrize("known", [True, False])
def test_mcl_tracks_and_localizes_globally(known: bool) -> None:
    sc = resolve_scenario("office").with_overrides(start=StartConfig(known=known))
    sim = simulate(sc, 2)
    loc = localize_many(sim, ["mcl"])["mcl"]
    err = np.hypot(*(loc.online_poses[:, :2] - sim.poses_true[:, :2]).T)
    assert np.all(np.isfinite(loc.online_poses))
    assert err[10:].max() < 0.5
    if not known:  # a uniform start is far off at first
        assert err[0] > 0.5


def test_mcl_is_not_among_the_compared_line_estimators() -> None:
    from graphloc import estimators

    assert "mcl" not in estimators.ESTIMATOR_NAMES
    assert estimators.create("mcl", resolve_scenario("office").world_map).name == "mcl"


def test_compare_reports_global_localization(tmp_path: Path) -> None:
    from graphloc.comparison import compare
    from graphloc.evaluation.comparison_results import ComparisonSummary

    result = compare(_unknown("corridor_short"), trials=2, seed=11)
    g = result.estimators["ekf"].global_localization
    assert g is not None and 0.0 <= g.localized_fraction <= 1.0
    steps = sum(b.steps for b in g.calibration)
    assert steps == 2 * result.steps
    files = result.write(tmp_path)
    doc = __import__("json").loads((tmp_path / "results.json").read_text())
    back = ComparisonSummary.from_dict(doc)
    assert back.estimators["ekf"].global_localization == g
    assert "## Global localization" in (tmp_path / "report.md").read_text()
    assert "report.md" in {Path(p).name for p in files.values()}


def _record(localized, kidnaps, n=10):
    from graphloc.estimators.localization import GlobalStart

    return GlobalStart(localized, kidnaps, np.zeros(n), np.ones(n, dtype=int))


@pytest.mark.parametrize(
    ("localized", "kidnaps", "wrong_at", "false_lock"),
    [
        (2, (), [], False),
        (2, (), [2], True),  # declared while wrong
        (2, (), [5], True),  # wrong later, never declared lost
        (2, ((7, 9),), [5, 6], False),  # the declaration at 7 ends the wrong stretch
        (2, ((4, 5),), [6], True),  # relocalized at 5, then wrong with nothing declared
        (2, ((4, None),), [4, 5, 6], False),  # lost, and says so
    ],
)
def test_false_lock(localized, kidnaps, wrong_at, false_lock) -> None:
    truth = np.zeros((10, 3))
    poses = truth.copy()
    poses[wrong_at, 0] = 1.0
    g = GlobalSummary.of(_record(localized, kidnaps), poses, truth)
    assert g.false_lock is false_lock


def test_a_wide_prior_is_searched_within() -> None:
    sc = resolve_scenario("office").with_overrides(
        estimators={"initial_sigma_xy_m": 1.0, "initial_sigma_theta_deg": 30.0},
        start=StartConfig(relocalize=True),
    )
    sim = simulate(sc, 2)
    loc = localize_many(sim, ["ekf"])["ekf"]
    g = GlobalSummary.of(loc.global_start, loc.online_poses, sim.poses_true)
    assert g.localized_step is not None and g.localized_step > 0  # searched, then declared
    assert not g.false_lock
    assert not wrong_steps(
        loc.online_poses[g.localized_step :], sim.poses_true[g.localized_step :]
    ).any()


BOX_KIDNAP = """name = "box_kidnap"
map = "box.toml"
seed = 5
[path]
waypoints = [[2.0, 1.5], [8.0, 1.5], [8.0, 4.5], [2.0, 4.5], [2.0, 1.5]]
step_m = 1.0
laps = 3
[faults]
kidnap_step = 12
kidnap_skip_steps = 4
[start]
relocalize = true
"""


def test_symmetric_room_is_not_relocalized_while_both_twins_fit(tmp_path: Path) -> None:
    (tmp_path / "box.toml").write_text(ROOM)
    (tmp_path / "run.toml").write_text(BOX_KIDNAP)
    sim = simulate(load_scenario(tmp_path / "run.toml"))
    g = localize_many(sim, ["ekf"])["ekf"].global_start
    assert g.kidnaps, "the carried robot is noticed"
    assert all(again is None for _, again in g.kidnaps)


def test_a_newborn_on_a_tracked_place_merges_into_it(tmp_path: Path) -> None:
    sim, tracker = _box_tracker(tmp_path)
    merge_m = tracker.settings.merge_xy_m
    for i, data in enumerate(sim.steps[:5]):
        tracker.step(data)
        truth = sim.poses_true[i]
        at_truth = [h for h in tracker.hyps if np.hypot(*(h.pose[:2] - truth[:2])) < merge_m]
        # Every sweep proposes the true place again; it stays the one filter from the first.
        assert len(at_truth) == 1
        assert at_truth[0].age == i
        for b in tracker.buried:  # a place found wanting is not born again
            newborn = [h for h in tracker.hyps if h.age == 0]
            assert all(np.hypot(*(h.pose[:2] - b.pose[:2])) >= merge_m for h in newborn)


def test_corridor_kidnap_is_relocalized_once_its_look_alikes_are_outweighed() -> None:
    # The door recesses repeat every 6 m: each sweep proposes the look-alike places again,
    # and only their scores against the tracked place's own keep them from taking weight.
    sim = simulate("faults_kidnap_relocalize", 2008)
    loc = localize_many(sim, ["ekf"])["ekf"]
    g = GlobalSummary.of(loc.global_start, loc.online_poses, sim.poses_true)
    declared, again = g.kidnaps[0]
    assert again is not None and again - declared <= 10
    assert not g.false_lock


def test_office_kidnap_is_not_locked_onto_the_rings_twin() -> None:
    # The office ring is point-symmetric: the first sweep after this kidnapping proposes only
    # the twin 28 m away and the true place a sweep later, fitting it alike; only the carry
    # prior tells them apart, and it must count in full against the twin tracked first.
    sim = simulate("faults_kidnap_office", 109)
    loc = localize_many(sim, ["ekf"])["ekf"]
    g = GlobalSummary.of(loc.global_start, loc.online_poses, sim.poses_true)
    again = g.kidnaps[0][1]
    assert again is not None
    assert not g.false_lock
    assert not wrong_steps(loc.online_poses[again:], sim.poses_true[again:]).any()


def test_a_hypothesis_the_sweep_does_not_fit_is_weighed_where_it_predicts(tmp_path: Path) -> None:
    # A hypothesis 0.4 m off the true place: its features fall outside its gates. It keeps
    # its place and loses the step's floor against the true one; refitted from a widened
    # covariance it would jump onto the true place and score as if it had been there.
    from graphloc.estimators.multi_hypothesis import _STEP_LOG_FLOOR, _Hypothesis

    sim, tracker = _box_tracker(tmp_path)
    for data in sim.steps[:3]:
        tracker.step(data)
    truth = sim.poses_true[2]
    at = min(tracker.hyps, key=lambda h: np.hypot(*(h.pose[:2] - truth[:2])))
    off_pose = at.pose + np.array([0.4, 0.0, 0.0])
    tracker.hyps = [
        _Hypothesis(None, 0.0, at.pose.copy(), at.cov.copy()),
        _Hypothesis(None, 0.0, off_pose, at.cov.copy()),
    ]
    tracker.buried = []
    tracker.step(sim.steps[3])
    merge_m = tracker.settings.merge_xy_m
    truth = sim.poses_true[3]
    near = [h for h in tracker.hyps if np.hypot(*(h.pose[:2] - truth[:2])) < merge_m]
    off = [h for h in tracker.hyps if h.age == 1 and h not in near]
    assert len(near) == 1 and len(off) == 1
    assert np.hypot(*(off[0].pose[:2] - truth[:2])) > merge_m
    assert near[0].log_w - off[0].log_w == pytest.approx(_STEP_LOG_FLOOR)


@pytest.mark.parametrize("seed", [2079, 2102])
def test_corridor_unknown_start_is_not_locked_onto_a_look_alike(seed: int) -> None:
    # 2079: the corridor turned end for end (its recesses 0.5 m off) fitted the first sweeps
    # only by being refitted from a widened covariance. 2102: the right place was declared,
    # but the filter started from the mixture's covariance, the spread of a rival 65 m away.
    sim = simulate("corridor_unknown_start", seed)
    loc = localize_many(sim, ["ekf"])["ekf"]
    g = GlobalSummary.of(loc.global_start, loc.online_poses, sim.poses_true)
    assert g.localized_step is not None
    assert g.error_at_localized_m < 0.5
    assert not g.false_lock


def test_the_declaring_sweep_is_fused_once() -> None:
    # The declared EKF starts from the leader's prediction to the declaring step and fuses
    # that step's sweep itself: its estimate is the leader filter's own update (the bank's
    # equations), not a second update on the same features from the leader's posterior.
    from graphloc.estimators import create
    from graphloc.estimators.multi_hypothesis import GlobalLocalizer

    sim = simulate("office_unknown_start", 42)
    sc = sim.scenario

    def factory(name: str):
        return create(name, sc.world_map, sc.estimators, sc.sonar)

    glob = GlobalLocalizer("ekf", sc.world_map, sc.estimators, sc.sonar, sc.start, factory)
    leaders = []
    track = glob.tracker.step

    def step_and_keep_the_leader(data):
        ts = track(data)
        leaders.append((ts, glob.tracker.hyps[0].pose.copy(), glob.tracker.hyps[0].cov.copy()))
        return ts

    glob.tracker.step = step_and_keep_the_leader
    glob.initialize(sim.initial_pose, sim.initial_covariance)
    for data in sim.steps:
        est = glob.step(data)
        if glob.active is not None:
            break
    ts, pose, cov = leaders[-1]
    assert ts.declared and glob.active is not None
    np.testing.assert_allclose(est.pose, pose, rtol=0, atol=1e-9)
    np.testing.assert_allclose(est.covariance, cov, rtol=1e-7, atol=1e-12)
    # Fused a second time, the same sweep would shrink the covariance again.
    twice = factory("ekf")
    twice.initialize(pose, cov)
    again = twice.step(dataclasses.replace(data, odometry=None))
    assert np.linalg.det(again.covariance) < 0.9 * np.linalg.det(cov)
