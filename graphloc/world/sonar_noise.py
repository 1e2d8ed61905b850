r"""The sonar noise the estimators are told, and the calibration file that holds it.

A feature's covariance is the estimators' model of the sensor, not the simulator's
physics: walls get ``R = diag(σφ², σr²)``, corners ``G diag(σφ², σr²) Gᵀ`` with ``G`` the
polar-to-Cartesian Jacobian at the corner's bearing and range (the paper's eq. 11 and its
corner form). By default both use ``[sonar]``'s ``sigma_bearing_deg`` and
``sigma_range_m``, the simulator's own; a scenario's ``[estimators] sonar_noise`` names a
file written by ``graphloc calibrate`` whose values replace them for the estimators only.

The file (TOML, ``schema_version = 1``)::

    schema_version = 1
    scenario = "corridor"     # what it was fitted from (optional)
    trials = 30
    first_seed = 2007

    [walls]
    sigma_phi_deg = 3.01      # in (0, 45]
    sigma_r_m = 0.0302        # in (0, 1]
    n = 9876                  # residuals the fit used, >= 10
    outlier_fraction = 0.004  # the fit's outlier share, in [0, 0.5]

    [corners]
    ...                       # the same keys

Every value is range-checked on reading; a failure names the file and the field.
"""

from __future__ import annotations

import dataclasses
import math
from pathlib import Path
from typing import Any

from graphloc.config import SonarConfig
from graphloc.config_loader import section_from_table
from graphloc.errors import FieldError, GraphlocError
from graphloc.world.map_io import read_toml

__all__ = ["KindNoise", "SonarNoise", "load_sonar_noise", "sonar_noise_document"]

SCHEMA_VERSION = 1
#: Largest σφ a calibration may give, degrees (a wall's normal is known to a few degrees).
MAX_SIGMA_PHI_DEG = 45.0
#: Largest σr a calibration may give, metres.
MAX_SIGMA_R_M = 1.0
#: Fewest residuals a fit is accepted from.
MIN_SAMPLES = 10


@dataclasses.dataclass(frozen=True)
class KindNoise:
    """σφ, σr of one feature kind, as a calibration file's ``[walls]`` or ``[corners]``.

    Attributes
    ----------
    sigma_phi_deg
        Standard deviation of the feature's bearing (a wall's normal direction, a
        corner's direction), degrees, in (0, 45].
    sigma_r_m
        Standard deviation of its range, metres, in (0, 1].
    n
        Residuals the fit used (>= 10); 0 for values not fitted (the ``[sonar]`` ones).
    outlier_fraction
        The fit's share of residuals explained by its outlier component, in [0, 0.5].
    """

    sigma_phi_deg: float
    sigma_r_m: float
    n: int = 0
    outlier_fraction: float = 0.0

    def __post_init__(self) -> None:
        if not 0.0 < self.sigma_phi_deg <= MAX_SIGMA_PHI_DEG:
            raise FieldError(
                "sigma_phi_deg",
                f"must lie in (0, {MAX_SIGMA_PHI_DEG:g}] degrees, got {self.sigma_phi_deg}",
            )
        if not 0.0 < self.sigma_r_m <= MAX_SIGMA_R_M:
            raise FieldError(
                "sigma_r_m", f"must lie in (0, {MAX_SIGMA_R_M:g}] metres, got {self.sigma_r_m}"
            )
        if self.n < 0 or 0 < self.n < MIN_SAMPLES:
            raise FieldError("n", f"must be >= {MIN_SAMPLES} residuals, got {self.n}")
        if not 0.0 <= self.outlier_fraction <= 0.5:
            raise FieldError(
                "outlier_fraction", f"must lie in [0, 0.5], got {self.outlier_fraction}"
            )

    @property
    def sigma_phi_rad(self) -> float:
        """σφ in radians."""
        return math.radians(self.sigma_phi_deg)


@dataclasses.dataclass(frozen=True)
class _FileHead:
    """The top-level keys of a calibration file."""

    schema_version: int
    scenario: str = ""
    trials: int = 0
    first_seed: int = 0

    def __post_init__(self) -> None:
        if self.schema_version != SCHEMA_VERSION:
            raise FieldError(
                "schema_version", f"must be {SCHEMA_VERSION}, got {self.schema_version}"
            )
        if self.trials < 0:
            raise FieldError("trials", f"must be >= 0, got {self.trials}")
        if self.first_seed < 0:
            raise FieldError("first_seed", f"must be >= 0, got {self.first_seed}")


@dataclasses.dataclass(frozen=True)
class SonarNoise:
    """The noise model the estimators give the features.

    Attributes
    ----------
    walls, corners
        σφ, σr of each kind.
    source
        Where it came from: the calibration file's path, or ``"[sonar]"`` (the
        simulator's own settings).
    """

    walls: KindNoise
    corners: KindNoise
    source: str = "[sonar]"

    @classmethod
    def from_sonar(cls, sonar: SonarConfig) -> SonarNoise:
        """The ``[sonar]`` table's σφ, σr for both kinds (the default model)."""
        kind = KindNoise(sonar.sigma_bearing_deg, sonar.sigma_range_m)
        return cls(kind, kind, "[sonar]")

    def to_dict(self) -> dict[str, Any]:
        """JSON-ready: ``source`` and the two tables (``config.json``'s ``sonar_noise``)."""
        return {
            "source": self.source,
            "walls": dataclasses.asdict(self.walls),
            "corners": dataclasses.asdict(self.corners),
        }


def sonar_noise_document(
    walls: KindNoise, corners: KindNoise, *, scenario: str, trials: int, first_seed: int
) -> dict[str, Any]:
    """A calibration file's contents as a TOML-ready dict (``schema_version`` first)."""
    return {
        "schema_version": SCHEMA_VERSION,
        "scenario": scenario,
        "trials": trials,
        "first_seed": first_seed,
        "walls": dataclasses.asdict(walls),
        "corners": dataclasses.asdict(corners),
    }


def load_sonar_noise(path: str | Path) -> SonarNoise:
    """Read and check a calibration file written by ``graphloc calibrate``.

    Raises
    ------
    GraphlocError
        Naming the file and the field: not TOML, a missing ``[walls]`` or ``[corners]``
        table or key, an unknown key, a wrong type, a value out of range.
    """
    path = Path(path)
    doc = read_toml(path)
    head = {k: v for k, v in doc.items() if k not in ("walls", "corners")}
    if "schema_version" not in head:
        raise GraphlocError("missing (give 1)", path=path, field="schema_version")
    section_from_table(_FileHead, head, path=path, section="")
    kinds = {}
    for table in ("walls", "corners"):
        if table not in doc:
            raise GraphlocError(
                "missing table (sigma_phi_deg, sigma_r_m, n)", path=path, field=table
            )
        raw = doc[table]
        known = {f.name for f in dataclasses.fields(KindNoise)}
        if isinstance(raw, dict) and set(raw) <= known:  # an unknown key is named below
            for key in ("sigma_phi_deg", "sigma_r_m"):
                if key not in raw:
                    raise GraphlocError("missing", path=path, field=f"{table}.{key}")
        kinds[table] = section_from_table(KindNoise, raw, path=path, section=table)
    return SonarNoise(kinds["walls"], kinds["corners"], str(path))
