"""ROS 1 and ROS 2 bags to a run log, with the ``rosbags`` library (no ROS install needed).

What is read, from the topics of :class:`BagTopics` (header stamps are the time):

- **sweeps**: ``sensor_msgs/msg/LaserScan`` (one message, one sweep: bearing
  ``angle_min + i·angle_increment``, time ``stamp + i·time_increment``, amplitude the
  intensity), or per-ping ``sensor_msgs/msg/Range`` with the transducer's bearing from a
  ``sensor_msgs/msg/JointState`` (the joint's latest position at or before the ping); a
  Range sweep ends when the robot moves or the transducer has turned a full revolution.
  REP 117: a range of ``inf``, ``NaN``, beyond ``range_max`` or below ``range_min`` is no
  echo (amplitude 0);
- **odometry**: ``nav_msgs/msg/Odometry`` poses (the increment of step ``k`` is the latest
  pose at or before sweep ``k``'s start ``between`` that at sweep ``k − 1``'s, with the
  covariance of :mod:`graphloc.world.motion`'s wheel model for that motion: a bag's own pose
  covariance is cumulative), or wheel ``JointState`` positions (radians, times the wheel
  radius: the log's wheel form);
- **truth** (optional): ``geometry_msgs/msg/PoseStamped``, heading the yaw of the
  quaternion.

Frames follow REP 103 (x forward, y left, angles counter-clockwise); the scan's frame is
taken as the robot frame (the model's sensor frame), with no transform applied.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import gtsam
import numpy as np

from graphloc.config import OdometryConfig, SonarConfig
from graphloc.errors import GraphlocError
from graphloc.sensing.run_log import OdometryRows, Pings, RunLog
from graphloc.world.motion import DiffDriveOdometry

__all__ = ["BagTopics", "import_bag"]

_SCAN = "sensor_msgs/msg/LaserScan"
_RANGE = "sensor_msgs/msg/Range"
_JOINTS = "sensor_msgs/msg/JointState"
_ODOM = "nav_msgs/msg/Odometry"
_POSE = "geometry_msgs/msg/PoseStamped"


@dataclass(frozen=True)
class BagTopics:
    """Where a bag's data is, and the robot's geometry for wheel odometry.

    Attributes
    ----------
    scan
        LaserScan or Range topic (default ``/scan``).
    odom
        Odometry or wheel JointState topic (default ``/odom``).
    truth
        PoseStamped topic (default ``/ground_truth``); absent: no truth, unless asked for.
    bearing
        JointState topic with the transducer's bearing, for Range sweeps.
    bearing_joint
        The transducer's joint in it.
    wheel_joints
        ``(left, right)`` joint names, for wheel JointState odometry.
    wheel_radius_m, wheelbase_m
        The wheels' radius (JointState positions are radians) and the wheelbase, metres.
    """

    scan: str = "/scan"
    odom: str = "/odom"
    truth: str | None = None
    bearing: str = "/sonar/joint_states"
    bearing_joint: str = "sonar_joint"
    wheel_joints: tuple[str, str] = ("left_wheel_joint", "right_wheel_joint")
    wheel_radius_m: float = OdometryConfig.wheel_radius_m
    wheelbase_m: float = OdometryConfig.wheelbase_m


#: The truth topic read when none is named (skipped if the bag has none).
DEFAULT_TRUTH_TOPIC = "/ground_truth"


def _stamp(msg: Any) -> float:
    return float(msg.header.stamp.sec) + 1e-9 * float(msg.header.stamp.nanosec)


def _yaw(q: Any) -> float:
    return math.atan2(2.0 * (q.w * q.z + q.x * q.y), 1.0 - 2.0 * (q.y * q.y + q.z * q.z))


class _Bag:
    """The messages of the topics wanted, deserialized, by topic."""

    def __init__(self, path: Path, topics: list[str | None]) -> None:
        from rosbags.highlevel import AnyReader
        from rosbags.typesys import Stores, get_typestore

        self.path = path
        try:
            reader = AnyReader([path], default_typestore=get_typestore(Stores.ROS2_HUMBLE))
            reader.open()
        except Exception as err:  # rosbags raises its own types for every malformed bag
            raise GraphlocError(f"cannot read the bag ({err})", path=path) from None
        try:
            self.types = {c.topic: c.msgtype for c in reader.connections}
            wanted = [c for c in reader.connections if c.topic in topics]
            self.messages: dict[str, list[Any]] = {t: [] for t in self.types}
            for conn, _t, raw in reader.messages(connections=wanted):
                self.messages[conn.topic].append(reader.deserialize(raw, conn.msgtype))
        finally:
            reader.close()

    def need(self, topic: str, types: tuple[str, ...], option: str) -> str:
        """The type of ``topic``; an error naming the bag's topics when it has none."""
        if topic not in self.types:
            have = ", ".join(f"{t} ({m})" for t, m in sorted(self.types.items())) or "none"
            raise GraphlocError(
                f"the bag has no topic {topic!r} (its topics: {have})", path=self.path, field=option
            )
        if self.types[topic] not in types:
            raise GraphlocError(
                f"{topic} is {self.types[topic]}, expected {' or '.join(types)}",
                path=self.path,
                field=option,
            )
        if not self.messages[topic]:
            raise GraphlocError(f"{topic} has no messages", path=self.path, field=option)
        return self.types[topic]


def _no_echo(r: np.ndarray, lo: float, hi: float) -> np.ndarray:
    return ~((r >= lo) & (r <= hi))  # NaN, ±inf and out-of-limits alike (REP 117)


def _laser_pings(msgs: list[Any], bag: Path) -> tuple[Pings, float, float, int]:
    t, b, r, a, s = [], [], [], [], []
    for k, m in enumerate(sorted(msgs, key=_stamp)):
        ranges = np.asarray(m.ranges, dtype=float)
        n = len(ranges)
        amp = np.asarray(m.intensities, dtype=float)
        if amp.shape != (n,):
            raise GraphlocError(
                f"scan {k} has {len(amp)} intensities for {n} ranges: the sonar's echo "
                "amplitudes are needed",
                path=bag,
                field="--scan-topic",
            )
        i = np.arange(n)
        t.append(_stamp(m) + i * float(m.time_increment))
        b.append(float(m.angle_min) + i * float(m.angle_increment))
        none = _no_echo(ranges, float(m.range_min), float(m.range_max)) | ~(amp > 0)
        r.append(np.where(none, np.nan, ranges))
        a.append(np.where(none, 0.0, amp))
        s.append(np.full(n, k, dtype=np.int64))
    first = sorted(msgs, key=_stamp)[0]
    pings = Pings(*(np.concatenate(x) for x in (t, b, r, a)), np.concatenate(s))
    return pings, float(first.range_min), float(first.range_max), len(first.ranges)


def _latest(times: np.ndarray, at: np.ndarray) -> np.ndarray:
    """Index of the latest of ``times`` at or before each of ``at`` (the first if none)."""
    return np.clip(np.searchsorted(times, at, side="right") - 1, 0, len(times) - 1)


def _range_pings(
    msgs: list[Any], joints: list[Any], topics: BagTopics, odom: tuple[np.ndarray, np.ndarray]
) -> tuple[Pings, float, float, int]:
    msgs = sorted(msgs, key=_stamp)
    jt, jb = [], []
    for m in joints:
        if topics.bearing_joint in m.name:
            jt.append(_stamp(m))
            jb.append(float(m.position[list(m.name).index(topics.bearing_joint)]))
    if not jt:
        raise GraphlocError(
            f"no JointState message names the joint {topics.bearing_joint!r}",
            field="--bearing-joint",
        )
    order = np.argsort(jt, kind="stable")
    jt_a, jb_a = np.asarray(jt)[order], np.asarray(jb)[order]
    t = np.array([_stamp(m) for m in msgs])
    ranges = np.array([float(m.range) for m in msgs])
    lo, hi = float(msgs[0].min_range), float(msgs[0].max_range)
    turned = np.unwrap(jb_a[_latest(jt_a, t)])
    bearing = np.array([math.remainder(v, 2 * math.pi) for v in turned])
    # A sweep ends where the robot moved or the transducer came round a full turn.
    pose_idx = _latest(odom[0], t)
    moved = np.any(np.abs(np.diff(odom[1][pose_idx], axis=0)) > 1e-9, axis=1)
    start, sweep = turned[0], np.zeros(len(t), dtype=np.int64)
    for i in range(1, len(t)):
        new = moved[i - 1] or abs(turned[i] - start) >= 2 * math.pi - 1e-9
        sweep[i] = sweep[i - 1] + new
        start = turned[i] if new else start
    none = _no_echo(ranges, lo, hi)
    # A Range message has no amplitude: a detected echo gets amplitude 1 (receiver units).
    amp = np.where(none, 0.0, 1.0)
    n_bearings = int(np.max(np.bincount(sweep)))
    return Pings(t, bearing, np.where(none, np.nan, ranges), amp, sweep), lo, hi, n_bearings


def _odometry_poses(bag: _Bag, topics: BagTopics) -> tuple[np.ndarray, np.ndarray]:
    msgs = sorted(bag.messages[topics.odom], key=_stamp)
    t = np.array([_stamp(m) for m in msgs])
    p = np.array(
        [
            [m.pose.pose.position.x, m.pose.pose.position.y, _yaw(m.pose.pose.orientation)]
            for m in msgs
        ]
    )
    return t, p


def _wheel_rows(bag: _Bag, topics: BagTopics) -> OdometryRows:
    left, right = topics.wheel_joints
    t, rl, rr = [], [], []
    for m in sorted(bag.messages[topics.odom], key=_stamp):
        names = list(m.name)
        if left in names and right in names:
            t.append(_stamp(m))
            rl.append(float(m.position[names.index(left)]) * topics.wheel_radius_m)
            rr.append(float(m.position[names.index(right)]) * topics.wheel_radius_m)
    if not t:
        raise GraphlocError(
            f"no JointState message names both wheels {left!r} and {right!r}",
            path=bag.path,
            field="--wheel-joints",
        )
    wheels = OdometryConfig(wheelbase_m=topics.wheelbase_m, wheel_radius_m=topics.wheel_radius_m)
    return OdometryRows(
        "wheels", np.asarray(t), right_m=np.asarray(rr), left_m=np.asarray(rl), wheels=wheels
    )


def _increment_rows(
    poses: tuple[np.ndarray, np.ndarray], sweep_t: np.ndarray, topics: BagTopics
) -> OdometryRows:
    """One increment per step, from the latest odometry pose at or before each sweep."""
    at = poses[1][_latest(poses[0], sweep_t)]
    robot = DiffDriveOdometry(
        OdometryConfig(
            wheelbase_m=topics.wheelbase_m,
            radius_error_right=0.0,
            radius_error_left=0.0,
            wheelbase_error=0.0,
        )
    )
    deltas, covs, dist = [], [], []
    for a, b in itertools.pairwise(at):
        d = gtsam.Pose2(*a).between(gtsam.Pose2(*b))
        delta = np.array([d.x(), d.y(), d.theta()])
        modelled = robot.measure(delta)  # the wheel model's covariance for this motion
        deltas.append(delta)
        covs.append(modelled.covariance)
        dist.append(modelled.distance_m)
    return OdometryRows(
        "increments",
        sweep_t[1:].copy(),
        delta=np.array(deltas).reshape(-1, 3),
        covariance=np.array(covs).reshape(-1, 3, 3),
        distance_m=np.array(dist, dtype=float),
    )


def import_bag(
    bag: str | Path,
    topics: BagTopics | None = None,
    *,
    map_file: str | Path | None = None,
    initial_pose: np.ndarray | None = None,
    name: str | None = None,
) -> RunLog:
    """Read a ROS 1 or ROS 2 bag into a run log (see the module docstring).

    Parameters
    ----------
    bag
        The bag (a ROS 1 ``.bag`` file or a ROS 2 bag folder).
    topics
        The topics and the wheel geometry (default :class:`BagTopics`).
    map_file
        The map the bag was recorded in, copied into the log.
    initial_pose
        ``[x_m, y_m, θ_rad]`` the estimators start from (default: the first true pose, else
        the first odometry pose: the odometry frame taken as the map's).
    name
        The log's name (default: the bag's).

    Raises
    ------
    GraphlocError
        For an unreadable bag, or a topic it does not have (naming the topics it has).
    """
    path, topics = Path(bag), topics or BagTopics()
    truth_topic = topics.truth or DEFAULT_TRUTH_TOPIC
    b = _Bag(path, [topics.scan, topics.odom, truth_topic, topics.bearing])
    scan_type = b.need(topics.scan, (_SCAN, _RANGE), "--scan-topic")
    odom_type = b.need(topics.odom, (_ODOM, _JOINTS), "--odom-topic")
    wheels = odom_type == _JOINTS
    odom_poses = None if wheels else _odometry_poses(b, topics)
    if scan_type == _SCAN:
        pings, lo, hi, n = _laser_pings(b.messages[topics.scan], path)
    else:
        b.need(topics.bearing, (_JOINTS,), "--bearing-topic")
        motion = odom_poses or (np.zeros(1), np.zeros((1, 3)))
        pings, lo, hi, n = _range_pings(
            b.messages[topics.scan], b.messages[topics.bearing], topics, motion
        )
    bounds = np.concatenate([[0], np.flatnonzero(np.diff(pings.sweep)) + 1])
    sweep_t = pings.time_s[bounds]
    odometry = _wheel_rows(b, topics) if wheels else _increment_rows(odom_poses, sweep_t, topics)
    truth_t = truth_p = None
    if topics.truth is not None or truth_topic in b.types:
        b.need(truth_topic, (_POSE,), "--truth-topic")
        msgs = sorted(b.messages[truth_topic], key=_stamp)
        truth_t = np.array([_stamp(m) for m in msgs])
        truth_p = np.array(
            [[m.pose.position.x, m.pose.position.y, _yaw(m.pose.orientation)] for m in msgs]
        )
    if initial_pose is None:
        if truth_p is not None:
            initial_pose = truth_p[_latest(truth_t, sweep_t[:1])[0]]
        elif odom_poses is not None:
            initial_pose = odom_poses[1][_latest(odom_poses[0], sweep_t[:1])[0]]
        else:
            initial_pose = np.zeros(3)
    sonar = SonarConfig(n_bearings=max(3, n), min_range_m=max(lo, 0.0), max_range_m=hi)
    return RunLog(
        name=name or path.stem,
        description=f"imported from {path.name}",
        sonar=sonar,
        initial_pose=np.asarray(initial_pose, dtype=float),
        pings=pings,
        odometry=odometry,
        map_file=None if map_file is None else Path(map_file),
        truth_time_s=truth_t,
        truth_poses=truth_p,
    )
