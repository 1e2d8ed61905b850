"""The typed configuration tree: one frozen dataclass per scenario-file table.

A scenario file holds top-level keys (``name``, ``map``, ``seed``) and the tables
``[path]``, ``[sonar]``, ``[odometry]``, ``[estimators]``, ``[faults]`` and ``[start]``;
each table maps onto one frozen dataclass (one module each), whose defaults are the
documented defaults. Degrees appear only here, at the edge (fields ending ``_deg``);
every section exposes radians.

Every numeric setting has a range, stated beside it (``field`` in ``[lo, hi]``; round
brackets are open ends) and checked in its section's ``__post_init__`` (raising
:class:`~graphloc.errors.FieldError`) before anything uses it;
:mod:`graphloc.config_loader` builds a section from a TOML table, checks keys, types and
finiteness, and names the file and the dotted field of any failure.
"""

from graphloc.config.estimators import EstimatorsConfig as EstimatorsConfig
from graphloc.config.estimators import check_calibration_prior as check_calibration_prior
from graphloc.config.faults import FaultsConfig as FaultsConfig
from graphloc.config.odometry import OdometryConfig as OdometryConfig
from graphloc.config.path import PathConfig as PathConfig
from graphloc.config.ranges import MAX_BEARINGS as MAX_BEARINGS
from graphloc.config.ranges import MAX_COORD_M as MAX_COORD_M
from graphloc.config.ranges import MAX_GHOST_RATE as MAX_GHOST_RATE
from graphloc.config.ranges import MAX_STOPS as MAX_STOPS
from graphloc.config.sonar import SonarConfig as SonarConfig
from graphloc.config.start import StartConfig as StartConfig

__all__ = [
    "MAX_BEARINGS",
    "MAX_COORD_M",
    "MAX_GHOST_RATE",
    "MAX_STOPS",
    "EstimatorsConfig",
    "FaultsConfig",
    "OdometryConfig",
    "PathConfig",
    "SonarConfig",
    "StartConfig",
    "check_calibration_prior",
]
