r"""Sweeping while moving: each ping at its own pose, and the features corrected for it.

With ``[path] continuous = true`` the robot does not stop for a sweep: it drives at
``speed_mps`` while the sonar steps through its ``n`` bearings in ``sweep_s``. Ping ``k``
(bearing ``b_k = 2πk / n``) is taken at

    t_k = (k + ½) · sweep_s / n − sweep_s / 2,

seconds from the sweep's middle (``t = 0``), which is the stop of the stop-and-go plan: the
step's pose, odometry and ground truth stay those of the stops, and every feature is
expressed at the middle, as lidar odometry deskews a scan to one instant.

**Motion within a sweep.** Around stop ``i`` the robot moves along the increments to its
neighbours at constant twist: with ``Δ₊ = x_i⁻¹ x_{i+1}`` (after the middle) and
``Δ₋ = x_i⁻¹ x_{i−1}`` (before it), the ping's pose in the middle's frame is

    δ(t) = Exp(f · Log(Δ±)),   f = min(speed · |t| / |Δ±|_xy, 1),

(``|Δ|_xy`` the increment's length; the robot stands where there is no neighbour or the
increment has no length). The true pings use the true increments; the correction uses the
odometry's, which is the odometry interpolated at the ping's time.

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
covariance ``R C Rᵀ``. The odometry's own error over half a sweep is left out of the
covariances (a few millimetres at the defaults).

**Simulation.** The reflectors are those visible from the middle pose; each keeps its
per-sweep apparent error (``δφ, δr``, the ``ln C_r`` jitter, as at a stop) while its
range and direction are recomputed from every ping's pose, over all bearings.
"""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from factors import wrap_angle
from graphloc.config import PathConfig, SonarConfig
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement
from graphloc.sensing.scan import SOURCE_CORNER, SOURCE_WALL, Scan
from graphloc.sensing.sonar import (
    _Echoes,
    _keep_nearest,
    _lose_and_add_spurious,
    _reflectors,
)

__all__ = [
    "deskew_features",
    "ping_times",
    "sense_while_moving",
    "simulate_moving_scan",
    "sweep_motion",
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


def sweep_motion(
    delta_before: np.ndarray | None,
    delta_after: np.ndarray | None,
    times_s: np.ndarray,
    speed_mps: float,
) -> np.ndarray:
    """Each ping's pose in the frame of the sweep's middle (see the module notes).

    Parameters
    ----------
    delta_before
        ``x_i⁻¹ x_{i−1}``: the previous stop in the middle's frame, or ``None``.
    delta_after
        ``x_i⁻¹ x_{i+1}``: the next stop in the middle's frame, or ``None``.
    times_s
        ``(n,)`` ping times from the middle, seconds.
    speed_mps
        Driving speed, m/s.

    Returns
    -------
    numpy.ndarray
        ``(n, 3)`` ``[dx_m, dy_m, dθ_rad]``.
    """
    out = np.zeros((times_s.shape[0], 3))
    for delta, mask in ((delta_before, times_s < 0), (delta_after, times_s > 0)):
        if delta is None or not mask.any():
            continue
        length = math.hypot(float(delta[0]), float(delta[1]))
        if length < 1e-9:
            continue
        f = np.minimum(speed_mps * np.abs(times_s[mask]) / length, 1.0)
        out[mask] = _exp(f[:, None] * _log(delta)[None, :])
    return out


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


def deskew_features(
    features: tuple[Feature, ...], motion: np.ndarray, bearing_step_rad: float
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
    """
    n = motion.shape[0]
    out = []
    for f in features:
        dx, dy, dth = motion[round(f.bearing_rad / bearing_step_rad) % n]
        c, s = math.cos(dth), math.sin(dth)
        if f.kind == FeatureKind.WALL:
            alpha = float(f.z[0]) + dth
            rho = float(f.z[1]) + dx * math.cos(alpha) + dy * math.sin(alpha)
            if rho < 0:
                alpha, rho = alpha + math.pi, -rho
            z, cov = np.array([wrap_angle(alpha), rho]), f.covariance
        else:
            rot = np.array([[c, -s], [s, c]])
            z = rot @ np.asarray(f.z, dtype=float) + np.array([dx, dy])
            cov = rot @ f.covariance @ rot.T
        out.append(
            Feature(
                kind=f.kind,
                z=z,
                covariance=cov,
                bearing_rad=wrap_angle(f.bearing_rad + dth),
                range_m=f.range_m,
                amplitude=f.amplitude,
                n_reflections=f.n_reflections,
                true_kind=f.true_kind,
            )
        )
    return tuple(out)


def sense_while_moving(
    world_map: Any,
    poses_true: np.ndarray,
    odometry: list[OdometryIncrement],
    stop: int,
    path: PathConfig,
    config: SonarConfig,
    rng: np.random.Generator,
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
    """
    from graphloc.sensing.features import extract_features

    def between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
        c, s = math.cos(a[2]), math.sin(a[2])
        d = b[:2] - a[:2]
        return np.array([c * d[0] + s * d[1], -s * d[0] + c * d[1], wrap_angle(b[2] - a[2])])

    def inverse(d: np.ndarray) -> np.ndarray:
        c, s = math.cos(d[2]), math.sin(d[2])
        return np.array([-(c * d[0] + s * d[1]), s * d[0] - c * d[1], -d[2]])

    m = poses_true.shape[0]
    times = ping_times(config.n_bearings, path.sweep_s)
    pose = poses_true[stop]
    true_before = between(pose, poses_true[stop - 1]) if stop > 0 else None
    true_after = between(pose, poses_true[stop + 1]) if stop + 1 < m else None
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
    odo_before = inverse(odometry[stop - 1].delta) if stop > 0 else None
    odo_after = odometry[stop].delta if stop + 1 < m else None
    motion = sweep_motion(odo_before, odo_after, times, path.speed_mps)
    features = tuple(extract_features(scan, config, ping_poses=motion).features)
    return scan, deskew_features(features, motion, config.bearing_step_rad)
