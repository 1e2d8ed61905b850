"""``[sonar]``: the rotary sonar, feature extraction and classification, error physics."""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

from graphloc.config.ranges import (
    MAX_BEARINGS,
    check_in,
)
from graphloc.errors import FieldError, shown

__all__ = ["SonarConfig"]


_PHYSICS_RANGES = {  # the sonar's optional error physics: low, high, as printed
    "surface_offset_sigma_m": (0.0, 1.0, "[0, 1] m"),
    "surface_ar_sigma_m": (0.0, 1.0, "[0, 1] m"),
    "surface_ar_coefficient": (0.0, 0.999, "[0, 0.999]"),
    "incidence_bias_m": (0.0, 0.1, "[0, 0.1] m"),
}


@dataclasses.dataclass(frozen=True)
class SonarConfig:
    """Rotary sonar, feature extraction and classification settings.

    The simulator (``graphloc.sensing.sonar``), the extractor
    (``graphloc.sensing.features``) and the classifiers (``graphloc.sensing.classify``) read
    this section. Degrees only at this edge: each ``*_deg`` field has a ``*_rad`` property.

    Attributes
    ----------
    n_bearings
        Bearings per 360° sweep (200: a 1.8° stepper). ``n_bearings`` in ``[3, 36000]``.
    max_range_m
        No echo is received beyond this range, metres. ``max_range_m`` in ``[0.01, 1000]``.
    min_range_m
        Blind zone of the transducer (ringing after emission): no echo nearer, metres.
        ``min_range_m`` in ``[0, 1000]``, below ``max_range_m``.
    sigma_bearing_deg, sigma_range_m
        Standard deviations of a wall feature's ``[φ, r]`` (paper eq. 11: 3°, 0.03 m).
        The simulator perturbs each reflector's apparent normal direction and range once
        per sweep with these (surface irregularity, sound-speed changes, stepper
        backlash), so the extracted features carry exactly this error; the estimators use
        ``R = diag(σφ², σr²)``.
        ``sigma_bearing_deg`` in ``[1e-06, 90]``, ``sigma_range_m`` in ``[1e-06, 10]``.
    beam_width_deg
        θ0 of the beam pattern ``exp(−(4θ/θ0)²)``, degrees (amplitude falls to e⁻¹ at
        θ = θ0/4, to e⁻⁴ at θ0/2). ``beam_width_deg`` in ``[0.1, 360]``.
    a0
        Transducer constant A0 of eq. 6, receiver units × metre. ``a0`` in ``[1e-06, 1e+12]``.
    attenuation_per_m
        Air attenuation α1 of eq. 6 (amplitude, one way), nepers per metre.
        ``attenuation_per_m`` in ``[0, 10]``.
    reflectivity
        Reflection coefficient Cr in (0, 1) of walls whose map gives none, and the nominal
        Cr the classifiers assume (eq. 7 divides by ln Cr, so Cr = 1 is refused here; a
        wall's own reflectivity in the map may be 1). ``reflectivity`` in ``[1e-06, 1)``.
    reflectivity_jitter
        Standard deviation of ln Cr drawn per bounce per sweep (the spot a beam hits
        differs from stop to stop; a corner's two bounces draw independently),
        dimensionless. ``reflectivity_jitter`` in ``[0, 1]``.
    detection_threshold
        Receiver threshold: weaker echoes are not detected, receiver units.
        ``detection_threshold`` in ``[1e-09, 1e+12]``.
    n_pulses
        Pulses per bearing whose echoes the receiver averages (16): amplitude noise is the
        single-pulse noise divided by ``√n_pulses``. ``n_pulses`` in ``[1, 10000]``.
    amplitude_noise_rel
        Relative amplitude noise of one pulse (speckle, interference), std.
        ``amplitude_noise_rel`` in ``[0, 10]``.
    amplitude_noise_abs
        Additive receiver noise of one pulse, std, receiver units.
        ``amplitude_noise_abs`` in ``[0, 1e+12]``.
    range_noise_m
        Time-of-flight noise of one bearing's range (on top of the per-sweep range
        perturbation), std, metres. ``range_noise_m`` in ``[0, 10]``.
    miss_rate
        Probability that a bearing's echo is lost. ``miss_rate`` in ``[0, 1]``.
    spurious_rate
        Probability that a bearing receives a spurious echo (multipath, crosstalk) at a
        random range. ``spurious_rate`` in ``[0, 1]``.
    range_tolerance_m
        Extraction: consecutive bearings whose ranges differ by less than this belong to
        one region of constant depth, metres. ``range_tolerance_m`` in ``[1e-06, 100]``.
    max_gap_bearings
        Extraction: a region survives this many consecutive bearings without a consistent
        echo (missed or spurious) inside it. ``max_gap_bearings`` in ``[0, 36000]``.
    min_group_bearings
        Extraction: regions with fewer echoes are dropped (isolated spurious echoes).
        ``min_group_bearings`` in ``[1, 36000]``.
    valley_ratio
        Extraction: a region is split where its amplitude dips below both its maxima on
        either side divided by this (two reflectors at about the same range).
        ``valley_ratio`` in ``(1, 1e+06]``.
    peak_fit_half_width
        Extraction: bearings each side of the amplitude peak used to refine it by the
        parabola fit of ln A. ``peak_fit_half_width`` in ``[1, 36000]``.
    classifier
        ``"eq7"``: the paper's eq. 7 at the amplitude peak; ``"profile"``: the
        likelihood-ratio test over the whole region's amplitude profile (the default).
    surface_offset_sigma_m, surface_ar_sigma_m, surface_ar_coefficient
        Error physics, all off (0) by default (``graphloc.sensing.sonar``): a wall's range
        offset fixed per run (std, m) plus an AR(1) over stops (stationary std, m; its
        coefficient). ``surface_offset_sigma_m`` in ``[0, 1]``,
        ``surface_ar_sigma_m`` in ``[0, 1]``, ``surface_ar_coefficient`` in ``[0, 0.999]``.
    incidence_bias_m, heavy_tail_dof
        Range bias ``b (4θ/θ0)²`` of an echo off the reflector's direction (``b``, m); ν of
        Student-t per-sweep errors of the same σ. ``incidence_bias_m`` in ``[0, 0.1]``,
        ``heavy_tail_dof`` in ``0 or (2, 1000]``.
    """

    n_bearings: int = 200
    max_range_m: float = 8.0
    min_range_m: float = 0.15
    sigma_bearing_deg: float = 3.0
    sigma_range_m: float = 0.03
    beam_width_deg: float = 25.0
    a0: float = 2000.0
    attenuation_per_m: float = 0.15
    reflectivity: float = 0.9
    reflectivity_jitter: float = 0.01
    detection_threshold: float = 1.0
    n_pulses: int = 16
    amplitude_noise_rel: float = 0.25
    amplitude_noise_abs: float = 1.0
    range_noise_m: float = 0.002
    miss_rate: float = 0.01
    spurious_rate: float = 0.005
    range_tolerance_m: float = 0.06
    max_gap_bearings: int = 1
    min_group_bearings: int = 3
    valley_ratio: float = 3.0
    peak_fit_half_width: int = 8
    classifier: Literal["eq7", "profile"] = "profile"
    surface_offset_sigma_m: float = 0.0
    surface_ar_sigma_m: float = 0.0
    surface_ar_coefficient: float = 0.0
    incidence_bias_m: float = 0.0
    heavy_tail_dof: float = 0.0

    def __post_init__(self) -> None:
        check_in("n_bearings", self.n_bearings, 3, MAX_BEARINGS)
        check_in("max_range_m", self.max_range_m, 0.01, 1000.0)
        check_in("min_range_m", self.min_range_m, 0.0, 1000.0)
        for name, (low, high, text) in _PHYSICS_RANGES.items():
            if not low <= getattr(self, name) <= high:
                raise FieldError(name, f"must lie in {text}, got {shown(getattr(self, name))}")
        if self.heavy_tail_dof != 0.0 and not 2.0 < self.heavy_tail_dof <= 1000.0:
            raise FieldError(
                "heavy_tail_dof", f"must be 0 or in (2, 1000], got {shown(self.heavy_tail_dof)}"
            )
        if not self.min_range_m < self.max_range_m:
            raise FieldError(
                "min_range_m", f"must be < max_range_m ({self.max_range_m}), got {self.min_range_m}"
            )
        check_in("sigma_bearing_deg", self.sigma_bearing_deg, 1e-6, 90.0)
        check_in("sigma_range_m", self.sigma_range_m, 1e-6, 10.0)
        check_in("beam_width_deg", self.beam_width_deg, 0.1, 360.0)
        check_in("a0", self.a0, 1e-6, 1e12)
        check_in("attenuation_per_m", self.attenuation_per_m, 0.0, 10.0)
        check_in("reflectivity", self.reflectivity, 0.0, 1.0, lo_open=True)
        if self.reflectivity == 1.0:  # a map's wall may have Cr = 1; the nominal may not
            raise FieldError(
                "reflectivity",
                "must be < 1: the classifiers tell a corner (N = 2) from a wall (N = 1) by "
                "N ln Cr (eq. 7 divides by ln Cr), which is 0 at Cr = 1; give a perfect "
                "reflector its own reflectivity in the map instead",
            )
        check_in("reflectivity", self.reflectivity, 1e-6, 1.0)
        # <= 1 as a std of ln Cr: e^±3 already spans Cr over a factor 400.
        check_in("reflectivity_jitter", self.reflectivity_jitter, 0.0, 1.0)
        check_in("detection_threshold", self.detection_threshold, 1e-9, 1e12)
        check_in("n_pulses", self.n_pulses, 1, 10_000)
        check_in("amplitude_noise_rel", self.amplitude_noise_rel, 0.0, 10.0)
        check_in("amplitude_noise_abs", self.amplitude_noise_abs, 0.0, 1e12)
        check_in("range_noise_m", self.range_noise_m, 0.0, 10.0)
        check_in("miss_rate", self.miss_rate, 0.0, 1.0)
        check_in("spurious_rate", self.spurious_rate, 0.0, 1.0)
        check_in("range_tolerance_m", self.range_tolerance_m, 1e-6, 100.0)
        check_in("max_gap_bearings", self.max_gap_bearings, 0, MAX_BEARINGS)
        check_in("min_group_bearings", self.min_group_bearings, 1, MAX_BEARINGS)
        check_in("valley_ratio", self.valley_ratio, 1.0, 1e6, lo_open=True)
        check_in("peak_fit_half_width", self.peak_fit_half_width, 1, MAX_BEARINGS)
        if self.classifier not in ("eq7", "profile"):
            raise FieldError(
                "classifier", f'must be one of "eq7", "profile", got {shown(self.classifier)}'
            )

    @property
    def sigma_bearing_rad(self) -> float:
        """σφ in radians."""
        return math.radians(self.sigma_bearing_deg)

    @property
    def beam_width_rad(self) -> float:
        """θ0 in radians."""
        return math.radians(self.beam_width_deg)

    @property
    def bearing_step_rad(self) -> float:
        """Angle between consecutive bearings, radians (2π / n_bearings)."""
        return 2.0 * math.pi / self.n_bearings

    @property
    def amplitude_noise_rel_mean(self) -> float:
        """Relative amplitude noise of the ``n_pulses`` average, std."""
        return self.amplitude_noise_rel / math.sqrt(self.n_pulses)

    @property
    def amplitude_noise_abs_mean(self) -> float:
        """Additive amplitude noise of the ``n_pulses`` average, std, receiver units."""
        return self.amplitude_noise_abs / math.sqrt(self.n_pulses)

    @property
    def noise_covariance(self) -> np.ndarray:
        """``R = diag(σφ², σr²)`` of a wall feature ``[φ_rad, r_m]`` (paper eq. 11)."""
        return np.diag([self.sigma_bearing_rad**2, self.sigma_range_m**2])
