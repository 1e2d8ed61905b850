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
    """The feature reported as the other class (wall ↔ corner), with that class's covariance."""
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
    """A multipath twin of a wall feature: farther by the extra path, its bearing jittered."""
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
    """The increment composed with the slip ``[slip_m, 0, slip_rad]`` (robot frame)."""
    delta = odometry.pose.compose(gtsam.Pose2(slip_m, 0.0, slip_rad))
    return dataclasses.replace(odometry, delta=np.array([delta.x(), delta.y(), delta.theta()]))


def _span(first: int, last: int, n: int) -> tuple[int, int]:
    """The inclusive stop span ``[first, last]`` clipped to a run of ``n`` stops (-1: last)."""
    return first, n - 1 if last < 0 else min(last, n - 1)


def _kidnap(steps: list[StepData], faults: FaultsConfig) -> tuple[list[StepData], list[FaultEvent]]:
    """Drop the stops the robot is carried past, before any re-indexing.

    Parameters
    ----------
    steps
        The clean run.
    faults
        ``kidnap_step`` and ``kidnap_skip_steps``.

    Returns
    -------
    steps, events
        The run without the skipped stops, and the kidnap event if there was one.
    """
    k, skip = faults.kidnap_step, faults.kidnap_skip_steps
    if not (0 < k < len(steps) and skip > 0):
        return steps, []
    skip = min(skip, len(steps) - k - 1)
    if skip <= 0:
        return steps, []
    # The robot stands at stop k-1, is carried to stop k-1+skip, then drives the ordinary
    # step to k+skip: that step's odometry is what the wheels report.
    event = FaultEvent(k, "kidnap", f"robot carried {skip} stops ahead before stop {k}", k)
    return steps[:k] + steps[k + skip :], [event]


def _dropout(steps: list[StepData], faults: FaultsConfig) -> list[FaultEvent]:
    """Empty the features (and the scan) of the dropout's stops, in place.

    Parameters
    ----------
    steps
        The re-indexed run.
    faults
        ``dropout_start_step`` and ``dropout_steps``.

    Returns
    -------
    list of FaultEvent
        The dropout event, or none.
    """
    if not (faults.dropout_steps > 0 and faults.dropout_start_step < len(steps)):
        return []
    first = faults.dropout_start_step
    last = min(first + faults.dropout_steps, len(steps)) - 1
    for i in range(first, last + 1):
        steps[i] = dataclasses.replace(steps[i], features=(), scan=None)
    return [FaultEvent(first, "dropout", f"sonar silent, stops {first}–{last}", last)]


def _slip(steps: list[StepData], faults: FaultsConfig) -> list[FaultEvent]:
    """Add the wheel slip to the odometry of its stop, in place.

    Parameters
    ----------
    steps
        The re-indexed run.
    faults
        ``slip_step``, ``slip_m`` (metres) and ``slip_rad`` (radians).

    Returns
    -------
    list of FaultEvent
        The slip event, or none.
    """
    i = faults.slip_step
    if not (0 < i < len(steps) and (faults.slip_m != 0 or faults.slip_rad != 0)):
        return []
    s = steps[i]
    if s.odometry is None:
        return []
    steps[i] = dataclasses.replace(s, odometry=_slipped(s.odometry, faults.slip_m, faults.slip_rad))
    detail = f"wheel slip {faults.slip_m:+.3f} m, {math.degrees(faults.slip_rad):+.2f}°"
    return [FaultEvent(i, "slip", detail, i)]


def _corrupt_features(
    features: tuple[Feature, ...],
    flip: bool,
    ghost: bool,
    faults: FaultsConfig,
    rng: np.random.Generator,
    sigma_bearing_rad: float,
    sigma_range_m: float,
) -> tuple[tuple[Feature, ...], int, int]:
    """Flip the classes of one stop's features, then add its ghost walls.

    Parameters
    ----------
    features
        The stop's features.
    flip, ghost
        Whether the stop lies in the misclassification span, in the ghost span.
    faults
        ``misclassification_rate`` and ``ghost_rate``.
    rng
        The fault generator: one uniform per feature when flipping; then, when there are
        walls to mirror, the ghost count, the walls they copy and each ghost's draws.
    sigma_bearing_rad, sigma_range_m
        The sonar's feature noise.

    Returns
    -------
    features, n_flipped, n_ghosts
        The stop's new features (flipped in place, ghosts appended) and the counts.
    """
    out = list(features)
    n_flipped = n_ghosts = 0
    if flip and out:
        flips = rng.random(len(out)) < faults.misclassification_rate
        for j in np.flatnonzero(flips):
            out[j] = _flip_kind(out[j], sigma_bearing_rad, sigma_range_m)
        n_flipped = int(flips.sum())
    walls = [f for f in out if f.kind is FeatureKind.WALL]
    if ghost and walls:
        n_ghosts = int(rng.poisson(faults.ghost_rate))
        for j in rng.integers(0, len(walls), size=n_ghosts):
            out.append(_ghost(walls[j], rng, sigma_bearing_rad))
    return tuple(out), n_flipped, n_ghosts


def _misclassify_and_ghost(
    steps: list[StepData],
    faults: FaultsConfig,
    rng: np.random.Generator,
    sigma_bearing_rad: float,
    sigma_range_m: float,
) -> list[FaultEvent]:
    """Flip feature classes and add ghost walls over their spans of stops, in place.

    Parameters
    ----------
    steps
        The re-indexed run.
    faults
        The rates and spans of both faults.
    rng
        The fault generator, drawn stop by stop (see :func:`_corrupt_features`).
    sigma_bearing_rad, sigma_range_m
        The sonar's feature noise.

    Returns
    -------
    list of FaultEvent
        The misclassification event then the ghost event, each only if it happened.
    """
    if not (faults.misclassification_rate > 0 or faults.ghost_rate > 0):
        return []
    n = len(steps)
    flip_span = _span(faults.misclassification_start_step, faults.misclassification_end_step, n)
    ghost_span = _span(faults.ghost_start_step, faults.ghost_end_step, n)
    n_flipped = n_ghosts = 0
    for i in range(min(flip_span[0], ghost_span[0]), n):
        flip = faults.misclassification_rate > 0 and flip_span[0] <= i <= flip_span[1]
        ghost = faults.ghost_rate > 0 and ghost_span[0] <= i <= ghost_span[1]
        features, flipped, ghosts = _corrupt_features(
            steps[i].features, flip, ghost, faults, rng, sigma_bearing_rad, sigma_range_m
        )
        n_flipped += flipped
        n_ghosts += ghosts
        steps[i] = dataclasses.replace(steps[i], features=features)
    events = []
    if n_flipped:
        first, last = flip_span
        detail = f"{n_flipped} features' class flipped, stops {first}–{last}"
        events.append(FaultEvent(first, "misclassification", detail, last))
    if n_ghosts:
        first, last = ghost_span
        detail = f"{n_ghosts} ghost walls added, stops {first}–{last}"
        events.append(FaultEvent(first, "ghost", detail, last))
    return events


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
    out, events = _kidnap(list(steps), faults)
    out = [dataclasses.replace(s, index=i) for i, s in enumerate(out)]
    events += _dropout(out, faults)
    events += _slip(out, faults)
    events += _misclassify_and_ghost(out, faults, rng, sigma_bearing_rad, sigma_range_m)
    events.sort(key=lambda e: e.step)
    return tuple(out), tuple(events)
