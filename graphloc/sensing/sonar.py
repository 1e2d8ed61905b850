r"""Rotary ultrasonic sonar: the raw 360° sweep of echoes, simulated against a line map.

The sensor sits at the robot's origin ({S} = {R}) and steps its transducer pair through
``n_bearings`` bearings ``b_k = 2πk / n`` (200 steps of 1.8°). At each bearing it emits a
train of pulses and keeps the *nearest* echo whose amplitude passes the receiver's
detection threshold: range by time of flight, amplitude by the source paper's eq. 6,

.. math::

    A = A_0 \, C_r^N \, \frac{e^{-2 α_1 r}}{2 r} \, e^{-(4θ/θ_0)^2},

θ the angle between the beam axis and the reflector's direction, ``N = 1`` for a wall,
``N = 2`` for a concave corner.

Reflectors. A wall returns a *specular* echo only from the foot of the perpendicular from
the sensor, so it is a reflector when that foot lies on the segment; its direction is the
wall's normal seen from the sensor, its range the perpendicular distance. A concave corner
(two walls meeting with the sensor inside their interior angle) returns the double
reflection from its apex, at the corner's distance, with ``C_r^N = C_{r,i} C_{r,j}``, the
product of its two walls' coefficients (one bounce on each). A reflector whose line of
sight crosses another wall is occluded and returns nothing.

Errors. Once per sweep and per reflector the apparent direction is rotated by
``δφ ~ N(0, σφ)`` and the apparent range shifted by ``δr ~ N(0, σr)`` (surface
irregularity, sound-speed changes, stepper backlash); beam angles, ranges and amplitudes
are computed from that apparent geometry, so a feature extracted from the sweep carries
errors with exactly the standard deviations ``σφ, σr`` of the paper's eq. 11. On top:
per-bearing time-of-flight noise, amplitude noise of a single pulse reduced by
``√n_pulses`` (the receiver averages the pulse train), a per-sweep jitter of ``ln C_r``,
lost echoes and spurious echoes at configurable rates. The jitter of ``ln C_r`` is drawn
per bounce (a corner's ``ln C_r^2`` varies by ``√2`` times a wall's).

Error physics that is not the estimators' model (``[sonar]`` options, off by default):
a persistent range error per wall (a fixed offset plus an AR(1) over stops, drawn by
:class:`graphloc.sensing.simulation.SurfaceErrors` and passed in per stop); an
incidence-dependent range bias, an echo at beam angle θ off the reflector's direction
reading ``b (4θ/θ0)²`` long (a weaker echo crosses the threshold later, so a feature's
range, averaged over its region, is biased more the wider, i.e. stronger, its echo); and
Student-t ``δφ, δr`` with ν degrees of freedom scaled by ``√((ν − 2)/ν)`` (same σ).

Everything is vectorised over reflectors × bearings; each reflector's echo is computed
only over the bearings where the strongest reflector's clean echo reaches a tenth of the
threshold (the beam pattern makes it vanish beyond), so detections of pure receiver noise
far outside every beam are left to the spurious-echo rate.

The sweep it returns, :class:`~graphloc.sensing.scan.Scan` with its ``SOURCE_*`` truth codes, is
:mod:`graphloc.sensing.scan`.
"""

from __future__ import annotations

import contextlib
import math
import weakref
from dataclasses import dataclass
from typing import Any, NamedTuple

import numpy as np

from graphloc.config import SonarConfig
from graphloc.sensing.scan import SOURCE_CORNER, SOURCE_NONE, SOURCE_SPURIOUS, SOURCE_WALL, Scan

__all__ = ["simulate_scan"]

_TWO_PI = 2.0 * math.pi
# Largest amplitude of a spurious echo, in multiples of the detection threshold.
_SPURIOUS_MAX_GAIN = 20.0


def _reflectivity(world_map: Any, config: SonarConfig) -> np.ndarray:
    """Per-wall Cr, the configured default where the map gives none (NaN or missing)."""
    cr = getattr(world_map, "reflectivity", None)
    n = world_map.starts.shape[0]
    if cr is None:
        return np.full(n, config.reflectivity)
    cr = np.asarray(cr, dtype=float)
    return np.where(np.isfinite(cr) & (cr > 0), cr, config.reflectivity)


def _occluded(
    origin: np.ndarray,
    targets: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    own: np.ndarray,
) -> np.ndarray:
    """Whether each sight line origin → target crosses a wall (other than its own).

    Parameters
    ----------
    origin
        ``(2,)`` sensor position, world frame.
    targets
        ``(k, 2)`` reflection points.
    starts, ends
        ``(n, 2)`` wall segments.
    own
        ``(k, n)`` bool, the walls a target belongs to (never occlude it).

    Returns
    -------
    numpy.ndarray
        ``(k,)`` bool.
    """
    dx = (targets[:, 0] - origin[0])[:, None]  # (k, 1) sight lines, t in [0, 1]
    dy = (targets[:, 1] - origin[1])[:, None]
    ex, ey = ends[:, 0] - starts[:, 0], ends[:, 1] - starts[:, 1]  # (n,) walls, u in [0, 1]
    wx, wy = starts[:, 0] - origin[0], starts[:, 1] - origin[1]
    denom = dx * ey - dy * ex  # d × e, (k, n)
    parallel = np.abs(denom) < 1e-12
    denom = np.where(parallel, 1.0, denom)  # parallel sight lines never cross a wall
    t = (wx * ey - wy * ex) / denom  # (w × e) / (d × e)
    u = (wx * dy - wy * dx) / denom  # (w × d) / (d × e)
    # Strictly before the target (a wall ending at a corner does not hide the corner).
    hit = (t > 1e-9) & (t < 1.0 - 1e-6) & (u >= -1e-9) & (u <= 1.0 + 1e-9) & ~(own | parallel)
    return hit.any(axis=1)


@dataclass(frozen=True)
class _Geometry:
    """Per-map constants of the sweep geometry (computed once per map)."""

    starts: np.ndarray
    ends: np.ndarray
    lines: np.ndarray
    normals: np.ndarray
    edges: np.ndarray
    inv_len2: np.ndarray
    corner_points: np.ndarray
    corner_walls: np.ndarray
    corner_concave: np.ndarray
    corner_dirs: np.ndarray
    corner_cross: np.ndarray
    midpoints: np.ndarray
    half_length: np.ndarray
    log_cr: dict[float, np.ndarray]  # ln Cr per wall, by the configured default Cr


_GEOMETRY: weakref.WeakKeyDictionary[Any, _Geometry] = weakref.WeakKeyDictionary()


def _geometry(world_map: Any) -> _Geometry:
    """The map's sweep constants, cached on the (immutable) map object."""
    try:
        return _GEOMETRY[world_map]
    except (KeyError, TypeError):
        pass
    starts = np.asarray(world_map.starts, dtype=float)
    ends = np.asarray(world_map.ends, dtype=float)
    lines = np.asarray(world_map.lines, dtype=float)
    edges = ends - starts
    points = np.asarray(getattr(world_map, "corner_points", np.zeros((0, 2))), dtype=float)
    points = points.reshape(-1, 2)
    cw = np.asarray(getattr(world_map, "corner_walls", np.zeros((0, 2))), dtype=int)
    cw = cw.reshape(-1, 2)
    concave = np.asarray(getattr(world_map, "corner_concave", np.zeros(0)), dtype=bool)
    dirs = np.stack([_far_end_dirs(starts, ends, points, cw[:, j]) for j in (0, 1)], axis=1)
    geo = _Geometry(
        starts=starts,
        ends=ends,
        lines=lines,
        normals=np.column_stack((np.cos(lines[:, 0]), np.sin(lines[:, 0]))),
        edges=edges,
        inv_len2=1.0 / np.einsum("ij,ij->i", edges, edges),
        corner_points=points,
        corner_walls=cw,
        corner_concave=concave,
        corner_dirs=dirs,
        corner_cross=dirs[:, 0, 0] * dirs[:, 1, 1] - dirs[:, 0, 1] * dirs[:, 1, 0],
        midpoints=0.5 * (starts + ends),
        half_length=0.5 * np.hypot(edges[:, 0], edges[:, 1]),
        log_cr={},
    )
    with contextlib.suppress(TypeError):  # not weak-referenceable: recompute each time
        _GEOMETRY[world_map] = geo
    return geo


def _far_end_dirs(
    starts: np.ndarray, ends: np.ndarray, points: np.ndarray, walls: np.ndarray
) -> np.ndarray:
    """Unit vectors from each corner point towards the far end of one of its walls."""
    a, b = starts[walls], ends[walls]
    closer_a = np.sum((a - points) ** 2, axis=1) < np.sum((b - points) ** 2, axis=1)
    v = np.where(closer_a[:, None], b, a) - points
    return v / np.hypot(v[:, 0], v[:, 1])[:, None]


def _log_reflectivity(world_map: Any, geo: _Geometry, config: SonarConfig) -> np.ndarray:
    """``ln C_r`` of every wall, cached on the map's geometry by the default ``C_r``."""
    log_cr = geo.log_cr.get(config.reflectivity)
    if log_cr is None:
        log_cr = geo.log_cr.setdefault(
            config.reflectivity, np.log(_reflectivity(world_map, config))
        )
    return log_cr


def _wall_reflectors(
    geo: _Geometry, position: np.ndarray, reach: float
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The walls whose perpendicular foot from ``position`` lies on the segment.

    Parameters
    ----------
    geo
        The map's sweep constants.
    position
        ``(2,)`` sensor position, world frame, metres.
    reach
        Farthest reflector considered, metres.

    Returns
    -------
    w_idx, w_dir, dist, foot
        Indices of the reflecting walls and their world direction from the sensor
        (radians); ``(n_walls,)`` distance to every wall's line and ``(n_walls, 2)`` the
        perpendicular feet (metres, world frame).
    """
    lines = geo.lines
    s = lines[:, 1] - (position @ geo.normals.T)  # signed distance to each line
    foot = position + s[:, None] * geo.normals
    rel_foot = foot - geo.starts
    t = (rel_foot[:, 0] * geo.edges[:, 0] + rel_foot[:, 1] * geo.edges[:, 1]) * geo.inv_len2
    dist = np.abs(s)
    on_segment = (t >= 0.0) & (t <= 1.0)
    wall_ok = on_segment & (dist > 1e-6) & (dist <= reach)
    w_idx = np.flatnonzero(wall_ok)
    w_dir = np.where(s[w_idx] > 0, lines[w_idx, 0], lines[w_idx, 0] + math.pi)
    return w_idx, w_dir, dist, foot


def _corner_reflectors(
    geo: _Geometry, position: np.ndarray, reach: float, log_cr: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """The concave corners within reach with the sensor inside their interior angle.

    Parameters
    ----------
    geo
        The map's sweep constants.
    position
        ``(2,)`` sensor position, world frame, metres.
    reach
        Farthest reflector considered, metres.
    log_cr
        ``(n_walls,)`` ``ln C_r`` of every wall.

    Returns
    -------
    c_idx, c_dir, c_log, cdist, cw
        Indices of the reflecting corners, their world direction from the sensor
        (radians) and ``ln C_r^2``; every corner's distance (metres) and ``(m, 2)`` walls.
    """
    points = geo.corner_points
    if not points.shape[0]:
        empty = np.zeros(0)
        return np.zeros(0, dtype=int), empty, empty, empty, np.zeros((0, 2), dtype=int)
    cw = geo.corner_walls
    u, v = geo.corner_dirs[:, 0], geo.corner_dirs[:, 1]
    wv = position - points
    cuv = geo.corner_cross
    cuw = u[:, 0] * wv[:, 1] - u[:, 1] * wv[:, 0]
    cwv = wv[:, 0] * v[:, 1] - wv[:, 1] * v[:, 0]
    inside = (cuw * cuv > 0) & (cwv * cuv > 0)
    cdist = np.hypot(wv[:, 0], wv[:, 1])
    corner_ok = geo.corner_concave & inside & (cdist <= reach) & (cdist > 1e-6)
    c_idx = np.flatnonzero(corner_ok)
    c_dir = np.arctan2(-wv[c_idx, 1], -wv[c_idx, 0])
    c_log = log_cr[cw[c_idx, 0]] + log_cr[cw[c_idx, 1]]
    return c_idx, c_dir, c_log, cdist, cw


def _visible(
    geo: _Geometry,
    position: np.ndarray,
    reach: float,
    targets: np.ndarray,
    w_idx: np.ndarray,
    c_idx: np.ndarray,
    cw: np.ndarray,
) -> np.ndarray:
    """Which reflection points (walls first, then corners) no nearby wall hides.

    Parameters
    ----------
    geo
        The map's sweep constants.
    position
        ``(2,)`` sensor position, world frame, metres.
    reach
        Farthest reflector considered, metres.
    targets
        ``(k, 2)`` the reflection points, world frame.
    w_idx, c_idx
        The reflecting walls and corners (``targets`` in that order).
    cw
        ``(m, 2)`` the walls of every corner.

    Returns
    -------
    numpy.ndarray
        ``(k,)`` bool.
    """
    # Only walls near the sensor can occlude anything within reach.
    mid = geo.midpoints - position
    near = np.flatnonzero(np.hypot(mid[:, 0], mid[:, 1]) <= reach + geo.half_length)
    k_w = w_idx.shape[0]
    own = np.zeros((targets.shape[0], geo.starts.shape[0]), dtype=bool)
    own[np.arange(k_w), w_idx] = True
    if c_idx.shape[0]:
        rows = np.arange(k_w, k_w + c_idx.shape[0])
        own[rows, cw[c_idx, 0]] = True
        own[rows, cw[c_idx, 1]] = True
    return ~_occluded(position, targets, geo.starts[near], geo.ends[near], own[:, near])


def _reflectors(
    world_map: Any, position: np.ndarray, config: SonarConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Visible specular reflectors from ``position``.

    Returns
    -------
    direction_rad, range_m, log_cr_n, kind, index : numpy.ndarray
        ``(k,)`` each: world direction from the sensor, distance, ``ln C_r^N``, source
        kind (1 wall, 2 corner) and map index of every unoccluded reflector within range.
    """
    geo = _geometry(world_map)
    log_cr = _log_reflectivity(world_map, geo, config)
    reach = config.max_range_m + 5.0 * config.sigma_range_m
    w_idx, w_dir, dist, foot = _wall_reflectors(geo, position, reach)
    c_idx, c_dir, c_log, cdist, cw = _corner_reflectors(geo, position, reach, log_cr)
    points = geo.corner_points
    targets = np.concatenate((foot[w_idx], points[c_idx])) if points.shape[0] else foot[w_idx]
    visible = _visible(geo, position, reach, targets, w_idx, c_idx, cw)
    direction = np.concatenate((w_dir, c_dir))[visible]
    range_m = np.concatenate((dist[w_idx], cdist[c_idx]))[visible]
    log_cr_n = np.concatenate((log_cr[w_idx], c_log))[visible]
    kind = np.concatenate(
        (
            np.full(w_idx.shape[0], SOURCE_WALL, dtype=np.int8),
            np.full(c_idx.shape[0], SOURCE_CORNER, dtype=np.int8),
        )
    )[visible]
    index = np.concatenate((w_idx, c_idx)).astype(np.int32)[visible]
    return direction, range_m, log_cr_n, kind, index


def _standard_errors(k: int, config: SonarConfig, rng: np.random.Generator) -> np.ndarray:
    """``k`` unit-variance draws: normal, or Student-t with ``heavy_tail_dof`` scaled to unit."""
    nu = config.heavy_tail_dof
    if nu == 0.0:
        return rng.standard_normal(k)
    return rng.standard_t(nu, k) * math.sqrt((nu - 2.0) / nu)


def _apparent_reflectors(
    direction: np.ndarray,
    dist: np.ndarray,
    log_cr_n: np.ndarray,
    kind: np.ndarray,
    index: np.ndarray,
    config: SonarConfig,
    rng: np.random.Generator,
    wall_offset_m: np.ndarray | None = None,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Draw each reflector's per-sweep apparent geometry; keep those in the sensor's range.

    Parameters
    ----------
    direction, dist, log_cr_n, kind, index
        ``(k,)`` each, as :func:`_reflectors` returns them (radians, metres).
    config
        ``σφ, σr``, the ``ln C_r`` jitter and the range limits.
    rng
        The run's generator: ``k`` normals (Student-t with heavy tails) for the direction,
        ``k`` for the range, then ``k`` normals for ``ln C_r`` when it jitters.
    wall_offset_m
        ``(n_walls,)`` the walls' persistent range errors at this stop (metres), or ``None``.

    Returns
    -------
    direction, dist, log_cr_n, kind, index
        The apparent reflectors within ``[min_range_m, max_range_m]``.
    """
    k = dist.shape[0]
    direction = direction + config.sigma_bearing_rad * _standard_errors(k, config, rng)
    dist = dist + config.sigma_range_m * _standard_errors(k, config, rng)
    if wall_offset_m is not None:
        walls = kind == SOURCE_WALL
        dist[walls] += wall_offset_m[index[walls]]
    if config.reflectivity_jitter > 0.0:
        # One independent spot per bounce: a corner's ln Cr² varies with √2 σ.
        n_bounces = kind.astype(float)  # 1 wall, 2 corner
        log_cr_n = log_cr_n + config.reflectivity_jitter * np.sqrt(n_bounces) * (
            rng.standard_normal(k)
        )
    in_range = (dist >= config.min_range_m) & (dist <= config.max_range_m)
    return (
        direction[in_range],
        dist[in_range],
        log_cr_n[in_range],
        kind[in_range],
        index[in_range],
    )


class _Echoes(NamedTuple):
    """The receiver's output per bearing, filled in place phase by phase."""

    range_m: np.ndarray
    amplitude: np.ndarray
    source_kind: np.ndarray
    source_index: np.ndarray


def _window_half_width(peak: np.ndarray, gain: float, config: SonarConfig) -> int:
    """Bearings each side of a reflector's centre where any echo can be detected.

    Only the bearings where the strongest reflector's clean echo (+5σ) is above a tenth
    of the threshold are computed (the pattern falls as ``exp(−(4θ/θ0)²)``); detections of
    pure receiver noise further out belong to the spurious rate.
    """
    n = config.n_bearings
    floor = max(
        config.detection_threshold - 5.0 * config.amplitude_noise_abs_mean,
        0.1 * config.detection_threshold,
    )
    top = float(peak.max()) * (1.0 + 5.0 * config.amplitude_noise_rel_mean)
    half = 1
    if top > floor:
        half = math.ceil(math.sqrt(math.log(top / floor) / gain) / config.bearing_step_rad) + 1
    return min(half, (n - 1) // 2)


def _pulse_echoes(
    rel: np.ndarray,
    dist: np.ndarray,
    log_cr_n: np.ndarray,
    config: SonarConfig,
    rng: np.random.Generator,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Each reflector's noisy echo over the bearings of its window (eq. 6).

    Parameters
    ----------
    rel
        ``(k,)`` reflector directions in the sensor frame, radians.
    dist, log_cr_n
        ``(k,)`` apparent ranges (metres) and ``ln C_r^N``.
    config
        Beam, amplitude and time-of-flight noise settings.
    rng
        The run's generator: ``(3, k, w)`` standard normals.

    Returns
    -------
    cols, amp, ranges
        ``(k, w)`` each: bearing index (distinct within a row), amplitude and range.
    """
    n = config.n_bearings
    step = config.bearing_step_rad
    gain = (4.0 / config.beam_width_rad) ** 2
    peak = config.a0 * np.exp(log_cr_n - 2.0 * config.attenuation_per_m * dist) / (2 * dist)
    half = _window_half_width(peak, gain, config)
    offsets = np.arange(-half, half + 1)
    centre = (rel / step).round().astype(np.int64)
    cols = (centre[:, None] + offsets[None, :]) % n  # (k, w), distinct within a row
    theta = (centre[:, None] + offsets[None, :]) * step - rel[:, None]
    theta = theta - _TWO_PI * (theta / _TWO_PI).round()
    amp = peak[:, None] * np.exp(-gain * theta * theta)
    noise = rng.standard_normal((3, *amp.shape))
    amp = amp * (1.0 + config.amplitude_noise_rel_mean * noise[0]) + (
        config.amplitude_noise_abs_mean * noise[1]
    )
    ranges = dist[:, None] + config.range_noise_m * noise[2]
    if config.incidence_bias_m > 0.0:
        ranges = ranges + config.incidence_bias_m * gain * theta * theta
    return cols, amp, ranges


def _keep_nearest(
    echoes: _Echoes,
    cols: np.ndarray,
    amp: np.ndarray,
    ranges: np.ndarray,
    kind: np.ndarray,
    index: np.ndarray,
    threshold: float,
) -> None:
    """Keep, bearing by bearing, the nearest echo above ``threshold`` (into ``echoes``).

    Parameters
    ----------
    echoes
        The sweep's outputs, written where an echo is detected.
    cols, amp, ranges
        ``(k, w)`` each, as :func:`_pulse_echoes` returns them.
    kind, index
        ``(k,)`` each reflector's source kind and map index.
    threshold
        The receiver's detection threshold.
    """
    k, n = cols.shape[0], echoes.range_m.shape[0]
    rows = np.arange(k)[:, None]  # broadcasts against cols in the indexing
    candidate = np.full((k, n), np.inf)
    candidate[rows, cols] = np.where(amp >= threshold, ranges, np.inf)
    amp_dense = np.zeros((k, n))
    amp_dense[rows, cols] = amp
    best = candidate.argmin(axis=0)  # the method: NumPy's wrapper costs more than the work
    all_cols = np.arange(n)
    best_range = candidate[best, all_cols]
    hit = np.isfinite(best_range)
    echoes.range_m[hit] = best_range[hit]
    echoes.amplitude[hit] = amp_dense[best, all_cols][hit]
    echoes.source_kind[hit] = kind[best[hit]]
    echoes.source_index[hit] = index[best[hit]]


def _lose_and_add_spurious(echoes: _Echoes, config: SonarConfig, rng: np.random.Generator) -> None:
    """Lose echoes at ``miss_rate`` and add spurious ones at ``spurious_rate`` (in place).

    Parameters
    ----------
    echoes
        The sweep's outputs.
    config
        The rates, the range limits and the detection threshold.
    rng
        The run's generator: ``(3, n)`` uniforms, then one per spurious echo that wins.
    """
    u = rng.random((3, echoes.range_m.shape[0]))
    lost = u[0] < config.miss_rate
    echoes.range_m[lost] = np.nan
    echoes.amplitude[lost] = 0.0
    echoes.source_kind[lost] = SOURCE_NONE
    echoes.source_index[lost] = -1
    spurious = u[1] < config.spurious_rate
    if not spurious.any():
        return
    s_range = config.min_range_m + (config.max_range_m - config.min_range_m) * u[2]
    # A spurious echo wins where it is nearer than the real one (or there is none).
    wins = spurious & ~(echoes.range_m <= s_range)
    m = int(np.count_nonzero(wins))
    echoes.range_m[wins] = s_range[wins]
    echoes.amplitude[wins] = config.detection_threshold * np.exp(
        math.log(_SPURIOUS_MAX_GAIN) * rng.random(m)
    )
    echoes.source_kind[wins] = SOURCE_SPURIOUS
    echoes.source_index[wins] = -1


def simulate_scan(
    world_map: Any,
    pose_world: np.ndarray,
    config: SonarConfig,
    rng: np.random.Generator,
    wall_offset_m: np.ndarray | None = None,
) -> Scan:
    """Simulate one 360° sweep from a robot pose.

    Parameters
    ----------
    world_map
        A ``graphloc.world.linemap.LineMap`` (uses ``starts``, ``ends``, ``lines``,
        ``reflectivity``, ``corner_points``, ``corner_concave``, ``corner_walls``).
    pose_world
        ``(3,)`` robot pose ``[x_m, y_m, theta_rad]`` in the world frame.
    config
        Sonar settings.
    rng
        The run's random generator (advanced by this call).
    wall_offset_m
        ``(n_walls,)`` persistent range errors of the walls at this stop, metres
        (:meth:`graphloc.sensing.simulation.SurfaceErrors.next_stop`); ``None``: none.

    Returns
    -------
    Scan
        The sweep, with ground truth of each echo's source.
    """
    x, y, heading = (float(v) for v in pose_world)
    position = np.array([x, y])
    n = config.n_bearings
    bearings = np.arange(n) * config.bearing_step_rad
    direction, dist, log_cr_n, kind, index = _apparent_reflectors(
        *_reflectors(world_map, position, config), config, rng, wall_offset_m
    )
    echoes = _Echoes(
        np.full(n, np.nan), np.zeros(n), np.zeros(n, dtype=np.int8), np.full(n, -1, dtype=np.int32)
    )
    if dist.shape[0]:
        # Reflector directions in the sensor frame.
        cols, amp, ranges = _pulse_echoes(direction - heading, dist, log_cr_n, config, rng)
        _keep_nearest(echoes, cols, amp, ranges, kind, index, config.detection_threshold)
    _lose_and_add_spurious(echoes, config, rng)
    return Scan(bearings, *echoes)
