"""Per-step covariances in the run folder, and in the bag exported from it."""

from __future__ import annotations

import json
import math

import numpy as np
import pytest

import graphloc
from graphloc.cli import main
from graphloc.outputs.covariance_io import COVARIANCE_FILE, read_covariances
from graphloc.outputs.trajectory_io import read_tum


@pytest.fixture(scope="module")
def folder(tmp_path_factory):
    result = graphloc.run("corridor_short", "isam2", seed=4, record=False)
    out = tmp_path_factory.mktemp("run") / "run"
    result.write(out)
    return result, out


def test_the_covariance_file_reads_back_as_the_runs_covariances(folder):
    result, out = folder
    doc = read_covariances(out / COVARIANCE_FILE)
    assert set(doc.covariances) == set(result.localizations)
    for name, loc in result.localizations.items():
        times, _ = read_tum(out / f"{name}.tum")
        np.testing.assert_array_equal(doc.times_s[name], times)
        np.testing.assert_array_equal(doc.covariances[name], loc.covariances)
    raw = json.loads((out / COVARIANCE_FILE).read_text(encoding="utf-8"))
    assert raw["schema_version"] == 1 and raw["frame"] == "body"


def _bag_messages(bag):
    from rosbags.highlevel import AnyReader
    from rosbags.typesys import Stores, get_typestore

    with AnyReader([bag], default_typestore=get_typestore(Stores.ROS2_HUMBLE)) as reader:
        conns = [c for c in reader.connections if c.topic == "/graphloc/pose"]
        return [reader.deserialize(raw, c.msgtype) for c, _, raw in reader.messages(conns)]


@pytest.mark.parametrize("ros", [1, 2])
def test_the_exported_bag_carries_the_covariances_in_the_world_frame(folder, tmp_path, ros):
    result, out = folder
    bag = tmp_path / ("out.bag" if ros == 1 else "out")
    assert main(["export-bag", str(out), "--out", str(bag), "--ros", str(ros), "-q"]) == 0
    loc = result.localizations["isam2"]
    _, poses = read_tum(out / "isam2.tum")  # the headings the bag's poses carry
    msgs = _bag_messages(bag)
    assert len(msgs) == len(loc.poses)
    for msg, pose, body in zip(msgs, poses, loc.covariances, strict=True):
        c6 = np.asarray(msg.pose.covariance, dtype=float).reshape(6, 6)
        c, s = math.cos(pose[2]), math.sin(pose[2])
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
        np.testing.assert_allclose(c6[np.ix_([0, 1, 5], [0, 1, 5])], R @ body @ R.T, rtol=1e-12)
        assert not c6[2:5].any() and not c6[:, 2:5].any()
    assert np.asarray(msgs[-1].pose.covariance).any()


def test_a_folder_without_the_file_exports_zeros(folder, tmp_path):
    _, out = folder
    old = tmp_path / "old"
    old.mkdir()
    for p in out.iterdir():
        if p.name != COVARIANCE_FILE:
            (old / p.name).write_bytes(p.read_bytes())
    assert main(["export-bag", str(old), "--out", str(tmp_path / "b"), "-q"]) == 0
    assert not any(np.asarray(m.pose.covariance).any() for m in _bag_messages(tmp_path / "b"))


def test_a_covariance_file_of_another_version_is_one_clear_error(folder, tmp_path, capsys):
    _, out = folder
    bad = tmp_path / "bad"
    bad.mkdir()
    for p in out.iterdir():
        (bad / p.name).write_bytes(p.read_bytes())
    doc = json.loads((bad / COVARIANCE_FILE).read_text(encoding="utf-8"))
    doc["schema_version"] = 2
    (bad / COVARIANCE_FILE).write_text(json.dumps(doc), encoding="utf-8")
    assert main(["export-bag", str(bad), "--out", str(tmp_path / "b"), "-q"]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert len(err) == 1 and err[0].startswith("graphloc: error: ")
    assert COVARIANCE_FILE in err[0] and "schema_version" in err[0]
    assert not (tmp_path / "b").exists()
