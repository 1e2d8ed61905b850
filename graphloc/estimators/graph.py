r"""The factors one step adds to a pose graph, shared by the graph estimators.

Variables: pose ``n`` is ``X(n) = symbol('x', n)`` (a ``Pose2``, world frame); with an
uncertain map, wall ``j`` is ``L(j) = symbol('l', j)`` (a 2-vector ``[α_W, ρ_W]``).

Per step ``n``:

- the first step: ``PriorFactorPose2(X(0), x₀, P₀)``;
- later steps: ``BetweenFactorPose2(X(n−1), X(n), u, Q)`` from the odometry increment;
  with the odometry's calibration as a state (``calibrate_odometry``), one variable
  ``C = symbol('c', 0)`` (a 3-vector ``[e_R, e_L, e_b]``, a ``PriorFactorVector`` from the
  increments' calibration prior when it is created) and instead the factor on
  ``(X(n−1), X(n), C)`` of :mod:`factors.odometry_factors`, with ``Q`` the random error's
  covariance alone;
- the matched sonar features. Known map: ONE stacked factor (``factors.stacked_line_factor``)
  holding all the step's line and corner measurements, whitened inside, the robust kernel
  per measurement — one Python callback per step instead of one per measurement. Where
  it is exact (``line_factor_form = "auto"``, no robust kernel, diagonal ``[φ, r]``
  covariances) the step's lines become instead one built-in ``PoseTranslationPrior2D`` and
  one ``PoseRotationPrior2D`` (``factors.line_prior_factors``, sides chosen at the
  predicted pose): the same linearization at every pose, evaluated in C++; the corners
  stay on a stacked factor.
  Uncertain map: the step's wall measurements (each the model of one binary
  ``pose_line_factor``) and, with ``corners_on_lines`` (the refining estimators), its
  corner measurements (each the model of one ternary ``corner_on_lines_factor`` on the pose
  and the two walls that make it) in ONE stacked factor on the pose and the lines they
  see (``factors.line_variable_factors``: whitened inside, the robust kernel per
  measurement, the same linearization as the single factors); ``one_factor_per_step =
  False`` (the fixed-lag smoother) makes one such factor per measurement. A
  ``PriorFactorPoint2`` goes on each line the first time it is seen (mean the map's line,
  covariance ``C_W``); corners not on two line variables stay in a stacked factor on the
  map's points.

The builder returns only the new factors and the new values: iSAM2 and the fixed-lag
smoother must be given each factor exactly once.
"""

from __future__ import annotations

from dataclasses import dataclass

import gtsam
import numpy as np

from factors.corner_factors import MIN_CORNER_DET
from factors.line_factors import stacked_line_factor
from factors.line_priors import (
    LineCollapse,
    collapse_line_measurements,
    collapsed_prior_factors,
    separable_covariances,
)
from factors.line_variable_factors import stacked_line_variable_factor
from factors.odometry_factors import calibrated_odometry_factor
from graphloc.association.gate import Association
from graphloc.config import EstimatorsConfig
from graphloc.estimators.matched import measurement_arrays
from graphloc.estimators.prediction import odometry_covariance
from graphloc.measurements import StepData
from graphloc.native import COMPILED

__all__ = ["CALIBRATION_KEY", "L", "StepFactors", "StepGraphBuilder", "X"]

#: Key of the odometry's calibration ``c = [e_R, e_L, e_b]`` (one variable per run).
CALIBRATION_KEY = gtsam.symbol("c", 0)


def X(n: int) -> int:
    """Key of pose ``n``."""
    return gtsam.symbol("x", n)


def L(j: int) -> int:
    """Key of line variable ``j``."""
    return gtsam.symbol("l", j)


@dataclass(frozen=True)
class StepFactors:
    """What one step adds: factors, initial values, and the keys involved.

    Attributes
    ----------
    graph
        The new factors only.
    values
        Initial values of the new variables only.
    new_keys
        Keys of the new variables.
    line_keys
        Keys of the line variables the step's factors touch.
    """

    graph: gtsam.NonlinearFactorGraph
    values: gtsam.Values
    new_keys: tuple[int, ...]
    line_keys: tuple[int, ...]


def _collapse(lines: np.ndarray, z: np.ndarray, cov: np.ndarray, pose: gtsam.Pose2) -> LineCollapse:
    """``factors.line_priors.collapse_line_measurements``, compiled where built."""
    if COMPILED is None:
        return collapse_line_measurements(lines, z, cov, pose)
    return LineCollapse(*COMPILED.collapse_lines(pose.x(), pose.y(), lines, z, cov))


def _odometry_factor(
    n: int, data: StepData, Q: np.ndarray | None, calibrated: bool
) -> gtsam.NonlinearFactor:
    """Step ``n``'s odometry factor: on ``(X(n−1), X(n))``, or with ``C`` when calibrating."""
    Q = odometry_covariance(data.odometry, calibrated) if Q is None else Q
    noise = gtsam.noiseModel.Gaussian.Covariance(Q)
    J_e = data.odometry.calibration_jacobian
    if calibrated and J_e is not None:
        return calibrated_odometry_factor(
            X(n - 1), X(n), CALIBRATION_KEY, data.odometry.pose, J_e, noise
        )
    return gtsam.BetweenFactorPose2(X(n - 1), X(n), data.odometry.pose, noise)


def _add_calibration(
    graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, prior: np.ndarray
) -> int:
    """Add the calibration variable at 0 with its prior; returns its key."""
    noise = gtsam.noiseModel.Gaussian.Covariance(np.asarray(prior, dtype=float))
    graph.add(gtsam.PriorFactorVector(CALIBRATION_KEY, np.zeros(3), noise))
    values.insert(CALIBRATION_KEY, np.zeros(3))
    return CALIBRATION_KEY


class StepGraphBuilder:
    """Turns a step's odometry and associations into new factors and values.

    Parameters
    ----------
    world_map
        The ``LineMap``.
    config
        Estimator settings (kernel, map-line prior).
    line_covariances
        ``(n_walls, 2, 2)`` prior covariance of each wall's ``[α, ρ]`` (uncertain map),
        in place of ``config.map_line_covariance`` for every wall.
    corners_on_lines
        Uncertain map: a corner measurement constrains the pose and both walls' line
        variables (``factors.corner_factors.corner_on_lines_factor``) instead of the map's
        fixed corner point.
    one_factor_per_step
        Uncertain map: the step's measurements of line variables in one stacked factor;
        ``False``: one (stacked) factor per measurement, as the fixed-lag smoother needs
        (see :mod:`graphloc.estimators.fixed_lag`).
    """

    def __init__(
        self,
        world_map,
        config: EstimatorsConfig,
        line_covariances: np.ndarray | None = None,
        corners_on_lines: bool = False,
        one_factor_per_step: bool = True,
    ):
        self.world_map = world_map
        self.config = config
        self.known_map = config.map_line_known
        self.C_line = None if self.known_map else config.map_line_covariance
        self._line_noise = (
            None if self.known_map else gtsam.noiseModel.Gaussian.Covariance(self.C_line)
        )
        self.line_key_of: dict[int, int] = {}  # wall index → key of its live variable
        self.line_covariances = line_covariances
        self.corners_on_lines = corners_on_lines
        self.one_factor_per_step = one_factor_per_step
        #: Number of steps that measured each wall, directly or at one of its corners
        #: (uncertain map).
        self.sightings = np.zeros(len(world_map.walls), dtype=int)

    def refined_lines(self, values: gtsam.Values) -> np.ndarray | None:
        """Every wall's line, from ``values`` where it is a live variable (``None``: known map)."""
        if self.known_map:
            return None
        lines = np.array(self.world_map.lines, dtype=float).reshape(-1, 2)
        for j, key in self.line_key_of.items():
            if values.exists(key):
                lines[j] = values.atPoint2(key)
        return lines

    def _line_key(
        self, j: int, graph: gtsam.NonlinearFactorGraph, values: gtsam.Values, new_keys: list
    ) -> int:
        """Key of wall ``j``'s live variable, created (value and prior) on first sight."""
        lk = self.line_key_of.get(j)
        if lk is None:
            lk = L(j)
            self.line_key_of[j] = lk
            line0 = np.asarray(self.world_map.lines[j], dtype=float)
            values.insert(lk, line0)
            graph.add(gtsam.PriorFactorPoint2(lk, line0, self._line_prior_noise(j)))
            new_keys.append(lk)
        return lk

    def _corners_on_lines(
        self,
        corner_idx: np.ndarray,
        graph: gtsam.NonlinearFactorGraph,
        values: gtsam.Values,
        new_keys: list,
        line_keys: list,
        measured: set,
    ) -> tuple[np.ndarray, list[tuple[int, int]]]:
        """The corner measurements that constrain both walls' line variables (their walls
        join ``measured``): their mask (a corner of nearly parallel walls stays a known
        point) and, for each, the keys of its two lines."""
        placed = np.zeros(len(corner_idx), dtype=bool)
        pairs: list[tuple[int, int]] = []
        for k, c in enumerate(corner_idx):
            i, j = (int(w) for w in self.world_map.corner_walls[c])
            a_i, a_j = self.world_map.lines[i, 0], self.world_map.lines[j, 0]
            if abs(np.sin(a_j - a_i)) < MIN_CORNER_DET:
                continue
            ki = self._line_key(i, graph, values, new_keys)
            kj = self._line_key(j, graph, values, new_keys)
            line_keys += [ki, kj]
            measured |= {i, j}
            pairs.append((ki, kj))
            placed[k] = True
        return placed, pairs

    def _line_variable_factors(
        self, key: int, association: Association, arrays: tuple, built: tuple
    ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Uncertain map: the step's wall (and, with ``corners_on_lines``, corner)
        measurements as stacked factors on the pose and their line variables; returns
        the corners left to the map's fixed points.

        ``arrays``: ``measurement_arrays``'s wall indices, ``z``, ``cov`` and the corners'
        points, ``z`` and ``cov``; ``built``: the step's graph, values, new keys and line
        keys, added to here.
        """
        wall_idx, z, cov, pts, zc, covc = arrays
        graph, values, new_keys, line_keys = built
        walls = [int(j) for j in np.asarray(wall_idx, dtype=int)]
        keys = [self._line_key(j, graph, values, new_keys) for j in walls]
        line_keys += keys
        measured = set(walls)
        pairs: list[tuple[int, int]] = []
        zc_lines, covc_lines = np.zeros((0, 2)), np.zeros((0, 2, 2))
        if len(pts) and self.corners_on_lines:
            corner_idx = association.map_index[~association.is_wall]
            on_lines, pairs = self._corners_on_lines(
                corner_idx, graph, values, new_keys, line_keys, measured
            )
            zc_lines, covc_lines = zc[on_lines], covc[on_lines]
            pts, zc, covc = pts[~on_lines], zc[~on_lines], covc[~on_lines]
        self.sightings[sorted(measured)] += 1
        lk = np.asarray(keys, dtype=np.int64)
        ck = np.asarray(pairs, dtype=np.int64).reshape(-1, 2)
        for f in self._line_variable_factor_list(key, lk, z, cov, ck, zc_lines, covc_lines):
            graph.add(f)
        return pts, zc, covc

    def _line_variable_factor_list(
        self,
        key: int,
        lk: np.ndarray,
        z: np.ndarray,
        cov: np.ndarray,
        ck: np.ndarray,
        zc: np.ndarray,
        covc: np.ndarray,
    ) -> list[gtsam.CustomFactor]:
        """The stacked factor(s) of the wall (keys ``lk``) and corner (key pairs ``ck``)
        measurements: one, or one per measurement (``one_factor_per_step = False``)."""
        kernel, param = self.config.robust_kernel, self.config.robust_kernel_param
        if self.one_factor_per_step:
            if not len(lk) + len(ck):
                return []
            return [stacked_line_variable_factor(key, lk, z, cov, ck, zc, covc, kernel, param)]
        none2, none22 = np.zeros((0, 2)), np.zeros((0, 2, 2))
        out = [
            stacked_line_variable_factor(
                key,
                lk[i : i + 1],
                z[i : i + 1],
                cov[i : i + 1],
                ck[:0],
                none2,
                none22,
                kernel,
                param,
            )
            for i in range(len(lk))
        ]
        out += [
            stacked_line_variable_factor(
                key,
                lk[:0],
                none2,
                none22,
                ck[i : i + 1],
                zc[i : i + 1],
                covc[i : i + 1],
                kernel,
                param,
            )
            for i in range(len(ck))
        ]
        return out

    def _line_prior_noise(self, j: int) -> gtsam.noiseModel.Base:
        if self.line_covariances is None:
            return self._line_noise
        return gtsam.noiseModel.Gaussian.Covariance(np.asarray(self.line_covariances[j]))

    def _priors_apply(self, lines: np.ndarray, cov: np.ndarray) -> bool:
        return (
            self.config.line_factor_form == "auto"
            and self.config.robust_kernel == "none"
            and len(lines) > 0
            and separable_covariances(cov)
        )

    def build(
        self,
        n: int,
        data: StepData,
        association: Association | None,
        pose_initial: gtsam.Pose2,
        prior: tuple[gtsam.Pose2, np.ndarray] | None = None,
        Q: np.ndarray | None = None,
        calibrated: bool = False,
        calibration_prior: np.ndarray | None = None,
    ) -> StepFactors:
        """The new factors and values of step ``n``.

        Parameters
        ----------
        n
            Pose number (0 for the first).
        data
            The step (its odometry is used from ``n = 1``).
        association
            The step's matches (``None`` or empty: odometry only).
        pose_initial
            Initial value of ``X(n)`` (the prediction).
        prior
            ``(pose, covariance)`` of the prior on ``X(0)``; required for ``n = 0``.
        Q
            Odometry covariance to use (default: the increment's own).
        calibrated
            The odometry factor depends on ``CALIBRATION_KEY`` (if the increment has a ``J_e``).
        calibration_prior
            ``(3, 3)`` covariance of ``c``: the variable starts here, at 0, with that prior.
        """
        graph, values, key = gtsam.NonlinearFactorGraph(), gtsam.Values(), X(n)
        if n == 0:
            pose0, cov0 = prior
            graph.add(
                gtsam.PriorFactorPose2(key, pose0, gtsam.noiseModel.Gaussian.Covariance(cov0))
            )
        else:
            graph.add(_odometry_factor(n, data, Q, calibrated))
        values.insert(key, pose_initial)
        new_keys = [key]
        if calibration_prior is not None:
            new_keys.append(_add_calibration(graph, values, calibration_prior))
        line_keys: list[int] = []
        if association is not None and association.n_accepted:
            wall_idx, lines, z, cov, pts, zc, covc = measurement_arrays(
                association, data.feature_stack, self.world_map
            )
            kernel = self.config.robust_kernel
            param = self.config.robust_kernel_param
            if self.known_map and self._priors_apply(lines, cov):
                # Same linearization as the stacked factor, in C++: no Python callback.
                for f in collapsed_prior_factors(key, _collapse(lines, z, cov, pose_initial)):
                    graph.add(f)
                if len(pts):
                    graph.add(
                        stacked_line_factor(key, None, None, None, pts, zc, covc, kernel, param)
                    )
            elif self.known_map:
                graph.add(stacked_line_factor(key, lines, z, cov, pts, zc, covc, kernel, param))
            else:
                arrays = (wall_idx, z, cov, pts, zc, covc)
                built = (graph, values, new_keys, line_keys)
                pts, zc, covc = self._line_variable_factors(key, association, arrays, built)
                if len(pts):
                    graph.add(
                        stacked_line_factor(key, None, None, None, pts, zc, covc, kernel, param)
                    )
        return StepFactors(graph, values, tuple(new_keys), tuple(dict.fromkeys(line_keys)))
