"""The run log: one run's recorded data as a documented, versioned folder.

A run log is the boundary between whatever produced the data (the simulator, a ROS bag, a
robot's own CSV files) and the estimators. The folder holds

- ``log.toml``: the manifest: ``format = "graphloc-run-log"``, ``format_version``, the
  run's ``name`` (and ``description``, and the ``seed`` of a simulated one), the ``map`` it
  was recorded in if known (relative to the folder), ``[frames]`` (REP 103: x forward, y
  left, angles counter-clockwise; the sonar's bearings are in the robot frame),
  ``[units]`` of the CSV columns, ``[odometry]`` (its ``form``: ``"increments"`` or
  ``"wheels"``, and for wheels the wheelbase and noise rates), ``[initial]`` (the start
  pose the estimators are given and its covariance), ``[sonar]`` (bearings per sweep,
  range limits, noise and extraction settings: :class:`graphloc.config.SonarConfig`) and
  optionally ``[estimators]``; from ``format_version = 2`` optionally ``[sweep]``
  (``continuous = true`` with ``speed_mps`` and ``wheelbase_m``: the sweeps were taken
  while driving and their features are corrected for the motion, :mod:`graphloc.sensing.moving`);
- ``pings.csv``: one row per ping: ``time_s, bearing_rad, range_m, amplitude`` and
  optionally ``sweep`` (explicit sweep index) and ``source`` (a simulation's truth:
  ``none``, ``wall``, ``corner``, ``spurious``) and ``offset_s`` (the ping's time from its
  sweep's middle, the instant its step refers to; without it, the middle is halfway
  between the sweep's first and last ping). No echo is a range of ``inf`` (REP 117)
  with amplitude 0; a range beyond ``sonar.max_range_m`` is no echo too;
- ``odometry.csv``: increments ``time_s, dx_m, dy_m, dtheta_rad, cov_xx, cov_xy, cov_xt,
  cov_yy, cov_yt, cov_tt[, distance_m]`` (the Pose2 between consecutive poses and its
  covariance in GTSAM's Pose2 tangent, always in m², m·rad, rad²) and optionally the
  wheel rolls of the step driven as turn, straight, turn (``turn1_right_m, turn1_left_m,
  straight_right_m, straight_left_m, turn2_right_m, turn2_left_m``), or cumulative wheel
  distances ``time_s, right_m, left_m``;
- ``truth.tum`` (optional): the true poses, TUM format (``t x y z qx qy qz qw``), world
  frame, at full precision;
- ``map.toml`` (optional): the map.

How the tables become steps (sweeps, increments, truth) is in
:mod:`graphloc.sensing.log_steps`; the tables' parsing and units in
:mod:`graphloc.sensing.log_tables`. :meth:`RunLog.from_simulated` writes a simulated run's
scans and increments exactly, so a run from the log equals the direct run.
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.atomic import ensure_writable_dir, write_bytes, write_text
from graphloc.config import EstimatorsConfig, OdometryConfig, SonarConfig
from graphloc.config_loader import config_to_dict, section_from_table
from graphloc.errors import GraphlocError
from graphloc.sensing import log_tables as tables
from graphloc.sensing.log_sweep import ROLL_COLUMNS, SweepMotion, read_sweep
from graphloc.world.map_io import read_toml

__all__ = [
    "FORMAT",
    "FORMAT_VERSION",
    "READ_VERSIONS",
    "SOURCE_NAMES",
    "OdometryRows",
    "Pings",
    "RunLog",
    "read_run_log",
]

FORMAT = "graphloc-run-log"
#: Version of the folder's layout with ``[sweep]``; a log without it is written as 1.
FORMAT_VERSION = 2
#: The versions this reader takes (1: no ``[sweep]``).
READ_VERSIONS = (1, 2)
#: ``source`` column words, by the code of :attr:`graphloc.sensing.scan.Scan.source_kind`.
SOURCE_NAMES = ("none", "wall", "corner", "spurious")
_SOURCE_CODES = {name: code for code, name in enumerate(SOURCE_NAMES)}
_TOP_KEYS = (
    "format",
    "format_version",
    "name",
    "description",
    "seed",
    "map",
    "frames",
    "units",
    "odometry",
    "initial",
    "sonar",
    "estimators",
    "sweep",
)
_INCREMENT_COLUMNS = ("dx", "dy", "dtheta")
_COV_COLUMNS = ("cov_xx", "cov_xy", "cov_xt", "cov_yy", "cov_yt", "cov_tt")
_COV_INDEX = ((0, 0), (0, 1), (0, 2), (1, 1), (1, 2), (2, 2))


@dataclass(frozen=True, eq=False)
class Pings:
    """The ping table, in seconds, radians and metres.

    Attributes
    ----------
    time_s, bearing_rad, range_m, amplitude
        ``(n,)`` each; ``range_m`` NaN where there is no echo (amplitude 0).
    sweep
        ``(n,)`` int64 explicit sweep index, or ``None`` (sweeps between stops).
    source
        ``(n,)`` int8 truth code (``SOURCE_NAMES``), or ``None``.
    offset_s
        ``(n,)`` each ping's time from its sweep's middle, seconds, or ``None``.
    """

    time_s: np.ndarray
    bearing_rad: np.ndarray
    range_m: np.ndarray
    amplitude: np.ndarray
    sweep: np.ndarray | None = None
    source: np.ndarray | None = None
    offset_s: np.ndarray | None = None

    def __len__(self) -> int:
        return int(self.time_s.shape[0])


@dataclass(frozen=True, eq=False)
class OdometryRows:
    """The odometry table: increments with covariances, or cumulative wheel distances.

    Attributes
    ----------
    form
        ``"increments"`` or ``"wheels"``.
    time_s
        ``(m,)`` seconds, non-decreasing.
    delta, covariance, distance_m
        Increments: ``(m, 3)`` ``[dx_m, dy_m, dθ_rad]``, ``(m, 3, 3)``, ``(m,)``.
    right_m, left_m
        Wheels: ``(m,)`` cumulative distances, metres.
    wheels
        Wheels: the wheelbase and the noise rates (:class:`graphloc.config.OdometryConfig`).
    rolls_m
        Increments, optionally: ``(m, 3, 2)`` the wheel rolls ``[d_R, d_L]`` of each row's
        turn, straight and turn, metres (as :attr:`OdometryIncrement.wheel_rolls_m`).
    """

    form: str
    time_s: np.ndarray
    delta: np.ndarray | None = None
    covariance: np.ndarray | None = None
    distance_m: np.ndarray | None = None
    right_m: np.ndarray | None = None
    left_m: np.ndarray | None = None
    wheels: OdometryConfig | None = None
    rolls_m: np.ndarray | None = None


@dataclass(frozen=True, eq=False)
class RunLog:
    """One run's recorded data (see the module docstring for the folder).

    Attributes
    ----------
    name, description
        The run's name and free text.
    seed
        The seed of the simulation that wrote it; ``None`` for recorded data.
    map_file
        The map it was recorded in, ``None`` if unknown.
    sonar
        The sonar's settings.
    estimators
        Estimator settings the log asks for, ``None``: the defaults.
    initial_pose, initial_covariance
        ``(3,)`` the start pose the estimators are given (world frame) and ``(3, 3)`` its
        Pose2 body-tangent covariance (``None``: from the estimator settings).
    pings, odometry
        The tables.
    truth_time_s, truth_poses
        ``(k,)`` and ``(k, 3)`` the true poses, or ``None``.
    frames
        Frame names (``world``, ``robot``), for the reader's information.
    file
        The manifest the log was read from (``None`` if built in code).
    moving
        How the sweeps were taken while driving, or ``None``: at standstill.
    """

    name: str
    sonar: SonarConfig
    initial_pose: np.ndarray
    pings: Pings
    odometry: OdometryRows
    initial_covariance: np.ndarray | None = None
    estimators: EstimatorsConfig | None = None
    seed: int | None = None
    map_file: Path | None = None
    truth_time_s: np.ndarray | None = None
    truth_poses: np.ndarray | None = None
    description: str = ""
    frames: dict[str, str] = dataclasses.field(
        default_factory=lambda: {"world": "map", "robot": "base_link"}
    )
    file: Path | None = None
    moving: SweepMotion | None = None

    @property
    def has_truth(self) -> bool:
        """Whether the log carries true poses."""
        return self.truth_poses is not None

    def manifest(self) -> dict[str, Any]:
        """The ``log.toml`` document (units: seconds, metres, radians)."""
        version = 1 if self.moving is None else FORMAT_VERSION
        doc: dict[str, Any] = {"format": FORMAT, "format_version": version}
        doc["name"] = self.name
        if self.description:
            doc["description"] = self.description
        if self.seed is not None:
            doc["seed"] = int(self.seed)
        if self.map_file is not None:
            doc["map"] = "map.toml"
        doc["frames"] = dict(self.frames)
        doc["units"] = {"time": "s", "length": "m", "angle": "rad"}
        odo: dict[str, Any] = {"form": self.odometry.form}
        if self.odometry.wheels is not None:
            w = self.odometry.wheels
            for key in ("wheelbase_m", "k_right_m2_per_m", "k_left_m2_per_m", "k_slip_m2_per_m"):
                odo[key] = getattr(w, key)
        doc["odometry"] = odo
        initial: dict[str, Any] = {"pose": [float(v) for v in self.initial_pose]}
        if self.initial_covariance is not None:
            initial["covariance"] = np.asarray(self.initial_covariance, dtype=float).tolist()
        doc["initial"] = initial
        doc["sonar"] = config_to_dict(self.sonar)
        if self.estimators is not None:
            doc["estimators"] = config_to_dict(self.estimators)
        if self.moving is not None:
            doc["sweep"] = {"continuous": True, **dataclasses.asdict(self.moving)}
        return doc

    def write(self, folder: str | Path) -> dict[str, Path]:
        """Write the log folder (each file atomically); the files written, by name."""
        import tomli_w

        out = ensure_writable_dir(Path(folder), field="out")
        files: dict[str, Path] = {}
        if self.map_file is not None:
            try:
                files["map.toml"] = write_bytes(out / "map.toml", Path(self.map_file).read_bytes())
            except OSError as err:
                raise GraphlocError(f"cannot read the map ({err})", path=self.map_file) from None
        files["pings.csv"] = write_text(out / "pings.csv", _pings_text(self.pings))
        files["odometry.csv"] = write_text(out / "odometry.csv", _odometry_text(self.odometry))
        if self.truth_poses is not None and self.truth_time_s is not None:
            files["truth.tum"] = write_text(
                out / "truth.tum", tables.format_truth(self.truth_time_s, self.truth_poses)
            )
        # The manifest last: a folder with log.toml is a complete log.
        files["log.toml"] = write_text(out / "log.toml", tomli_w.dumps(self.manifest()))
        return files


def _pings_text(p: Pings) -> str:
    rng = np.where(np.isnan(p.range_m), math.inf, p.range_m)
    header = ["time_s", "bearing_rad", "range_m", "amplitude"]
    cols: list[Any] = [
        p.time_s.tolist(),
        p.bearing_rad.tolist(),
        rng.tolist(),
        p.amplitude.tolist(),
    ]
    if p.sweep is not None:
        header.append("sweep")
        cols.append(p.sweep.tolist())
    if p.source is not None:
        header.append("source")
        cols.append([SOURCE_NAMES[c] for c in p.source.tolist()])
    if p.offset_s is not None:
        header.append("offset_s")
        cols.append(p.offset_s.tolist())
    return tables.format_csv(header, cols)


def _odometry_text(o: OdometryRows) -> str:
    if o.form == "wheels":
        assert o.right_m is not None and o.left_m is not None
        return tables.format_csv(
            ["time_s", "right_m", "left_m"],
            [o.time_s.tolist(), o.right_m.tolist(), o.left_m.tolist()],
        )
    assert o.delta is not None and o.covariance is not None and o.distance_m is not None
    cols = [o.time_s.tolist(), *(o.delta[:, i].tolist() for i in range(3))]
    cols += [o.covariance[:, i, j].tolist() for i, j in _COV_INDEX]
    cols.append(o.distance_m.tolist())
    header = ["time_s", "dx_m", "dy_m", "dtheta_rad", *_COV_COLUMNS, "distance_m"]
    if o.rolls_m is not None:
        rolls = np.asarray(o.rolls_m, dtype=float).reshape(-1, 6)
        cols += [rolls[:, i].tolist() for i in range(6)]
        header += [f"{name}_m" for name in ROLL_COLUMNS]
    return tables.format_csv(header, cols)


def _check_non_decreasing(t: tables.Table, column: str, values: np.ndarray) -> None:
    back = np.flatnonzero(np.diff(values) < 0)
    if back.size:
        k = int(back[0]) + 1
        raise t.fail(
            k,
            column,
            f"time goes backwards ({float(values[k])!r} s after {float(values[k - 1])!r} s)",
        )


def _string(doc: dict[str, Any], key: str, path: Path, default: str | None = None) -> str:
    value = doc.get(key, default)
    if not isinstance(value, str) or not value.strip():
        raise GraphlocError(f"must be a non-empty string, got {value!r}", path=path, field=key)
    return value


def _units(doc: dict[str, Any], path: Path) -> dict[str, str]:
    table = doc.get("units", {})
    if not isinstance(table, dict):
        raise GraphlocError("must be a table", path=path, field="units")
    out = {}
    for kind, known in (
        ("time", tables.TIME_UNITS),
        ("length", tables.LENGTH_UNITS),
        ("angle", tables.ANGLE_UNITS),
    ):
        unit = table.get(kind, next(iter(known)))
        if unit not in known:
            raise GraphlocError(
                f"must be one of {', '.join(map(repr, known))}, got {unit!r}",
                path=path,
                field=f"units.{kind}",
            )
        out[kind] = unit
    for key in table:
        if key not in out:
            raise GraphlocError("unknown unit (known: time, length, angle)", path=path, field=key)
    return out


def _matrix(value: Any, shape: tuple[int, ...], path: Path, field: str) -> np.ndarray:
    try:
        a = np.array(value, dtype=float)
    except (TypeError, ValueError):
        raise GraphlocError("must be numbers", path=path, field=field) from None
    if a.shape != shape or not np.all(np.isfinite(a)):
        raise GraphlocError(f"must be finite numbers of shape {shape}", path=path, field=field)
    return a


def _initial(doc: dict[str, Any], path: Path) -> tuple[np.ndarray, np.ndarray | None]:
    table = doc.get("initial")
    if not isinstance(table, dict) or "pose" not in table:
        raise GraphlocError(
            "missing: the start pose the estimators are given, [x_m, y_m, theta_rad]",
            path=path,
            field="initial.pose",
        )
    pose = _matrix(table["pose"], (3,), path, "initial.pose")
    if "covariance" not in table:
        return pose, None
    cov = _matrix(table["covariance"], (3, 3), path, "initial.covariance")
    if not np.allclose(cov, cov.T) or np.any(np.linalg.eigvalsh(0.5 * (cov + cov.T)) <= 0):
        raise GraphlocError(
            "must be symmetric positive definite", path=path, field="initial.covariance"
        )
    return pose, cov


def _read_manifest(path: Path) -> dict[str, Any]:
    doc = read_toml(path)
    if doc.get("format") != FORMAT:
        raise GraphlocError(
            f"not a run log (format = {doc.get('format')!r}, expected {FORMAT!r})",
            path=path,
            field="format",
        )
    version = doc.get("format_version")
    if isinstance(version, bool) or version not in READ_VERSIONS:
        raise GraphlocError(
            f"format_version {version!r}; this graphloc reads "
            f"{' or '.join(map(str, READ_VERSIONS))}",
            path=path,
            field="format_version",
        )
    for key in doc:
        if key == "sweep" and version < 2:
            raise GraphlocError("needs format_version = 2", path=path, field="sweep")
        if key not in _TOP_KEYS:
            raise GraphlocError(
                f"unknown key (known: {', '.join(_TOP_KEYS)})", path=path, field=key
            )
    seed = doc.get("seed")
    if seed is not None and (isinstance(seed, bool) or not isinstance(seed, int) or seed < 0):
        raise GraphlocError(
            f"must be a non-negative integer, got {seed!r}", path=path, field="seed"
        )
    return doc


def _read_pings(path: Path, units: dict[str, str], sonar: SonarConfig) -> Pings:
    time = ("time", tables.TIME_UNITS, units["time"])
    t = tables.read_csv_table(
        path,
        {
            "time": time,
            "bearing": ("angle", tables.ANGLE_UNITS, units["angle"]),
            "range": ("length", tables.LENGTH_UNITS, units["length"]),
            "amplitude": None,
            "sweep": None,
            "offset": time,
        },
        text=("source",),
        required=("time", "bearing", "range", "amplitude"),
        allow_inf=("range",),
    )
    if len(t) == 0:
        raise GraphlocError("holds no ping", path=path)
    c = t.columns
    _check_non_decreasing(t, "time", c["time"])
    rng, amp = c["range"], c["amplitude"]
    if np.any(amp < 0):
        raise t.fail(int(np.flatnonzero(amp < 0)[0]), "amplitude", "must be >= 0")
    if np.any(rng <= 0):
        raise t.fail(int(np.flatnonzero(rng <= 0)[0]), "range", "must be > 0 (inf: no echo)")
    no_echo = ~(rng <= sonar.max_range_m)  # REP 117: inf or beyond range_max
    orphan = no_echo & (amp > 0)
    if orphan.any():
        k = int(np.flatnonzero(orphan)[0])
        raise t.fail(
            k, "amplitude", f"is {float(amp[k])!r} on a ping with no echo (range {float(rng[k])!r})"
        )
    rng = np.where(no_echo, np.nan, rng)
    sweep = None
    if "sweep" in c:
        s = c["sweep"]
        if np.any(s != np.round(s)):
            raise t.fail(int(np.flatnonzero(s != np.round(s))[0]), "sweep", "must be an integer")
        sweep = s.astype(np.int64)
        step = np.diff(sweep)
        if np.any((step != 0) & (step != 1)):
            k = int(np.flatnonzero((step != 0) & (step != 1))[0]) + 1
            what = (
                f"sweep {sweep[k - 1] + 1} has no pings"
                if step[k - 1] > 1
                else "sweeps must follow in time order"
            )
            raise t.fail(k, "sweep", f"{what} (sweep {sweep[k]} after {sweep[k - 1]})")
    source = None
    if "source" in t.text:
        try:
            source = np.array([_SOURCE_CODES[w] for w in t.text["source"]], dtype=np.int8)
        except KeyError as err:
            k = t.text["source"].index(err.args[0])
            raise t.fail(k, "source", f"must be one of {', '.join(SOURCE_NAMES)}") from None
    return Pings(c["time"], c["bearing"], rng, amp, sweep, source, c.get("offset"))


def _read_odometry(path: Path, units: dict[str, str], doc: dict[str, Any], mpath: Path):
    table = doc.get("odometry", {})
    if not isinstance(table, dict):
        raise GraphlocError("must be a table", path=mpath, field="odometry")
    table = dict(table)
    form = table.pop("form", "increments")
    if form not in ("increments", "wheels"):
        raise GraphlocError(
            f"must be 'increments' or 'wheels', got {form!r}", path=mpath, field="odometry.form"
        )
    length = ("length", tables.LENGTH_UNITS, units["length"])
    time = ("time", tables.TIME_UNITS, units["time"])
    if form == "wheels":
        wheels = section_from_table(OdometryConfig, table, path=mpath, section="odometry")
        t = tables.read_csv_table(
            path,
            {"time": time, "right": length, "left": length},
            required=("time", "right", "left"),
        )
        _check_non_decreasing(t, "time", t.columns["time"])
        c = t.columns
        return OdometryRows(
            "wheels", c["time"], right_m=c["right"], left_m=c["left"], wheels=wheels
        )
    if table:
        key = next(iter(table))
        raise GraphlocError(
            "unknown key for the increment form (only 'form')", path=mpath, field=f"odometry.{key}"
        )
    angle = ("angle", tables.ANGLE_UNITS, units["angle"])
    spec: dict[str, Any] = {"time": time, "dx": length, "dy": length, "dtheta": angle}
    spec |= {name: None for name in _COV_COLUMNS} | {"distance": length}
    spec |= {name: length for name in ROLL_COLUMNS}
    t = tables.read_csv_table(path, spec, required=("time", *_INCREMENT_COLUMNS, *_COV_COLUMNS))
    c = t.columns
    rolls = None
    present = [name for name in ROLL_COLUMNS if name in c]
    if present:
        missing = next((name for name in ROLL_COLUMNS if name not in c), None)
        if missing is not None:
            raise GraphlocError(
                "missing column: the wheel rolls come as all six columns or none",
                path=path,
                field=f"{missing}_{units['length']}",
            )
        rolls = np.stack([c[name] for name in ROLL_COLUMNS], axis=1).reshape(-1, 3, 2)
    _check_non_decreasing(t, "time", c["time"])
    delta = np.stack([c[k] for k in _INCREMENT_COLUMNS], axis=1)
    cov = np.empty((len(t), 3, 3))
    for name, (i, j) in zip(_COV_COLUMNS, _COV_INDEX, strict=True):
        cov[:, i, j] = cov[:, j, i] = c[name]
    dist = c.get("distance")
    dist = np.hypot(delta[:, 0], delta[:, 1]) if dist is None else dist
    return OdometryRows(
        "increments", c["time"], delta=delta, covariance=cov, distance_m=dist, rolls_m=rolls
    )


def read_run_log(folder: str | Path) -> RunLog:
    """Read and check a run log folder.

    Raises
    ------
    GraphlocError
        Naming the file, and the line and column of a bad table row (a missing column,
        time going backwards, a NaN range, a sweep with no pings, a unit that is not the
        manifest's).
    """
    folder = Path(folder)
    if not folder.is_dir():
        raise GraphlocError("run log folder not found", path=folder)
    mpath = folder / "log.toml"
    doc = _read_manifest(mpath)
    units = _units(doc, mpath)
    sonar = section_from_table(SonarConfig, doc.get("sonar"), path=mpath, section="sonar")
    estimators = None
    if "estimators" in doc:
        estimators = section_from_table(
            EstimatorsConfig, doc["estimators"], path=mpath, section="estimators"
        )
    pose, cov = _initial(doc, mpath)
    map_file = None
    if "map" in doc:
        map_file = (folder / _string(doc, "map", mpath)).resolve()
    truth_t = truth_p = None
    if (folder / "truth.tum").exists():
        truth_t, truth_p = tables.read_truth(folder / "truth.tum", tables.TIME_UNITS[units["time"]])
    odometry = _read_odometry(folder / "odometry.csv", units, doc, mpath)
    frames = doc.get("frames", {"world": "map", "robot": "base_link"})
    if not isinstance(frames, dict) or not all(isinstance(v, str) for v in frames.values()):
        raise GraphlocError("must be a table of frame names", path=mpath, field="frames")
    return RunLog(
        name=_string(doc, "name", mpath, folder.name),
        description=str(doc.get("description", "")),
        seed=doc.get("seed"),
        sonar=sonar,
        estimators=estimators,
        initial_pose=pose,
        initial_covariance=cov,
        pings=_read_pings(folder / "pings.csv", units, sonar),
        odometry=odometry,
        map_file=map_file,
        truth_time_s=truth_t,
        truth_poses=truth_p,
        frames=dict(frames),
        file=mpath,
        moving=read_sweep(doc, odometry.wheels, mpath),
    )
