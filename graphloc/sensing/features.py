r"""Feature extraction from a sonar sweep: regions of constant depth → walls and corners.

1. **Echoes.** A bearing has an echo when its range is finite and > 0 and its amplitude
   finite and > 0; ``range NaN`` with amplitude 0 (or NaN) is "no echo". Anything else
   (infinite, zero or negative range, a NaN range with an amplitude, a bad amplitude) is a
   *bad echo*: skipped and counted.
2. **Regions.** Consecutive echoes (circularly: a region may wrap through 0°) whose ranges
   differ by less than ``range_tolerance_m`` form a region of constant depth; up to
   ``max_gap_bearings`` bearings without an echo may lie between two of them. A single
   echo inconsistent with both neighbours while they agree with each other (a spurious
   echo inside a region) is dropped first. A region is split where its amplitude dips
   below both its maxima on either side by ``valley_ratio`` (two reflectors at about the
   same range side by side, a wall and a door recess's corner). Regions with fewer than
   ``min_group_bearings`` echoes are dropped, and so are regions whose strongest echo is
   their first or last (the rest of the echo hidden behind a nearer one: the true peak,
   hence the bearing, is unknown).
3. **Peak.** The region's strongest echo; its bearing is refined below the step by fitting
   ``ln A`` over the ``peak_fit_half_width`` bearings each side with a parabola of the
   beam's curvature ``k = (4/θ0)²`` (eq. 6 makes ``ln A`` exactly quadratic in θ). With
   ``Δ`` the bearing offset from the peak sample and ``δ`` that of the true peak,
   ``ln A + kΔ² = (c − kδ²) + 2kδ Δ`` is linear in ``Δ``: a weighted least-squares line
   (weights ``1/var(ln A)`` from the amplitude noise model) gives ``δ`` and the peak
   log-amplitude ``c = a + s²/(4k)`` with its first-order variance, which the profile
   classifier uses. The bearing shift is clipped to three steps (a poor fit, not
   information); the extraction's own bearing error is ~0.04° (noise-free geometry,
   default amplitude noise), far below σφ.
4. **Features.** Bearing ``φ = b_peak + δ``, range the mean over the fit window. A wall
   gives ``z = [φ, r]`` with ``R = diag(σφ², σr²)`` (paper eq. 11); a corner gives
   ``z = r [cos φ, sin φ]`` with ``G R Gᵀ``, ``G = ∂z/∂[φ, r]``. The class comes from the
   classifier named by ``config.classifier`` (``graphloc.sensing.classify``); both classifiers'
   statistics are kept on the :class:`Extraction` for comparison.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np

from factors import corner_covariances_from_polar, wrap_angle
from graphloc.config import SonarConfig
from graphloc.measurements import Feature, FeatureKind
from graphloc.sensing.classify import (
    eq7_is_corner,
    eq7_reflections,
    profile_is_corner,
    profile_log_likelihood_ratio,
)
from graphloc.sensing.peak_fit import fit_vertex, weighted_rss
from graphloc.sensing.scan import SOURCE_CORNER, SOURCE_WALL, Scan

__all__ = ["Extraction", "extract_features"]


@dataclass(frozen=True)
class Extraction:
    """The features of one sweep and what the extractor saw on the way.

    Attributes
    ----------
    features
        Extracted features, in order of bearing.
    n_bad_echoes
        Bearings with a corrupt echo (skipped).
    n_echoes
        Bearings with a usable echo.
    n_dropped_regions
        Regions of constant depth too small to make a feature (isolated echoes).
    eq7_n
        ``(k,)`` the paper's eq. 7 ``N`` at each feature's peak sample.
    profile_llr
        ``(k,)`` the profile classifier's log-likelihood ratio, corner vs wall.
    region_size
        ``(k,)`` number of echoes in each feature's region.
    """

    features: tuple[Feature, ...]
    n_bad_echoes: int
    n_echoes: int = 0
    n_dropped_regions: int = 0
    eq7_n: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    profile_llr: np.ndarray = field(default_factory=lambda: np.zeros(0), repr=False)
    region_size: np.ndarray = field(default_factory=lambda: np.zeros(0, dtype=int), repr=False)


def _next(a: np.ndarray) -> np.ndarray:
    """Circular successor of each element (``np.roll(a, -1)`` without its overhead)."""
    return np.concatenate((a[1:], a[:1]))


def _prev(a: np.ndarray) -> np.ndarray:
    """Circular predecessor of each element (``np.roll(a, 1)``)."""
    return np.concatenate((a[-1:], a[:-1]))


def _rotate(a: np.ndarray, shift: int) -> np.ndarray:
    """``np.roll(a, -shift)``: element ``shift`` first."""
    return np.concatenate((a[shift:], a[:shift]))


def _usable_echoes(r_all: np.ndarray, a_all: np.ndarray) -> tuple[np.ndarray, int]:
    """The bearings with a usable echo, and how many held a bad one (step 1).

    Parameters
    ----------
    r_all, a_all
        ``(n,)`` range (metres) and amplitude of every bearing.

    Returns
    -------
    idx, n_bad
        Indices of the usable echoes in bearing order; count of bad echoes.
    """
    n = r_all.shape[0]
    # Comparisons with NaN are False without a warning; no errstate needed.
    valid = np.isfinite(r_all) & (r_all > 0) & np.isfinite(a_all) & (a_all > 0)
    no_echo = np.isnan(r_all) & ~(a_all > 0)
    n_bad = int(n - np.count_nonzero(valid) - np.count_nonzero(no_echo))
    return np.flatnonzero(valid), n_bad


def _drop_lone_echoes(
    idx: np.ndarray, rr: np.ndarray, n: int, config: SonarConfig
) -> tuple[np.ndarray, np.ndarray]:
    """Drop each echo inconsistent with both neighbours while they agree with each other.

    Parameters
    ----------
    idx, rr
        ``(m,)`` bearing index and range (metres) of the usable echoes.
    n
        Bearings per sweep.
    config
        ``range_tolerance_m`` and ``max_gap_bearings``.

    Returns
    -------
    idx, rr
        The echoes kept.
    """
    if idx.shape[0] < 3:
        return idx, rr
    tol = config.range_tolerance_m
    prev_r, next_r = _prev(rr), _next(rr)
    between = (_next(idx) - _prev(idx)) % n - 1  # bearings between neighbours
    lone = (
        (np.abs(rr - prev_r) > tol)
        & (np.abs(rr - next_r) > tol)
        & (np.abs(prev_r - next_r) <= tol)
        & (between - 1 <= config.max_gap_bearings)
    )
    if lone.any():
        return idx[~lone], rr[~lone]
    return idx, rr


def _group_regions(
    idx: np.ndarray, rr: np.ndarray, n: int, config: SonarConfig
) -> tuple[np.ndarray, np.ndarray, np.ndarray, bool]:
    """Group consecutive consistent echoes (circularly) into regions of constant depth.

    Parameters
    ----------
    idx, rr
        ``(m,)`` bearing index and range (metres) of the echoes, in bearing order.
    n
        Bearings per sweep.
    config
        ``range_tolerance_m`` and ``max_gap_bearings``.

    Returns
    -------
    idx, rr
        The echoes, rotated so that the first begins a region.
    starts
        Position of each region's first echo.
    closed
        Whether no break was found: one region all the way round.
    """
    m = idx.shape[0]
    # Circular breaks between consecutive echoes j and j+1.
    step = (_next(idx) - idx) % n
    step[step == 0] = n  # a single echo
    join = (step - 1 <= config.max_gap_bearings) & (
        np.abs(_next(rr) - rr) <= config.range_tolerance_m
    )
    if m == 1:
        join[:] = False
    breaks = np.flatnonzero(~join)
    if not breaks.shape[0]:
        return idx, rr, np.zeros(1, dtype=int), True
    shift = breaks[0] + 1  # start the arrays at the beginning of a region
    idx, rr = _rotate(idx, shift), _rotate(rr, shift)
    join = _rotate(join, shift)
    starts = np.concatenate(([0], np.flatnonzero(~join)[:-1] + 1))
    return idx, rr, starts, False


def _split_at_valleys(
    idx: np.ndarray, rr: np.ndarray, aa: np.ndarray, starts: np.ndarray, valley_ratio: float
) -> tuple[np.ndarray, ...]:
    """Split regions at deep amplitude valleys, dropping the valley echoes.

    Two reflectors at about the same range (a wall and a nearby corner) side by side: a
    sample is a valley when both the region's strongest sample before it and after it
    exceed it by ``valley_ratio``.

    Parameters
    ----------
    idx, rr, aa
        ``(m,)`` bearing index, range (metres) and amplitude of the echoes, by region.
    starts
        Position of each region's first echo.
    valley_ratio
        Depth of a valley, as a ratio of amplitudes (> 1).

    Returns
    -------
    idx, rr, aa, la
        ``(m',)`` each: the echoes kept and their ``ln A``.
    starts, sizes, label
        Each region's first echo and echo count, and each echo's region number.
    """
    m = idx.shape[0]
    sizes = np.diff(np.concatenate((starts, [m])))
    label = np.repeat(np.arange(starts.shape[0]), sizes)
    la = np.log(aa)
    off = 1e3 * label  # |ln A| << 1e3: per-region running maxima with one accumulate
    left = np.maximum.accumulate(la + off) - off
    off_r = 1e3 * (label[-1] - label)
    right = np.maximum.accumulate((la + off_r)[::-1])[::-1] - off_r
    dip = la < np.minimum(left, right) - math.log(valley_ratio)
    if not dip.any():
        return idx, rr, aa, la, starts, sizes, label
    is_start = np.zeros(m, dtype=bool)
    is_start[starts] = True
    is_start |= _prev(dip) & ~dip
    keep = ~dip
    idx, rr, aa, la = idx[keep], rr[keep], aa[keep], la[keep]
    starts = np.flatnonzero(is_start[keep])
    sizes = np.diff(np.concatenate((starts, [idx.shape[0]])))
    label = np.repeat(np.arange(starts.shape[0]), sizes)
    return idx, rr, aa, la, starts, sizes, label


def _region_peaks(
    aa: np.ndarray,
    label: np.ndarray,
    starts: np.ndarray,
    sizes: np.ndarray,
    ring: bool,
    min_group_bearings: int,
) -> tuple[np.ndarray, np.ndarray]:
    """Each region's strongest echo, and which regions make a feature (step 3).

    Parameters
    ----------
    aa, label
        ``(m,)`` amplitude and region number of each echo.
    starts, sizes
        ``(g,)`` position of each region's first echo and its echo count.
    ring
        One region all the way round (it has no edge).
    min_group_bearings
        Smallest region that makes a feature.

    Returns
    -------
    peak_pos, keep
        ``(g,)`` position of each region's peak echo; whether the region is kept.
    """
    # The first of each label after sorting by (label, −amplitude).
    order = np.lexsort((-aa, label))
    peak_pos = order[starts]
    # A peak on the region's edge is a truncated echo (the rest hidden by a nearer one):
    # its true peak, hence its bearing, is unknown.
    edge = ((peak_pos == starts) | (peak_pos == starts + sizes - 1)) & (sizes > 1) & (not ring)
    return peak_pos, (sizes >= min_group_bearings) & ~edge


def _refine_peaks(
    idx: np.ndarray,
    rr: np.ndarray,
    aa: np.ndarray,
    la: np.ndarray,
    label: np.ndarray,
    peak_idx: np.ndarray,
    b_all: np.ndarray,
    n: int,
    config: SonarConfig,
    drift_rad: np.ndarray | None = None,
) -> tuple[np.ndarray, ...]:
    """Refine each region's peak by the parabola fit of ``ln A`` around it (step 3).

    Parameters
    ----------
    idx, rr, aa, la, label
        ``(m,)`` bearing index, range (metres), amplitude, ``ln A`` and region of each echo.
    peak_idx
        ``(g,)`` bearing index of each region's peak echo.
    b_all
        ``(n,)`` bearing of every index, sensor frame, radians.
    n
        Bearings per sweep.
    config
        ``peak_fit_half_width``, the beam width and the amplitude noise model.
    drift_rad
        ``(m,)`` how far the reflector's direction in each echo's ping frame has moved
        from its direction at the peak ping (a sweep taken while moving), radians;
        ``None``: no drift (one pose for the whole sweep).

    Returns
    -------
    bearing, range_m, log_peak, log_peak_var
        ``(g,)`` each: refined bearing (radians, sensor frame), mean range over the
        window (metres), peak log-amplitude and its variance; with ``drift_rad`` also
        the fit's weighted residual sum of squares
        (:func:`~graphloc.sensing.peak_fit.weighted_rss`).
    """
    # Window around each peak, in bearing steps (circular).
    off_steps = (idx - peak_idx[label] + n // 2) % n - n // 2
    win = np.abs(off_steps) <= config.peak_fit_half_width
    lw = label[win]
    delta = wrap_angle(b_all[idx[win]] - b_all[peak_idx[lw]])
    if drift_rad is not None:
        # The beam's angle off the reflector, not off the peak ping's direction to it.
        delta = delta - drift_rad[win]
    a_w = aa[win]
    k2 = (4.0 / config.beam_width_rad) ** 2
    y = la[win] + k2 * delta * delta
    var_ln = config.amplitude_noise_rel_mean**2 + (config.amplitude_noise_abs_mean / a_w) ** 2
    w = 1.0 / (var_ln + 1e-12)
    g = peak_idx.shape[0]
    sums = tuple(
        np.bincount(lw, weights=wx, minlength=g)
        for wx in (w, w * delta, w * delta * delta, w * y, w * delta * y)
    )
    shift_rad, log_peak, log_peak_var = fit_vertex(sums, k2, n)
    range_m = np.bincount(lw, weights=rr[win], minlength=g) / np.bincount(lw, minlength=g)
    bearing = wrap_angle(b_all[peak_idx] + shift_rad)
    if drift_rad is None:
        return bearing, range_m, log_peak, log_peak_var
    return bearing, range_m, log_peak, log_peak_var, weighted_rss(sums, lw, w, y, g)


def _drifts(
    idx: np.ndarray,
    rr: np.ndarray,
    label: np.ndarray,
    peak_idx: np.ndarray,
    b_all: np.ndarray,
    ping_poses: np.ndarray,
) -> tuple[np.ndarray, np.ndarray]:
    """Each echo's reflector drift ``ψ_j − ψ_p`` under the wall and the corner geometry.

    ``ψ_j`` is the reflector's direction in the frame of echo ``j``'s ping, ``p`` the
    region's peak ping. A wall's normal is fixed in the world, so only the heading moves
    it: ``ψ_j − ψ_p = −(dθ_j − dθ_p)``. A corner is a point ``q`` (placed at the peak's
    bearing and range, in the sweep's middle frame) seen from each ping's position.

    Parameters
    ----------
    idx, rr, label
        ``(m,)`` bearing index, range (metres) and region of each echo.
    peak_idx
        ``(g,)`` bearing index of each region's peak echo.
    b_all
        ``(n,)`` bearing of every index, sensor frame, radians.
    ping_poses
        ``(n, 3)`` each ping's pose ``[dx_m, dy_m, dθ_rad]`` in the middle frame.

    Returns
    -------
    wall_rad, corner_rad
        ``(m,)`` each, radians.
    """
    own, peak = ping_poses[idx], ping_poses[peak_idx[label]]
    wall = -(own[:, 2] - peak[:, 2])
    at_peak = idx == peak_idx[label]
    r_peak = np.zeros(peak_idx.shape[0])
    r_peak[label[at_peak]] = rr[at_peak]
    b_p, r_p = b_all[peak_idx[label]], r_peak[label]
    hp = peak[:, 2] + b_p
    qx = peak[:, 0] + r_p * np.cos(hp)
    qy = peak[:, 1] + r_p * np.sin(hp)
    psi = np.arctan2(qy - own[:, 1], qx - own[:, 0]) - own[:, 2]
    corner = wrap_angle(psi - b_p)
    return wall, np.asarray(corner, dtype=float)


def _true_kinds(scan: Scan, peak_idx: np.ndarray) -> np.ndarray:
    """The simulator's source code at each peak bearing (zeros for real data)."""
    source = getattr(scan, "source_kind", None)  # no ground truth in real data
    if source is None:
        return np.zeros(peak_idx.shape[0], dtype=int)
    return np.asarray(source)[peak_idx]


def _make_features(
    kept: np.ndarray,
    corner: np.ndarray,
    bearing: np.ndarray,
    range_m: np.ndarray,
    amplitude: np.ndarray,
    eq7_n: np.ndarray,
    truth_kind: np.ndarray,
    config: SonarConfig,
) -> tuple[Feature, ...]:
    """The kept regions as features with their covariances (step 4).

    Parameters
    ----------
    kept
        Indices of the regions that make a feature, in bearing order.
    corner, bearing, range_m, amplitude, eq7_n, truth_kind
        ``(g,)`` each, per region: classified as a corner; refined bearing (radians,
        sensor frame); range (metres); peak amplitude; eq. 7 ``N``; source code.
    config
        The sensor noise ``σφ, σr``.

    Returns
    -------
    tuple of Feature
        Walls ``[φ, r]`` with ``R``, corners ``r [cos φ, sin φ]`` with ``G R Gᵀ``.
    """
    # Covariances: R for walls, G R Gᵀ for corners (polar → Cartesian, first order).
    R_wall = config.noise_covariance
    C_corner = corner_covariances_from_polar(
        bearing, range_m, config.sigma_bearing_rad, config.sigma_range_m
    )
    # Python floats once per array: indexing NumPy scalars one by one costs more.
    cb, sbn = np.cos(bearing).tolist(), np.sin(bearing).tolist()
    ranges, bearings, amplitudes = range_m.tolist(), bearing.tolist(), amplitude.tolist()
    eq7, is_corner, truth = eq7_n.tolist(), corner.tolist(), truth_kind.tolist()
    features = []
    for i in kept.tolist():
        rng_i, b_i = ranges[i], bearings[i]
        if is_corner[i]:
            z = np.array([rng_i * cb[i], rng_i * sbn[i]])
            cov = C_corner[i].copy()
            kind = FeatureKind.CORNER
        else:
            z = np.array([b_i, rng_i])  # wrap_angle: already the line convention (−π, π]
            cov = R_wall.copy()
            kind = FeatureKind.WALL
        tk = truth[i]
        true_kind = (
            FeatureKind.WALL
            if tk == SOURCE_WALL
            else FeatureKind.CORNER
            if tk == SOURCE_CORNER
            else None
        )
        features.append(
            Feature(
                kind=kind,
                z=z,
                covariance=cov,
                bearing_rad=b_i,
                range_m=rng_i,
                amplitude=amplitudes[i],
                n_reflections=eq7[i],
                true_kind=true_kind,
            )
        )
    return tuple(features)


def extract_features(
    scan: Scan, config: SonarConfig, ping_poses: np.ndarray | None = None
) -> Extraction:
    """Extract wall and corner features from one sweep.

    Parameters
    ----------
    scan
        The sweep (simulated, or real data through :meth:`Scan.from_arrays`, or raw).
    config
        Extraction settings and the sensor noise model (``graphloc.config.SonarConfig``).
    ping_poses
        ``(n, 3)`` each ping's pose ``[dx_m, dy_m, dθ_rad]`` in one frame, for a sweep
        taken while moving: each region's profile is then fitted against the angle
        between the beam and the reflector as it drifts across the pings, once under the
        wall's geometry and once under the corner's, and the classifier compares the two
        fits: their peaks, and how well each geometry explains the profile's shape (half
        the difference of their weighted residual sums of squares, a log-likelihood
        ratio). Each feature stays in the frame of its peak ping. ``None``: one pose.

    Returns
    -------
    Extraction
        Features in the sensor frame with covariances, the count of bad echoes skipped,
        and both classifiers' statistics.
    """
    r_all = np.asarray(scan.range_m, dtype=float)
    a_all = np.asarray(scan.amplitude, dtype=float)
    n = r_all.shape[0]
    idx, n_bad = _usable_echoes(r_all, a_all)
    if idx.shape[0] == 0:
        return Extraction((), n_bad, 0)
    idx, rr = _drop_lone_echoes(idx, r_all[idx], n, config)
    idx, rr, starts, closed = _group_regions(idx, rr, n, config)
    idx, rr, aa, la, starts, sizes, label = _split_at_valleys(
        idx, rr, a_all[idx], starts, config.valley_ratio
    )
    m = idx.shape[0]
    ring = closed and starts.shape[0] == 1
    peak_pos, keep = _region_peaks(aa, label, starts, sizes, ring, config.min_group_bearings)
    n_dropped = int(np.count_nonzero(~keep))
    if not keep.any():
        return Extraction((), n_bad, m, n_dropped)
    peak_idx = idx[peak_pos]
    b_all = np.asarray(scan.bearings_rad, dtype=float)
    fit = (idx, rr, aa, la, label, peak_idx, b_all, n, config)
    if ping_poses is None:
        bearing, range_m, log_peak, log_peak_var = _refine_peaks(*fit)
        corner_fit = None
    else:
        wall_drift, corner_drift = _drifts(idx, rr, label, peak_idx, b_all, ping_poses)
        bearing, range_m, log_peak, log_peak_var, w_rss = _refine_peaks(*fit, wall_drift)
        c_bearing, _, c_peak, c_var, c_rss = _refine_peaks(*fit, corner_drift)
        corner_fit = (c_peak, c_var, 0.5 * (w_rss - c_rss))
    amplitude = a_all[peak_idx]
    eq7_n = eq7_reflections(amplitude, range_m, config)
    llr = profile_log_likelihood_ratio(log_peak, log_peak_var, range_m, config, corner_fit)
    corner = eq7_is_corner(eq7_n) if config.classifier == "eq7" else profile_is_corner(llr)
    if ping_poses is not None:
        bearing = np.where(corner, c_bearing, bearing)
    kept = np.flatnonzero(keep)
    features = _make_features(
        kept, corner, bearing, range_m, amplitude, eq7_n, _true_kinds(scan, peak_idx), config
    )
    return Extraction(
        features=features,
        n_bad_echoes=n_bad,
        n_echoes=m,
        n_dropped_regions=n_dropped,
        eq7_n=eq7_n[kept],
        profile_llr=llr[kept],
        region_size=sizes[kept],
    )
