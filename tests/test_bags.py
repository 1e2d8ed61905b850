"""ROS bags written with rosbags' own writers (ROS 1 and ROS 2), imported and localized."""

from __future__ import annotations

import math

import numpy as np
import pytest
from bag_helpers import odometry_poses, write_bag

from graphloc.cli import main
from graphloc.outputs.bag_export import world_covariance_6x6, write_estimate_bag
from graphloc.outputs.trajectory_io import read_tum
from graphloc.runner import run_from_log, simulate
from graphloc.sensing.bag_import import BagTopics, import_bag
from graphloc.sensing.run_log import read_run_log
from graphloc.world.scenario import bundled_datasets_dir

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"


@pytest.fixture(scope="module")
def sim():
    return simulate(SHORT, seed=3)


@pytest.fixture(scope="module", params=[1, 2], ids=["ros1", "ros2"])
def laser_bag(request, sim, tmp_path_factory):
    name = "run.bag" if request.param == 1 else "run_ros2"
    return write_bag(sim, tmp_path_factory.mktemp("bag") / name, request.param)


def test_a_laserscan_bag_becomes_the_runs_sweeps_odometry_and_truth(sim, laser_bag):
    log = import_bag(laser_bag, map_file=sim.scenario.map_path)
    n = sim.steps[0].scan.n_bearings
    assert len(log.pings) == n * len(sim.steps)
    # REP 117: the simulator's missing echoes were written as inf and come back as none.
    ranges = np.concatenate([s.scan.range_m for s in sim.steps])
    np.testing.assert_array_equal(np.isnan(log.pings.range_m), np.isnan(ranges))
    ok = ~np.isnan(ranges)
    np.testing.assert_allclose(log.pings.range_m[ok], ranges[ok], rtol=1e-7)  # float32
    # Increments are the odometry poses' between at each sweep: the run's own increments.
    odo = odometry_poses(sim)
    for k in range(1, len(sim.steps)):
        np.testing.assert_allclose(
            log.odometry.delta[k - 1], sim.steps[k].odometry.delta, atol=1e-6
        )
    np.testing.assert_allclose(log.truth_poses[::10], sim.poses_true, atol=1e-6)
    np.testing.assert_allclose(log.initial_pose, sim.poses_true[0], atol=1e-6)
    assert odo.shape == sim.poses_true.shape


def test_an_imported_bag_localizes(sim, laser_bag, tmp_path):
    out = tmp_path / "log"
    assert main(["import-bag", str(laser_bag), "--out", str(out), "--map",
                 str(sim.scenario.map_path), "-q"]) == 0  # fmt: skip
    result = run_from_log(read_run_log(out), "isam2", record=False)
    est = result.summary.estimators["isam2"]
    assert est.ate_rmse_m < 0.05
    assert est.ate_rmse_m < result.summary.estimators["odometry"].ate_rmse_m


def test_range_pings_with_a_joint_bearing_make_one_sweep_per_stop(sim, tmp_path):
    bag = write_bag(sim, tmp_path / "range.bag", 1, ping_topic="range")
    log = import_bag(bag, BagTopics(scan="/sonar/range"), map_file=sim.scenario.map_path)
    assert int(log.pings.sweep[-1]) + 1 == len(sim.steps)
    bearings = np.concatenate([s.scan.bearings_rad for s in sim.steps])
    np.testing.assert_allclose(
        np.cos(log.pings.bearing_rad - bearings), 1.0, atol=1e-12
    )  # same angle, wrapped


def test_a_missing_topic_names_the_topics_the_bag_has(laser_bag, tmp_path, capsys):
    code = main(["import-bag", str(laser_bag), "--out", str(tmp_path / "l"),
                 "--odom-topic", "/wheel_odom"])  # fmt: skip
    err = capsys.readouterr().err
    assert code == 2 and err.count("\n") == 1
    assert "--odom-topic" in err and "/wheel_odom" in err
    assert "/scan (sensor_msgs/msg/LaserScan)" in err and "/odom (nav_msgs/msg/Odometry)" in err


@pytest.mark.parametrize("ros", [1, 2])
def test_exported_estimates_read_back_as_poses_and_a_path(sim, tmp_path, ros):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    log = import_bag(write_bag(sim, tmp_path / "in.bag", 1), map_file=sim.scenario.map_path)
    result = run_from_log(log, "ekf", record=False)
    folder = tmp_path / "run"
    result.write(folder)
    bag = tmp_path / ("out.bag" if ros == 1 else "out")
    assert main(["export-bag", str(folder), "--out", str(bag), "--ros", str(ros), "-q"]) == 0
    _, poses = read_tum(folder / "ekf.tum")
    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        got = {c.topic: [] for c in reader.connections}
        for conn, _, raw in reader.messages():
            got[conn.topic].append(reader.deserialize(raw, conn.msgtype))
    singles = got["/graphloc/pose"]
    assert len(singles) == len(poses) and len(got["/graphloc/path"]) == 1
    xy = np.array([[m.pose.pose.position.x, m.pose.pose.position.y] for m in singles])
    np.testing.assert_allclose(xy, poses[:, :2])
    q = singles[-1].pose.pose.orientation
    assert 2 * math.atan2(q.z, q.w) == pytest.approx(poses[-1, 2], abs=1e-8)
    assert len(got["/graphloc/path"][0].poses) == len(poses)


def test_the_ros_covariance_is_the_body_covariance_turned_into_the_world_frame(tmp_path):
    theta = 0.7
    body = np.array([[4e-4, 1e-5, 2e-6], [1e-5, 1e-4, 3e-6], [2e-6, 3e-6, 1e-5]])
    c6 = world_covariance_6x6(np.array([1.0, 2.0, theta]), body)
    c, s = math.cos(theta), math.sin(theta)
    R = np.array([[c, -s, 0], [s, c, 0], [0, 0, 1]])
    world = R @ body @ R.T
    np.testing.assert_allclose(c6[np.ix_([0, 1, 5], [0, 1, 5])], world)
    assert not c6[2].any() and not c6[3].any() and not c6[4].any()
    bag = write_estimate_bag(tmp_path / "b.bag", np.arange(2.0), np.zeros((2, 3)),
                             np.stack([body, body]), ros=1)  # fmt: skip
    assert bag.is_file()
