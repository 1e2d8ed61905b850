"""Whole-run simulation: structure, the documented random streams, determinism."""

from __future__ import annotations

import numpy as np

from graphloc.measurements import Feature, FeatureKind
from graphloc.sensing.simulation import simulate_run
from graphloc.world.motion import plan_stops, simulate_odometry
from graphloc.world.scenario import bundled_datasets_dir, load_scenario

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"


def fake_sense(world_map, pose_world, config, rng):
    """One draw per stop, so the sonar stream's position is observable."""
    value = rng.standard_normal()
    f = Feature(kind=FeatureKind.WALL, z=np.array([0.0, value]), covariance=np.eye(2))
    return ("scan", float(pose_world[0])), (f,)


def test_run_structure_and_streams():
    sc = load_scenario(SHORT)
    run = simulate_run(sc, sense=fake_sense)
    poses = plan_stops(sc.path.waypoints, sc.path.step_m, sc.path.laps)
    np.testing.assert_array_equal(run.poses_true, poses)
    assert [s.index for s in run.steps] == list(range(len(poses)))
    assert run.steps[0].odometry is None
    # The documented streams: spawn(2) from default_rng(seed); odometry first, sonar second.
    odo_rng, sonar_rng = np.random.default_rng(sc.seed).spawn(2)
    odo = simulate_odometry(poses, sc.odometry, odo_rng)
    for step, inc in zip(run.steps[1:], odo, strict=True):
        np.testing.assert_array_equal(step.odometry.delta, inc.delta)
        np.testing.assert_array_equal(step.odometry.covariance, inc.covariance)
    expected = sonar_rng.standard_normal(len(poses))
    got = [s.features[0].z[1] for s in run.steps]
    np.testing.assert_array_equal(got, expected)
    for step, p in zip(run.steps, poses, strict=True):
        np.testing.assert_array_equal(step.pose_true, p)
        assert step.scan == ("scan", float(p[0]))


def test_seed_argument_overrides_scenario_seed():
    sc = load_scenario(SHORT)
    a = simulate_run(sc, seed=sc.seed, sense=fake_sense)
    b = simulate_run(sc.with_overrides(seed=sc.seed + 1), sense=fake_sense)
    c = simulate_run(sc, seed=sc.seed + 1, sense=fake_sense)
    assert c.scenario.seed == sc.seed + 1
    d_a = np.array([s.odometry.delta for s in a.steps[1:]])
    d_b = np.array([s.odometry.delta for s in b.steps[1:]])
    d_c = np.array([s.odometry.delta for s in c.steps[1:]])
    np.testing.assert_array_equal(d_b, d_c)
    assert not np.array_equal(d_a, d_b)


def test_real_sonar_run_is_bit_identical_per_seed():
    sc = load_scenario(SHORT)
    a, b = simulate_run(sc), simulate_run(sc)
    assert len(a.steps) == 21
    for sa, sb in zip(a.steps, b.steps, strict=True):
        assert len(sa.features) == len(sb.features)
        for fa, fb in zip(sa.features, sb.features, strict=True):
            assert fa.kind == fb.kind
            np.testing.assert_array_equal(fa.z, fb.z)
    assert sum(len(s.features) for s in a.steps) > 0
