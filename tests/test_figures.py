"""The comparison figures: the along/across error they plot, and that they are written."""

from __future__ import annotations

import math

import numpy as np
import pytest
from PIL import Image

from graphloc.evaluation.metrics import path_frame_errors
from graphloc.outputs import figures
from graphloc.world.linemap import LineMap


def _straight_then_turned():
    """Along +x for 4 m, then along +y for 3 m: 1 m steps, headings 0 then π/2."""
    xs = [(float(k), 0.0, 0.0) for k in range(5)]
    ys = [(4.0, float(k), math.pi / 2) for k in range(1, 4)]
    return np.array(xs + ys)


def test_along_and_across_errors_on_a_constructed_path():
    truth = _straight_then_turned()
    est = truth.copy()
    est[:, 0] += 0.02  # 2 cm in world +x: ahead on the first leg, to the right on the second
    est[:, 1] += 0.01  # 1 cm in world +y: left on the first leg, ahead on the second
    cov = np.tile(np.diag([0.04**2, 0.01**2, 1e-4]), (len(truth), 1, 1))
    e = path_frame_errors(est, cov, truth)
    assert e.distance_m == pytest.approx([0, 1, 2, 3, 4, 5, 6, 7])
    assert e.along_m == pytest.approx([0.02] * 5 + [0.01] * 3)
    assert e.across_m == pytest.approx([0.01] * 5 + [-0.02] * 3)
    # Body covariance 4 cm along the robot's x, 1 cm along its y: the robot faces the path.
    assert e.sigma_along_m == pytest.approx([0.04] * 8)
    assert e.sigma_across_m == pytest.approx([0.01] * 8)


def test_sigma_follows_the_estimate_heading_not_the_path():
    truth = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0]])
    est = truth.copy()
    est[:, 2] = math.pi / 2  # the estimate faces +y: its body x is the world's y
    cov = np.tile(np.diag([0.04**2, 0.01**2, 1e-4]), (2, 1, 1))
    e = path_frame_errors(est, cov, truth)
    assert e.sigma_along_m == pytest.approx([0.01, 0.01])
    assert e.sigma_across_m == pytest.approx([0.04, 0.04])


@pytest.fixture(scope="module")
def drawn(tmp_path_factory):
    out = tmp_path_factory.mktemp("fig")
    world = LineMap.from_segments(
        "box", [[[-1, -1], [5, -1]], [[5, -1], [5, 4]], [[5, 4], [-1, 4]]]
    )
    truth = _straight_then_turned()
    cov = np.tile(np.diag([1e-4, 1e-4, 1e-5]), (len(truth), 1, 1))
    trial = {
        "seed": 7,
        "paths": {
            "truth": truth.tolist(),
            **{
                n: {"poses": (truth + d).tolist(), "covariances": (cov * m).tolist()}
                for n, d, m in (("odometry", 0.3, 100.0), ("ekf", 0.01, 1.0), ("isam2", 0.005, 1.0))
            },
        },
    }
    return out, figures._path_figures(out, world, "box", trial)


def test_path_figures_are_written(drawn):
    out, files = drawn
    assert list(files) == [
        "paths_odometry.png",
        "path_error_odometry.png",
        "paths_estimated.png",
        "path_error_estimated.png",
    ]
    for name, path in files.items():
        assert path == out / name
        with Image.open(path) as im:
            assert im.format == "PNG" and min(im.size) > 300
    assert sorted(p.name for p in out.iterdir()) == sorted(files)  # no temporary left


@pytest.fixture(scope="module")
def written(tmp_path_factory):
    from graphloc import compare
    from graphloc.world.scenario import bundled_datasets_dir

    out = tmp_path_factory.mktemp("cmp")
    scenario = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"
    return out, compare(scenario, trials=1).write(out)


def test_comparison_writes_every_figure_and_the_report_links_them(written):
    out, files = written
    pngs = [n for n in files if n.endswith(".png")]
    assert pngs == [
        "paths_odometry.png",
        "path_error_odometry.png",
        "paths_estimated.png",
        "path_error_estimated.png",
        "error_vs_step.png",
        "nees_vs_step.png",
    ]
    report = (out / "report.md").read_text()
    lines = report.splitlines()
    for name in pngs:
        link = f"![{name}]({name})"  # relative: renders beside the report as it is
        at = lines.index(link)
        assert lines[at - 2].strip(), f"{name} has no caption line"
    assert "(/" not in report and "](http" not in report


def test_report_tables_fit(written):
    out, _ = written
    for line in (out / "report.md").read_text().splitlines():
        if line.startswith("|"):
            assert line.count("|") - 1 <= 8
            if set(line) <= set("|- "):
                continue
            assert len(line) <= 110, line
