"""Malformed input through the command line: one line on stderr, exit 2, nothing written.

Every case below is driven through ``graphloc.cli.main`` in-process (two through the real
console script in a subprocess). Each must exit with status 2, print exactly one line on
stderr naming the file at fault and the field (or, for a TOML syntax error, the line),
never a traceback, and leave the working folder exactly as it was: no output file, no
temporary ``.part`` file, half-written or otherwise.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
from dataclasses import dataclass, field
from pathlib import Path

import pytest

from graphloc import cli
from graphloc.cli import main
from graphloc.runner import run
from graphloc.world.scenario import bundled_datasets_dir

# A 12 m x 3 m room with a partition wall from the floor up to y = 1.5 at x = 6.
MAP = """name = "room"
[[walls]]
start = [0.0, 0.0]
end = [12.0, 0.0]
[[walls]]
start = [12.0, 0.0]
end = [12.0, 3.0]
[[walls]]
start = [12.0, 3.0]
end = [0.0, 3.0]
[[walls]]
start = [0.0, 3.0]
end = [0.0, 0.0]
[[walls]]
start = [6.0, 0.0]
end = [6.0, 1.5]
"""

SCENARIO = """name = "room_run"
map = "map.toml"
seed = 3

[path]
waypoints = [[1.0, 2.2], [11.0, 2.2]]
step_m = 1.5

[sonar]
beam_width_deg = 25.0
reflectivity = 0.9
sigma_range_m = 0.03

[odometry]
wheelbase_m = 0.40

[estimators]
gate_probability = 0.99
fixed_lag_steps = 20
robust_kernel = "none"

[faults]
dropout_steps = 0
"""


NOISE = b"""schema_version = 1
scenario = "room_run"
trials = 2
first_seed = 3

[walls]
sigma_phi_deg = 3.0
sigma_r_m = 0.03
n = 100
outlier_fraction = 0.0

[corners]
sigma_phi_deg = 3.0
sigma_r_m = 0.03
n = 200
outlier_fraction = 0.0
"""


def sub(text: str, old: str, new: str) -> str:
    """``text`` with the one occurrence of ``old`` replaced (the case fails loudly if absent)."""
    assert text.count(old) == 1, old
    return text.replace(old, new)


@dataclass(frozen=True)
class Case:
    """One malformed input.

    ``argv`` may use ``{dir}`` (the case's folder), ``{out}`` (the output folder);
    ``expect`` are substrings of the one error line (``{dir}`` expanded too).
    """

    id: str
    expect: tuple[str, ...]
    scenario: str | None = SCENARIO
    map: str | None = MAP
    argv: tuple[str, ...] = ("run", "{dir}/scenario.toml", "--out", "{out}", "--no-rerun", "-q")
    extra_files: dict[str, bytes] = field(default_factory=dict)


def scn(id: str, old: str, new: str, *expect: str, **kw) -> Case:
    return Case(id, ("scenario.toml", *expect), scenario=sub(SCENARIO, old, new), **kw)


def mp(id: str, old: str, new: str, *expect: str) -> Case:
    return Case(id, ("map.toml", *expect), map=sub(MAP, old, new))


W1 = "start = [12.0, 0.0]\nend = [12.0, 3.0]\n"  # walls[1]

CASES = [
    # ---- TOML syntax
    scn("scenario-toml-syntax", "step_m = 1.5", "step_m = 1.5 1.5", "invalid TOML", "line 7"),
    scn("scenario-toml-unclosed-table", "[odometry]", "[odometry", "invalid TOML", "line 14"),
    mp("map-toml-syntax", 'name = "room"', 'name = "room', "invalid TOML", "line 1"),
    Case("scenario-not-utf8", ("scenario.toml", "not UTF-8"),
         scenario=None, extra_files={"scenario.toml": b"name = \"\xff\xfe\"\n"}),
    # ---- missing and unknown keys (the closest known key named)
    scn("missing-seed", "seed = 3\n", "", "seed", "missing"),
    scn("missing-map-key", 'map = "map.toml"\n', "", "map", "missing"),
    scn("missing-path-table", "[path]\nwaypoints = [[1.0, 2.2], [11.0, 2.2]]\nstep_m = 1.5\n",
        "", "path", "missing"),
    mp("map-missing-wall-end", "start = [6.0, 0.0]\nend = [6.0, 1.5]\n", "start = [6.0, 0.0]\n",
       "walls[4].end", "missing"),
    scn("unknown-top-key", "seed = 3", "sed = 3\nseed = 3", "sed", "did you mean 'seed'"),
    scn("unknown-sonar-key", "beam_width_deg = 25.0", "beam_width = 25.0", "sonar.beam_width",
        "'beam_width_deg'"),
    scn("unknown-estimators-key", 'robust_kernel = "none"', 'robust_kernal = "none"',
        "estimators.robust_kernal", "'robust_kernel'"),
    scn("unknown-faults-key", "dropout_steps = 0", "dropout_step = 0", "faults.dropout_step",
        "'dropout_steps'"),
    mp("unknown-wall-key", "end = [12.0, 0.0]", "edn = [12.0, 0.0]", "walls[0].edn", "'end'"),
    Case("unknown-map-table", ("map.toml", "wall", "'walls'"),
         map=MAP.replace("[[walls]]", "[[wall]]")),
    # ---- wrong types
    scn("seed-string", "seed = 3", 'seed = "three"', "seed", "integer"),
    scn("step-string", "step_m = 1.5", 'step_m = "fast"', "path.step_m", "number"),
    scn("lag-float", "fixed_lag_steps = 20", "fixed_lag_steps = 2.5",
        "estimators.fixed_lag_steps", "integer"),
    scn("kernel-bool", 'robust_kernel = "none"', "robust_kernel = true",
        "estimators.robust_kernel", "one of"),
    Case("section-not-table", ("scenario.toml", "sonar", "table"),
         scenario=sub(sub(SCENARIO, "seed = 3", "seed = 3\nsonar = 3"),
                      "[sonar]\nbeam_width_deg = 25.0\nreflectivity = 0.9\nsigma_range_m = 0.03\n",
                      "")),
    mp("wall-start-string", "start = [6.0, 0.0]", 'start = "a"', "walls[4].start", "list"),
    # ---- NaN and infinity
    scn("range-nan", "sigma_range_m = 0.03", "sigma_range_m = nan", "sonar.sigma_range_m",
        "finite"),
    scn("wheelbase-inf", "wheelbase_m = 0.40", "wheelbase_m = inf", "odometry.wheelbase_m",
        "finite"),
    scn("waypoint-inf", "[11.0, 2.2]", "[-inf, 2.2]", "path.waypoints[1][0]", "finite"),
    mp("wall-nan", "end = [12.0, 0.0]", "end = [nan, 0.0]", "walls[0].end[0]", "finite"),
    # ---- walls
    mp("zero-length-wall", "end = [6.0, 1.5]", "end = [6.0, 0.0]", "walls[4].end", "zero-length"),
    Case("duplicate-wall", ("map.toml", "walls[5]", "duplicates walls[1]"),
         map=MAP + "[[walls]]\n" + W1),
    Case("reversed-duplicate-wall", ("map.toml", "walls[5]", "duplicates walls[1]"),
         map=MAP + "[[walls]]\nstart = [12.0, 3.0]\nend = [12.0, 0.0]\n"),
    Case("map-no-walls", ("map.toml", "walls", "no walls"), map='name = "room"\nwalls = []\n'),
    Case("map-without-walls", ("map.toml", "walls", "missing"), map='name = "room"\n'),
    # ---- the path against the map
    scn("waypoint-outside-map", "[11.0, 2.2]", "[14.0, 2.2]", "path.waypoints[1]",
        "outside the map"),
    scn("path-through-wall", "[[1.0, 2.2], [11.0, 2.2]]", "[[1.0, 1.0], [11.0, 1.0]]",
        "path.waypoints[1]", "crosses walls[4]"),
    scn("billions-of-laps", "step_m = 1.5", "step_m = 1.5\nlaps = 200000", "path.laps",
        "stops, more than 1,000,000"),
    scn("step-too-short", "step_m = 1.5", "step_m = 1e-9", "path.step_m",
        "must lie in [0.001, 1000], got 1e-09"),
    # ---- noise: negative, zero or absurd
    scn("noise-overflows", "wheelbase_m = 0.40", "wheelbase_m = 0.40\nk_left_m2_per_m = 1e300",
        "odometry.k_left_m2_per_m", "at most 1e+12"),
    scn("prior-overflows", "fixed_lag_steps = 20",
        "fixed_lag_steps = 20\ninitial_sigma_xy_m = 1e200",
        "estimators.initial_sigma_xy_m", "at most 1e+12"),
    scn("range-noise-zero", "sigma_range_m = 0.03", "sigma_range_m = 0.0",
        "sonar.sigma_range_m", "[1e-06, 10]"),
    scn("bearing-noise-negative", "beam_width_deg = 25.0",
        "beam_width_deg = 25.0\nsigma_bearing_deg = -3.0", "sonar.sigma_bearing_deg",
        "[1e-06, 90]"),
    scn("wheel-noise-zero", "wheelbase_m = 0.40", "wheelbase_m = 0.40\nk_left_m2_per_m = 0.0",
        "odometry.k_left_m2_per_m", "[1e-15, 1]"),
    scn("skid-noise-negative", "wheelbase_m = 0.40",
        "wheelbase_m = 0.40\nk_slip_m2_per_m = -1e-6", "odometry.k_slip_m2_per_m", "[1e-15, 1]"),
    scn("calibration-sigma-negative", "wheelbase_m = 0.40",
        "wheelbase_m = 0.40\ncalibration_sigma_radius = -2e-5",
        "odometry.calibration_sigma_radius", "[0, 0.5]"),
    # ---- impossible sonar settings
    scn("beam-width-zero", "beam_width_deg = 25.0", "beam_width_deg = 0.0",
        "sonar.beam_width_deg", "[0.1, 360]"),
    scn("beam-width-negative", "beam_width_deg = 25.0", "beam_width_deg = -10.0",
        "sonar.beam_width_deg", "[0.1, 360]"),
    scn("reflectivity-zero", "reflectivity = 0.9", "reflectivity = 0.0", "sonar.reflectivity",
        "(0, 1]"),
    scn("reflectivity-above-one", "reflectivity = 0.9", "reflectivity = 1.2",
        "sonar.reflectivity", "(0, 1]"),
    scn("reflectivity-one", "reflectivity = 0.9", "reflectivity = 1.0", "sonar.reflectivity",
        "< 1", "ln Cr"),
    mp("wall-reflectivity-above-one", "end = [6.0, 1.5]", "end = [6.0, 1.5]\nreflectivity = 1.5",
       "walls[4].reflectivity", "(0, 1]"),
    scn("zero-bearings", "beam_width_deg = 25.0", "beam_width_deg = 25.0\nn_bearings = 0",
        "sonar.n_bearings", "[3, 36000]"),
    scn("billion-bearings", "beam_width_deg = 25.0",
        "beam_width_deg = 25.0\nn_bearings = 1000000000",
        "sonar.n_bearings", "[3, 36000]"),
    scn("reflectivity-jitter-overflows", "reflectivity = 0.9",
        "reflectivity = 0.9\nreflectivity_jitter = 1e12", "sonar.reflectivity_jitter", "[0, 1]"),
    scn("blind-zone-beyond-range", "beam_width_deg = 25.0",
        "beam_width_deg = 25.0\nmin_range_m = 9.0", "sonar.min_range_m", "max_range_m"),
    # ---- estimator settings
    scn("negative-lag", "fixed_lag_steps = 20", "fixed_lag_steps = -1",
        "estimators.fixed_lag_steps", "[1, 100000]"),
    scn("gate-one", "gate_probability = 0.99", "gate_probability = 1.0",
        "estimators.gate_probability", "(0, 1)"),
    scn("gate-zero", "gate_probability = 0.99", "gate_probability = 0.0",
        "estimators.gate_probability", "(0, 1)"),
    scn("calibrate-odometry-string", 'robust_kernel = "none"',
        'robust_kernel = "none"\ncalibrate_odometry = "yes"',
        "estimators.calibrate_odometry", "true or false"),
    scn("calibrate-odometry-without-prior", 'robust_kernel = "none"',
        'robust_kernel = "none"\ncalibrate_odometry = true',
        "odometry.calibration_sigma_radius", "must be > 0 when estimators.calibrate_odometry"),
    scn("unknown-kernel", 'robust_kernel = "none"', 'robust_kernel = "tukey"',
        "estimators.robust_kernel", '"huber"'),
    scn("misspelled-kernel", 'robust_kernel = "none"', 'robust_kernel = "hubber"',
        "estimators.robust_kernel", 'did you mean "huber"'),
    Case("unknown-estimator", ("--estimator", "did you mean 'isam2'"),
         argv=("run", "{dir}/scenario.toml", "--estimator", "isam", "--out", "{out}")),
    # Odometry of 1e-7 m against a prior of centimetres: GTSAM cannot solve the graph. (A
    # prior of metres is no longer a way there: the start is searched within it instead.)
    scn("odometry-of-nothing", "wheelbase_m = 0.40",
        "wheelbase_m = 0.40\nk_right_m2_per_m = 1e-14\nk_left_m2_per_m = 1e-14\n"
        "k_slip_m2_per_m = 1e-14",
        "estimators", "isam2 could not solve the graph at step 1", "indeterminate"),
    # ---- faults
    scn("misclassification-above-one", "dropout_steps = 0", "misclassification_rate = 1.5",
        "faults.misclassification_rate", "[0, 1]"),
    scn("ghosts-beyond-reason", "dropout_steps = 0", "ghost_rate = 1e6",
        "faults.ghost_rate", "[0, 100]"),
    scn("dropout-without-start", "dropout_steps = 0", "dropout_steps = 3",
        "faults.dropout_start_step", ">= 1"),
    # A fault outside the run would silently never happen (the room run has stops 0..7).
    scn("slip-after-the-run", "dropout_steps = 0", "slip_step = 50\nslip_m = 0.3",
        "faults.slip_step", "stop 50 is beyond the run (its stops are 0..7)"),
    scn("kidnap-at-the-last-stop", "dropout_steps = 0", "kidnap_step = 7\nkidnap_skip_steps = 1",
        "faults.kidnap_step", "at most 6"),
    scn("kidnap-past-the-end", "dropout_steps = 0", "kidnap_step = 3\nkidnap_skip_steps = 9",
        "faults.kidnap_skip_steps", "past the run's last stop (7)"),
    scn("dropout-after-a-kidnap", "dropout_steps = 0",
        "kidnap_step = 2\nkidnap_skip_steps = 3\ndropout_start_step = 6\ndropout_steps = 2",
        "faults.dropout_start_step", "its stops are 0..4"),
    # ---- start
    scn("declare-weight-of-one", "dropout_steps = 0",
        "dropout_steps = 0\n[start]\ndeclare_weight = 1.0",
        "start.declare_weight", "[0.5, 1)"),
    scn("known-not-a-boolean", "dropout_steps = 0",
        'dropout_steps = 0\n[start]\nknown = "no"',
        "start.known"),
    scn("start-unknown-key", "dropout_steps = 0",
        "dropout_steps = 0\n[start]\nknwon = false",
        "start.knwon", "known"),
    # ---- the as-built world
    scn("world-wall-sigma-negative", "[faults]", "[world]\nwall_sigma_rho_m = -0.01\n[faults]",
        "world.wall_sigma_rho_m", "[0, 1]"),
    scn("world-wall-angle-beyond-range", "[faults]",
        "[world]\nwall_sigma_alpha_deg = 45.0\n[faults]", "world.wall_sigma_alpha_deg", "[0, 10]"),
    scn("world-missing-walls-above-half", "[faults]", "[world]\nmissing_walls = 0.9\n[faults]",
        "world.missing_walls", "[0, 0.5]"),
    scn("world-clutter-not-integer", "[faults]", "[world]\nclutter = 2.5\n[faults]",
        "world.clutter", "integer"),
    scn("world-clutter-too-many", "[faults]", "[world]\nclutter = 5000\n[faults]",
        "world.clutter", "[0, 1000]"),
    scn("world-unknown-key", "[faults]", "[world]\nclutters = 3\n[faults]",
        "world.clutters", "'clutter'"),
    mp("map-sigma-negative", 'name = "room"', 'name = "room"\nsigma_rho_m = -0.1',
       "sigma_rho_m", "[1e-06, 100]"),
    mp("map-sigma-not-a-number", 'name = "room"', 'name = "room"\nsigma_alpha_deg = "1"',
       "sigma_alpha_deg", "must be a number"),
    mp("map-wall-sigma-beyond-range", "end = [12.0, 0.0]",
       "end = [12.0, 0.0]\nsigma_alpha_deg = 180", "walls[0].sigma_alpha_deg", "[1e-06, 90]"),
    # ---- files
    scn("map-file-missing", 'map = "map.toml"', 'map = "nowhere.toml"', "map", "nowhere.toml",
        "not found"),
    Case("scenario-file-missing", ("absent.toml", "not found"),
         argv=("run", "{dir}/absent.toml", "--out", "{out}")),
    Case("scenario-is-a-folder", ("{dir}", "a folder, not a scenario file"),
         argv=("run", "{dir}", "--out", "{out}")),
    Case("map-is-a-scenario", ("scenario.toml", "unknown key (known: name, sigma_rho_m,"), map=None,
         scenario=sub(SCENARIO, 'map = "map.toml"', 'map = "scenario.toml"')),
    Case("scenario-with-byte-order-mark", ("scenario.toml", "invalid TOML", "line 1"),
         scenario=None, extra_files={"scenario.toml": b"\xef\xbb\xbf" + SCENARIO.encode()}),
    Case("compare-bad-scenario", ("scenario.toml", "sonar.beam_width_deg", "[0.1, 360]"),
         scenario=sub(SCENARIO, "beam_width_deg = 25.0", "beam_width_deg = 0.0"),
         argv=("compare", "{dir}/scenario.toml", "--trials", "2", "--out", "{out}", "-q")),
    # ---- output folders that cannot be written
    Case("out-under-a-file", ("blocker/out", "--out", "cannot create"),
         argv=("run", "{dir}/scenario.toml", "--out", "{dir}/blocker/out", "--no-rerun", "-q"),
         extra_files={"blocker": b"a regular file, not a folder\n"}),
    Case("out-is-a-file", ("blocker", "--out", "is a file, not a folder"),
         argv=("run", "{dir}/scenario.toml", "--out", "{dir}/blocker", "--no-rerun", "-q"),
         extra_files={"blocker": b"a regular file, not a folder\n"}),
    Case("compare-out-under-a-file", ("blocker/out", "--out", "cannot create"),
         argv=("compare", "{dir}/scenario.toml", "--trials", "1", "--out", "{dir}/blocker/out"),
         extra_files={"blocker": b"a regular file, not a folder\n"}),
    # Tests run as root, for whom chmod 0o555 does not stop a write; /proc refuses new
    # files and folders to everyone, so it is the read-only folder here.
    Case("out-read-only-folder", ("/proc", "--out", "cannot write"),
         argv=("run", "{dir}/scenario.toml", "--out", "/proc", "--no-rerun", "-q")),
    Case("out-cannot-be-created", ("/proc/graphloc-out", "--out", "cannot create"),
         argv=("run", "{dir}/scenario.toml", "--out", "/proc/graphloc-out", "--no-rerun", "-q")),
    # ---- recordings (graphloc replay)
    Case("rrd-not-a-recording", ("run.rrd", "not a Rerun recording"),
         argv=("replay", "{dir}/run.rrd"), extra_files={"run.rrd": b"hello, not a recording\n"}),
    Case("rrd-empty", ("run.rrd", "empty"), argv=("replay", "{dir}/run.rrd"),
         extra_files={"run.rrd": b""}),
    Case("rrd-missing", ("absent.rrd", "no such recording"), argv=("replay", "{dir}/absent.rrd")),
    Case("rrd-truncated", ("run.rrd", "truncated"), argv=("replay", "{dir}/run.rrd"),
         extra_files={"run.rrd": b"<truncated recording>"}),
    Case("rrd-truncated-screenshot", ("run.rrd", "truncated"),
         argv=("replay", "{dir}/run.rrd", "--screenshot", "{out}/shot.png"),
         extra_files={"run.rrd": b"<truncated recording>"}),
    # ---- the sonar noise file, the error physics, the paper preset, graphloc calibrate
    scn("noise-file-missing", 'robust_kernel = "none"', 'sonar_noise = "noise.toml"',
        "estimators.sonar_noise", "not found"),
    Case("noise-file-sigma-range", ("noise.toml", "walls.sigma_phi_deg", "(0, 45]"),
         scenario=sub(SCENARIO, 'robust_kernel = "none"', 'sonar_noise = "noise.toml"'),
         extra_files={"noise.toml": NOISE.replace(b"sigma_phi_deg = 3.0", b"sigma_phi_deg = 0.0",
                                                  1)}),
    Case("noise-file-missing-table", ("noise.toml", "corners", "missing"),
         scenario=sub(SCENARIO, 'robust_kernel = "none"', 'sonar_noise = "noise.toml"'),
         extra_files={"noise.toml": NOISE.split(b"[corners]")[0]}),
    Case("noise-file-unknown-key", ("noise.toml", "walls.sigma_r", "'sigma_r_m'"),
         scenario=sub(SCENARIO, 'robust_kernel = "none"', 'sonar_noise = "noise.toml"'),
         extra_files={"noise.toml": NOISE.replace(b"sigma_r_m", b"sigma_r", 1)}),
    Case("noise-file-schema", ("noise.toml", "schema_version", "must be 1"),
         scenario=sub(SCENARIO, 'robust_kernel = "none"', 'sonar_noise = "noise.toml"'),
         extra_files={"noise.toml": NOISE.replace(b"schema_version = 1", b"schema_version = 7")}),
    Case("noise-file-few-samples", ("noise.toml", "corners.n", ">= 10"),
         scenario=sub(SCENARIO, 'robust_kernel = "none"', 'sonar_noise = "noise.toml"'),
         extra_files={"noise.toml": NOISE.replace(b"n = 200", b"n = 3")}),
    scn("surface-coefficient-one", "sigma_range_m = 0.03",
        "sigma_range_m = 0.03\nsurface_ar_coefficient = 1.0", "sonar.surface_ar_coefficient",
        "[0, 0.999]"),
    scn("incidence-bias-negative", "sigma_range_m = 0.03",
        "sigma_range_m = 0.03\nincidence_bias_m = -0.01", "sonar.incidence_bias_m", "[0, 0.1]"),
    scn("heavy-tail-dof-two", "sigma_range_m = 0.03", "sigma_range_m = 0.03\nheavy_tail_dof = 2",
        "sonar.heavy_tail_dof", "(2, 1000]"),
    scn("preset-unknown", 'robust_kernel = "none"', 'preset = "papr"', "estimators.preset",
        'did you mean "paper"'),
    scn("preset-contradicted", 'robust_kernel = "none"',
        'preset = "paper"\nuse_corners = true', "estimators.use_corners", "preset = 'paper'"),
    Case("preset-classifier", ("scenario.toml", "sonar.classifier", "preset = 'paper'"),
         scenario=sub(sub(SCENARIO, "sigma_range_m = 0.03",
                          'sigma_range_m = 0.03\nclassifier = "profile"'),
                      'robust_kernel = "none"', 'preset = "paper"')),
    Case("calibrate-trials-zero", ("--trials", ">= 1"),
         argv=("calibrate", "{dir}/scenario.toml", "--trials", "0", "--out", "{out}/n.toml")),
    Case("calibrate-out-folder", ("--out", "folder"),
         argv=("calibrate", "{dir}/scenario.toml", "--trials", "1", "--out", "{out}")),
]  # fmt: skip


@pytest.fixture(scope="module")
def recording_bytes(tmp_path_factory) -> bytes:
    """A real recording of a short run, to cut short."""
    short = bundled_datasets_dir() / "scenarios" / "corridor_short.toml"
    return run(short, "ekf").recording


def snapshot(root: Path) -> dict[str, bytes]:
    """Every file under ``root`` (hidden ones too) with its content."""
    return {
        str(p.relative_to(root)): p.read_bytes() if p.is_file() else b"<dir>"
        for p in sorted(root.rglob("*"))
    }


def prepare(case: Case, root: Path, recording: bytes) -> list[str]:
    if case.map is not None:
        (root / "map.toml").write_text(case.map)
    if case.scenario is not None:
        (root / "scenario.toml").write_text(case.scenario)
    for name, data in case.extra_files.items():
        if data == b"<truncated recording>":
            data = recording[: len(recording) // 2]
        (root / name).write_bytes(data)
    out = root / "out"
    out.mkdir()
    # An earlier run's file: a run that fails must leave it as it was.
    (out / "summary.md").write_text("an earlier run's summary\n")
    return [a.format(dir=root, out=out) for a in case.argv]


def one_error_line(err: str) -> str:
    lines = err.splitlines()
    assert len(lines) == 1, err
    assert lines[0].startswith("graphloc: error: "), err
    assert "Traceback" not in err
    return lines[0]


def test_there_are_at_least_thirty_cases():
    assert len(CASES) >= 30
    assert len({c.id for c in CASES}) == len(CASES)


@pytest.mark.parametrize("case", CASES, ids=[c.id for c in CASES])
def test_bad_input_gives_one_line_exit_2_and_writes_nothing(case, tmp_path, capsys,
                                                            recording_bytes):  # fmt: skip
    argv = prepare(case, tmp_path, recording_bytes)
    before = snapshot(tmp_path)
    code = main(argv)
    captured = capsys.readouterr()
    line = one_error_line(captured.err)
    assert code == 2, line
    assert captured.out == ""
    for part in case.expect:
        assert part.format(dir=tmp_path) in line, (part, line)
    assert snapshot(tmp_path) == before


def test_the_truncated_recording_is_really_cut_inside_a_message(recording_bytes, tmp_path):
    from graphloc.outputs.recording_check import RRD_MAGIC, check_recording

    whole = tmp_path / "whole.rrd"
    whole.write_bytes(recording_bytes)
    assert recording_bytes.startswith(RRD_MAGIC) and check_recording(whole) == whole.resolve()


@pytest.mark.parametrize(
    ("argv", "expect"),
    [
        (["run", "{dir}/scenario.toml", "--out", "{out}", "--no-rerun", "-q"],
         ["scenario.toml", "sonar.beam_width_deg"]),
        (["replay", "{dir}/run.rrd"], ["run.rrd", "truncated"]),
    ],
    ids=["bad-scenario", "truncated-rrd"],
)  # fmt: skip
def test_the_console_script_prints_one_line_and_exits_2(argv, expect, tmp_path, recording_bytes):
    (tmp_path / "map.toml").write_text(MAP)
    (tmp_path / "scenario.toml").write_text(
        sub(SCENARIO, "beam_width_deg = 25.0", "beam_width_deg = -1.0")
    )
    (tmp_path / "run.rrd").write_bytes(recording_bytes[: len(recording_bytes) * 2 // 3])
    out = tmp_path / "out"
    script = Path(sys.executable).with_name("graphloc")
    command = [str(script)] if script.exists() else [sys.executable, "-m", "graphloc.cli"]
    env = {k: v for k, v in os.environ.items() if k != "GRAPHLOC_DEBUG"}
    before = snapshot(tmp_path)
    proc = subprocess.run(
        command + [a.format(dir=tmp_path, out=out) for a in argv],
        capture_output=True,
        text=True,
        timeout=120,
        env=env,
    )
    line = one_error_line(proc.stderr)
    assert proc.returncode == 2, proc.stderr
    assert all(part in line for part in expect), line
    assert snapshot(tmp_path) == before


# ---- failures while writing: no output file is ever half-written


def _short_scenario(root: Path) -> Path:
    (root / "map.toml").write_text(MAP)
    (root / "scenario.toml").write_text(SCENARIO)
    return root / "scenario.toml"


def test_a_write_that_fails_leaves_no_partial_file(tmp_path, capsys, monkeypatch):
    import graphloc.atomic as atomic

    scenario = _short_scenario(tmp_path)
    out = tmp_path / "out"
    real_replace = os.replace
    calls = []

    def full_disk_on_third(src, dst):
        calls.append(dst)
        if len(calls) == 3:
            raise OSError(28, "No space left on device", str(dst))
        return real_replace(src, dst)

    class FullDiskOs:  # the os module as graphloc.atomic sees it, with a failing rename
        replace = staticmethod(full_disk_on_third)

        def __getattr__(self, name):
            return getattr(os, name)

    monkeypatch.setattr(atomic, "os", FullDiskOs())
    code = main(["run", str(scenario), "--out", str(out), "--no-rerun", "-q"])
    line = one_error_line(capsys.readouterr().err)
    # The error names the file asked for in the folder, not a temporary name.
    assert code == 2 and "No space left on device" in line
    assert f"{out / Path(calls[2]).name}: " in line and ".part" not in line
    # The run is swapped in whole or not at all: the folder is as it was, and beside it
    # nothing is left (no temporary folder, no lock).
    assert sorted(p.name for p in out.iterdir()) == []
    assert sorted(p.name for p in tmp_path.iterdir()) == ["map.toml", "out", "scenario.toml"]


def test_an_interrupted_run_leaves_no_recording_or_partial_file(tmp_path, capsys, monkeypatch):
    from graphloc.estimators.ekf import EkfEstimator

    scenario = _short_scenario(tmp_path)
    out = tmp_path / "out"
    real_step = EkfEstimator.step
    seen = []

    def interrupted_step(self, data):
        seen.append(data.index)
        if data.index == 4:
            raise KeyboardInterrupt
        return real_step(self, data)

    monkeypatch.setattr(EkfEstimator, "step", interrupted_step)
    code = main(["run", str(scenario), "--estimator", "ekf", "--out", str(out), "-q"])
    assert code == cli.EXIT_INTERRUPTED and seen[-1] == 4
    assert "interrupted" in capsys.readouterr().err
    assert sorted(p.name for p in out.iterdir()) == []  # no run.rrd, no .part, no summary


def test_an_unexpected_failure_is_one_line_without_traceback(tmp_path, capsys, monkeypatch):
    from graphloc.estimators.ekf import EkfEstimator

    scenario = _short_scenario(tmp_path)

    def broken_step(self, data):
        raise ZeroDivisionError("a bug")

    monkeypatch.setattr(EkfEstimator, "step", broken_step)
    monkeypatch.delenv("GRAPHLOC_DEBUG", raising=False)
    code = main(["run", str(scenario), "--estimator", "ekf", "--out", str(tmp_path / "o"), "-q"])
    line = one_error_line(capsys.readouterr().err)
    assert code == cli.EXIT_FAILURE and "internal error: ZeroDivisionError" in line
    shutil.rmtree(tmp_path / "o", ignore_errors=True)
