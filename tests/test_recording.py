"""The Rerun recording, read back with ``rerun.chunk.RrdReader``: what is where, and the views."""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from graphloc.association.gate import Association
from graphloc.measurements import Feature, FeatureKind
from graphloc.outputs import entities as ent
from graphloc.outputs import recording as rec
from graphloc.outputs import scene
from graphloc.outputs.replay import featured_step
from graphloc.world.linemap import LineMap

N_STEPS = 12
RANGE_M = 6.0
SIGMA_M = (0.01, 0.02)  # the primary's position standard deviations, body x and y


@dataclass(frozen=True)
class _Scan:
    bearings_rad: np.ndarray
    range_m: np.ndarray
    amplitude: np.ndarray


# A 20 m x 2 m corridor closed at x = 20: walls at y = -1 and y = +1 and an end wall.
WORLD = LineMap.from_segments(
    "box", [[[0.0, -1.0], [20.0, -1.0]], [[20.0, -1.0], [20.0, 1.0]], [[20.0, 1.0], [0.0, 1.0]]]
)


def _pose(k: int) -> np.ndarray:
    """The primary's estimate at step k: along the corridor, turning slowly."""
    return np.array([1.5 * k, 0.1, 0.05 * k])


def _features(pose: np.ndarray) -> tuple[Feature, ...]:
    """The left wall (y = 1) as seen from ``pose``, 5 cm further than predicted, and the
    corner (20, 1) as seen from it, plus a spurious wall the gate will reject."""
    _, y, th = pose
    left = Feature(FeatureKind.WALL, np.array([math.pi / 2 - th, 1.0 - y + 0.05]), np.eye(2))
    corner_r = scene.to_robot(pose, np.array([[20.0, 1.0]]))[0]
    corner = Feature(FeatureKind.CORNER, corner_r, np.eye(2))
    ghost = Feature(FeatureKind.WALL, np.array([0.3, 4.0]), np.eye(2))
    return left, corner, ghost


def _association(k: int) -> Association | tuple:
    if k == 5:
        return ()
    # Wall 2 is the left wall (y = 1), corner 1 is (20, 1) (corners sorted by their walls).
    return Association(
        status=np.array([0, 0, 1], dtype=np.int8),
        nearest_d2=np.array([0.1, 0.2, 40.0]),
        feature_index=np.array([0, 1]),
        map_index=np.array([2, _corner_index((20.0, 1.0))]),
        is_wall=np.array([True, False]),
        d2=np.array([0.1, 0.2]),
        stack_rows=np.array([0, 2]),
    )


def _corner_index(xy) -> int:
    return int(np.argmin(np.hypot(*(WORLD.corner_points - np.array(xy)).T)))


def _fake_run(path, names=("odometry", "isam2")):
    logger = rec.RerunLogger(WORLD, recording_name="fake", range_m=RANGE_M)
    logger.log_map(WORLD)
    b = np.linspace(-math.pi, math.pi, 200, endpoint=False)
    cov = np.diag([SIGMA_M[0] ** 2, SIGMA_M[1] ** 2, 0.001])
    for k in range(N_STEPS):
        pose = _pose(k)
        logger.set_step(k)
        logger.log_truth(pose - 0.01)
        for n in names:
            logger.log_estimate(n, pose, cov)
        r = np.where(np.abs(np.sin(b)) > 0.3, 1.0 / np.maximum(np.abs(np.sin(b)), 1e-3), np.nan)
        scan = None if k == 3 else _Scan(b, r, np.exp(-np.nan_to_num(r, nan=1.0)))
        feats = () if k == 5 else _features(pose)
        logger.log_robot("isam2", pose, cov, scan, feats, _association(k))
        if k % 4 == 0:
            logger.log_event(f"step {k}: isam2 gated out 1 feature", level="WARN")
    steps = np.arange(N_STEPS)
    for n in names:
        logger.log_series(n, steps, **{s: np.linspace(0, 1, N_STEPS) for s in ent.SERIES})
        logger.log_path(n, np.column_stack([1.5 * steps, 0 * steps, 0 * steps]))
    featured = logger.featured_step
    path.write_bytes(logger.close())
    return names, featured


def _read(path):
    """entity -> static?, and entity -> {step: {component: value}} for the temporal rows."""
    rows: dict[str, dict[int, dict]] = defaultdict(dict)
    static: dict[str, bool] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        ep = chunk.entity_path
        static[ep] = chunk.is_static
        if chunk.is_static:
            continue
        batch = chunk.to_record_batch()
        steps = pa.array(batch.column(batch.schema.get_field_index("step"))).to_pylist()
        cols = {f.name: batch.column(f.name).to_pylist() for f in batch.schema if ":" in f.name}
        for i, k in enumerate(steps):
            rows[ep].setdefault(k, {}).update({c: v[i] for c, v in cols.items()})
    return rows, static


@pytest.fixture(scope="module")
def fake_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    names, featured = _fake_run(path)
    rows, static = _read(path)
    return path, names, featured, rows, static


def _component(rows, entity, step, name):
    return rows["/" + entity][step][name]


def test_file_is_renamed_into_place(fake_recording):
    path = fake_recording[0]
    assert path.is_file() and path.stat().st_size > 0
    assert [p.name for p in path.parent.iterdir()] == ["run.rrd"]


def test_map_paths_and_view_frames_are_static(fake_recording):
    static = fake_recording[4]
    for entity in (ent.MAP_WALLS, ent.MAP_CORNERS, ent.estimator_path("isam2")):
        assert static["/" + entity] is True
    for entity in (ent.MAP_VIEW_FRAME, ent.FOLLOW_VIEW_FRAME, ent.ROBOT_VIEW_FRAME):
        assert static["/" + entity] is True


def test_every_per_step_entity_has_one_row_per_step(fake_recording):
    _, names, _, rows, static = fake_recording
    for entity in ent.entity_paths(names):
        assert sorted(rows["/" + entity]) == list(range(N_STEPS)), entity
        assert static["/" + entity] is False
    for n in names:
        for s in ent.SERIES:
            assert sorted(rows["/" + ent.series_path(s, n)]) == list(range(N_STEPS))
    assert sorted(rows["/" + ent.EVENTS]) == [0, 4, 8]


def test_robot_frame_is_the_estimated_pose(fake_recording):
    rows = fake_recording[3]
    for k in range(N_STEPS):
        x, y, th = _pose(k)
        (t,) = _component(rows, ent.ROBOT, k, "Transform3D:translation")
        assert t == pytest.approx([x, y, 0.0])
        (rot,) = _component(rows, ent.ROBOT, k, "Transform3D:rotation_axis_angle")
        assert rot["axis"] == pytest.approx([0.0, 0.0, 1.0])
        assert rot["angle"] == pytest.approx(th)
        (follow,) = _component(rows, ent.FOLLOW, k, "Transform3D:translation")
        assert follow == pytest.approx([x, y, 0.0])


def test_associations_join_the_feature_to_its_map_feature(fake_recording):
    rows = fake_recording[3]
    k = 4
    pose = _pose(k)
    strips = _component(rows, ent.ASSOCIATIONS, k, "LineStrips2D:strips")
    assert len(strips) == 2
    wall, corner = (np.asarray(s) for s in strips)
    # The wall feature's foot (5 cm beyond the line) to the map line's foot, robot frame.
    feat = _features(pose)[0].z
    foot_feature = feat[1] * np.array([math.cos(feat[0]), math.sin(feat[0])])
    foot_map = (feat[1] - 0.05) * np.array([math.cos(feat[0]), math.sin(feat[0])])
    assert wall == pytest.approx(np.stack([foot_feature, foot_map]), abs=1e-5)
    assert np.hypot(*(wall[1] - wall[0])) == pytest.approx(0.05, abs=1e-5)
    # The corner: its measured point is the map corner seen from the pose.
    assert corner[0] == pytest.approx(corner[1], abs=1e-5)
    assert scene.to_world(pose, corner[1:])[0] == pytest.approx([20.0, 1.0], abs=1e-5)
    assert _component(rows, ent.ASSOCIATIONS, 5, "LineStrips2D:strips") in (None, [])


def test_rejected_features_are_marked_with_the_reason(fake_recording):
    rows = fake_recording[3]
    pts = _component(rows, ent.REJECTED, 4, "Points2D:positions")
    assert np.asarray(pts) == pytest.approx(np.array([[4.0 * math.cos(0.3), 4.0 * math.sin(0.3)]]))
    assert _component(rows, ent.REJECTED, 4, "Points2D:labels") == ["gated out"]


def test_ellipses_are_exaggerated_by_the_stated_factor(fake_recording):
    rows = fake_recording[3]
    k = 2
    robot = np.asarray(_component(rows, ent.ROBOT_ELLIPSE, k, "LineStrips2D:strips")[0])
    # Body frame = robot frame: the half-axes are 3σ × the factor along x and y.
    half = 0.5 * np.ptp(robot, axis=0)
    factor = scene.ELLIPSE_SCALE
    assert half == pytest.approx(3 * factor * np.array(SIGMA_M), rel=2e-3)
    assert _component(rows, ent.ROBOT_ELLIPSE, k, "LineStrips2D:labels") == [
        f"isam2 3σ × {factor:g}"
    ]
    world = np.asarray(
        _component(rows, ent.estimator_ellipse("isam2"), k, "LineStrips2D:strips")[0]
    )
    expected = scene.covariance_ellipse_world(
        _pose(k), np.diag([SIGMA_M[0] ** 2, SIGMA_M[1] ** 2, 0.0]), scale=factor
    )
    assert world == pytest.approx(expected, abs=1e-5)
    # Dead reckoning's ellipse is drawn at its true size, and its label says so.
    odo = _component(rows, ent.estimator_ellipse("odometry"), k, "LineStrips2D:labels")
    assert odo == ["odometry 3σ"]


def test_tracks_hold_the_path_up_to_the_step(fake_recording):
    rows = fake_recording[3]
    for k in (0, 6, N_STEPS - 1):
        track = np.asarray(
            _component(rows, ent.estimator_track("isam2"), k, "LineStrips2D:strips")[0]
        )
        assert track == pytest.approx(np.array([_pose(j)[:2] for j in range(k + 1)]), abs=1e-5)


def test_predicted_walls_are_the_map_seen_from_the_estimate(fake_recording):
    rows = fake_recording[3]
    k = 10  # at x = 15: both long walls and the end wall within 6 m
    pose = _pose(k)
    strips = [
        np.asarray(s) for s in _component(rows, ent.PREDICTED_WALLS, k, "LineStrips2D:strips")
    ]
    assert len(strips) == 3
    for s in strips:
        assert np.all(np.hypot(s[:, 0], s[:, 1]) <= RANGE_M + 1e-4)  # clipped to the range
        w = scene.to_world(pose, s)
        on_wall = [
            np.allclose(w[:, 1], -1.0, atol=1e-4),
            np.allclose(w[:, 1], 1.0, atol=1e-4),
            np.allclose(w[:, 0], 20.0, atol=1e-4),
        ]
        assert sum(on_wall) == 1


def test_featured_step_shows_every_kind_and_is_stored(fake_recording):
    path, _, featured, rows, _ = fake_recording
    assert featured_step(path) == featured
    assert featured not in (3, 5)  # no sweep at 3, no features at 5
    assert rows["/" + ent.PREDICTED_CORNERS][featured]["Points2D:positions"]


def _views(path):
    reader = RrdReader(path)
    views = {}
    for chunk in reader.stream(store=reader.blueprints()[0]).to_chunks():
        batch = chunk.to_record_batch()
        names = [f.name for f in batch.schema]
        if "ViewBlueprint:space_origin" in names:
            name = batch.column("ViewBlueprint:display_name").to_pylist()[0][0]
            views[name] = batch.column("ViewBlueprint:space_origin").to_pylist()[0][0]
    return views


def test_blueprint_has_the_map_view_and_the_robot_view(fake_recording):
    views = _views(fake_recording[0])
    assert views["robot (estimated frame)"] == "/" + ent.ROBOT_VIEW_FRAME
    # 20 m is not much larger than a 6 m range: the map view shows the whole map.
    assert views["map"] == "/" + ent.MAP_VIEW_FRAME


def test_on_a_long_map_the_map_view_follows_the_robot(tmp_path):
    logger = rec.RerunLogger(WORLD, range_m=2.0)
    logger.set_step(0)
    logger.log_robot("isam2", _pose(1), np.eye(3) * 1e-4, None, ())
    path = tmp_path / "run.rrd"
    path.write_bytes(logger.close())
    assert _views(path)["map"] == "/" + ent.FOLLOW_VIEW_FRAME


def test_view_frames_turn_the_axes_up_the_screen():
    # Rerun's 2-D views draw y downwards: the world's +y and the robot's forward must
    # come out as screen up (view -y), and the robot's left as screen left (view -x).
    up_in_view = np.array([0.0, -1.0, 0.0])
    assert rec.MAP_VIEW_TO_WORLD @ up_in_view == pytest.approx([0.0, 1.0, 0.0])
    assert rec.ROBOT_VIEW_TO_ROBOT @ up_in_view == pytest.approx([1.0, 0.0, 0.0])
    assert rec.ROBOT_VIEW_TO_ROBOT @ np.array([-1.0, 0.0, 0.0]) == pytest.approx([0.0, 1.0, 0.0])
    for m in (rec.MAP_VIEW_TO_WORLD, rec.ROBOT_VIEW_TO_ROBOT):
        assert np.linalg.det(m) == pytest.approx(1.0)  # rotations: no mirror in 3-D


def test_long_tracks_are_thinned_keeping_the_newest_half():
    p = np.arange(1000.0)[:, None].repeat(2, axis=1)
    t = rec.track_points(p, limit=400)
    assert len(t) <= 400 + 1
    assert t[0] == pytest.approx(p[0]) and t[-200:] == pytest.approx(p[-200:])
    assert rec.track_points(p[:400], limit=400) == pytest.approx(p[:400])


def test_ellipse_rotates_body_covariance_to_world():
    # Long along the body x axis; the robot faces world +y, so the ellipse is long along y.
    outline = scene.covariance_ellipse_world(
        np.array([0.0, 0.0, math.pi / 2]), np.diag([0.04, 0.0001, 0.0])
    )
    assert np.ptp(outline[:, 1]) == pytest.approx(2 * 3 * 0.2, rel=1e-3)
    assert np.ptp(outline[:, 0]) == pytest.approx(2 * 3 * 0.01, rel=1e-2)


def test_segment_clipped_to_the_range():
    seg = scene.clip_segment_to_disc(np.array([-10.0, 3.0]), np.array([10.0, 3.0]), 5.0)
    assert seg == pytest.approx(np.array([[-4.0, 3.0], [4.0, 3.0]]))
    assert scene.clip_segment_to_disc(np.array([-1.0, 6.0]), np.array([1.0, 6.0]), 5.0) is None


def test_null_logger_has_the_same_methods():
    public = {m for m in dir(rec.RerunLogger) if not m.startswith("_")}
    assert public <= set(dir(rec.NullLogger))
