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
from graphloc.sensing.scan import SOURCE_CORNER, SOURCE_WALL, Scan

__all__ = ["Extraction", "extract_features"]

_TWO_PI = 2.0 * math.pi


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


def extract_features(scan: Scan, config: SonarConfig) -> Extraction:
    """Extract wall and corner features from one sweep.

    Parameters
    ----------
    scan
        The sweep (simulated, or real data through :meth:`Scan.from_arrays`, or raw).
    config
        Extraction settings and the sensor noise model (``graphloc.config.SonarConfig``).

    Returns
    -------
    Extraction
        Features in the sensor frame with covariances, the count of bad echoes skipped,
        and both classifiers' statistics.
    """
    r_all = np.asarray(scan.range_m, dtype=float)
    a_all = np.asarray(scan.amplitude, dtype=float)
    n = r_all.shape[0]
    # Comparisons with NaN are False without a warning; no errstate needed.
    valid = np.isfinite(r_all) & (r_all > 0) & np.isfinite(a_all) & (a_all > 0)
    no_echo = np.isnan(r_all) & ~(a_all > 0)
    n_bad = int(n - np.count_nonzero(valid) - np.count_nonzero(no_echo))
    idx = np.flatnonzero(valid)
    m = idx.shape[0]
    if m == 0:
        return Extraction((), n_bad, m)
    rr = r_all[idx]
    tol = config.range_tolerance_m
    gap_limit = config.max_gap_bearings

    # A lone echo inside a region (spurious, or a glimpse of something nearer) is dropped.
    if m >= 3:
        prev_r, next_r = _prev(rr), _next(rr)
        between = (_next(idx) - _prev(idx)) % n - 1  # bearings between neighbours
        lone = (
            (np.abs(rr - prev_r) > tol)
            & (np.abs(rr - next_r) > tol)
            & (np.abs(prev_r - next_r) <= tol)
            & (between - 1 <= gap_limit)
        )
        if lone.any():
            idx, rr = idx[~lone], rr[~lone]
            m = idx.shape[0]

    # Circular breaks between consecutive echoes j and j+1.
    step = (_next(idx) - idx) % n
    step[step == 0] = n  # a single echo
    join = (step - 1 <= gap_limit) & (np.abs(_next(rr) - rr) <= tol)
    if m == 1:
        join[:] = False
    breaks = np.flatnonzero(~join)
    if breaks.shape[0]:
        shift = breaks[0] + 1  # start the arrays at the beginning of a region
        idx, rr = _rotate(idx, shift), _rotate(rr, shift)
        join = _rotate(join, shift)
        starts = np.concatenate(([0], np.flatnonzero(~join)[:-1] + 1))
    else:
        starts = np.zeros(1, dtype=int)  # one region all the way round
    aa = a_all[idx]
    # Split regions at deep amplitude valleys: two reflectors at about the same range
    # (a wall and a nearby corner) side by side. A sample is a valley when both the
    # region's strongest sample before it and after it exceed it by valley_ratio.
    label = np.repeat(np.arange(starts.shape[0]), np.diff(np.concatenate((starts, [m]))))
    la = np.log(aa)
    off = 1e3 * label  # |ln A| << 1e3: per-region running maxima with one accumulate
    left = np.maximum.accumulate(la + off) - off
    off_r = 1e3 * (label[-1] - label)
    right = np.maximum.accumulate((la + off_r)[::-1])[::-1] - off_r
    dip = la < np.minimum(left, right) - math.log(config.valley_ratio)
    if dip.any():
        is_start = np.zeros(m, dtype=bool)
        is_start[starts] = True
        is_start |= _prev(dip) & ~dip
        keep_s = ~dip
        idx, rr, aa, la = idx[keep_s], rr[keep_s], aa[keep_s], la[keep_s]
        starts = np.flatnonzero(is_start[keep_s])
        m = idx.shape[0]
    sizes = np.diff(np.concatenate((starts, [m])))
    label = np.repeat(np.arange(starts.shape[0]), sizes)

    # Peak of each region: the first of each label after sorting by (label, −amplitude).
    order = np.lexsort((-aa, label))
    peak_pos = order[starts]
    peak_idx = idx[peak_pos]
    # A peak on the region's edge is a truncated echo (the rest hidden by a nearer one):
    # its true peak, hence its bearing, is unknown.
    ring = bool(breaks.shape[0] == 0 and starts.shape[0] == 1)
    edge = ((peak_pos == starts) | (peak_pos == starts + sizes - 1)) & (sizes > 1) & (not ring)
    keep = (sizes >= config.min_group_bearings) & ~edge
    n_dropped = int(np.count_nonzero(~keep))
    if not keep.any():
        return Extraction((), n_bad, m, n_dropped)

    # Window around each peak, in bearing steps (circular).
    off_steps = (idx - peak_idx[label] + n // 2) % n - n // 2
    win = np.abs(off_steps) <= config.peak_fit_half_width
    lw = label[win]
    b_all = np.asarray(scan.bearings_rad, dtype=float)
    delta = wrap_angle(b_all[idx[win]] - b_all[peak_idx[lw]])
    a_w = aa[win]
    k2 = (4.0 / config.beam_width_rad) ** 2
    y = la[win] + k2 * delta * delta
    var_ln = config.amplitude_noise_rel_mean**2 + (config.amplitude_noise_abs_mean / a_w) ** 2
    w = 1.0 / (var_ln + 1e-12)
    g = starts.shape[0]
    s0 = np.bincount(lw, weights=w, minlength=g)
    s1 = np.bincount(lw, weights=w * delta, minlength=g)
    s2 = np.bincount(lw, weights=w * delta * delta, minlength=g)
    sy = np.bincount(lw, weights=w * y, minlength=g)
    s1y = np.bincount(lw, weights=w * delta * y, minlength=g)
    det = s0 * s2 - s1 * s1
    ok = det > 1e-12 * np.maximum(s0 * s0, 1e-300)
    safe = np.where(ok, det, 1.0)
    intercept = np.where(ok, (s2 * sy - s1 * s1y) / safe, sy / s0)
    slope = np.where(ok, (s0 * s1y - s1 * sy) / safe, 0.0)
    vertex = slope / (2.0 * k2)
    log_peak = intercept + k2 * vertex * vertex
    # The peak sample is within a step or two of the true peak (noise on a flat top);
    # a vertex further out is a poor fit, not information.
    max_shift = 3.0 * _TWO_PI / n
    shift_rad = np.minimum(np.maximum(vertex, -max_shift), max_shift)
    # Variance of c = a + s²/(4k) by first-order propagation of the fit's covariance.
    gs = np.where(ok, slope / (2.0 * k2), 0.0)
    var_a = np.where(ok, s2 / safe, 1.0 / s0)
    var_s = np.where(ok, s0 / safe, 0.0)
    cov_as = np.where(ok, -s1 / safe, 0.0)
    log_peak_var = var_a + gs * gs * var_s + 2.0 * gs * cov_as
    range_m = np.bincount(lw, weights=rr[win], minlength=g) / np.bincount(lw, minlength=g)
    bearing = wrap_angle(b_all[peak_idx] + shift_rad)

    eq7_n = eq7_reflections(a_all[peak_idx], range_m, config)
    llr = profile_log_likelihood_ratio(log_peak, log_peak_var, range_m, config)
    corner = eq7_is_corner(eq7_n) if config.classifier == "eq7" else profile_is_corner(llr)

    # Covariances: R for walls, G R Gᵀ for corners (polar → Cartesian, first order).
    R_wall = config.noise_covariance
    C_corner = corner_covariances_from_polar(
        bearing, range_m, config.sigma_bearing_rad, config.sigma_range_m
    )
    cb, sbn = np.cos(bearing), np.sin(bearing)
    source = getattr(scan, "source_kind", None)  # no ground truth in real data
    truth_kind = (
        np.zeros(peak_idx.shape[0], dtype=int) if source is None else np.asarray(source)[peak_idx]
    )
    features = []
    kept = np.flatnonzero(keep)
    for i in kept:
        rng_i, b_i = float(range_m[i]), float(bearing[i])
        if corner[i]:
            z = np.array([rng_i * float(cb[i]), rng_i * float(sbn[i])])
            cov = C_corner[i].copy()
            kind = FeatureKind.CORNER
        else:
            z = np.array([b_i, rng_i])  # wrap_angle: already the line convention (−π, π]
            cov = R_wall.copy()
            kind = FeatureKind.WALL
        tk = truth_kind[i]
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
                amplitude=float(a_all[peak_idx[i]]),
                n_reflections=float(eq7_n[i]),
                true_kind=true_kind,
            )
        )
    return Extraction(
        features=tuple(features),
        n_bad_echoes=n_bad,
        n_echoes=m,
        n_dropped_regions=n_dropped,
        eq7_n=eq7_n[kept],
        profile_llr=llr[kept],
        region_size=sizes[kept],
    )
