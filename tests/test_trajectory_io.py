"""TUM files: round trip, format, determinism, bad files."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.errors import GraphlocError
from graphloc.outputs.trajectory_io import format_tum, read_tum, write_tum


def _poses(n: int = 50, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    theta = rng.uniform(-math.pi, math.pi, n)
    theta[:3] = [math.pi, -math.pi + 1e-9, 0.0]  # the cut and zero
    return np.column_stack([rng.uniform(-80, 80, n), rng.uniform(-5, 5, n), theta])


def test_round_trip(tmp_path):
    poses = _poses()
    path = write_tum(tmp_path / "a.tum", poses)
    t, back = read_tum(path)
    np.testing.assert_array_equal(t, np.arange(len(poses)))
    np.testing.assert_allclose(back[:, :2], poses[:, :2], atol=1e-9)
    dtheta = np.angle(np.exp(1j * (back[:, 2] - poses[:, 2])))
    np.testing.assert_allclose(dtheta, 0.0, atol=1e-8)


def test_line_layout_and_quaternion():
    text = format_tum(np.array([[1.0, 2.0, math.pi / 2]]), times_s=np.array([7.0]))
    rows = [r for r in text.splitlines() if not r.startswith("#")]
    assert len(rows) == 1
    values = [float(v) for v in rows[0].split()]
    assert values[:4] == [7.0, 1.0, 2.0, 0.0]
    assert values[4:6] == [0.0, 0.0]
    assert values[6] == pytest.approx(math.sin(math.pi / 4), abs=1e-9)
    assert values[7] == pytest.approx(math.cos(math.pi / 4), abs=1e-9)
    assert "-0.000000000" not in format_tum(np.array([[-0.0, -1e-12, 0.0]]))


def test_same_poses_give_identical_bytes(tmp_path):
    a = write_tum(tmp_path / "a.tum", _poses(seed=5))
    b = write_tum(tmp_path / "b.tum", _poses(seed=5).copy())
    assert a.read_bytes() == b.read_bytes()
    assert list(tmp_path.iterdir()) == [a, b] or sorted(tmp_path.iterdir()) == sorted([a, b])


def test_write_leaves_no_temporary_file(tmp_path):
    write_tum(tmp_path / "a.tum", _poses(5))
    assert [p.name for p in tmp_path.iterdir()] == ["a.tum"]


def test_nan_pose_is_refused_and_nothing_written(tmp_path):
    poses = _poses(5)
    poses[2, 0] = np.nan
    with pytest.raises(ValueError):
        write_tum(tmp_path / "a.tum", poses)
    assert list(tmp_path.iterdir()) == []


@pytest.mark.parametrize(
    ("text", "where"),
    [
        ("0 1 2 0 0 0 0\n", "line 1"),
        ("# c\n0 1 2 0 0 0 0 x\n", "line 2"),
        ("0 nan 2 0 0 0 0 1\n", "line 1"),
    ],
)
def test_bad_lines_name_the_line(tmp_path, text, where):
    p = tmp_path / "bad.tum"
    p.write_text(text)
    with pytest.raises(GraphlocError) as err:
        read_tum(p)
    assert err.value.field == where
    assert str(p) in str(err.value)


def test_missing_file(tmp_path):
    with pytest.raises(GraphlocError, match="cannot read"):
        read_tum(tmp_path / "none.tum")
