r"""Sweeping while moving: each ping at its own pose, and the features corrected for it.

With ``[path] continuous = true`` the robot does not stop for a sweep: it drives at
``speed_mps`` while the sonar steps through its ``n`` bearings in ``sweep_s``. Ping ``k``
(bearing ``b_k = 2πk / n``) is taken at

    t_k = (k + ½) · sweep_s / n − sweep_s / 2,

seconds from the sweep's middle (``t = 0``), which is the stop of the stop-and-go plan: the
step's pose, odometry and ground truth stay those of the stops, and every feature is
expressed at the middle, as lidar odometry deskews a scan to one instant.

**Motion within a sweep.** The robot drives each step as the simulator's odometry does
(:mod:`graphloc.world.motion`): turn ``φ1`` in place, straight ``s``, turn ``φ2``, its
wheels rolling at ``speed_mps`` throughout (a turn in place rolls each wheel ``b φ / 2``,
so it turns at ``2 v / b``). A ping ``|t|`` seconds after the middle lies ``u = v |t|`` of
wheel travel into the step to the next stop; one before it, ``u`` short of the end of the
step from the previous stop (the robot stands at a neighbour stop it reaches, and where
there is none). Along a step with wheel rolls ``(d_R, d_L)`` per portion the pose after
travel ``u`` composes the portions done with the fraction ``g`` of the current one,
``wheel_arc(g d_R, g d_L, b)``, and the part of the step's end not explained by the rolls
(the skid), ``Exp(G Log(skid))`` with ``G`` the fraction of the whole travel, so the
step ends exactly at its increment. The true pings use the true rolls and wheelbase; the
correction uses the rolls the encoders reported (``OdometryIncrement.wheel_rolls_m``) and
the nominal wheelbase: the odometry interpolated at the ping's time. That keeps the way
the robot turned at a waypoint, which the increment alone cannot tell for a turn of
about ``π`` (``π − ε`` and ``−π + ε`` end alike and pass through opposite headings).
An increment without its rolls is split into ``φ1 = atan2(dy, dx)``, ``s``, ``φ2`` as
the simulator splits the true motion.

**Extraction.** While the sonar steps through its bearings a reflector's direction in the
sensor frame drifts: a wall's normal only with the heading, a corner with the position too.
Its amplitude profile over the bearings is then stretched or squeezed, and the profile
classifier, which reads the peak log-amplitude from a parabola of the beam's fixed
curvature, would take a stretched corner for a wall (its fitted peak rises by more than the
``|ln C_r|`` that separates the classes). With the odometry's ping poses the extractor fits
each profile against the beam's angle off the drifting reflector, under each class's
geometry (:func:`graphloc.sensing.features.extract_features`, ``ping_poses``).

**Correction.** A feature is measured in the frame of the ping at its amplitude peak
(``k`` nearest its bearing). With that ping's odometry pose ``δ = (dx, dy, dθ)`` in the
middle frame, a wall ``[φ, r]`` becomes ``α = φ + dθ``, ``ρ = r + dx cos α + dy sin α``
(normalised to ``ρ ≥ 0``), a corner ``q`` becomes ``R(dθ) q + [dx, dy]`` with its
covariance ``R C Rᵀ``. The odometry's own error between the ping and the middle is added
to the feature's covariance as ``J Σ_δ Jᵀ`` (:func:`deskew_jacobian`, the derivative in
the ping pose's Pose2 tangent), with ``Σ_δ`` the share of the step's increment
covariance that the travel between them carries (:func:`motion_covariance`).

**Simulation.** The reflectors are those visible from the middle pose; each keeps its
per-sweep apparent error (``δφ, δr``, the ``ln C_r`` jitter, as at a stop) while its
range and direction are recomputed from every ping's pose, over all bearings.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np

from factors import wrap_angle
from graphloc.config import OdometryConfig, PathConfig, SonarConfig
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement
from graphloc.sensing.scan import SOURCE_CORNER, SOURCE_WALL, Scan
from graphloc.sensing.sonar import (
    _Echoes,
    _keep_nearest,
    _lose_and_add_spurious,
    _reflectors,
)
from graphloc.world.motion import turn_straight_turn

__all__ = [
    "StepDrive",
    "correct_sweep",
    "deskew_features",
    "deskew_jacobian",
    "deskew_z",
    "drive_along",
    "motion_covariance",
    "odometry_drive",
    "ping_times",
    "sense_while_moving",
    "simulate_moving_scan",
    "split_step",
    "sweep_motion",
    "true_drive",
]

_TWO_PI = 2.0 * math.pi


def ping_times(n_bearings: int, sweep_s: float) -> np.ndarray:
    """``(n,)`` each ping's time from the sweep's middle, seconds."""
    return (np.arange(n_bearings) + 0.5) * (sweep_s / n_bearings) - 0.5 * sweep_s


def _log(delta: np.ndarray) -> np.ndarray:
    """Pose2 logarithm ``[vx, vy, ω]`` of ``delta = [x, y, θ]``."""
    import gtsam

    return np.asarray(gtsam.Pose2.Logmap(gtsam.Pose2(*(float(v) for v in delta))))


def _exp(xi: np.ndarray) -> np.ndarray:
    """Pose2 exponential of each row ``[vx, vy, ω]`` of ``xi``, shape (k, 3)."""
    vx, vy, w = xi[:, 0], xi[:, 1], xi[:, 2]
    small = np.abs(w) < 1e-9
    ws = np.where(small, 1.0, w)
    a = np.where(small, 1.0 - w * w / 6.0, np.sin(ws) / ws)
    b = np.where(small, w / 2.0, (1.0 - np.cos(ws)) / ws)
    return np.column_stack((a * vx - b * vy, b * vx + a * vy, w))


class StepDrive(NamedTuple):
    """How the robot drove one step: what :func:`sweep_motion` interpolates.

    Attributes
    ----------
    rolls_m
        ``(3, 2)`` wheel rolls ``[[d_R, d_L]] × (turn, straight, turn)``, metres.
    wheelbase_m
        The wheelbase the rolls are integrated with, metres.
    delta
        ``(3,)`` the step's end ``[dx_m, dy_m, dθ_rad]`` in the frame of its start.
    """

    rolls_m: np.ndarray
    wheelbase_m: float
    delta: np.ndarray


def split_step(delta: np.ndarray, wheelbase_m: float) -> np.ndarray:
    """``(3, 2)`` the wheel rolls of ``delta`` driven as turn, straight, turn (no errors)."""
    phi1, s, phi2 = turn_straight_turn(delta)
    hb = 0.5 * wheelbase_m
    return np.array([[hb * phi1, -hb * phi1], [s, s], [hb * phi2, -hb * phi2]])


def _between_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a⁻¹ b`` for one pose ``a`` ``(3,)`` and many ``b`` ``(k, 3)``."""
    c, s = math.cos(a[2]), math.sin(a[2])
    d = b[:, :2] - a[:2]
    return np.column_stack(
        (c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], wrap_angle(b[:, 2] - a[2]))
    )


def drive_along(drive: StepDrive, travel_m: np.ndarray) -> np.ndarray:
    """``(k, 3)`` the pose after ``travel_m`` of wheel travel into a step, in its start frame.

    Travel is counted along the portions in turn, each as long as its larger roll; beyond
    the step's end the robot stands at it. A portion's arc is ``Exp([Δs, 0, Δθ])``,
    ``Δs = (d_R + d_L) / 2``, ``Δθ = (d_R − d_L) / b`` (:func:`graphloc.world.motion.wheel_arc`).
    """
    rolls = np.asarray(drive.rolls_m, dtype=float).reshape(3, 2)
    lengths = np.abs(rolls).max(axis=1)
    cum = np.concatenate(([0.0], np.cumsum(lengths)))
    total = float(cum[-1])
    u = np.clip(np.asarray(travel_m, dtype=float), 0.0, total)
    twists = np.column_stack(
        (rolls.mean(axis=1), np.zeros(3), (rolls[:, 0] - rolls[:, 1]) / drive.wheelbase_m)
    )
    starts = np.zeros((4, 3))
    for p in range(3):
        starts[p + 1] = _compose(starts[p], _exp(twists[p : p + 1]))[0]
    part = np.clip(np.searchsorted(cum, u, side="right") - 1, 0, 2)
    length = lengths[part]
    g = np.clip((u - cum[part]) / np.where(length > 0, length, 1.0), 0.0, 1.0)
    out = _compose_rows(starts[part], _exp(g[:, None] * twists[part]))
    # The rest of the increment (the skid), spread over the travel.
    skid = _log(_between_rows(starts[3], np.asarray(drive.delta, dtype=float)[None, :])[0])
    frac = u / total if total > 0 else np.zeros_like(u)
    return _compose_rows(out, _exp(frac[:, None] * skid[None, :]))


def sweep_motion(
    before: StepDrive | None,
    after: StepDrive | None,
    times_s: np.ndarray,
    speed_mps: float,
) -> np.ndarray:
    """Each ping's pose in the frame of the sweep's middle (see the module notes).

    Parameters
    ----------
    before
        The step from the previous stop to this one, or ``None``.
    after
        The step from this stop to the next, or ``None``.
    times_s
        ``(n,)`` ping times from the middle, seconds.
    speed_mps
        The wheels' rolling speed, m/s.

    Returns
    -------
    numpy.ndarray
        ``(n, 3)`` ``[dx_m, dy_m, dθ_rad]``.
    """
    out = np.zeros((times_s.shape[0], 3))
    travel = speed_mps * np.abs(times_s)
    if after is not None:
        mask = times_s > 0
        out[mask] = drive_along(after, travel[mask])
    if before is not None:
        mask = times_s < 0
        total = float(np.abs(np.asarray(before.rolls_m, dtype=float)).max(axis=1).sum())
        poses = drive_along(before, total - travel[mask])
        out[mask] = _between_rows(np.asarray(before.delta, dtype=float), poses)
    return out


def _compose_rows(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a[j] ⊕ b[j]`` row by row, shapes (k, 3)."""
    c, s = np.cos(a[:, 2]), np.sin(a[:, 2])
    x = a[:, 0] + c * b[:, 0] - s * b[:, 1]
    y = a[:, 1] + s * b[:, 0] + c * b[:, 1]
    return np.column_stack((x, y, a[:, 2] + b[:, 2]))


def _compose(pose: np.ndarray, rel: np.ndarray) -> np.ndarray:
    """``pose ⊕ rel`` for one pose ``(3,)`` and many ``rel`` ``(k, 3)``."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x = pose[0] + c * rel[:, 0] - s * rel[:, 1]
    y = pose[1] + s * rel[:, 0] + c * rel[:, 1]
    return np.column_stack((x, y, pose[2] + rel[:, 2]))


def simulate_moving_scan(
    world_map: Any,
    pings_world: np.ndarray,
    middle: int,
    config: SonarConfig,
    rng: np.random.Generator,
) -> Scan:
    """One sweep whose ping ``k`` is taken from ``pings_world[k]``.

    Parameters
    ----------
    world_map
        The line map (as :func:`graphloc.sensing.sonar.simulate_scan` reads it).
    pings_world
        ``(n, 3)`` the sensor pose ``[x_m, y_m, θ_rad]`` of every ping, world frame.
    middle
        The ping whose position decides which reflectors are visible.
    config
        Sonar settings.
    rng
        The run's generator (advanced by this call).

    Returns
    -------
    Scan
        The sweep (without ``time_s``: the caller knows the times).
    """
    n = config.n_bearings
    bearings = np.arange(n) * config.bearing_step_rad
    _, dist0, log_cr_n, kind, index = _reflectors(world_map, pings_world[middle, :2], config)
    k = dist0.shape[0]
    dphi = config.sigma_bearing_rad * rng.standard_normal(k)
    dr = config.sigma_range_m * rng.standard_normal(k)
    if config.reflectivity_jitter > 0.0:
        log_cr_n = log_cr_n + config.reflectivity_jitter * np.sqrt(kind.astype(float)) * (
            rng.standard_normal(k)
        )
    echoes = _Echoes(
        np.full(n, np.nan), np.zeros(n), np.zeros(n, dtype=np.int8), np.full(n, -1, dtype=np.int32)
    )
    if k:
        direction, dist = _ping_geometry(world_map, pings_world, kind, index)
        direction = direction + dphi[:, None]
        dist = dist + dr[:, None]
        gain = (4.0 / config.beam_width_rad) ** 2
        safe = np.maximum(dist, 1e-6)
        peak = config.a0 * np.exp(log_cr_n[:, None] - 2.0 * config.attenuation_per_m * safe)
        peak = peak / (2 * safe)
        in_range = (dist >= config.min_range_m) & (dist <= config.max_range_m)
        theta = bearings[None, :] - (direction - pings_world[None, :, 2])
        theta = theta - _TWO_PI * np.round(theta / _TWO_PI)
        amp = np.where(in_range, peak * np.exp(-gain * theta * theta), 0.0)
        noise = rng.standard_normal((3, k, n))
        amp = amp * (1.0 + config.amplitude_noise_rel_mean * noise[0]) + (
            config.amplitude_noise_abs_mean * noise[1]
        )
        ranges = dist + config.range_noise_m * noise[2]
        cols = np.broadcast_to(np.arange(n), (k, n))
        _keep_nearest(echoes, cols, amp, ranges, kind, index, config.detection_threshold)
    _lose_and_add_spurious(echoes, config, rng)
    return Scan(bearings, *echoes)


def _ping_geometry(
    world_map: Any, pings_world: np.ndarray, kind: np.ndarray, index: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """``(k, n)`` world direction and distance of each reflector from each ping."""
    p = pings_world[:, :2]
    k, n = kind.shape[0], p.shape[0]
    direction, dist = np.zeros((k, n)), np.zeros((k, n))
    walls = kind == SOURCE_WALL
    if walls.any():
        lines = np.asarray(world_map.lines, dtype=float)[index[walls]]
        normal = np.column_stack((np.cos(lines[:, 0]), np.sin(lines[:, 0])))
        s = lines[:, 1:2] - normal @ p.T  # (kw, n) signed distance to the line
        dist[walls] = np.abs(s)
        direction[walls] = np.where(s > 0, lines[:, 0:1], lines[:, 0:1] + math.pi)
    corners = kind == SOURCE_CORNER
    if corners.any():
        pts = np.asarray(world_map.corner_points, dtype=float)[index[corners]]
        v = pts[:, None, :] - p[None, :, :]  # (kc, n, 2)
        dist[corners] = np.hypot(v[..., 0], v[..., 1])
        direction[corners] = np.arctan2(v[..., 1], v[..., 0])
    return direction, dist


def deskew_z(kind: FeatureKind, z: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """A feature ``z`` seen from a ping at ``delta`` (middle frame), in the middle frame.

    Wall ``[φ, r]`` → ``[α, ρ] = [φ + dθ, r + dx cos α + dy sin α]`` (normalised to
    ``ρ ≥ 0``); corner ``q`` → ``R(dθ) q + [dx, dy]``.
    """
    dx, dy, dth = (float(v) for v in delta)
    if kind == FeatureKind.WALL:
        alpha = float(z[0]) + dth
        rho = float(z[1]) + dx * math.cos(alpha) + dy * math.sin(alpha)
        if rho < 0:
            alpha, rho = alpha + math.pi, -rho
        return np.array([wrap_angle(alpha), rho])
    c, s = math.cos(dth), math.sin(dth)
    return np.array([c * z[0] - s * z[1] + dx, s * z[0] + c * z[1] + dy])


def deskew_jacobian(kind: FeatureKind, z: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``(2, 3)`` derivative of :func:`deskew_z` w.r.t. the ping pose in its Pose2 tangent.

    The ping pose perturbed as ``delta ⊕ Exp(ξ)`` (GTSAM's body tangent): to first order
    ``[dx, dy]`` moves by ``R(dθ) ξ_xy`` and ``dθ`` by ``ξ_θ``, so
    ``J = J_δ · blockdiag(R(dθ), 1)`` with, for a wall,
    ``J_δ = ±[[0, 0, 1], [cos α, sin α, −dx sin α + dy cos α]]`` (the ρ row's sign flips
    with the normalisation), and for a corner ``J_δ = [[1, 0, −(R q)_y], [0, 1, (R q)_x]]``.
    """
    dx, dy, dth = (float(v) for v in delta)
    c, s = math.cos(dth), math.sin(dth)
    if kind == FeatureKind.WALL:
        alpha = float(z[0]) + dth
        ca, sa = math.cos(alpha), math.sin(alpha)
        sign = 1.0 if float(z[1]) + dx * ca + dy * sa >= 0 else -1.0
        J_d = np.array([[0.0, 0.0, 1.0], [sign * ca, sign * sa, sign * (-dx * sa + dy * ca)]])
    else:
        rq = np.array([c * z[0] - s * z[1], s * z[0] + c * z[1]])
        J_d = np.array([[1.0, 0.0, -rq[1]], [0.0, 1.0, rq[0]]])
    rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])
    return J_d @ rot


def deskew_features(
    features: tuple[Feature, ...],
    motion: np.ndarray,
    bearing_step_rad: float,
    motion_covariance: np.ndarray | None = None,
) -> tuple[Feature, ...]:
    """Features moved from their peak ping's frame to the sweep's middle frame.

    Parameters
    ----------
    features
        As extracted from the sweep (each in the frame of the ping at its bearing).
    motion
        ``(n, 3)`` each ping's pose in the middle frame (the odometry's).
    bearing_step_rad
        The sweep's bearing step, radians.
    motion_covariance
        ``(n, 3, 3)`` the covariance of each ping's pose in its Pose2 body tangent (the
        odometry's error between the ping and the middle): added to each feature's as
        ``J Σ Jᵀ`` (:func:`deskew_jacobian`). ``None``: left out.
    """
    n = motion.shape[0]
    out = []
    for f in features:
        k = round(f.bearing_rad / bearing_step_rad) % n
        delta = motion[k]
        z_ping = np.asarray(f.z, dtype=float)
        if f.kind == FeatureKind.WALL:
            cov = f.covariance
        else:
            c, s = math.cos(delta[2]), math.sin(delta[2])
            rot = np.array([[c, -s], [s, c]])
            cov = rot @ f.covariance @ rot.T
        if motion_covariance is not None:
            J = deskew_jacobian(f.kind, z_ping, delta)
            cov = cov + J @ motion_covariance[k] @ J.T
        out.append(
            Feature(
                kind=f.kind,
                z=deskew_z(f.kind, z_ping, delta),
                covariance=cov,
                bearing_rad=wrap_angle(f.bearing_rad + float(delta[2])),
                range_m=f.range_m,
                amplitude=f.amplitude,
                n_reflections=f.n_reflections,
                true_kind=f.true_kind,
            )
        )
    return tuple(out)


def motion_covariance(
    before: tuple[StepDrive, np.ndarray] | None,
    after: tuple[StepDrive, np.ndarray] | None,
    motion: np.ndarray,
    times_s: np.ndarray,
    speed_mps: float,
) -> np.ndarray:
    """``(n, 3, 3)`` each ping pose's covariance from the odometry, Pose2 body tangent.

    A wheel's error variance grows with the distance it rolls, so the part of a step
    between the middle and a ping carries the fraction ``G`` of the step's travel of its
    increment's covariance ``Σ``: ``G Σ`` after the middle; before it the ping pose is
    the inverse of the part still to drive, ``δ = r⁻¹``, so ``Ad(δ)⁻¹ G Σ Ad(δ)⁻ᵀ``.

    Parameters
    ----------
    before, after
        ``(drive, Σ)`` of the step from the previous stop and to the next, or ``None``.
    motion
        ``(n, 3)`` the ping poses (:func:`sweep_motion`).
    times_s, speed_mps
        Ping times (seconds) and wheel speed (m/s).
    """
    out = np.zeros((times_s.shape[0], 3, 3))
    travel = speed_mps * np.abs(times_s)
    for side, mask in ((after, times_s > 0), (before, times_s < 0)):
        if side is None:
            continue
        drive, cov = side
        total = float(np.abs(np.asarray(drive.rolls_m, dtype=float)).max(axis=1).sum())
        if total <= 0.0:
            continue
        g = np.minimum(travel / total, 1.0)
        for k in np.flatnonzero(mask):
            sigma = g[k] * np.asarray(cov, dtype=float)
            if side is before:
                dx, dy, dth = motion[k]
                c, s = math.cos(dth), math.sin(dth)
                ad_inv = np.linalg.inv(np.array([[c, -s, dy], [s, c, -dx], [0.0, 0.0, 1.0]]))
                sigma = ad_inv @ sigma @ ad_inv.T
            out[k] = sigma
    return out


def true_drive(poses_true: np.ndarray, a: int, robot: OdometryConfig) -> StepDrive:
    """How the robot truly drove from stop ``a`` to ``a + 1``: the simulated wheels' split.

    The increment is GTSAM's ``between`` of the two stops and the rolls those of
    :meth:`graphloc.world.motion.DiffDriveOdometry.wheel_rolls`, as the odometry is
    simulated, so a turn of about π turns the way the wheels did.
    """
    import gtsam

    from graphloc.world.motion import DiffDriveOdometry

    x0, x1 = (gtsam.Pose2(*(float(v) for v in poses_true[j])) for j in (a, a + 1))
    d = x0.between(x1)
    delta = np.array([d.x(), d.y(), d.theta()])
    b_true = robot.wheelbase_m * (1.0 + robot.wheelbase_error)
    return StepDrive(DiffDriveOdometry(robot).wheel_rolls(delta), b_true, delta)


def odometry_drive(increment: OdometryIncrement, robot: OdometryConfig) -> StepDrive:
    """How the odometry says the robot drove a step: its encoder readings, else the split
    of its increment (:func:`split_step`), with the nominal wheelbase."""
    return _odometry_drive(increment, robot.wheelbase_m)


def _odometry_drive(increment: OdometryIncrement, wheelbase_m: float) -> StepDrive:
    rolls = increment.wheel_rolls_m
    if rolls is None:
        rolls = split_step(increment.delta, wheelbase_m)
    return StepDrive(np.asarray(rolls, dtype=float), wheelbase_m, increment.delta)


def correct_sweep(
    scan: Scan,
    config: SonarConfig,
    times_s: np.ndarray,
    before: OdometryIncrement | None,
    after: OdometryIncrement | None,
    speed_mps: float,
    wheelbase_m: float,
) -> tuple[Feature, ...]:
    """The features of a sweep taken while driving, corrected from the odometry.

    Parameters
    ----------
    scan
        The sweep, each ping at its own pose.
    config
        Sonar settings (extraction).
    times_s
        ``(n,)`` each ping's time from the sweep's middle, seconds.
    before, after
        The measured increments from the previous stop and to the next, or ``None``.
    speed_mps
        The wheels' rolling speed, m/s.
    wheelbase_m
        The nominal wheelbase the rolls are integrated with, metres.

    Returns
    -------
    tuple of Feature
        In the frame of the sweep's middle, the odometry's error in their covariances.
    """
    from graphloc.sensing.features import extract_features

    odo_before = None if before is None else _odometry_drive(before, wheelbase_m)
    odo_after = None if after is None else _odometry_drive(after, wheelbase_m)
    motion = sweep_motion(odo_before, odo_after, times_s, speed_mps)
    features = tuple(extract_features(scan, config, ping_poses=motion).features)
    cov = motion_covariance(
        None if before is None else (odo_before, before.covariance),
        None if after is None else (odo_after, after.covariance),
        motion,
        times_s,
        speed_mps,
    )
    return deskew_features(features, motion, config.bearing_step_rad, cov)


def sense_while_moving(
    world_map: Any,
    poses_true: np.ndarray,
    odometry: list[OdometryIncrement],
    stop: int,
    path: PathConfig,
    config: SonarConfig,
    rng: np.random.Generator,
    robot: OdometryConfig,
) -> tuple[Scan, tuple[Feature, ...]]:
    """The sweep around stop ``stop`` taken while driving, and its (corrected) features.

    Parameters
    ----------
    world_map
        The line map.
    poses_true
        ``(m, 3)`` the stops' true poses, world frame.
    odometry
        The ``m − 1`` measured increments between the stops.
    stop
        Which stop's sweep.
    path
        ``speed_mps``, ``sweep_s`` and ``deskew``.
    config
        Sonar settings.
    rng
        The sonar stream.
    robot
        The odometry model: the true wheelbase the robot turns with, the nominal one the
        correction integrates with.
    """
    from graphloc.sensing.features import extract_features

    m = poses_true.shape[0]
    times = ping_times(config.n_bearings, path.sweep_s)
    pose = poses_true[stop]
    true_before = true_drive(poses_true, stop - 1, robot) if stop > 0 else None
    true_after = true_drive(poses_true, stop, robot) if stop + 1 < m else None
    pings = _compose(pose, sweep_motion(true_before, true_after, times, path.speed_mps))
    scan = simulate_moving_scan(world_map, pings, config.n_bearings // 2, config, rng)
    scan = Scan(
        scan.bearings_rad,
        scan.range_m,
        scan.amplitude,
        scan.source_kind,
        scan.source_index,
        time_s=times,
    )
    if not path.deskew:
        return scan, tuple(extract_features(scan, config).features)
    before = odometry[stop - 1] if stop > 0 else None
    after = odometry[stop] if stop + 1 < m else None
    return scan, correct_sweep(
        scan, config, times, before, after, path.speed_mps, robot.wheelbase_m
    )
