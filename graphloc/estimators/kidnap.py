"""Kidnap detection: an innovation test over consecutive steps, multipath echoes left out.

Each step's innovation statistic is the median over its features of the
nearest candidate's squared Mahalanobis distance, gate or not (features without any
candidate, and invalid ones, are left out); a median ignores a minority of spurious
echoes. Multipath echoes can be the majority of a sweep, and they have a signature: a ghost
comes back at the bearing of a real wall but later. So a wall feature with a nearer wall
feature within three standard deviations of its bearing (and at least
``MULTIPATH_MIN_EXTRA_M`` nearer) is left out of the median too. A step with at least two
such features and a statistic above
``kidnap_nis_threshold`` is suspicious; ``kidnap_steps`` consecutive suspicious steps
declare a kidnapping at the last of them. Steps with fewer features neither extend nor
break the run.
"""

from __future__ import annotations

import math
import statistics
from collections.abc import Sequence

import numpy as np

from graphloc.association.gate import Association
from graphloc.measurements import Feature, FeatureStack, as_stack
from graphloc.native import COMPILED

__all__ = ["MULTIPATH_MIN_EXTRA_M", "KidnapMonitor", "multipath_candidates"]


#: A wall feature this much farther than another at its bearing may be a multipath ghost.
MULTIPATH_MIN_EXTRA_M = 0.1


def multipath_candidates(features: Sequence[Feature] | FeatureStack) -> np.ndarray:
    """``(n,)`` bool: wall features with a nearer wall feature at about their bearing.

    "About" is within three standard deviations of the farther feature's bearing (from
    its covariance); "nearer" is by at least ``MULTIPATH_MIN_EXTRA_M``. Invalid features
    (see ``FeatureStack.invalid``) take part neither way.

    Parameters
    ----------
    features
        The step's features (feature order out), or their ``FeatureStack``.
    """
    stack = as_stack(features)
    out = np.zeros(len(stack), dtype=bool)
    nw = stack.n_walls
    if nw < 2:
        return out
    if COMPILED is not None:
        rows = np.empty(len(stack), dtype=bool)
        COMPILED.multipath(
            stack.z, stack.covariance, stack.invalid, nw, MULTIPATH_MIN_EXTRA_M, rows
        )
        out[stack.order] = rows
        return out
    z = stack.z[:nw]
    tol = 3.0 * np.sqrt(stack.covariance[:nw, 0, 0])
    # [i, j]: bearing of j relative to i, wrapped to [-π, π); j nearer than i.
    dphi = np.abs(np.remainder(z[None, :, 0] - z[:, None, 0] + np.pi, 2 * np.pi) - np.pi)
    hit = (dphi < tol[:, None]) & (z[None, :, 1] < z[:, None, 1] - MULTIPATH_MIN_EXTRA_M)
    np.fill_diagonal(hit, False)
    bad = stack.invalid[:nw]
    if bad.any():
        hit[bad, :] = False
        hit[:, bad] = False
    out[stack.order[:nw]] = hit.any(axis=1)
    return out


class KidnapMonitor:
    """Consecutive-step innovation test (see the module docstring).

    Parameters
    ----------
    threshold
        Median nearest-candidate ``d²`` above which a step is suspicious.
    steps
        Consecutive suspicious steps that declare a kidnapping.
    """

    def __init__(self, threshold: float, steps: int):
        self.threshold = float(threshold)
        self.steps = int(steps)
        self.run = 0
        self.detected: list[int] = []
        self._ghost_of: tuple[object, np.ndarray] | None = None
        self._stat_of: tuple[object, object, float] | None = None

    def statistic(
        self, association: Association | None, features: Sequence[Feature] | FeatureStack = ()
    ) -> float:
        """Median nearest-candidate ``d²`` over the features that have a candidate.

        Invalid features and features without any candidate (``nearest_d2 = inf``) say
        nothing about how far the prediction is off, and would drag an even-sized median
        to ``inf``: they are left out; with the step's ``features`` (or their
        ``FeatureStack``) given, so are the multipath candidates. ``nan`` with fewer than
        two features left.
        """
        if association is None:
            return float("nan")
        # One step asks up to three times about the same association and features.
        memo = self._stat_of
        if memo is not None and memo[0] is association and memo[1] is features:
            return memo[2]
        values = association.nearest_d2
        if len(features) == len(values) and len(values) > 1:
            if self._ghost_of is None or self._ghost_of[0] is not features:
                self._ghost_of = (features, multipath_candidates(features))
            values = values[~self._ghost_of[1]]
        d2 = values[np.isfinite(values)].tolist()
        # statistics.median on a short list: a tenth of np.median's cost on 8 values.
        stat = statistics.median(d2) if len(d2) >= 2 else float("nan")
        self._stat_of = (association, features, stat)
        return stat

    def suspicious(
        self, association: Association | None, features: Sequence[Feature] | FeatureStack = ()
    ) -> bool:
        """Whether the step's statistic is over the threshold."""
        return self.statistic(association, features) > self.threshold

    def observe(
        self,
        association: Association | None,
        index: int,
        features: Sequence[Feature] | FeatureStack = (),
    ) -> tuple[float, bool]:
        """Feed one step; returns ``(innovation_stat, kidnap_declared_now)``."""
        stat = self.statistic(association, features)
        if math.isnan(stat):
            return stat, False
        if stat > self.threshold:
            self.run += 1
            if self.run == self.steps:
                self.detected.append(index)
                return stat, True
        else:
            self.run = 0
        return stat, False
