"""The run log: a simulated run through a log equals the direct run; bad logs are refused."""

from __future__ import annotations

import math
import shutil
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from graphloc.cli import main
from graphloc.config import OdometryConfig
from graphloc.sensing import log_tables
from graphloc.sensing.log_steps import compose_increments_cov, wheel_increment
from graphloc.sensing.run_log import read_run_log
from graphloc.world.motion import wheel_arc
from graphloc.world.scenario import bundled_datasets_dir

SHORT = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"
SEED = 11
COMPARED = ("truth.tum", "odometry.tum", "summary.md", "summary.json")


@pytest.fixture(scope="module")
def log_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("log") / "log"
    assert main(["simulate", str(SHORT), "--seed", str(SEED), "--out", str(out), "-q"]) == 0
    return out


@pytest.mark.parametrize("estimator", ["ekf", "isam2", "batch"])
def test_run_from_the_log_equals_the_direct_run(tmp_path, log_dir, estimator):
    direct, logged = tmp_path / "direct", tmp_path / "logged"
    common = ["--estimator", estimator, "--no-rerun", "--no-timing", "-q"]
    assert main(["run", str(SHORT), "--seed", str(SEED), "--out", str(direct), *common]) == 0
    assert main(["run", "--log", str(log_dir), "--out", str(logged), *common]) == 0
    for name in (*COMPARED, f"{estimator}.tum"):
        assert (logged / name).read_bytes() == (direct / name).read_bytes(), name


def test_a_log_without_truth_runs_without_error_figures(tmp_path, log_dir):
    log = tmp_path / "log"
    shutil.copytree(log_dir, log)
    (log / "truth.tum").unlink()
    out = tmp_path / "run"
    assert main(["run", "--log", str(log), "--out", str(out), "--no-rerun", "-q"]) == 0
    assert not (out / "truth.tum").exists()
    assert (out / "isam2.tum").exists()
    table = (out / "summary.md").read_text()
    assert "iSAM2" in table and "—" in table.splitlines()[4]


def test_the_log_is_plain_text_with_the_documented_columns(log_dir):
    assert (log_dir / "pings.csv").read_text().splitlines()[0] == (
        "time_s,bearing_rad,range_m,amplitude,sweep,source"
    )
    head = (log_dir / "odometry.csv").read_text().splitlines()[0].split(",")
    assert head[:4] == ["time_s", "dx_m", "dy_m", "dtheta_rad"] and head[-1] == "distance_m"
    log = read_run_log(log_dir)
    assert log.seed == SEED and log.has_truth and log.map_file is not None


@settings(max_examples=300, deadline=None)
@given(st.floats(-math.pi, math.pi, exclude_min=True).filter(lambda t: t == 0 or abs(t) > 1e-300))
def test_truth_headings_survive_the_tum_quaternion_bit_for_bit(tmp_path_factory, theta):
    # Below ~1e-308 half a heading is subnormal: no quaternion holds such a heading exactly.
    path = tmp_path_factory.mktemp("tum") / "truth.tum"
    path.write_text(log_tables.format_truth(np.zeros(1), np.array([[1.0, 2.0, theta]])))
    _, poses = log_tables.read_truth(path)
    assert poses[0, 2] == theta


def test_wheel_rows_of_one_arc_split_in_two_give_the_arc():
    """Composing the two halves of a constant-curvature drive is the whole arc."""
    right, left, b = 1.3, 0.9, 0.4
    inc = wheel_increment(
        np.array([0.0, right / 2, right]),
        np.array([0.0, left / 2, left]),
        OdometryConfig(wheelbase_m=b),
    )
    whole, _ = wheel_arc(right, left, b)
    np.testing.assert_allclose(inc.delta, whole, atol=1e-12)
    assert inc.distance_m == pytest.approx((right + left) / 2)


def test_composed_increment_covariance_is_the_adjoint_transport():
    import gtsam

    a = (np.array([1.0, 0.1, 0.3]), np.diag([1e-4, 2e-4, 3e-5]))
    b = (np.array([0.5, -0.2, -0.7]), np.diag([2e-4, 1e-4, 1e-5]))
    delta, cov = compose_increments_cov(a, b)
    ad = gtsam.Pose2(*b[0]).inverse().AdjointMap()
    np.testing.assert_allclose(cov, ad @ a[1] @ ad.T + b[1], rtol=1e-12)
    whole = gtsam.Pose2(*a[0]).compose(gtsam.Pose2(*b[0]))
    np.testing.assert_allclose(delta, [whole.x(), whole.y(), whole.theta()], atol=1e-15)


def _edit(path: Path, line: int, old: str, new: str) -> None:
    lines = path.read_text().splitlines()
    assert old in lines[line - 1], lines[line - 1]
    lines[line - 1] = lines[line - 1].replace(old, new, 1)
    path.write_text("\n".join(lines) + "\n")


def _bad_log(tmp_path: Path, log_dir: Path, edit) -> Path:
    log = tmp_path / "bad"
    shutil.copytree(log_dir, log)
    edit(log)
    return log


def _cell(path: Path, line: int, column: int, value: str) -> None:
    lines = path.read_text().splitlines()
    cells = lines[line - 1].split(",")
    cells[column] = value
    lines[line - 1] = ",".join(cells)
    path.write_text("\n".join(lines) + "\n")


BAD = {
    "missing column": (
        lambda d: _edit(d / "pings.csv", 1, "amplitude,", "amp,"),
        "pings.csv: line 1: amplitude: missing column",
    ),
    "time backwards": (
        lambda d: _cell(d / "pings.csv", 30, 0, "0.0"),
        "pings.csv: line 30: time: time goes backwards",
    ),
    "NaN range": (
        lambda d: _cell(d / "pings.csv", 12, 2, "nan"),
        "pings.csv: line 12: range_m: NaN value",
    ),
    "sweep with no pings": (
        lambda d: (d / "pings.csv").write_text(
            "\n".join(
                line if i < 401 else _shift_sweep(line)
                for i, line in enumerate((d / "pings.csv").read_text().splitlines())
            )
            + "\n"
        ),
        "pings.csv: line 402: sweep: sweep 2 has no pings",
    ),
    "unit not the manifest's": (
        lambda d: _edit(d / "pings.csv", 1, "range_m", "range_mm"),
        "pings.csv: line 1: range_mm: the column is in mm but log.toml declares units.length",
    ),
    "odometry time backwards": (
        lambda d: _cell(d / "odometry.csv", 4, 0, "0.1"),
        "odometry.csv: line 4: time: time goes backwards",
    ),
    "not a number": (
        lambda d: _cell(d / "odometry.csv", 3, 2, "abc"),
        "odometry.csv: line 3: dy_m: not a number",
    ),
}


def _shift_sweep(line: str) -> str:
    cells = line.split(",")
    cells[4] = str(int(cells[4]) + 1)
    return ",".join(cells)


@pytest.mark.parametrize("case", sorted(BAD))
def test_a_bad_log_is_one_line_naming_file_line_and_field(tmp_path, log_dir, capsys, case):
    edit, expected = BAD[case]
    log = _bad_log(tmp_path, log_dir, edit)
    code = main(["run", "--log", str(log), "--out", str(tmp_path / "out"), "-q"])
    err = capsys.readouterr().err
    assert code == 2
    assert err.startswith("graphloc: error: ") and err.count("\n") == 1
    assert expected in err, err
    assert not (tmp_path / "out" / "summary.md").exists()


def test_a_log_in_other_declared_units_reads_the_same(tmp_path, log_dir):
    log = tmp_path / "deg"
    shutil.copytree(log_dir, log)
    text = (log / "pings.csv").read_text().splitlines()
    rows = [text[0].replace("bearing_rad", "bearing_deg")]
    for line in text[1:]:
        c = line.split(",")
        c[1] = repr(math.degrees(float(c[1])))
        rows.append(",".join(c))
    (log / "pings.csv").write_text("\n".join(rows) + "\n")
    manifest = (log / "log.toml").read_text().replace('angle = "rad"', 'angle = "deg"')
    (log / "log.toml").write_text(manifest)
    header, *body = (log / "odometry.csv").read_text().splitlines()
    rows = [header.replace("dtheta_rad", "dtheta_deg")]
    for line in body:
        c = line.split(",")
        c[3] = repr(math.degrees(float(c[3])))
        rows.append(",".join(c))
    (log / "odometry.csv").write_text("\n".join(rows) + "\n")
    deg, rad = read_run_log(log), read_run_log(log_dir)
    np.testing.assert_allclose(deg.pings.bearing_rad, rad.pings.bearing_rad, atol=1e-12)
    np.testing.assert_allclose(deg.odometry.delta, rad.odometry.delta, atol=1e-12)


def test_calibrating_a_simulated_log_equals_calibrating_the_run(tmp_path, log_dir):
    """The log's pings give the run's features again, its truth the run's poses: the same
    ML fit, the same file, byte for byte."""
    direct, logged = tmp_path / "direct.toml", tmp_path / "logged.toml"
    base = ["calibrate", "-q"]
    assert (
        main([*base, str(SHORT), "--trials", "1", "--seed", str(SEED), "--out", str(direct)]) == 0
    )
    assert main([*base, "--log", str(log_dir), "--out", str(logged)]) == 0
    assert logged.read_bytes() == direct.read_bytes()


def test_calibrating_two_logs_pools_their_features(tmp_path, log_dir):
    from graphloc.sensing.calibration import calibrate
    from graphloc.sensing.log_calibration import calibrate_logs
    from graphloc.world.scenario import load_scenario

    second = tmp_path / "second"
    assert main(["simulate", str(SHORT), "--seed", str(SEED + 1), "--out", str(second), "-q"]) == 0
    pooled = calibrate_logs([log_dir, second])
    direct = calibrate(load_scenario(SHORT), trials=2, first_seed=SEED)
    assert pooled.walls == direct.walls and pooled.corners == direct.corners
    assert pooled.trials == 2 and pooled.n_stops == direct.n_stops


def _calibrate_error(capsys, argv: list[str]) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1 and err.startswith("graphloc: error: ")
    return err


def test_calibrating_a_log_without_truth_is_refused(tmp_path, log_dir, capsys):
    log = tmp_path / "log"
    shutil.copytree(log_dir, log)
    (log / "truth.tum").unlink()
    out = tmp_path / "noise.toml"
    err = _calibrate_error(capsys, ["calibrate", "--log", str(log), "--out", str(out)])
    assert str(log / "truth.tum") in err and "true poses" in err
    assert not out.exists()


def test_calibrating_a_log_without_a_map_needs_one(tmp_path, log_dir, capsys):
    log = tmp_path / "log"
    shutil.copytree(log_dir, log)
    manifest = log / "log.toml"
    manifest.write_text(
        "".join(ln for ln in manifest.read_text().splitlines(True) if not ln.startswith("map ="))
    )
    (log / "map.toml").unlink()
    out = tmp_path / "noise.toml"
    err = _calibrate_error(capsys, ["calibrate", "--log", str(log), "--out", str(out)])
    assert f"{manifest}: map: " in err and "--map" in err
    assert not out.exists()
    with_map = tmp_path / "with_map.toml"
    corridor_map = bundled_datasets_dir() / "maps" / "corridor.toml"
    assert (
        main(
            [
                "calibrate",
                "-q",
                "--log",
                str(log),
                "--map",
                str(corridor_map),
                "--out",
                str(with_map),
            ]
        )
        == 0
    )
    direct = tmp_path / "direct.toml"
    assert (
        main(
            [
                "calibrate",
                "-q",
                str(SHORT),
                "--trials",
                "1",
                "--seed",
                str(SEED),
                "--out",
                str(direct),
            ]
        )
        == 0
    )
    assert with_map.read_bytes() == direct.read_bytes()
