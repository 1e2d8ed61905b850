"""Injected faults: what a real sonar and real wheels do to a clean simulated run.

Each fault is a pure transformation of a run's steps, driven by the scenario's
``[faults]`` table (all off by default) and its own seeded generator, and each leaves a
:class:`FaultEvent` so a report can say what happened and when.

- **Dropout**: the sonar returns nothing for a span of stops (features emptied).
- **Ghost walls**: multipath. An echo that bounced off a second surface comes back at
  the bearing of a real wall but later, so a wall feature ``[φ, r]`` gains a twin
  ``[φ + ε, r + d]`` with ``d`` the extra path (0.3–3 m), ``ε ~ N(0, σφ)``; a Poisson
  number of ghosts per sweep (mean ``ghost_rate``) over a span of stops. Ghosts carry
  ``true_kind = None``.
- **Misclassification**: each feature of a span of stops has its class flipped with
  probability ``misclassification_rate``. A wall ``[φ, r]`` reported as a
  corner becomes the point of the wall's perpendicular foot ``[r cos φ, r sin φ]`` with
  the polar→Cartesian covariance; a corner ``[x, y]`` reported as a wall becomes
  ``[atan2(y, x), hypot(x, y)]`` with the wall covariance.
- **Wheel slip**: one odometry increment gains a forward and a heading error the robot
  did not move: the measured ``delta`` becomes ``delta ⊕ [slip_m, 0, slip_rad]``.
- **Kidnapping**: before stop ``k`` the robot is carried ``n`` stops ahead along its
  path; the odometry of stop ``k`` still reports one ordinary step. Implemented by
  dropping the skipped stops from the run, so the remaining stops keep their own
  consistent scans, features and truth.
"""

from __future__ import annotations

import dataclasses
import math

import gtsam
import numpy as np

from factors import corner_covariance_from_polar
from graphloc.config import FaultsConfig
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement, StepData

__all__ = ["FaultEvent", "apply_faults"]

#: Extra path length of a multipath ghost, metres (uniform).
GHOST_EXTRA_RANGE_M = (0.3, 3.0)


@dataclasses.dataclass(frozen=True)
class FaultEvent:
    """One injected fault.

    Attributes
    ----------
    step
        Index (after re-indexing) of the first stop the fault affects.
    kind
        ``"dropout"``, ``"ghost"``, ``"misclassification"``, ``"slip"`` or ``"kidnap"``.
    detail
        One human-readable line.
    end_step
        Last stop the fault affects (same as ``step`` for an instantaneous fault).
    """

    step: int
    kind: str
    detail: str
    end_step: int


def _flip_kind(feature: Feature, sigma_bearing_rad: float, sigma_range_m: float) -> Feature:
    if feature.kind is FeatureKind.WALL:
        phi, r = float(feature.z[0]), float(feature.z[1])
        z = np.array([r * math.cos(phi), r * math.sin(phi)])
        cov = corner_covariance_from_polar(phi, r, sigma_bearing_rad, sigma_range_m)
        return dataclasses.replace(feature, kind=FeatureKind.CORNER, z=z, covariance=cov)
    x, y = float(feature.z[0]), float(feature.z[1])
    z = np.array([math.atan2(y, x), math.hypot(x, y)])
    cov = np.diag([sigma_bearing_rad**2, sigma_range_m**2])
    return dataclasses.replace(feature, kind=FeatureKind.WALL, z=z, covariance=cov)


def _ghost(feature: Feature, rng: np.random.Generator, sigma_bearing_rad: float) -> Feature:
    extra = rng.uniform(*GHOST_EXTRA_RANGE_M)
    phi = float(feature.z[0]) + rng.normal(0.0, sigma_bearing_rad)
    r = float(feature.z[1]) + extra
    return dataclasses.replace(
        feature,
        z=np.array([phi, r]),
        bearing_rad=phi,
        range_m=r,
        amplitude=feature.amplitude * math.exp(-2.0 * extra),
        true_kind=None,
    )


def _slipped(odometry: OdometryIncrement, slip_m: float, slip_rad: float) -> OdometryIncrement:
    delta = odometry.pose.compose(gtsam.Pose2(slip_m, 0.0, slip_rad))
    return dataclasses.replace(odometry, delta=np.array([delta.x(), delta.y(), delta.theta()]))


def _span(first: int, last: int, n: int) -> tuple[int, int]:
    """The inclusive stop span ``[first, last]`` clipped to a run of ``n`` stops (-1: last)."""
    return first, n - 1 if last < 0 else min(last, n - 1)


def apply_faults(
    steps: tuple[StepData, ...],
    faults: FaultsConfig,
    rng: np.random.Generator,
    *,
    sigma_bearing_rad: float,
    sigma_range_m: float,
) -> tuple[tuple[StepData, ...], tuple[FaultEvent, ...]]:
    """Apply the scenario's faults to a simulated run.

    Parameters
    ----------
    steps
        The clean run, step 0 the start pose.
    faults
        Which faults, when and how strong.
    rng
        The fault generator (its own stream, so switching faults on leaves the clean
        run's random numbers untouched).
    sigma_bearing_rad, sigma_range_m
        The sonar's feature noise, for the covariance of re-classified and ghost features.

    Returns
    -------
    steps, events
        The faulty run (re-indexed 0..n-1) and what was injected, in step order.
    """
    if not faults.any_active:
        return steps, ()
    events: list[FaultEvent] = []
    out = list(steps)

    k, skip = faults.kidnap_step, faults.kidnap_skip_steps
    if 0 < k < len(out) and skip > 0:
        skip = min(skip, len(out) - k - 1)
        if skip > 0:
            # The robot stands at stop k-1, is carried to stop k-1+skip, then drives the
            # ordinary step to k+skip: that step's odometry is what the wheels report.
            out = out[:k] + out[k + skip :]
            events.append(
                FaultEvent(k, "kidnap", f"robot carried {skip} stops ahead before stop {k}", k)
            )
    out = [dataclasses.replace(s, index=i) for i, s in enumerate(out)]

    if faults.dropout_steps > 0 and faults.dropout_start_step < len(out):
        first = faults.dropout_start_step
        last = min(first + faults.dropout_steps, len(out)) - 1
        for i in range(first, last + 1):
            out[i] = dataclasses.replace(out[i], features=(), scan=None)
        events.append(FaultEvent(first, "dropout", f"sonar silent, stops {first}–{last}", last))

    if 0 < faults.slip_step < len(out) and (faults.slip_m != 0 or faults.slip_rad != 0):
        s = out[faults.slip_step]
        if s.odometry is not None:
            out[faults.slip_step] = dataclasses.replace(
                s, odometry=_slipped(s.odometry, faults.slip_m, faults.slip_rad)
            )
            events.append(
                FaultEvent(
                    faults.slip_step,
                    "slip",
                    f"wheel slip {faults.slip_m:+.3f} m, {math.degrees(faults.slip_rad):+.2f}°",
                    faults.slip_step,
                )
            )

    if faults.misclassification_rate > 0 or faults.ghost_rate > 0:
        n = len(out)
        flip_span = _span(faults.misclassification_start_step, faults.misclassification_end_step, n)
        ghost_span = _span(faults.ghost_start_step, faults.ghost_end_step, n)
        n_flipped = n_ghosts = 0
        for i in range(min(flip_span[0], ghost_span[0]), n):
            s = out[i]
            features = list(s.features)
            flip = faults.misclassification_rate > 0 and flip_span[0] <= i <= flip_span[1]
            if flip and features:
                flips = rng.random(len(features)) < faults.misclassification_rate
                for j in np.flatnonzero(flips):
                    features[j] = _flip_kind(features[j], sigma_bearing_rad, sigma_range_m)
                n_flipped += int(flips.sum())
            walls = [f for f in features if f.kind is FeatureKind.WALL]
            ghost = faults.ghost_rate > 0 and ghost_span[0] <= i <= ghost_span[1]
            if ghost and walls:
                k = int(rng.poisson(faults.ghost_rate))
                for j in rng.integers(0, len(walls), size=k):
                    features.append(_ghost(walls[j], rng, sigma_bearing_rad))
                n_ghosts += k
            out[i] = dataclasses.replace(s, features=tuple(features))
        if n_flipped:
            first, last = flip_span
            events.append(
                FaultEvent(
                    first,
                    "misclassification",
                    f"{n_flipped} features' class flipped, stops {first}–{last}",
                    last,
                )
            )
        if n_ghosts:
            first, last = ghost_span
            events.append(
                FaultEvent(
                    first, "ghost", f"{n_ghosts} ghost walls added, stops {first}–{last}", last
                )
            )

    events.sort(key=lambda e: e.step)
    return tuple(out), tuple(events)
