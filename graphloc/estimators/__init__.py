"""Localizers over one measurement model: dead reckoning, the paper's EKF, iSAM2, batch
smoothing and fixed-lag smoothing, behind one interface (:class:`Estimator`).

``create(name, world_map, scenario_or_config)`` builds one by name; the arguments after
the name may come in either order, and a ``Scenario`` supplies its map, its estimator
settings and its sonar settings at once.
"""

from __future__ import annotations

from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.errors import GraphlocError
from graphloc.estimators.base import Estimator as Estimator
from graphloc.estimators.base import StepEstimate as StepEstimate
from graphloc.estimators.base import Trajectory as Trajectory
from graphloc.estimators.batch import BatchEstimator as BatchEstimator
from graphloc.estimators.ekf import EkfEstimator as EkfEstimator
from graphloc.estimators.fixed_lag import FixedLagEstimator as FixedLagEstimator
from graphloc.estimators.isam2 import Isam2Estimator as Isam2Estimator
from graphloc.estimators.odometry import OdometryEstimator as OdometryEstimator

__all__ = [
    "ESTIMATOR_NAMES",
    "BatchEstimator",
    "EkfEstimator",
    "Estimator",
    "FixedLagEstimator",
    "Isam2Estimator",
    "OdometryEstimator",
    "StepEstimate",
    "Trajectory",
    "check_name",
    "create",
]

_REGISTRY: dict[str, type[Estimator]] = {
    cls.name: cls
    for cls in (
        OdometryEstimator,
        EkfEstimator,
        Isam2Estimator,
        BatchEstimator,
        FixedLagEstimator,
    )
}

#: Estimator names in the order reports list them.
ESTIMATOR_NAMES: tuple[str, ...] = tuple(_REGISTRY)


def check_name(name: str, field: str = "estimators.name") -> str:
    """Refuse an unknown estimator name, naming the field, the closest and the known names.

    Raises
    ------
    GraphlocError
        On a name not in :data:`ESTIMATOR_NAMES`, with ``field``.
    """
    if name not in _REGISTRY:
        import difflib

        close = difflib.get_close_matches(name, ESTIMATOR_NAMES, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise GraphlocError(
            f"unknown estimator {name!r}{hint}; choose from {', '.join(ESTIMATOR_NAMES)}",
            field=field,
        )
    return name


def create(
    name: str,
    world_map=None,
    scenario_or_config=None,
    *,
    sonar: SonarConfig | None = None,
) -> Estimator:
    """Build an estimator by name.

    Parameters
    ----------
    name
        One of :data:`ESTIMATOR_NAMES`.
    world_map, scenario_or_config
        The ``LineMap`` and a ``Scenario`` or an ``EstimatorsConfig`` (either order; a
        ``Scenario`` alone also supplies the map; ``None`` config: the defaults).
    sonar
        Sonar settings when a bare config is given (default ``SonarConfig()``).

    Raises
    ------
    GraphlocError
        On an unknown name (field ``estimators.name``) or no map.
    """
    check_name(name)
    args = [a for a in (world_map, scenario_or_config) if a is not None]
    config: EstimatorsConfig | None = None
    the_map = None
    for a in args:
        if isinstance(a, EstimatorsConfig):
            config = a
        elif hasattr(a, "estimators") and hasattr(a, "world_map"):  # a Scenario
            config = a.estimators
            sonar = a.sonar if sonar is None else sonar
            the_map = a.world_map if the_map is None else the_map
        else:
            the_map = a
    if the_map is None:
        raise GraphlocError("an estimator needs a map", field="map")
    return _REGISTRY[name](the_map, config or EstimatorsConfig(), sonar)
