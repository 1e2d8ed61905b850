"""The estimators of a run, each behind a search for its pose when it needs one.

A run's estimator searches for its pose
(:class:`~graphloc.estimators.multi_hypothesis.GlobalLocalizer`) when the start is
unknown, when it is to find its pose again after a declared kidnapping
(``[start] relocalize``), or when the start prior is wider than nearest-neighbour
association can bear (:func:`graphloc.association.prior_search.prior_width`: a visible
map feature's gate holds another). Otherwise it runs from the prior's mean as it is.
``mcl`` localizes globally on its own and is never wrapped.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from graphloc import estimators
from graphloc.association.gate import gate_threshold
from graphloc.association.prior_search import prior_width
from graphloc.config import EstimatorsConfig, SonarConfig, StartConfig
from graphloc.estimators.base import Estimator
from graphloc.estimators.mcl import MclEstimator
from graphloc.estimators.multi_hypothesis import GlobalLocalizer
from graphloc.world.linemap import LineMap

__all__ = ["create_run_estimators", "prior_is_wide"]


def prior_is_wide(
    world_map: LineMap,
    config: EstimatorsConfig,
    sonar: SonarConfig,
    pose_world: np.ndarray,
    covariance: np.ndarray,
) -> bool:
    """Whether the start prior must be searched within (:mod:`~graphloc.association.prior_search`).

    Parameters
    ----------
    world_map, config, sonar
        The map and the settings (the gate probability, the sensor noise, the range).
    pose_world
        The prior's mean ``[x_m, y_m, θ_rad]``, world frame.
    covariance
        ``(3, 3)`` its covariance, Pose2 body tangent.
    """
    return prior_width(
        world_map,
        pose_world,
        covariance,
        sigma_bearing_rad=sonar.sigma_bearing_rad,
        sigma_range_m=sonar.sigma_range_m,
        max_range_m=sonar.max_range_m,
        gate=gate_threshold(config.gate_probability),
    ).wide


def create_run_estimators(
    world_map: LineMap,
    start: StartConfig,
    config: EstimatorsConfig,
    sonar: SonarConfig,
    names: Sequence[str],
    initial_pose: np.ndarray,
    initial_covariance: np.ndarray,
) -> dict[str, Estimator]:
    """One estimator per name, behind a pose search when the start calls for one.

    Parameters
    ----------
    world_map, start, config, sonar
        The map and the scenario's ``[start]``, ``[estimators]`` and ``[sonar]`` settings.
    names
        The estimators' names.
    initial_pose, initial_covariance
        The start prior the estimators will be initialized with (world pose; body tangent).
    """

    def make(name: str) -> Estimator:
        est = estimators.create(name, world_map, config, sonar=sonar)
        if isinstance(est, MclEstimator):  # it localizes globally on its own
            est.uniform_start = not start.known
        return est

    def wide(pose: np.ndarray, cov: np.ndarray) -> bool:
        return prior_is_wide(world_map, config, sonar, pose, cov)

    search = not start.known or start.relocalize or wide(initial_pose, initial_covariance)
    if not search:
        return {n: make(n) for n in names}
    return {
        n: make(n)
        if n == MclEstimator.name
        else GlobalLocalizer(n, world_map, config, sonar, start, make, wide=wide)
        for n in names
    }
