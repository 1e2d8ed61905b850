"""iSAM2 in segments (``isam2_segment_steps``): same answers as one tree, bounded live tree.

A segment boundary hands the new tree the old tree's marginal of the last pose, at its
linearization point: the online estimates and covariances equal the single tree's to
rounding, the final trajectory is the full-graph optimum (batch's), and the live tree
holds at most ``S + 1`` poses. With map lines as variables segments do not apply.
"""

from __future__ import annotations

import dataclasses
import functools
from pathlib import Path

import gtsam
import numpy as np
import pytest

from factors.lines import wrap_angle
from graphloc import estimators
from graphloc.cli import main
from graphloc.config import EstimatorsConfig
from graphloc.config_loader import section_from_table
from graphloc.errors import FieldError, GraphlocError
from graphloc.estimators.isam2 import FINAL_FLOOR
from graphloc.runner import simulate
from graphloc.sensing.synthetic import (
    OCTAGON_SONAR,
    octagon_loop_poses,
    octagon_loop_steps,
    octagon_map,
    room_map,
    synthetic_run,
)
from graphloc.world.scenario import default_scenario_path, load_scenario

FIELD = "estimators.isam2_segment_steps"


@dataclasses.dataclass(frozen=True, eq=False)  # hashed by identity: a cache key
class Workload:
    """One run: map, settings, steps, first pose and its covariance."""

    world: object
    config: EstimatorsConfig
    sonar: object
    steps: tuple
    pose0: np.ndarray
    cov0: np.ndarray


@functools.cache
def corridor() -> Workload:
    """The paper's corridor (103 stops), the bundled scenario's settings."""
    sc = load_scenario(default_scenario_path())
    run = simulate(sc, 2007)
    pose0 = np.asarray(run.poses_true[0], dtype=float)
    cov0 = sc.estimators.initial_covariance
    return Workload(sc.world_map, sc.estimators, sc.sonar, tuple(run.steps), pose0, cov0)


@functools.cache
def loop(n_steps: int) -> Workload:
    """The benchmark's loop room: 8 walls, all within the sonar's reach from every stop."""
    config, sonar = EstimatorsConfig(), OCTAGON_SONAR
    steps = tuple(octagon_loop_steps(n_steps))
    pose0 = octagon_loop_poses(0)
    return Workload(octagon_map(), config, sonar, steps, pose0, config.initial_covariance)


@functools.cache
def run(w: Workload, name: str = "isam2", S: int = 0, **overrides):
    """``(estimator, online estimates, final trajectory, live-tree pose counts per step)``.

    Cached: callers only read what it returns.
    """
    cfg = dataclasses.replace(w.config, isam2_segment_steps=S, **overrides)
    est = estimators.create(name, w.world, cfg, sonar=w.sonar)
    est.initialize(w.pose0, w.cov0)
    online, live = [], []
    for data in w.steps:
        online.append(est.step(data))
        if name == "isam2":
            live.append(est.isam.getLinearizationPoint().size())
    return est, online, est.finish(), live


def pose_diff(a, b) -> float:
    d = np.asarray(a, dtype=float) - np.asarray(b, dtype=float)
    d[..., 2] = wrap_angle(d[..., 2])
    return float(np.abs(d).max())


def cov_diff(a, b) -> float:
    """Largest entry of ``a − b`` over the largest entry of ``b``."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    return float(np.abs(a - b).max() / np.abs(b).max())


# Online agreement with one tree (m and rad; covariances relative to the largest entry).
# Measured: corridor 1.5e-9 / 6e-8, loop 3e-8 / 9e-7 — the level at which one tree itself
# moves when one earlier pose is nudged by 1e-14 (checked below).
ONLINE = {"corridor": (1e-8, 1e-6), "loop": (2e-7, 1e-5)}


@pytest.mark.parametrize("S", [1, 3, 7])
@pytest.mark.parametrize("workload", ["corridor", "loop"])
def test_online_estimates_and_covariances_equal_one_tree(workload, S):
    w = corridor() if workload == "corridor" else loop(300)
    _, one, _, _ = run(w)
    _, seg, _, _ = run(w, S=S)
    pose_tol, cov_tol = ONLINE[workload]
    assert [e.index for e in seg] == [e.index for e in one]
    # Same associations at every step: the handoff changes no gate decision.
    assert [e.n_accepted for e in seg] == [e.n_accepted for e in one]
    assert max(pose_diff(a.pose, b.pose) for a, b in zip(seg, one, strict=True)) < pose_tol
    assert (
        max(cov_diff(a.covariance, b.covariance) for a, b in zip(seg, one, strict=True)) < cov_tol
    )


def test_the_default_segment_length_on_a_run_longer_than_it():
    w = loop(1100)  # handoffs at steps 250, 500, 750 and 1000
    assert EstimatorsConfig().isam2_segment_steps == 250
    _, one, tr_one, live_one = run(w)
    _, seg, tr_seg, live = run(w, S=250)
    assert max(pose_diff(a.pose, b.pose) for a, b in zip(seg, one, strict=True)) < 2e-7
    assert max(cov_diff(a.covariance, b.covariance) for a, b in zip(seg, one, strict=True)) < 1e-5
    assert max(live) == 251 and live[-1] == 1100 - 1000 + 1 and live_one[-1] == 1100
    # finish() on the whole graph: the one tree's final trajectory (to its convergence).
    assert pose_diff(tr_seg.poses, tr_one.poses) < 1e-5


def test_a_rounding_nudge_moves_one_tree_by_less_than_the_loop_tolerance():
    """The loop tolerance above covers rounding: a 1e-14 nudge of one pose in one tree
    moves the later estimates by less than it.

    How far a nudge moves them is the machine's rounding (4e-8 m on one machine, 2e-13 m on
    another), so only the upper bound is a property of the estimator.
    """
    w = loop(40)
    cfg = dataclasses.replace(w.config, isam2_segment_steps=0)
    out = []
    for eps in (0.0, 1e-14):
        est = estimators.create("isam2", w.world, cfg, sonar=w.sonar)
        est.initialize(w.pose0, w.cov0)
        poses = []
        for data in w.steps:
            if data.index == 20:
                est.pose = gtsam.Pose2(est.pose.x() + eps, est.pose.y(), est.pose.theta())
            poses.append(est.step(data).pose)
        out.append(np.array(poses))
    moved = max(pose_diff(a, b) for a, b in zip(*out, strict=True))
    assert moved < ONLINE["loop"][0]


@pytest.mark.parametrize("S", [1, 3, 7])
def test_final_trajectory_is_one_trees_and_batchs_on_the_corridor(S):
    w = corridor()
    _, _, tr_one, _ = run(w)
    _, on_seg, tr_seg, _ = run(w, S=S)
    _, _, tr_batch, _ = run(w, "batch")
    n = len(w.steps)
    assert tr_seg.poses.shape == (n, 3) and tr_seg.indices.tolist() == list(range(n))
    assert pose_diff(tr_seg.poses, tr_one.poses) < 1e-8  # measured 1.4e-9
    assert pose_diff(tr_seg.poses, tr_batch.poses) < 1e-8
    assert cov_diff(tr_seg.covariances, tr_batch.covariances) < 1e-6  # measured 1e-7
    # The smoothed trajectory is not the online one: finish() did smooth across segments.
    online = np.array([e.pose for e in on_seg])
    assert pose_diff(tr_seg.poses, online) > 1e-4


@pytest.mark.parametrize("S", [1, 3, 7])
def test_final_trajectory_on_the_loop_is_batchs_to_one_trees_convergence(S):
    # iSAM2's forced relinearization stalls at a few 1e-6 on this graph with one tree
    # too (S = 0 vs batch: 2.4e-6): the segments add nothing to that.
    w = loop(300)
    _, _, tr_one, _ = run(w)
    _, _, tr_seg, _ = run(w, S=S)
    _, _, tr_batch, _ = run(w, "batch")
    assert pose_diff(tr_one.poses, tr_batch.poses) < 1e-5
    assert pose_diff(tr_seg.poses, tr_batch.poses) < 1e-5
    assert pose_diff(tr_seg.poses, tr_one.poses) < 1e-5
    assert cov_diff(tr_seg.covariances, tr_batch.covariances) < 1e-3


@pytest.mark.parametrize("S", [1, 2, 7])
def test_the_live_tree_holds_at_most_S_plus_one_poses(S):
    w = corridor()
    est, _, _, live = run(w, S=S)
    n = len(w.steps)
    # Step k (0-based) lives in the segment started at S·⌊k/S⌋, with the boundary pose.
    expected = [k + 1 if k < S else k - S * (k // S) + 2 for k in range(n)]
    assert live == expected
    assert max(live) == S + 1
    # After finish() one tree holds the whole run again.
    assert est.isam.getLinearizationPoint().size() == n
    _, _, _, live_one = run(w)
    assert live_one == list(range(1, n + 1))


def test_a_new_segment_every_step_works():
    w = corridor()
    _, online, tr, live = run(w, S=1)
    assert live[0] == 1 and set(live[1:]) == {2}
    assert all(np.isfinite(e.pose).all() and np.isfinite(e.covariance).all() for e in online)
    _, _, tr_batch, _ = run(w, "batch")
    assert pose_diff(tr.poses, tr_batch.poses) < 1e-8
    # A fresh estimator: a second finish() re-converges the one tree, same trajectory.
    cfg = dataclasses.replace(w.config, isam2_segment_steps=1)
    est = estimators.create("isam2", w.world, cfg, sonar=w.sonar)
    est.initialize(w.pose0, w.cov0)
    for data in w.steps:
        est.step(data)
    assert est.segment_steps == 1
    first, again = est.finish(), est.finish()
    assert pose_diff(first.poses, tr.poses) < 1e-12
    assert pose_diff(again.poses, first.poses) < 1e-8  # iSAM2 converge() noise: 1.5e-9


def _refining(n_steps: int, seed: int, **overrides) -> Workload:
    steps, _, pose0, cov0 = synthetic_run(n_steps, np.random.default_rng(seed), corners=True)
    cfg = EstimatorsConfig(map_sigma_alpha_deg=1.0, map_sigma_rho_m=0.05, **overrides)
    return Workload(room_map(), cfg, None, tuple(steps), pose0, cov0)


@pytest.mark.parametrize("name", ["isam2", "isam2_refine"])
@pytest.mark.parametrize("S", [3, 7])
def test_segments_with_line_variables_equal_one_tree(name, S):
    # Relinearization off: every factor stays at its first linearization point, where the
    # handoff's joint marginal of the last pose and the live lines is exact, so the online
    # estimates and marginals are one tree's to rounding.
    w = _refining(40, 21, relinearize_threshold=1e3)
    est0, on0, tr0, _ = run(w, name, S=0)
    est3, on3, tr3, _ = run(w, name, S=S)
    assert est3.segment_steps == S and est0.segment_steps == 0
    assert [e.n_accepted for e in on3] == [e.n_accepted for e in on0]
    assert max(pose_diff(a.pose, b.pose) for a, b in zip(on3, on0, strict=True)) < 1e-9
    assert max(cov_diff(a.covariance, b.covariance) for a, b in zip(on3, on0, strict=True)) < 1e-8
    # The final solve is of the whole graph either way: the same optimum, to the level at
    # which the final relinearization updates stop (FINAL_FLOOR).
    assert pose_diff(tr3.poses, tr0.poses) < FINAL_FLOOR
    np.testing.assert_allclose(tr3.map_lines, tr0.map_lines, atol=FINAL_FLOOR)


def test_segments_bound_the_live_tree_with_line_variables():
    w = _refining(40, 21)
    est = estimators.create(
        "isam2_refine", w.world, dataclasses.replace(w.config, isam2_segment_steps=5)
    )
    est.initialize(w.pose0, w.cov0)
    live = []
    for data in w.steps:
        est.step(data)
        size = est.isam.getLinearizationPoint().size()
        live.append(size - len(est.builder.line_key_of))
    assert max(live) <= 6  # S + 1 poses, besides the lines
    tr = est.finish()
    _, _, one, _ = run(w, "isam2_refine", S=0)
    assert pose_diff(tr.poses, one.poses) < FINAL_FLOOR
    np.testing.assert_array_equal(tr.map_sightings, one.map_sightings)


def test_zero_is_one_tree():
    w = corridor()
    est, _, _, live = run(w, S=0)
    assert est.segment_steps == 0 and live == list(range(1, len(w.steps) + 1))
    assert EstimatorsConfig(isam2_segment_steps=0).isam2_segment_steps == 0


@pytest.mark.parametrize(
    ("value", "message"),
    [(-1, "[0, 1e+06]"), (-500, "[0, 1e+06]"), (2.5, "integer"), (500.0, "integer"),
     (True, "integer"), ("500", "integer")],
)  # fmt: skip
def test_bad_segment_steps_name_the_field(value, message):
    with pytest.raises(GraphlocError) as info:
        section_from_table(
            EstimatorsConfig, {"isam2_segment_steps": value}, path="s.toml", section="estimators"
        )
    assert info.value.field == FIELD
    assert "s.toml" in str(info.value) and message in str(info.value)
    # Built in code, the section refuses the same values itself.
    with pytest.raises(FieldError) as direct:
        EstimatorsConfig(isam2_segment_steps=value)
    assert direct.value.field == "isam2_segment_steps"


def test_segment_steps_accepts_numpy_integers():
    assert EstimatorsConfig(isam2_segment_steps=np.int64(7)).isam2_segment_steps == 7


def _scenario_with(tmp_path: Path, line: str) -> Path:
    """The bundled corridor scenario with ``line`` in an ``[estimators]`` table."""
    src = default_scenario_path()
    text = src.read_text()
    map_path = (src.parent / "../maps/corridor.toml").resolve()
    text = text.replace('map = "../maps/corridor.toml"', f'map = "{map_path.as_posix()}"')
    assert "[estimators]" not in text
    path = tmp_path / "scenario.toml"
    path.write_text(f"{text}\n[estimators]\n{line}\n")
    return path


def test_the_setting_is_read_from_a_scenario_file(tmp_path):
    sc = load_scenario(_scenario_with(tmp_path, "isam2_segment_steps = 7"))
    assert sc.estimators.isam2_segment_steps == 7


@pytest.mark.parametrize("line", ["isam2_segment_steps = -1", "isam2_segment_steps = 2.5"])
def test_a_bad_value_in_a_scenario_file_is_one_line_and_exit_2(tmp_path, capsys, line):
    path = _scenario_with(tmp_path, line)
    out = tmp_path / "out"
    code = main(["run", str(path), "--out", str(out), "--no-rerun", "-q"])
    err = capsys.readouterr().err.strip().splitlines()
    assert code == 2 and len(err) == 1, err
    assert "scenario.toml" in err[0] and FIELD in err[0]
    assert not out.exists()


def test_segments_with_the_odometry_calibration_equal_one_tree():
    # c is in every odometry factor: each segment starts from the joint marginal of the
    # last pose and c, exact at the linearization point.
    from graphloc import runner

    sc = runner.resolve_scenario("corridor_short").with_overrides(
        odometry={"calibration_sigma_radius": 1e-3, "calibration_sigma_wheelbase": 2e-3},
        estimators={"calibrate_odometry": True},
    )
    sim = simulate(sc, 3)
    out = {}
    for S in (0, 4):
        cfg = dataclasses.replace(sc.estimators, isam2_segment_steps=S)
        est = estimators.create("isam2", sc.world_map, cfg, sonar=sc.sonar)
        est.initialize(sim.initial_pose, sim.initial_covariance)
        online = [est.step(d) for d in sim.steps]
        out[S] = (est, online, est.finish())
    (e0, on0, tr0), (e4, on4, tr4) = out[0], out[4]
    assert e4.segment_steps == 4 and len(sim.steps) > 8
    assert max(pose_diff(a.pose, b.pose) for a, b in zip(on4, on0, strict=True)) < 1e-9
    assert max(cov_diff(a.covariance, b.covariance) for a, b in zip(on4, on0, strict=True)) < 1e-8
    assert np.abs(e4.calibration - e0.calibration).max() < 1e-9
    assert pose_diff(tr4.poses, tr0.poses) < FINAL_FLOOR
