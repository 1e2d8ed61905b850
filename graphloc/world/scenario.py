"""Scenarios: a map, a stop-and-go path, a seed and the settings of every part of a run.

A scenario file (TOML) holds ``name`` (optional, default: the file's stem), ``map`` (the
map file, relative to the scenario file), ``seed`` (a non-negative integer), an optional
``description``, the ``[path]`` table (``waypoints``, ``step_m``, ``laps``) and the
optional tables ``[sonar]``, ``[odometry]``, ``[estimators]``, ``[faults]`` and
``[start]`` whose keys override the defaults of :mod:`graphloc.config`, and ``[world]``
(:class:`graphloc.world.as_built.WorldConfig`: how the true building differs from the map).

Besides each section's own checks, the loader checks the path against the map: every
waypoint inside the map's bounding box and no leg (the leg closing a lap included)
touching or crossing a wall; the run's length: at most ``MAX_STOPS`` stops; and that
every fault switched on falls inside the run. Every failure is a
:class:`~graphloc.errors.GraphlocError` naming the file and the field.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import unicodedata
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import numpy as np

from graphloc.config import (
    MAX_STOPS,
    EstimatorsConfig,
    FaultsConfig,
    OdometryConfig,
    PathConfig,
    SonarConfig,
    StartConfig,
    check_calibration_prior,
)
from graphloc.config_loader import section_from_table
from graphloc.errors import FieldError, GraphlocError, shown, toml_type
from graphloc.world.as_built import WorldConfig
from graphloc.world.linemap import LineMap
from graphloc.world.map_io import file_kind, load_map, read_toml
from graphloc.world.motion import path_legs
from graphloc.world.sonar_noise import SonarNoise, load_sonar_noise

__all__ = [
    "MAX_NAME_CHARS",
    "MAX_STOPS",
    "Scenario",
    "bundled_datasets_dir",
    "check_name",
    "default_scenario_path",
    "graphloc_model",
    "load_scenario",
    "paper_model",
    "suspect_settings",
]

_SECTIONS: dict[str, type] = {
    "path": PathConfig,
    "sonar": SonarConfig,
    "odometry": OdometryConfig,
    "estimators": EstimatorsConfig,
    "faults": FaultsConfig,
    "start": StartConfig,
    "world": WorldConfig,
}
_TOP_KEYS = ("name", "description", "map", "seed", *_SECTIONS)
_BBOX_TOL_M = 1e-9
#: Longest scenario name (it names the output folder, with the estimator and the seed).
MAX_NAME_CHARS = 100


@dataclasses.dataclass(frozen=True, eq=False)
class Scenario:
    """Everything that defines a simulated run.

    Attributes
    ----------
    name
        The scenario's name.
    file
        The scenario file it was loaded from (``None`` if built in code).
    map_path
        The map file.
    seed
        Seed of the run's one random generator.
    path
        The stop-and-go path.
    sonar, odometry, estimators, faults
        The configuration sections.
    world_map
        The loaded map.
    description
        Free text from the file.
    sonar_noise
        The noise the features' covariances use, from ``[estimators] sonar_noise``;
        ``None``: the ``[sonar]`` table's (see :attr:`estimator_noise`).
    start
        What the estimators know of the start pose.
    world
        How the true building differs from the map (``[world]``; default: not at all).
    """

    name: str
    file: Path | None
    map_path: Path
    seed: int
    path: PathConfig
    sonar: SonarConfig
    odometry: OdometryConfig
    estimators: EstimatorsConfig
    faults: FaultsConfig
    world_map: LineMap
    description: str = ""
    sonar_noise: SonarNoise | None = None
    start: StartConfig = dataclasses.field(default_factory=StartConfig)
    world: WorldConfig = dataclasses.field(default_factory=WorldConfig)

    @property
    def estimator_noise(self) -> SonarNoise:
        """The sonar noise the estimators are told: the calibration file's, else ``[sonar]``'s."""
        return (
            self.sonar_noise if self.sonar_noise is not None else SonarNoise.from_sonar(self.sonar)
        )

    def __post_init__(self) -> None:
        check_name(self.name, self.file)

    def with_overrides(self, **changes: Any) -> Scenario:
        """A copy with some fields replaced.

        A configuration section may be given whole (an instance) or as a mapping of its
        fields to change, e.g. ``with_overrides(seed=3, odometry={"wheelbase_error": 0})``.

        Raises
        ------
        GraphlocError
            For an unknown field or an invalid section value (the field named).
        """
        known = {f.name for f in dataclasses.fields(self)}
        out: dict[str, Any] = {}
        for key, value in changes.items():
            if key not in known:
                close = difflib.get_close_matches(key, sorted(known), n=1)
                hint = f" (did you mean {close[0]!r}?)" if close else ""
                raise GraphlocError(f"unknown scenario field{hint}", path=self.file, field=key)
            if key in _SECTIONS and isinstance(value, Mapping):
                section = getattr(self, key)
                try:
                    if isinstance(section, EstimatorsConfig):  # its kernel's own threshold
                        value = section.with_changes(**value)
                    else:
                        value = dataclasses.replace(section, **value)
                except FieldError as err:
                    raise GraphlocError(
                        err.message, path=self.file, field=f"{key}.{err.field}"
                    ) from None
                except TypeError as err:
                    raise GraphlocError(str(err), path=self.file, field=key) from None
            out[key] = value
        changed = dataclasses.replace(self, **out)
        if {"path", "world_map", "faults"} & set(out):  # what the loader checks together
            n_stops = _check_run_length(changed.path, self.file)
            _check_faults_in_run(changed.faults, n_stops, self.file)
            _check_path_in_map(changed.path, changed.world_map, self.file)
        _check_sections(changed.odometry, changed.estimators, self.file)
        return changed


def bundled_datasets_dir() -> Path:
    """The bundled ``datasets`` folder: inside the installed package, else the source tree's."""
    package = Path(__file__).resolve().parents[1]  # graphloc/, this file is graphloc/world/
    installed = package / "datasets"
    if installed.is_dir():
        return installed
    return package.parent / "datasets"


def default_scenario_path() -> Path:
    """The bundled paper corridor scenario."""
    return bundled_datasets_dir() / "scenarios" / "corridor.toml"


def load_scenario(path: str | Path) -> Scenario:
    """Load and validate a scenario file and its map.

    Parameters
    ----------
    path
        The scenario TOML file.

    Returns
    -------
    Scenario
        The scenario, with its map loaded.

    Raises
    ------
    GraphlocError
        Naming the file (the scenario's, or the map's for an error inside the map) and
        the field.
    """
    path = Path(path)
    doc = read_toml(path)
    for key in doc:
        if key not in _TOP_KEYS:
            close = difflib.get_close_matches(key, _TOP_KEYS, n=1, cutoff=0.5)
            hint = f"did you mean {close[0]!r}?" if close else "known: " + ", ".join(_TOP_KEYS)
            raise GraphlocError(f"unknown key ({hint})", path=path, field=key)

    name = doc.get("name", path.stem)
    check_name(name, path)
    description = doc.get("description", "")
    if not isinstance(description, str):
        raise GraphlocError(
            f"must be a string, got {toml_type(description)}", path=path, field="description"
        )
    if "seed" not in doc:
        raise GraphlocError("missing (give a non-negative integer)", path=path, field="seed")
    seed = doc["seed"]
    if isinstance(seed, bool) or not isinstance(seed, int) or not 0 <= seed < 2**63:
        raise GraphlocError(
            f"must be an integer in [0, 2^63), got {toml_type(seed)} {shown(seed)}",
            path=path,
            field="seed",
        )
    map_path = _map_path(doc, path)
    if "path" not in doc:
        raise GraphlocError(
            "missing table [path] (waypoints, step_m, laps)", path=path, field="path"
        )

    tables = _with_preset(doc, path)
    sections = {
        key: section_from_table(cls, tables.get(key), path=path, section=key)
        for key, cls in _SECTIONS.items()
    }
    _check_sections(sections["odometry"], sections["estimators"], path)
    noise = _load_noise_file(sections["estimators"].sonar_noise, path)
    n_stops = _check_run_length(sections["path"], path)
    _check_faults_in_run(sections["faults"], n_stops, path)
    world_map = load_map(map_path)
    _check_path_in_map(sections["path"], world_map, path)
    return Scenario(
        name=name,
        file=path,
        map_path=map_path,
        seed=seed,
        world_map=world_map,
        description=description,
        sonar_noise=noise,
        **sections,
    )


def check_name(name: Any, file: Path | None) -> None:
    """Refuse a scenario name that is not one safe path component.

    The name makes the default output folder (``runs/<name>-<estimator>-<seed>``), and a
    scenario file may come from anyone: so no path separator, no ``.`` or ``..``, no
    control character (NUL included), no leading or trailing space, at most
    ``MAX_NAME_CHARS`` characters.
    """
    if not isinstance(name, str) or not name.strip():
        raise GraphlocError(
            f"must be a non-empty string, got {toml_type(name)} {shown(name)}",
            path=file,
            field="name",
        )
    why = None
    if "/" in name or "\\" in name:
        why = "a path separator (/ or \\)"
    elif name in (".", ".."):
        why = "only dots"
    elif any(unicodedata.category(c) in ("Cc", "Cf", "Zl", "Zp") for c in name):
        why = "a control character"
    elif name != name.strip():
        why = "leading or trailing space"
    elif len(name) > MAX_NAME_CHARS:
        why = f"more than {MAX_NAME_CHARS} characters"
    if why:
        raise GraphlocError(
            f"must be one folder name (it names the output folder), but {shown(name)} has {why}",
            path=file,
            field="name",
        )


def _map_path(doc: Mapping[str, Any], path: Path) -> Path:
    """The scenario's map file, resolved against its folder; refused unless a readable file."""
    if "map" not in doc:
        raise GraphlocError(
            "missing (give the map file, relative to this file)", path=path, field="map"
        )
    text = doc["map"]
    if not isinstance(text, str) or not text.strip():
        raise GraphlocError(
            f"must be a file name, got {toml_type(text)} {shown(text)}", path=path, field="map"
        )
    if "\x00" in text:
        raise GraphlocError(
            f"a file name cannot hold a NUL character, got {shown(text)}", path=path, field="map"
        )
    map_path = (path.parent / text).resolve()
    kind = file_kind(map_path)
    if kind == "not found":
        raise GraphlocError(f"map file not found: {map_path}", path=path, field="map")
    if kind is not None:
        what = kind if kind.startswith(("unreadable", "too large")) else f"is {kind}"
        raise GraphlocError(f"{map_path} {what}, not a map file", path=path, field="map")
    return map_path


def _check_sections(odometry: OdometryConfig, estimators: EstimatorsConfig, file: Any) -> None:
    """Settings of two sections that must agree (see ``config.check_calibration_prior``)."""
    try:
        check_calibration_prior(odometry, estimators)
    except FieldError as err:
        raise GraphlocError(err.message, path=file, field=err.field) from None


#: What ``[estimators] preset = "paper"`` sets: table -> key -> value.
_PAPER_PRESET = {
    "sonar": {"classifier": "eq7"},
    "estimators": {"use_corners": False, "ekf_frame": "world"},
}


def _with_preset(doc: Mapping[str, Any], file: Path) -> dict[str, Any]:
    """The section tables with a preset's settings filled in; a contradiction is refused."""
    tables = {key: doc.get(key) for key in _SECTIONS}
    est = tables["estimators"]
    if not isinstance(est, Mapping) or est.get("preset") != "paper":
        return tables
    for section, values in _PAPER_PRESET.items():
        raw = tables[section]
        if raw is not None and not isinstance(raw, Mapping):
            continue  # refused, naming the table, when it is read
        table = dict(raw or {})
        for key, value in values.items():
            if key in table and table[key] != value:
                raise GraphlocError(
                    f"must be {value!r} with [estimators] preset = 'paper' (the paper's model),"
                    f" got {table[key]!r}",
                    path=file,
                    field=f"{section}.{key}",
                )
            table[key] = value
        tables[section] = table
    return tables


def paper_model(scenario: Scenario) -> Scenario:
    """The scenario with the paper's model (``preset = "paper"``): same world, seeds, physics."""
    return scenario.with_overrides(
        sonar=_PAPER_PRESET["sonar"], estimators={**_PAPER_PRESET["estimators"], "preset": "paper"}
    )


def graphloc_model(scenario: Scenario) -> Scenario:
    """The scenario with graphloc's own model in place of the paper's (``preset = "none"``):
    what :data:`_PAPER_PRESET` sets back at its defaults, walls and corners fused, the
    body-frame EKF, the default classifier; same world, seeds, physics."""
    sonar_defaults = SonarConfig()
    est_defaults = EstimatorsConfig()
    return scenario.with_overrides(
        sonar={key: getattr(sonar_defaults, key) for key in _PAPER_PRESET["sonar"]},
        estimators={
            **{key: getattr(est_defaults, key) for key in _PAPER_PRESET["estimators"]},
            "preset": "none",
        },
    )


def _load_noise_file(name: str, file: Path) -> SonarNoise | None:
    """The calibration file ``[estimators] sonar_noise`` names (relative to ``file``)."""
    if not name:
        return None
    noise_path = (file.parent / name).resolve()
    if not noise_path.is_file():
        raise GraphlocError(
            f"sonar noise file not found: {noise_path}", path=file, field="estimators.sonar_noise"
        )
    return load_sonar_noise(noise_path)


def _n_stops(path_cfg: PathConfig, laps: int) -> int:
    legs = path_legs(path_cfg.waypoints, laps)
    step = path_cfg.step_m
    return 1 + sum(max(1, math.ceil(float(np.hypot(*(b - a))) / step - 1e-6)) for a, b in legs)


def _check_run_length(path_cfg: PathConfig, file: Path) -> int:
    """Refuse a path of more than ``MAX_STOPS`` stops (counted without planning them).

    Returns the number of stops.
    """
    one = _n_stops(path_cfg, 1)
    per_lap = _n_stops(path_cfg, 2) - one if path_cfg.laps > 1 else 0
    n = one + (path_cfg.laps - 1) * per_lap
    if n > MAX_STOPS:
        raise GraphlocError(
            f"the path makes {n:,} stops, more than {MAX_STOPS:,}: lengthen step_m or drive "
            "fewer laps",
            path=file,
            field="path.laps" if path_cfg.laps > 1 and one <= MAX_STOPS else "path.step_m",
        )
    return n


def _check_faults_in_run(faults: FaultsConfig, n_stops: int, file: Path) -> None:
    """Every fault switched on must fall inside the run, or it would silently never happen.

    Steps after a kidnapping count in the shortened run (the skipped stops are gone).
    """

    def beyond(field: str, step: int, last: int) -> GraphlocError:
        return GraphlocError(
            f"stop {step} is beyond the run (its stops are 0..{last})",
            path=file,
            field=f"faults.{field}",
        )

    last = n_stops - 1
    if faults.kidnap_step > 0:
        if faults.kidnap_step >= last:
            raise GraphlocError(
                f"stop {faults.kidnap_step} leaves no stop to carry the robot to (the run's "
                f"stops are 0..{last}: at most {last - 1})",
                path=file,
                field="faults.kidnap_step",
            )
        if faults.kidnap_step + faults.kidnap_skip_steps > last:
            raise GraphlocError(
                f"carries the robot past the run's last stop ({last}) from stop "
                f"{faults.kidnap_step}",
                path=file,
                field="faults.kidnap_skip_steps",
            )
        last -= faults.kidnap_skip_steps
    if faults.dropout_steps > 0 and faults.dropout_start_step > last:
        raise beyond("dropout_start_step", faults.dropout_start_step, last)
    if (faults.slip_m != 0 or faults.slip_rad != 0) and faults.slip_step > last:
        raise beyond("slip_step", faults.slip_step, last)
    if faults.ghost_rate > 0 and faults.ghost_start_step > last:
        raise beyond("ghost_start_step", faults.ghost_start_step, last)
    if faults.misclassification_rate > 0 and faults.misclassification_start_step > last:
        raise beyond("misclassification_start_step", faults.misclassification_start_step, last)


def _check_path_in_map(path_cfg: PathConfig, world_map: LineMap, file: Path) -> None:
    """Waypoints inside the map's bounding box, not behind walls; no leg meeting a wall."""
    x0, y0, x1, y1 = world_map.bounds
    for i, (x, y) in enumerate(path_cfg.waypoints):
        if not (
            x0 - _BBOX_TOL_M <= x <= x1 + _BBOX_TOL_M and y0 - _BBOX_TOL_M <= y <= y1 + _BBOX_TOL_M
        ):
            raise GraphlocError(
                f"[{x}, {y}] lies outside the map (x in [{x0}, {x1}], y in [{y0}, {y1}])",
                path=file,
                field=f"path.waypoints[{i}]",
            )
        if world_map.behind_walls((x, y)):
            raise GraphlocError(
                f"{shown([x, y])} lies behind every wall around it, inside solid or outside "
                "the walls (a wall's front, towards free space, is its left side from start "
                "to end)",
                path=file,
                field=f"path.waypoints[{i}]",
            )
    n = len(path_cfg.waypoints)
    legs = path_legs(path_cfg.waypoints, min(path_cfg.laps, 2))
    for k, (a, b) in enumerate(legs):
        wall = world_map.first_crossing(a, b)
        if wall < 0:
            continue
        seg = f"{world_map.walls[wall].start.tolist()} to {world_map.walls[wall].end.tolist()}"
        if k < n - 1:
            raise GraphlocError(
                f"the leg from waypoints[{k}] crosses walls[{wall}] ({seg})",
                path=file,
                field=f"path.waypoints[{k + 1}]",
            )
        raise GraphlocError(
            f"the leg back to waypoints[0] for the next lap crosses walls[{wall}] ({seg})",
            path=file,
            field=f"path.waypoints[{n - 1}]",
        )


#: What each setting :func:`suspect_settings` weighs is compared with: its default, or a
#: typical size where the default is 0 (off).
_TYPICAL = {
    "odometry.calibration_sigma_radius": 2e-5,
    "odometry.calibration_sigma_wheelbase": 3e-4,
    "estimators.map_sigma_alpha_deg": 1.0,
    "estimators.map_sigma_rho_m": 0.05,
    "faults.slip_m": 0.3,
    "faults.slip_rad": 0.1,
}


def suspect_settings(scenario: Scenario) -> str:
    """The settings most likely to make a graph unsolvable, as one clause of a message.

    A graph is indeterminate when its standard deviations span too many orders of
    magnitude. The settings that set them (the initial pose's sigmas, the wheels' and the
    skid's random error, the calibration sigmas, the sonar's sigmas, the map prior, the
    step length and an injected slip) are each compared with their default (or a typical
    size, when off by default); those more than 100 times from it are named, farthest
    first (at most three); ``""`` when none is.
    """
    sections = {
        "path": (scenario.path, PathConfig(waypoints=((0.0, 0.0), (1.0, 0.0)))),
        "odometry": (scenario.odometry, OdometryConfig()),
        "estimators": (scenario.estimators, EstimatorsConfig()),
        "sonar": (scenario.sonar, SonarConfig()),
        "faults": (scenario.faults, FaultsConfig()),
    }
    keys = (
        "path.step_m",
        "estimators.initial_sigma_xy_m",
        "estimators.initial_sigma_theta_deg",
        "sonar.sigma_range_m",
        "sonar.sigma_bearing_deg",
        "odometry.k_right_m2_per_m",
        "odometry.k_left_m2_per_m",
        "odometry.k_slip_m2_per_m",
        *_TYPICAL,
    )
    off: dict[str, tuple[float, float]] = {}
    for key in keys:
        section, field = key.split(".")
        if sections[section][0] is None:  # a run from a log has no planned path
            continue
        value = abs(float(getattr(sections[section][0], field)))
        typical = _TYPICAL.get(key) or abs(float(getattr(sections[section][1], field)))
        if key.startswith("faults.") and (
            scenario.faults is None or scenario.faults.slip_step <= 0
        ):
            continue  # the slip is off
        if value > 0 and typical > 0:
            # Variances per metre (k) count by their square root: a standard deviation.
            power = 0.5 if key.startswith("odometry.k_") else 1.0
            off[key] = (value, power * abs(math.log10(value / typical)))
    far = sorted((k for k in off if off[k][1] >= 2.0), key=lambda k: -off[k][1])
    if not far:
        return ""
    named = ", ".join(f"{k} = {shown(off[k][0])}" for k in far[:3])
    return f"the likely cause: {named} (more than 100 times its usual size)"
