"""A run's estimates as a ROS 1 or ROS 2 bag, for RViz and Foxglove.

Two topics, written with the ``rosbags`` library: ``/graphloc/pose``
(``geometry_msgs/msg/PoseWithCovarianceStamped``, one per step) and ``/graphloc/path``
(``nav_msgs/msg/Path``, the whole trajectory, once, stamped at the last step), in the
world frame (``map`` by default, REP 105), z = 0 and the heading as a rotation about z.

The covariance is the 6x6 row-major ``(x, y, z, roll, pitch, yaw)`` of ROS, in the header's
frame: graphloc's Pose2 body-tangent covariance ``P`` rotated into the world frame,
``blockdiag(R(θ), 1) P blockdiag(R(θ), 1)ᵀ``, its ``(x, y, yaw)`` entries placed in the
6x6; z, roll and pitch are fixed by the planar model and carry zero.
:func:`export_run_folder` reads them from the run folder's ``covariances.json``
(:mod:`graphloc.outputs.covariance_io`); a folder written before that file existed has
none, and its bag carries zeros (RViz then draws no ellipse). :func:`write_estimate_bag`
takes the covariances from the caller.
"""

from __future__ import annotations

import json
import math
import shutil
from pathlib import Path

import numpy as np

from graphloc.errors import GraphlocError
from graphloc.outputs.covariance_io import COVARIANCE_FILE, read_covariances
from graphloc.outputs.trajectory_io import read_tum

__all__ = ["export_run_folder", "world_covariance_6x6", "write_estimate_bag"]

POSE_TOPIC = "/graphloc/pose"
PATH_TOPIC = "/graphloc/path"


def world_covariance_6x6(pose_world: np.ndarray, covariance_body: np.ndarray) -> np.ndarray:
    """The ROS 6x6 pose covariance (world frame) of a Pose2 body-tangent 3x3 covariance."""
    c, s = math.cos(float(pose_world[2])), math.sin(float(pose_world[2]))
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    p = rot @ np.asarray(covariance_body, dtype=float) @ rot.T
    out = np.zeros((6, 6))
    idx = (0, 1, 5)
    for i, a in enumerate(idx):
        for j, b in enumerate(idx):
            out[a, b] = p[i, j]
    return out


def _messages(typestore, times_s: np.ndarray, poses: np.ndarray, covs, frame: str):
    t = typestore.types
    header_t, time_t = t["std_msgs/msg/Header"], t["builtin_interfaces/msg/Time"]
    pose_t, point_t, quat_t = (
        t["geometry_msgs/msg/Pose"],
        t["geometry_msgs/msg/Point"],
        t["geometry_msgs/msg/Quaternion"],
    )
    pwc_t, pwcs_t = (
        t["geometry_msgs/msg/PoseWithCovariance"],
        t["geometry_msgs/msg/PoseWithCovarianceStamped"],
    )
    stamped_t, path_t = t["geometry_msgs/msg/PoseStamped"], t["nav_msgs/msg/Path"]

    def header(ts: float):
        sec = math.floor(ts)
        kw = {"seq": 0} if "seq" in header_t.__dataclass_fields__ else {}
        stamp = time_t(sec=sec, nanosec=round((ts - sec) * 1e9) % 1_000_000_000)
        return header_t(**kw, stamp=stamp, frame_id=frame)

    def pose(p) -> object:
        half = 0.5 * float(p[2])
        return pose_t(
            position=point_t(x=float(p[0]), y=float(p[1]), z=0.0),
            orientation=quat_t(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)),
        )

    singles = []
    for k, (ts, p) in enumerate(zip(times_s.tolist(), poses, strict=True)):
        cov = np.zeros(36) if covs is None else world_covariance_6x6(p, covs[k]).reshape(36)
        singles.append((ts, pwcs_t(header=header(ts), pose=pwc_t(pose=pose(p), covariance=cov))))
    path = path_t(
        header=header(float(times_s[-1])),
        poses=[
            stamped_t(header=header(ts), pose=pose(p)) for ts, p in zip(times_s, poses, strict=True)
        ],
    )
    return singles, (float(times_s[-1]), path)


def write_estimate_bag(
    out: str | Path,
    times_s: np.ndarray,
    poses_world: np.ndarray,
    covariances: np.ndarray | None = None,
    *,
    ros: int = 2,
    frame: str = "map",
) -> Path:
    """Write estimates as a bag (see the module docstring); the bag's path.

    Parameters
    ----------
    out
        The bag: a ROS 1 ``.bag`` file, or a ROS 2 bag folder; it must not exist.
    times_s
        ``(n,)`` stamps, seconds.
    poses_world
        ``(n, 3)`` ``[x_m, y_m, θ_rad]``, world frame.
    covariances
        ``(n, 3, 3)`` Pose2 body-tangent covariances, or ``None`` (zeros).
    ros
        1 or 2.
    frame
        The world frame's name.
    """
    from rosbags.typesys import Stores, get_typestore

    out = Path(out)
    if out.exists():
        raise GraphlocError("already exists: give a new bag", path=out, field="--out")
    poses = np.asarray(poses_world, dtype=float).reshape(-1, 3)
    if len(poses) == 0:
        raise GraphlocError("no poses to export", path=out)
    store = get_typestore(Stores.ROS1_NOETIC if ros == 1 else Stores.ROS2_HUMBLE)
    singles, (t_path, path_msg) = _messages(
        store, np.asarray(times_s, float), poses, covariances, frame
    )
    pwcs, path_type = "geometry_msgs/msg/PoseWithCovarianceStamped", "nav_msgs/msg/Path"
    tmp = out.with_name(out.name + ".partial")
    shutil.rmtree(tmp, ignore_errors=True) if tmp.is_dir() else tmp.unlink(missing_ok=True)
    if ros == 1:
        from rosbags.rosbag1 import Writer as Writer1

        writer, serialize = Writer1(tmp), store.serialize_ros1
    else:
        from rosbags.rosbag2 import Writer as Writer2

        writer, serialize = Writer2(tmp, version=8), store.serialize_cdr
    with writer:
        c_pose = writer.add_connection(POSE_TOPIC, pwcs, typestore=store)
        c_path = writer.add_connection(PATH_TOPIC, path_type, typestore=store)
        for ts, msg in singles:
            writer.write(c_pose, round(ts * 1e9), serialize(msg, pwcs))
        writer.write(c_path, round(t_path * 1e9), serialize(path_msg, path_type))
    tmp.rename(out)  # the bag appears whole or not at all
    return out


def export_run_folder(run_dir: str | Path, out: str | Path, *, ros: int = 2) -> Path:
    """The estimates of a run folder (its estimator's TUM file) as a bag; its path.

    The run's estimator is the one ``config.json`` names; stamps are the TUM file's (the
    step index, in seconds). Covariances come from ``covariances.json``, zeros without it
    or without the estimator in it (see the module docstring).

    Raises
    ------
    GraphlocError
        Naming the file: no ``config.json``, an unreadable TUM or covariance file, or
        covariances whose stamps are not the TUM file's.
    """
    run_dir = Path(run_dir)
    cfg_path = run_dir / "config.json"
    try:
        estimator = json.loads(cfg_path.read_text(encoding="utf-8"))["run"]["estimator"]
    except FileNotFoundError:
        raise GraphlocError("not a run folder (no config.json)", path=run_dir) from None
    except (OSError, ValueError, KeyError, TypeError) as err:
        raise GraphlocError(f"cannot read the run's estimator ({err})", path=cfg_path) from None
    times, poses = read_tum(run_dir / f"{estimator}.tum")
    return write_estimate_bag(
        out, times, poses, _folder_covariances(run_dir, estimator, times), ros=ros
    )


def _folder_covariances(run_dir: Path, estimator: str, times_s: np.ndarray) -> np.ndarray | None:
    """The estimator's covariances from the run folder, or ``None`` (an older folder)."""
    path = run_dir / COVARIANCE_FILE
    if not path.exists():
        return None
    doc = read_covariances(path)
    if estimator not in doc.covariances:
        return None
    t = doc.times_s[estimator]
    if t.shape != times_s.shape or not np.allclose(t, times_s, rtol=0.0, atol=1e-6):
        raise GraphlocError(
            f"{t.shape[0]} covariances whose stamps are not the {estimator}.tum rows "
            f"({times_s.shape[0]})",
            path=path,
            field=f"estimators.{estimator}.t",
        )
    return doc.covariances[estimator]
