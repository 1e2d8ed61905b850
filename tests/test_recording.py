"""The Rerun recording, read back with ``rerun.chunk.RrdReader``."""

from __future__ import annotations

import math
from collections import defaultdict
from dataclasses import dataclass

import numpy as np
import pyarrow as pa
import pytest
from rerun.chunk import RrdReader

from graphloc.measurements import Feature, FeatureKind
from graphloc.outputs import entities as ent
from graphloc.outputs import recording as rec


@dataclass(frozen=True)
class _Map:
    starts: np.ndarray
    ends: np.ndarray
    corner_points: np.ndarray


@dataclass(frozen=True)
class _Scan:
    bearings_rad: np.ndarray
    range_m: np.ndarray
    amplitude: np.ndarray


def _fake_run(path, n_steps=12, names=("odometry", "isam2")):
    world = _Map(
        starts=np.array([[0.0, -1.0], [0.0, 1.0]]),
        ends=np.array([[20.0, -1.0], [20.0, 1.0]]),
        corner_points=np.array([[20.0, 1.0]]),
    )
    logger = rec.RerunLogger(world, recording_name="fake")
    logger.log_map(world)
    b = np.linspace(-math.pi, math.pi, 200, endpoint=False)
    for k in range(n_steps):
        pose = np.array([1.5 * k, 0.0, 0.0])
        logger.set_step(k)
        logger.log_truth(pose)
        for n in names:
            logger.log_estimate(n, pose + 0.01, np.diag([0.01, 0.02, 0.001]))
        r = np.where(np.abs(np.sin(b)) > 0.3, 1.0 / np.maximum(np.abs(np.sin(b)), 1e-3), np.nan)
        r[r > 8] = np.nan
        scan = None if k == 3 else _Scan(b, r, np.exp(-np.nan_to_num(r, nan=1.0)))
        logger.log_scan(pose, scan)
        feats = (
            ()
            if k == 5
            else (
                Feature(FeatureKind.WALL, np.array([math.pi / 2, 1.0]), np.eye(2)),
                Feature(FeatureKind.CORNER, np.array([2.0, 1.0]), np.eye(2)),
            )
        )
        assoc = () if k == 5 else ((0, 1), (1, "corner", 0))
        logger.log_features(pose, feats, assoc, world)
        if k % 4 == 0:
            logger.log_event(f"step {k}: isam2 gated out 1 feature", level="WARN")
    steps = np.arange(n_steps)
    for n in names:
        logger.log_series(n, steps, **{s: np.linspace(0, 1, n_steps) for s in ent.SERIES})
        logger.log_path(n, np.column_stack([1.5 * steps, 0 * steps, 0 * steps]))
    path.write_bytes(logger.close())
    return names


def _read(path):
    rows: dict[str, list[int]] = defaultdict(list)
    static: dict[str, bool] = {}
    for chunk in RrdReader(path).stream().to_chunks():
        ep = chunk.entity_path
        static[ep] = chunk.is_static
        if not chunk.is_static:
            batch = chunk.to_record_batch()
            rows[ep] += pa.array(batch.column(batch.schema.get_field_index("step"))).to_pylist()
    return rows, static


@pytest.fixture(scope="module")
def fake_recording(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.rrd"
    names = _fake_run(path)
    return path, names


def test_file_is_renamed_into_place(fake_recording):
    path, _ = fake_recording
    assert path.is_file() and path.stat().st_size > 0
    assert [p.name for p in path.parent.iterdir()] == ["run.rrd"]


def test_map_is_static(fake_recording):
    _, static = _read(fake_recording[0])
    assert static["/" + ent.MAP_WALLS] is True
    assert static["/" + ent.MAP_CORNERS] is True
    assert static["/" + ent.estimator_path("isam2")] is True


def test_every_per_step_entity_has_one_row_per_step(fake_recording):
    path, names = fake_recording
    rows, static = _read(path)
    for entity in ent.entity_paths(names):
        assert sorted(rows["/" + entity]) == list(range(12)), entity
        assert static["/" + entity] is False
    for n in names:
        for s in ent.SERIES:
            assert sorted(rows["/" + ent.series_path(s, n)]) == list(range(12))
    assert sorted(rows["/" + ent.EVENTS]) == [0, 4, 8]


def test_recording_has_a_blueprint(fake_recording):
    assert len(RrdReader(fake_recording[0]).blueprints()) == 1


def test_ellipse_rotates_body_covariance_to_world():
    # Long along the body x axis; the robot faces world +y, so the ellipse is long along y.
    outline = rec.covariance_ellipse_world(
        np.array([0.0, 0.0, math.pi / 2]), np.diag([0.04, 0.0001, 0.0])
    )
    assert np.ptp(outline[:, 1]) == pytest.approx(2 * 3 * 0.2, rel=1e-3)
    assert np.ptp(outline[:, 0]) == pytest.approx(2 * 3 * 0.01, rel=1e-2)


def test_null_logger_has_the_same_methods():
    public = {m for m in dir(rec.RerunLogger) if not m.startswith("_")}
    assert public <= set(dir(rec.NullLogger))
