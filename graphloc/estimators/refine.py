r"""Estimators that refine the map: the graph estimators with every wall seen a variable.

``isam2_refine``, ``batch_refine`` and ``fixed_lag_refine`` are ``isam2``, ``batch`` and
``fixed_lag`` with the map's lines uncertain (``graphloc.estimators.graph``): the first
sighting of wall ``j`` makes a variable ``L(j) = [α_W, ρ_W]`` with the prior
``N(line_j, C_j)``, each wall measurement is a pose–line factor on ``(X(n), L(j))``, and
each corner measurement a factor on the pose and the lines of **both** walls that make the
corner (their intersection, ``factors.corner_factors.corner_on_lines_factor``).

**The prior.** ``σ_α``, ``σ_ρ`` of each wall, about its midpoint (as the as-built world
turns and moves it; :func:`prior_covariances` turns them into the ``[α, ρ]`` covariance
``C_j``, correlated through the midpoint's lever): ``estimators.map_sigma_*`` when set
(every wall alike), else the map file's ``sigma_alpha_deg`` / ``sigma_rho_m`` (per wall
where stated, see ``graphloc.world.map_io``), else :data:`DEFAULT_MAP_SIGMA_RHO_M` and
:data:`DEFAULT_MAP_SIGMA_ALPHA_DEG`. The association gate adds the largest of the walls'
prior covariances to every innovation (conservative where the walls differ).

After ``finish`` the trajectory carries every wall's refined line, its marginal covariance
(the prior for a wall never seen) and the number of steps that measured it. The fixed-lag
smoother keeps every wall seen in its window to the end (see
``graphloc.estimators.fixed_lag``).
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.estimators.base import Trajectory
from graphloc.estimators.batch import BatchEstimator, cramer_rao_bound
from graphloc.estimators.fixed_lag import FixedLagEstimator
from graphloc.estimators.graph import StepGraphBuilder
from graphloc.estimators.isam2 import Isam2Estimator

__all__ = [
    "DEFAULT_MAP_SIGMA_ALPHA_DEG",
    "DEFAULT_MAP_SIGMA_RHO_M",
    "BatchRefineEstimator",
    "FixedLagRefineEstimator",
    "Isam2RefineEstimator",
    "MapPrior",
    "cramer_rao_bound_refine",
    "map_prior_sigmas",
    "midpoint_sigmas",
    "prior_covariances",
]

#: ``batch_refine``'s :attr:`BatchEstimator.floor`: see :class:`BatchRefineEstimator`.
REFINE_FLOOR = 1e-4
#: Prior σ of a wall's ρ, metres, when neither the settings nor the map file state it.
DEFAULT_MAP_SIGMA_RHO_M = 0.05
#: Prior σ of a wall's α, degrees, when neither the settings nor the map file state it.
DEFAULT_MAP_SIGMA_ALPHA_DEG = 1.0


def map_prior_sigmas(world_map, config: EstimatorsConfig) -> np.ndarray:
    """``(n_walls, 2)`` prior ``[σ_α_rad, σ_ρ_m]`` of every wall (see the module notes)."""
    n = len(world_map.walls)
    if not config.map_line_known:
        return np.tile([math.radians(config.map_sigma_alpha_deg), config.map_sigma_rho_m], (n, 1))
    out = np.tile([math.radians(DEFAULT_MAP_SIGMA_ALPHA_DEG), DEFAULT_MAP_SIGMA_RHO_M], (n, 1))
    stated = getattr(world_map, "line_sigma", None)
    if stated is not None:
        out = np.where(np.isfinite(stated), stated, out)
    return out


def _refining_config(config: EstimatorsConfig, sigmas: np.ndarray) -> EstimatorsConfig:
    """``config`` with the map uncertain: the walls' largest prior σ (gate and default)."""
    s_alpha, s_rho = np.max(sigmas, axis=0) if len(sigmas) else (1.0, 1.0)
    return dataclasses.replace(
        config,
        map_sigma_alpha_deg=float(min(max(math.degrees(s_alpha), 1e-6), 90.0)),
        map_sigma_rho_m=float(min(max(s_rho, 1e-6), 100.0)),
    )


class MapPrior:
    """The walls' prior every refining estimator starts from (a mixin before its parent).

    ``prior_sigmas`` and ``prior_covariances`` as :func:`map_prior_sigmas` and
    :func:`prior_covariances` give them; the parent is built with the refining settings.
    """

    refines_map = True

    def __init__(self, world_map, config: EstimatorsConfig, sonar: SonarConfig | None = None):
        self.prior_sigmas = map_prior_sigmas(world_map, config)
        self.prior_covariances = prior_covariances(world_map, self.prior_sigmas)
        super().__init__(world_map, _refining_config(config, self.prior_sigmas), sonar)


class _RefinesMap(MapPrior):
    """What the three refining smoothers add to their known-map parents."""

    builder: StepGraphBuilder

    def _reset(self) -> None:
        super()._reset()
        self.builder = StepGraphBuilder(
            self.world_map,
            self.config,
            self.prior_covariances,
            corners_on_lines=True,
            one_factor_per_step=not isinstance(self, FixedLagEstimator),
        )

    def finish(self) -> Trajectory:
        traj = super().finish()
        lines = np.array(self.world_map.lines, dtype=float).reshape(-1, 2)
        covs = self.prior_covariances.copy()
        for j, key in self.builder.line_key_of.items():
            est = self._line_estimate(key)
            if est is not None:
                lines[j], covs[j] = est
        return dataclasses.replace(
            traj,
            map_lines=lines,
            map_line_covariances=covs,
            map_sightings=self.builder.sightings.copy(),
        )

    def _line_estimate(self, key: int) -> tuple[np.ndarray, np.ndarray] | None:
        raise NotImplementedError


class Isam2RefineEstimator(_RefinesMap, Isam2Estimator):
    """iSAM2 with the walls seen as variables, the map as their prior."""

    name = "isam2_refine"

    def _line_estimate(self, key: int) -> tuple[np.ndarray, np.ndarray] | None:
        est = self.isam.calculateBestEstimate()
        if not est.exists(key):
            return None
        return np.asarray(est.atPoint2(key)), np.asarray(self.isam.marginalCovariance(key))


class BatchRefineEstimator(_RefinesMap, BatchEstimator):
    """Batch smoothing with the walls seen as variables, the map as their prior."""

    name = "batch_refine"

    @property
    def floor(self) -> float:  # type: ignore[override]
        """Updates that count as rounding once the error stops decreasing.

        With the lines as variables the system is far less well conditioned (lines and
        poses move together, held by the priors alone): its Gauss–Newton updates are
        rounding up to a few 1e-6 (the loop at 1,000 steps: 4e-6 with the error unchanged
        to 1e-12), so :data:`REFINE_FLOOR`. With a robust kernel the surrogate error is no
        merit function of the updates (its weights move with them): the known map's floor.
        """
        return REFINE_FLOOR if self.config.robust_kernel == "none" else super().floor

    def _line_estimate(self, key: int) -> tuple[np.ndarray, np.ndarray] | None:
        if not self.values.exists(key):
            return None
        # The final solve's marginals (one factorization for the poses and the lines).
        return np.asarray(self.values.atPoint2(key)), self.marginals.marginalCovariance(key)


class FixedLagRefineEstimator(_RefinesMap, FixedLagEstimator):
    """Fixed-lag smoothing with the walls seen as variables, the map as their prior."""

    name = "fixed_lag_refine"

    def _line_estimate(self, key: int) -> tuple[np.ndarray, np.ndarray] | None:
        # Every wall seen stays in the window (graphloc.estimators.fixed_lag).
        line = np.asarray(self.smoother.calculateEstimatePoint2(key))
        return line, np.asarray(self.smoother.marginalCovariance(key))


def _lever_m(world_map) -> np.ndarray:
    """``(n,)`` ``s = ∂ρ/∂α`` of each wall turned about its midpoint: ``m · midpoint``."""
    alpha = np.asarray(world_map.lines, dtype=float).reshape(-1, 2)[:, 0]
    mid = 0.5 * (np.asarray(world_map.starts) + np.asarray(world_map.ends)).reshape(-1, 2)
    return -np.sin(alpha) * mid[:, 0] + np.cos(alpha) * mid[:, 1]


def prior_covariances(world_map, sigmas: np.ndarray) -> np.ndarray:
    """``(n, 2, 2)`` prior covariance of each wall's ``[α, ρ]`` from its σ about its midpoint.

    A wall known to ``σ_ρ`` along its normal and ``σ_α`` in direction, both at its
    midpoint (as the as-built world moves it), has ``δρ_line = δρ + s δα`` with the lever
    ``s = m · midpoint`` (``m = [−sin α, cos α]``): ``C = J diag(σ_α², σ_ρ²) Jᵀ``,
    ``J = [[1, 0], [s, 1]]``.
    """
    s = _lever_m(world_map)
    J = np.zeros((len(sigmas), 2, 2))
    J[:, 0, 0], J[:, 1, 0], J[:, 1, 1] = 1.0, s, 1.0
    D = np.zeros_like(J)
    D[:, 0, 0], D[:, 1, 1] = sigmas[:, 0] ** 2, sigmas[:, 1] ** 2
    return J @ D @ J.transpose(0, 2, 1)


def midpoint_sigmas(world_map, covariances: np.ndarray) -> np.ndarray:
    """``(n, 2)`` ``[σ_α_rad, σ_ρ_m]`` about each wall's midpoint from ``[α, ρ]`` covariances
    (the inverse of :func:`prior_covariances`, for the map file)."""
    s = _lever_m(world_map)
    Ji = np.zeros((len(s), 2, 2))
    Ji[:, 0, 0], Ji[:, 1, 0], Ji[:, 1, 1] = 1.0, -s, 1.0
    C = Ji @ np.asarray(covariances) @ Ji.transpose(0, 2, 1)
    return np.sqrt(np.stack([C[:, 0, 0], C[:, 1, 1]], axis=1))


def cramer_rao_bound_refine(
    world_map,
    config: EstimatorsConfig,
    steps,
    poses_true: np.ndarray,
    cov0: np.ndarray,
    sonar: SonarConfig | None = None,
) -> np.ndarray:
    """Cramér–Rao bound of ``batch_refine`` on one run, the map prior included.

    As :func:`graphloc.estimators.batch.cramer_rao_bound`, with every wall seen a variable
    with its prior (:func:`map_prior_sigmas`) and the corners on both walls' lines. The
    line variables are linearized at the map's lines (the truth is not the estimator's to
    know; the walls differ from it by centimetres).

    Returns
    -------
    numpy.ndarray
        ``(n, 3, 3)`` body-tangent covariances of the poses.
    """
    sigmas = map_prior_sigmas(world_map, config)
    return cramer_rao_bound(
        world_map,
        _refining_config(config, sigmas),
        steps,
        poses_true,
        cov0,
        sonar,
        line_covariances=prior_covariances(world_map, sigmas),
    )
