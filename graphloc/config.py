"""The typed configuration tree and its TOML loader.

A scenario file holds top-level keys (``name``, ``map``, ``seed``) and the tables
``[path]``, ``[sonar]``, ``[odometry]``, ``[estimators]`` and ``[faults]``; each table
maps onto one frozen dataclass below, whose defaults are the documented defaults. Degrees
appear only here, at the edge (fields ending ``_deg``); every section exposes radians.

The loader checks what a user can get wrong: unknown keys (naming the closest known
one), wrong types, NaN and infinity, and each section's own ranges (its
``__post_init__`` raises :class:`~graphloc.errors.FieldError`). Every failure becomes a
:class:`~graphloc.errors.GraphlocError` naming the file and the dotted field.
"""

from __future__ import annotations

import dataclasses
import difflib
import math
import types
import typing
from collections.abc import Mapping
from pathlib import Path
from typing import Any, Literal, TypeVar, get_args, get_origin, get_type_hints

import numpy as np

from graphloc.errors import FieldError, GraphlocError

__all__ = [
    "EstimatorsConfig",
    "FaultsConfig",
    "OdometryConfig",
    "PathConfig",
    "SonarConfig",
    "config_to_dict",
    "section_from_table",
]

T = TypeVar("T")


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise FieldError(name, f"must be > 0, got {value}")


def _non_negative(name: str, value: float) -> None:
    if not value >= 0:
        raise FieldError(name, f"must be >= 0, got {value}")


def _probability(name: str, value: float, *, open_interval: bool = False) -> None:
    ok = 0 < value < 1 if open_interval else 0 <= value <= 1
    if not ok:
        interval = "(0, 1)" if open_interval else "[0, 1]"
        raise FieldError(name, f"must lie in {interval}, got {value}")


@dataclasses.dataclass(frozen=True)
class PathConfig:
    """Stop-and-go path: the robot starts at the first waypoint facing the second.

    Attributes
    ----------
    waypoints
        ``[[x_m, y_m], ...]`` in the world frame, at least two.
    step_m
        Distance driven between two stops (sonar sweeps), metres.
    laps
        How many times the waypoint list is driven from start to end.
    """

    waypoints: tuple[tuple[float, float], ...] = ()
    step_m: float = 1.5
    laps: int = 1

    def __post_init__(self) -> None:
        if len(self.waypoints) < 2:
            raise FieldError("waypoints", "needs at least two [x, y] points")
        for i, w in enumerate(self.waypoints):
            if len(w) != 2:
                raise FieldError(f"waypoints[{i}]", f"must be [x, y], got {list(w)}")
        for i in range(1, len(self.waypoints)):
            a, b = self.waypoints[i - 1], self.waypoints[i]
            if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-9:
                raise FieldError(f"waypoints[{i}]", "repeats the previous waypoint")
        _positive("step_m", self.step_m)
        if self.laps < 1:
            raise FieldError("laps", f"must be >= 1, got {self.laps}")


@dataclasses.dataclass(frozen=True)
class SonarConfig:
    """Rotary sonar and feature extraction settings (see ``graphloc.sonar``).

    Attributes
    ----------
    n_bearings
        Bearings per 360° sweep (200: a 1.8° stepper).
    max_range_m
        No echo is received beyond this range.
    sigma_bearing_deg, sigma_range_m
        Standard deviations of a wall feature's ``[φ, r]`` (paper eq. 11: 3°, 0.03 m).
    """

    n_bearings: int = 200
    max_range_m: float = 8.0
    sigma_bearing_deg: float = 3.0
    sigma_range_m: float = 0.03

    def __post_init__(self) -> None:
        if self.n_bearings < 1:
            raise FieldError("n_bearings", f"must be >= 1, got {self.n_bearings}")
        _positive("max_range_m", self.max_range_m)
        _positive("sigma_bearing_deg", self.sigma_bearing_deg)
        _positive("sigma_range_m", self.sigma_range_m)

    @property
    def sigma_bearing_rad(self) -> float:
        """σφ in radians."""
        return math.radians(self.sigma_bearing_deg)


@dataclasses.dataclass(frozen=True)
class OdometryConfig:
    """Differential-drive odometry (see ``graphloc.motion``)."""

    wheel_radius_m: float = 0.08
    wheelbase_m: float = 0.40

    def __post_init__(self) -> None:
        _positive("wheel_radius_m", self.wheel_radius_m)
        _positive("wheelbase_m", self.wheelbase_m)


@dataclasses.dataclass(frozen=True)
class EstimatorsConfig:
    """Settings shared by the estimators (see ``graphloc.estimators``).

    Attributes
    ----------
    gate_probability
        χ²₂ quantile of the validation gate (0.99 → d² < 9.21).
    ambiguity_margin
        A feature whose two best map candidates are both inside the gate with squared
        Mahalanobis distances less than this apart is rejected as ambiguous.
    visibility_margin_m
        Candidate walls are those visible from the predicted position or from points this
        far from it along x or y (pose uncertainty), within the sonar range plus the margin.
    robust_kernel
        ``"none"``, ``"huber"`` or ``"cauchy"`` on the sonar factors.
    robust_kernel_param
        The kernel's threshold in whitened units (standard deviations).
    map_sigma_alpha_deg, map_sigma_rho_m
        Standard deviations of every map line's ``[α, ρ]``. Both 0: the map is known
        exactly. Both > 0: the graph estimators make the lines variables with this prior
        and refine them; the EKF adds the line covariance to each innovation (eq. 5).
    initial_sigma_xy_m, initial_sigma_theta_deg
        Standard deviations of the initial pose (prior on the first pose).
    relinearize_threshold
        iSAM2 relinearizes a variable whose tangent update exceeds this.
    relinearize_skip
        iSAM2 checks for relinearization every this many updates.
    fixed_lag_steps
        Window of the fixed-lag smoother, in steps.
    kidnap_nis_threshold
        A step is suspicious when the median over its features of the nearest candidate's
        squared Mahalanobis distance exceeds this (χ²₂ at 0.999 → 13.8).
    kidnap_steps
        A kidnapping is declared after this many consecutive suspicious steps.
    """

    gate_probability: float = 0.99
    ambiguity_margin: float = 1.0
    visibility_margin_m: float = 0.3
    robust_kernel: Literal["none", "huber", "cauchy"] = "none"
    robust_kernel_param: float = 1.345
    map_sigma_alpha_deg: float = 0.0
    map_sigma_rho_m: float = 0.0
    initial_sigma_xy_m: float = 0.02
    initial_sigma_theta_deg: float = 1.0
    relinearize_threshold: float = 1e-3
    relinearize_skip: int = 1
    fixed_lag_steps: int = 20
    kidnap_nis_threshold: float = 13.8
    kidnap_steps: int = 3

    def __post_init__(self) -> None:
        _probability("gate_probability", self.gate_probability, open_interval=True)
        _non_negative("ambiguity_margin", self.ambiguity_margin)
        _non_negative("visibility_margin_m", self.visibility_margin_m)
        if self.robust_kernel not in ("none", "huber", "cauchy"):
            raise FieldError(
                "robust_kernel",
                f"must be one of 'none', 'huber', 'cauchy', got {self.robust_kernel!r}",
            )
        _positive("robust_kernel_param", self.robust_kernel_param)
        _non_negative("map_sigma_alpha_deg", self.map_sigma_alpha_deg)
        _non_negative("map_sigma_rho_m", self.map_sigma_rho_m)
        if (self.map_sigma_alpha_deg > 0) != (self.map_sigma_rho_m > 0):
            raise FieldError(
                "map_sigma_rho_m" if self.map_sigma_alpha_deg > 0 else "map_sigma_alpha_deg",
                "map_sigma_alpha_deg and map_sigma_rho_m must both be 0 (known map) or both > 0",
            )
        _positive("initial_sigma_xy_m", self.initial_sigma_xy_m)
        _positive("initial_sigma_theta_deg", self.initial_sigma_theta_deg)
        _positive("relinearize_threshold", self.relinearize_threshold)
        if self.relinearize_skip < 1:
            raise FieldError("relinearize_skip", f"must be >= 1, got {self.relinearize_skip}")
        if self.fixed_lag_steps < 1:
            raise FieldError("fixed_lag_steps", f"must be >= 1, got {self.fixed_lag_steps}")
        _positive("kidnap_nis_threshold", self.kidnap_nis_threshold)
        if self.kidnap_steps < 1:
            raise FieldError("kidnap_steps", f"must be >= 1, got {self.kidnap_steps}")

    @property
    def map_line_known(self) -> bool:
        """True when the map lines are exact (no line variables)."""
        return self.map_sigma_alpha_deg == 0.0

    @property
    def map_line_covariance(self) -> np.ndarray:
        """2x2 covariance of a map line ``[α_rad, ρ_m]`` (zeros for a known map)."""
        return np.diag([math.radians(self.map_sigma_alpha_deg) ** 2, self.map_sigma_rho_m**2])

    @property
    def initial_covariance(self) -> np.ndarray:
        """3x3 covariance of the initial pose in the Pose2 body tangent."""
        s_xy, s_th = self.initial_sigma_xy_m, math.radians(self.initial_sigma_theta_deg)
        return np.diag([s_xy**2, s_xy**2, s_th**2])


@dataclasses.dataclass(frozen=True)
class FaultsConfig:
    """Injected faults, all off by default (see ``graphloc.faults``)."""


def _type_name(tp: Any) -> str:
    origin = get_origin(tp)
    if origin is Literal:
        return "one of " + ", ".join(repr(a) for a in get_args(tp))
    if origin is tuple:
        return "a list"
    return getattr(tp, "__name__", str(tp))


def _convert(value: Any, tp: Any, field: str) -> Any:
    """Convert a TOML value to the annotated type, or raise FieldError."""
    origin = get_origin(tp)
    if origin in (typing.Union, types.UnionType):
        args = [a for a in get_args(tp) if a is not type(None)]
        return _convert(value, args[0], field)
    if origin is Literal:
        allowed = get_args(tp)
        if value not in allowed:
            close = difflib.get_close_matches(str(value), [str(a) for a in allowed], n=1)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise FieldError(field, f"must be {_type_name(tp)}, got {value!r}{hint}")
        return value
    if origin is tuple:
        if not isinstance(value, list | tuple):
            raise FieldError(field, f"must be a list, got {type(value).__name__}")
        args = get_args(tp)
        if len(args) == 2 and args[1] is Ellipsis:
            return tuple(_convert(v, args[0], f"{field}[{i}]") for i, v in enumerate(value))
        if len(value) != len(args):
            raise FieldError(field, f"must have {len(args)} elements, got {len(value)}")
        return tuple(_convert(v, a, f"{field}[{i}]") for i, (v, a) in enumerate(zip(value, args)))
    if tp is float:
        if isinstance(value, bool) or not isinstance(value, int | float):
            raise FieldError(field, f"must be a number, got {type(value).__name__} {value!r}")
        if not math.isfinite(value):
            raise FieldError(field, f"must be finite, got {value}")
        return float(value)
    if tp is int:
        if isinstance(value, bool) or not isinstance(value, int):
            raise FieldError(field, f"must be an integer, got {type(value).__name__} {value!r}")
        return value
    if tp is bool:
        if not isinstance(value, bool):
            raise FieldError(field, f"must be true or false, got {value!r}")
        return value
    if tp is str:
        if not isinstance(value, str):
            raise FieldError(field, f"must be a string, got {type(value).__name__}")
        return value
    raise TypeError(f"unsupported config type {tp!r} for {field}")  # a bug, not user input


def section_from_table(
    cls: type[T], table: Any, *, path: str | Path, section: str
) -> T:
    """Build config section ``cls`` from a TOML table, with defaults for missing keys.

    Parameters
    ----------
    cls
        A frozen config dataclass.
    table
        The parsed TOML table (a ``dict``), or ``None`` for all defaults.
    path
        The file the table came from, for error messages.
    section
        The table's name in the file (``"sonar"``), prefixed to field names in errors.

    Raises
    ------
    GraphlocError
        On an unknown key, a wrong type, a non-finite number or an out-of-range value.
    """
    table = {} if table is None else table
    prefix = f"{section}." if section else ""
    if not isinstance(table, Mapping):
        raise GraphlocError(f"must be a table, got {type(table).__name__}", path=path,
                            field=section or None)
    hints = get_type_hints(cls)
    known = [f.name for f in dataclasses.fields(cls) if f.init]
    kwargs: dict[str, Any] = {}
    for key, value in table.items():
        if key not in known:
            close = difflib.get_close_matches(key, known, n=1, cutoff=0.5)
            hint = f" (did you mean {close[0]!r}?)" if close else ""
            raise GraphlocError(f"unknown key{hint}", path=path, field=f"{prefix}{key}")
        try:
            kwargs[key] = _convert(value, hints[key], key)
        except FieldError as err:
            raise GraphlocError(err.message, path=path, field=f"{prefix}{err.field}") from None
    try:
        return cls(**kwargs)
    except FieldError as err:
        raise GraphlocError(err.message, path=path, field=f"{prefix}{err.field}") from None


def config_to_dict(section: Any) -> dict[str, Any]:
    """A config dataclass as a plain dict (TOML/JSON-ready: tuples become lists)."""

    def plain(v: Any) -> Any:
        if isinstance(v, tuple | list):
            return [plain(x) for x in v]
        if isinstance(v, Path):
            return str(v)
        return v

    return {f.name: plain(getattr(section, f.name)) for f in dataclasses.fields(section)}
