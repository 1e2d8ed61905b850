"""Localizers over one measurement model: dead reckoning, the paper's EKF, iSAM2, batch
smoothing and fixed-lag smoothing, behind one interface (:class:`Estimator`), and the
smoothers that refine the map (``*_refine``, :mod:`graphloc.estimators.refine`).

``create(name, world_map, config, sonar)`` builds one by name.
"""

from __future__ import annotations

from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.errors import GraphlocError
from graphloc.estimators.base import Estimator as Estimator
from graphloc.estimators.base import StepEstimate as StepEstimate
from graphloc.estimators.base import Trajectory as Trajectory
from graphloc.estimators.batch import BatchEstimator as BatchEstimator
from graphloc.estimators.ekf import EkfEstimator as EkfEstimator
from graphloc.estimators.ekf_refine import EkfRefineEstimator as EkfRefineEstimator
from graphloc.estimators.fixed_lag import FixedLagEstimator as FixedLagEstimator
from graphloc.estimators.isam2 import Isam2Estimator as Isam2Estimator
from graphloc.estimators.mcl import MclEstimator
from graphloc.estimators.odometry import OdometryEstimator as OdometryEstimator
from graphloc.estimators.refine import BatchRefineEstimator as BatchRefineEstimator
from graphloc.estimators.refine import FixedLagRefineEstimator as FixedLagRefineEstimator
from graphloc.estimators.refine import Isam2RefineEstimator as Isam2RefineEstimator
from graphloc.world.linemap import LineMap

__all__ = [
    "ESTIMATOR_NAMES",
    "EXTRA_ESTIMATOR_NAMES",
    "REFINING_NAMES",
    "BatchEstimator",
    "BatchRefineEstimator",
    "EkfEstimator",
    "EkfRefineEstimator",
    "Estimator",
    "FixedLagEstimator",
    "FixedLagRefineEstimator",
    "Isam2Estimator",
    "Isam2RefineEstimator",
    "MclEstimator",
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
        EkfRefineEstimator,
        Isam2RefineEstimator,
        BatchRefineEstimator,
        FixedLagRefineEstimator,
    )
}

#: Estimator names in the order reports list them.
ESTIMATOR_NAMES: tuple[str, ...] = tuple(_REGISTRY)
#: Estimators run only when named: the particle-filter baseline on the raw sweep.
EXTRA_ESTIMATOR_NAMES: tuple[str, ...] = (MclEstimator.name,)
_REGISTRY[MclEstimator.name] = MclEstimator
#: The estimators that refine the map (walls as variables, the map as their prior).
REFINING_NAMES: tuple[str, ...] = tuple(
    n for n, cls in _REGISTRY.items() if getattr(cls, "refines_map", False)
)


def check_name(name: str, field: str = "estimators.name") -> str:
    """Refuse an unknown estimator name, naming the field, the closest and the known names.

    Raises
    ------
    GraphlocError
        On a name not in :data:`ESTIMATOR_NAMES`, with ``field``.
    """
    if name not in _REGISTRY:
        import difflib

        known = ESTIMATOR_NAMES + EXTRA_ESTIMATOR_NAMES
        close = difflib.get_close_matches(name, known, n=1)
        hint = f" (did you mean {close[0]!r}?)" if close else ""
        raise GraphlocError(
            f"unknown estimator {name!r}{hint}; choose from {', '.join(known)}",
            field=field,
        )
    return name


def create(
    name: str,
    world_map: LineMap,
    config: EstimatorsConfig | None = None,
    sonar: SonarConfig | None = None,
) -> Estimator:
    """Build an estimator by name.

    Parameters
    ----------
    name
        One of :data:`ESTIMATOR_NAMES`.
    world_map
        The known map (a scenario's is ``scenario.world_map``).
    config
        Estimator settings (``scenario.estimators``); ``None``: the defaults.
    sonar
        Sonar settings, whose range bounds the walls an estimator expects to see
        (``scenario.sonar``); ``None``: the defaults.

    Raises
    ------
    GraphlocError
        On an unknown name (field ``estimators.name``), or an argument of another type
        (field ``map``, ``estimators`` or ``sonar``).
    """
    check_name(name)
    _check_argument(world_map, LineMap, "world_map", "map")
    if config is not None:
        _check_argument(config, EstimatorsConfig, "config", "estimators")
    if sonar is not None:
        _check_argument(sonar, SonarConfig, "sonar", "sonar")
    return _REGISTRY[name](world_map, EstimatorsConfig() if config is None else config, sonar)


def _check_argument(value: object, expected: type, argument: str, field: str) -> None:
    """Refuse an argument of :func:`create` that is not an ``expected``, naming it."""
    if isinstance(value, expected):
        return
    hint = ""
    if hasattr(value, "world_map") and hasattr(value, "estimators"):  # a Scenario
        hint = "; from a scenario: create(name, sc.world_map, sc.estimators, sonar=sc.sonar)"
    raise GraphlocError(
        f"create(): {argument} must be {expected.__name__}, got {type(value).__name__}{hint}",
        field=field,
    )
