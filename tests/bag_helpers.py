"""Bags written with rosbags' own writers from a simulated run, for the import tests."""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np

from graphloc.world.motion import compose_increments


def _store(ros: int):
    from rosbags.typesys import Stores, get_typestore

    return get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)


def _header(store, t: float, frame: str):
    T = store.types
    sec = math.floor(t)
    kw = {"seq": 0} if "seq" in T["std_msgs/msg/Header"].__dataclass_fields__ else {}
    stamp = T["builtin_interfaces/msg/Time"](sec=sec, nanosec=round((t - sec) * 1e9))
    return T["std_msgs/msg/Header"](**kw, stamp=stamp, frame_id=frame)


def _pose(store, p):
    T = store.types
    return T["geometry_msgs/msg/Pose"](
        position=T["geometry_msgs/msg/Point"](x=float(p[0]), y=float(p[1]), z=0.0),
        orientation=T["geometry_msgs/msg/Quaternion"](
            x=0.0, y=0.0, z=math.sin(p[2] / 2), w=math.cos(p[2] / 2)
        ),
    )


class _Writer:
    def __init__(self, path: Path, ros: int):
        self.ros, self.store = ros, _store(ros)
        if ros == 1:
            from rosbags.rosbag1 import Writer

            self.w, self.ser = Writer(path), self.store.serialize_ros1
        else:
            from rosbags.rosbag2 import Writer

            self.w, self.ser = Writer(path, version=9), self.store.serialize_cdr
        self.conns: dict[str, object] = {}

    def __enter__(self):
        self.w.open()
        return self

    def __exit__(self, *exc):
        self.w.close()

    def write(self, topic: str, msg, t: float) -> None:
        if topic not in self.conns:
            self.conns[topic] = self.w.add_connection(topic, msg.__msgtype__, typestore=self.store)
        self.w.write(self.conns[topic], round(t * 1e9), self.ser(msg, msg.__msgtype__))


def odometry_poses(sim) -> np.ndarray:
    """Dead reckoning of the run's increments from its first true pose (the odom frame)."""
    return compose_increments(sim.poses_true[0], [s.odometry for s in sim.steps[1:]])


def write_bag(sim, path: Path, ros: int, *, ping_topic: str = "scan", truth: bool = True) -> Path:
    """The run as a bag: LaserScan sweeps (or Range pings), Odometry, PoseStamped truth.

    Sweep ``k`` is stamped at ``k + 0.1`` s; during a stop the odometry repeats its pose
    (10 Hz), and moves to the next pose between stops.
    """
    odo = odometry_poses(sim)
    T = _store(ros).types
    with _Writer(path, ros) as w:
        s = w.store
        for k, step in enumerate(sim.steps):
            t0 = k + 0.1
            for j in range(10):  # the stop's odometry (and truth) messages, every 0.1 s
                tj = k + 0.1 * j
                od = T["nav_msgs/msg/Odometry"](
                    header=_header(s, tj, "odom"),
                    child_frame_id="base_link",
                    pose=T["geometry_msgs/msg/PoseWithCovariance"](
                        pose=_pose(s, odo[k]), covariance=np.zeros(36)
                    ),
                    twist=T["geometry_msgs/msg/TwistWithCovariance"](
                        twist=T["geometry_msgs/msg/Twist"](
                            linear=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                            angular=T["geometry_msgs/msg/Vector3"](x=0.0, y=0.0, z=0.0),
                        ),
                        covariance=np.zeros(36),
                    ),
                )
                w.write("/odom", od, tj)
                if truth:
                    ps = T["geometry_msgs/msg/PoseStamped"](
                        header=_header(s, tj, "map"), pose=_pose(s, sim.poses_true[k])
                    )
                    w.write("/ground_truth", ps, tj)
            scan = step.scan
            n = scan.n_bearings
            ranges = np.where(np.isnan(scan.range_m), np.inf, scan.range_m).astype(np.float32)
            amp = np.asarray(scan.amplitude, dtype=np.float32)
            if ping_topic == "scan":
                msg = T["sensor_msgs/msg/LaserScan"](
                    header=_header(s, t0, "base_link"),
                    angle_min=0.0,
                    angle_max=float(2 * math.pi * (n - 1) / n),
                    angle_increment=float(2 * math.pi / n),
                    time_increment=0.5 / n,
                    scan_time=0.5,
                    range_min=float(sim.scenario.sonar.min_range_m),
                    range_max=float(sim.scenario.sonar.max_range_m),
                    ranges=ranges,
                    intensities=amp,
                )
                w.write("/scan", msg, t0)
                continue
            for i in range(n):
                ti = t0 + 0.5 * i / n
                js = T["sensor_msgs/msg/JointState"](
                    header=_header(s, ti, "base_link"),
                    name=["sonar_joint"],
                    position=np.array([float(scan.bearings_rad[i])]),
                    velocity=np.zeros(0),
                    effort=np.zeros(0),
                )
                w.write("/sonar/joint_states", js, ti)
                rg = T["sensor_msgs/msg/Range"](
                    header=_header(s, ti, "base_link"),
                    radiation_type=0,
                    field_of_view=0.4,
                    min_range=float(sim.scenario.sonar.min_range_m),
                    max_range=float(sim.scenario.sonar.max_range_m),
                    range=float(ranges[i]),
                )
                w.write("/sonar/range", rg, ti)
    return path
