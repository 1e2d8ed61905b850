"""The typed configuration tree: one frozen dataclass per scenario-file table.

A scenario file holds top-level keys (``name``, ``map``, ``seed``) and the tables
``[path]``, ``[sonar]``, ``[odometry]``, ``[estimators]``, ``[faults]`` and ``[start]``;
each table maps onto one frozen dataclass below, whose defaults are the documented
defaults. Degrees appear only here (fields ending ``_deg``); every section exposes radians.

Every numeric setting has a range, stated beside it (``field`` in ``[lo, hi]``; round
brackets are open ends) and checked in its section's ``__post_init__`` (raising
:class:`~graphloc.errors.FieldError`) before anything uses it;
:mod:`graphloc.config_loader` builds a section from a TOML table, checks keys, types and
finiteness, and names the file and the dotted field of any failure.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

from graphloc.errors import FieldError, shown

__all__ = [
    "EstimatorsConfig",
    "FaultsConfig",
    "OdometryConfig",
    "PathConfig",
    "SonarConfig",
    "StartConfig",
]

#: Most bearings a sweep may have (0.01° steps).
MAX_BEARINGS = 36_000
#: Largest coordinate of a waypoint (and of a map's wall), metres.
MAX_COORD_M = 1e6
#: Most stops a scenario's path may make; also the bound of every step-count setting.
MAX_STOPS = 1_000_000
#: Most multipath ghosts a sweep may receive on average.
MAX_GHOST_RATE = 100.0


def _in(
    name: str, value: float, lo: float, hi: float, *, lo_open: bool = False, hi_open: bool = False
) -> None:
    """Refuse ``value`` outside ``[lo, hi]`` (``(`` / ``)`` where open): the documented range."""
    ok = (value > lo if lo_open else value >= lo) and (value < hi if hi_open else value <= hi)
    if not ok:
        interval = f"{'(' if lo_open else '['}{lo:g}, {hi:g}{')' if hi_open else ']'}"
        raise FieldError(name, f"must lie in {interval}, got {shown(value)}")


def _off_or_in(name: str, value: float, lo: float, hi: float) -> None:
    """Refuse ``value`` unless it is 0 (off) or in ``[lo, hi]``."""
    if value != 0 and not lo <= value <= hi:
        raise FieldError(name, f"must be 0 or lie in [{lo:g}, {hi:g}], got {shown(value)}")


@dataclasses.dataclass(frozen=True)
class PathConfig:
    """Stop-and-go path: the robot starts at the first waypoint facing the second.

    Attributes
    ----------
    waypoints
        ``[[x_m, y_m], ...]`` in the world frame, at least two.
    step_m
        Distance driven between two stops (sonar sweeps), metres. ``step_m`` in ``[0.001, 1000]``.
    laps
        How many times the waypoint list is driven from start to end. ``laps`` in ``[1, 1e6]``.
    """

    waypoints: tuple[tuple[float, float], ...] = ()
    step_m: float = 1.5
    laps: int = 1

    def __post_init__(self) -> None:
        if len(self.waypoints) < 2:
            raise FieldError("waypoints", "needs at least two [x, y] points")
        for i, w in enumerate(self.waypoints):
            if len(w) != 2:
                raise FieldError(f"waypoints[{i}]", f"must be [x, y], got {shown(list(w))}")
            for k in (0, 1):
                _in(f"waypoints[{i}][{k}]", w[k], -MAX_COORD_M, MAX_COORD_M)
        for i in range(1, len(self.waypoints)):
            a, b = self.waypoints[i - 1], self.waypoints[i]
            if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-9:
                raise FieldError(f"waypoints[{i}]", "repeats the previous waypoint")
        _in("step_m", self.step_m, 1e-3, 1e3)
        _in("laps", self.laps, 1, MAX_STOPS)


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

    def __post_init__(self) -> None:
        _in("n_bearings", self.n_bearings, 3, MAX_BEARINGS)
        _in("max_range_m", self.max_range_m, 0.01, 1000.0)
        _in("min_range_m", self.min_range_m, 0.0, 1000.0)
        if not self.min_range_m < self.max_range_m:
            raise FieldError(
                "min_range_m", f"must be < max_range_m ({self.max_range_m}), got {self.min_range_m}"
            )
        _in("sigma_bearing_deg", self.sigma_bearing_deg, 1e-6, 90.0)
        _in("sigma_range_m", self.sigma_range_m, 1e-6, 10.0)
        _in("beam_width_deg", self.beam_width_deg, 0.1, 360.0)
        _in("a0", self.a0, 1e-6, 1e12)
        _in("attenuation_per_m", self.attenuation_per_m, 0.0, 10.0)
        _in("reflectivity", self.reflectivity, 0.0, 1.0, lo_open=True)
        if self.reflectivity == 1.0:  # a map's wall may have Cr = 1; the nominal may not
            raise FieldError(
                "reflectivity",
                "must be < 1: the classifiers tell a corner (N = 2) from a wall (N = 1) by "
                "N ln Cr (eq. 7 divides by ln Cr), which is 0 at Cr = 1; give a perfect "
                "reflector its own reflectivity in the map instead",
            )
        _in("reflectivity", self.reflectivity, 1e-6, 1.0)
        # <= 1 as a std of ln Cr: e^±3 already spans Cr over a factor 400.
        _in("reflectivity_jitter", self.reflectivity_jitter, 0.0, 1.0)
        _in("detection_threshold", self.detection_threshold, 1e-9, 1e12)
        _in("n_pulses", self.n_pulses, 1, 10_000)
        _in("amplitude_noise_rel", self.amplitude_noise_rel, 0.0, 10.0)
        _in("amplitude_noise_abs", self.amplitude_noise_abs, 0.0, 1e12)
        _in("range_noise_m", self.range_noise_m, 0.0, 10.0)
        _in("miss_rate", self.miss_rate, 0.0, 1.0)
        _in("spurious_rate", self.spurious_rate, 0.0, 1.0)
        _in("range_tolerance_m", self.range_tolerance_m, 1e-6, 100.0)
        _in("max_gap_bearings", self.max_gap_bearings, 0, MAX_BEARINGS)
        _in("min_group_bearings", self.min_group_bearings, 1, MAX_BEARINGS)
        _in("valley_ratio", self.valley_ratio, 1.0, 1e6, lo_open=True)
        _in("peak_fit_half_width", self.peak_fit_half_width, 1, MAX_BEARINGS)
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


@dataclasses.dataclass(frozen=True)
class OdometryConfig:
    """Differential-drive odometry (see ``graphloc.world.motion`` for the model).

    The defaults are a well-calibrated robot with sharp-edged encoder wheels, like the
    paper's: a small left/right radius asymmetry (curvature 1e-4 rad/m), a wheelbase
    0.3 per mille off, and little random error (each wheel about 0.2 mm per metre
    rolled). On the paper's out-and-back corridor run (150 m) they give a median
    transverse end error of about 0.63 m (the paper's εx = 0.631 m): along-track scale
    errors cancel on the way back, heading errors do not.

    Attributes
    ----------
    wheel_radius_m
        Nominal wheel radius the odometry assumes, metres. ``wheel_radius_m`` in ``[0.001, 10]``.
    wheelbase_m
        Nominal distance between the wheels the odometry assumes, metres.
        ``wheelbase_m`` in ``[0.001, 100]``.
    radius_error_right, radius_error_left
        Systematic wheel-radius scale errors, real radius / nominal − 1 (dimensionless,
        in (−0.5, 0.5)): the encoders under-report the distance of a larger wheel.
        ``radius_error_right`` in ``(-0.5, 0.5)``, ``radius_error_left`` in ``(-0.5, 0.5)``.
    wheelbase_error
        Systematic wheelbase scale error, real / nominal − 1 (dimensionless, in
        (−0.5, 0.5)): a wider real wheelbase makes in-place turns read too large.
        ``wheelbase_error`` in ``(-0.5, 0.5)``.
    k_right_m2_per_m, k_left_m2_per_m
        Random error of each wheel's reading: variance per metre the wheel rolls, m²/m,
        > 0. ``k_right_m2_per_m`` in ``[1e-15, 1]``, ``k_left_m2_per_m`` in ``[1e-15, 1]``.
    k_slip_m2_per_m
        Random skid of the robot's centre, forward and sideways: variance per metre the
        wheels roll, m²/m. ``k_slip_m2_per_m`` in ``[1e-15, 1]``.
    calibration_sigma_radius
        How well the robot's wheel radii are known: the standard deviation of each wheel's
        radius scale error as the estimators believe it (dimensionless, >= 0). It only
        widens the increments' covariance; the simulated errors are
        ``radius_error_right`` and ``radius_error_left``. 0: the covariance models the
        random error alone. ``calibration_sigma_radius`` in ``[0, 0.5]``.
    calibration_sigma_wheelbase
        The same for the wheelbase scale error (dimensionless, >= 0; the simulated error
        is ``wheelbase_error``). ``calibration_sigma_wheelbase`` in ``[0, 0.5]``.
    """

    wheel_radius_m: float = 0.08
    wheelbase_m: float = 0.40
    radius_error_right: float = 2e-5
    radius_error_left: float = -2e-5
    wheelbase_error: float = 3e-4
    k_right_m2_per_m: float = 5e-8
    k_left_m2_per_m: float = 5e-8
    k_slip_m2_per_m: float = 1e-6
    calibration_sigma_radius: float = 0.0
    calibration_sigma_wheelbase: float = 0.0

    def __post_init__(self) -> None:
        _in("wheel_radius_m", self.wheel_radius_m, 1e-3, 10.0)
        _in("wheelbase_m", self.wheelbase_m, 1e-3, 100.0)
        for name in ("radius_error_right", "radius_error_left", "wheelbase_error"):
            _in(name, getattr(self, name), -0.5, 0.5, lo_open=True, hi_open=True)
        for name in ("k_right_m2_per_m", "k_left_m2_per_m", "k_slip_m2_per_m"):
            _in(name, getattr(self, name), 1e-15, 1.0)
        _in("calibration_sigma_radius", self.calibration_sigma_radius, 0.0, 0.5)
        _in("calibration_sigma_wheelbase", self.calibration_sigma_wheelbase, 0.0, 0.5)

    @property
    def systematic(self) -> bool:
        """Whether any systematic (bias) error is set."""
        return any((self.radius_error_right, self.radius_error_left, self.wheelbase_error))


@dataclasses.dataclass(frozen=True)
class EstimatorsConfig:
    """Settings shared by the estimators (see ``graphloc.estimators``).

    Attributes
    ----------
    gate_probability
        χ²₂ quantile of the validation gate (0.99 → d² < 9.21). ``gate_probability`` in ``(0, 1)``.
    ambiguity_margin
        A feature whose two best map candidates are both inside the gate with squared
        Mahalanobis distances less than this apart is rejected as ambiguous.
        ``ambiguity_margin`` in ``[0, 1e+06]``.
    visibility_margin_m
        Candidate walls are those visible from the predicted position within the sonar range
        plus this margin, and walls whose perpendicular foot misses the segment by less.
        ``visibility_margin_m`` in ``[0, 100]``.
    robust_kernel
        ``"none"``, ``"huber"`` or ``"cauchy"`` on the sonar factors.
    robust_kernel_param
        The kernel's threshold in whitened units (standard deviations).
        ``robust_kernel_param`` in ``[0.001, 1000]``.
    line_factor_form
        ``"auto"``: a step's wall measurements become built-in pose priors with the same
        linearization where that is exact (no kernel, diagonal covariances, known map),
        the stacked custom factor otherwise. ``"stacked"``: always the stacked factor.
    map_sigma_alpha_deg, map_sigma_rho_m
        Standard deviations of every map line's ``[α, ρ]``. Both 0: the map is known
        exactly. Both > 0: the graph estimators make the lines variables with this prior
        and refine them; the EKF adds the line covariance to each innovation (eq. 5).
        ``map_sigma_alpha_deg`` in ``0 or [1e-06, 90]``,
        ``map_sigma_rho_m`` in ``0 or [1e-06, 100]``.
    initial_sigma_xy_m, initial_sigma_theta_deg
        Standard deviations of the initial pose (prior on the first pose).
        ``initial_sigma_xy_m`` in ``[1e-06, 1000]``,
        ``initial_sigma_theta_deg`` in ``[1e-06, 180]``.
    relinearize_threshold
        iSAM2 relinearizes a variable whose tangent update exceeds this.
        ``relinearize_threshold`` in ``[1e-09, 1000]``.
    relinearize_skip
        iSAM2 checks for relinearization every this many updates.
        ``relinearize_skip`` in ``[1, 1e6]``.
    isam2_segment_steps
        With a known map, iSAM2 starts a fresh Bayes tree every this many steps, seeded
        with a prior from the last pose's estimate and marginal, so an update's cost stays
        bounded (see ``graphloc.estimators.isam2``); ``finish`` still smooths the whole
        graph. An integer >= 0; 0: one tree for the whole run.
        ``isam2_segment_steps`` in ``[0, 1e6]``.
    fixed_lag_steps
        Window of the fixed-lag smoother, in steps. ``fixed_lag_steps`` in ``[1, 100000]``.
    kidnap_nis_threshold
        A step is suspicious when the median over its features of the nearest candidate's
        squared Mahalanobis distance exceeds this (χ²₂ at 0.999 → 13.8).
        ``kidnap_nis_threshold`` in ``[0.001, 1e+06]``.
    kidnap_steps
        A kidnapping is declared after this many consecutive suspicious steps.
        ``kidnap_steps`` in ``[1, 1e6]``.
    recovery_sigma_xy_m, recovery_sigma_theta_deg
        A suspicious step is re-associated with the odometry noise inflated by these
        standard deviations (a wheel slip the odometry did not see); both 0: off.
        ``recovery_sigma_xy_m`` in ``0 or [1e-06, 1000]``,
        ``recovery_sigma_theta_deg`` in ``0 or [1e-06, 180]``.
    """

    gate_probability: float = 0.99
    ambiguity_margin: float = 1.0
    visibility_margin_m: float = 0.3
    robust_kernel: Literal["none", "huber", "cauchy"] = "none"
    robust_kernel_param: float = 1.345
    line_factor_form: Literal["auto", "stacked"] = "auto"
    map_sigma_alpha_deg: float = 0.0
    map_sigma_rho_m: float = 0.0
    initial_sigma_xy_m: float = 0.02
    initial_sigma_theta_deg: float = 1.0
    relinearize_threshold: float = 0.1
    relinearize_skip: int = 10
    isam2_segment_steps: int = 250
    fixed_lag_steps: int = 20
    kidnap_nis_threshold: float = 13.8
    kidnap_steps: int = 3
    recovery_sigma_xy_m: float = 0.2
    recovery_sigma_theta_deg: float = 10.0

    def __post_init__(self) -> None:
        _in("gate_probability", self.gate_probability, 0.0, 1.0, lo_open=True, hi_open=True)
        _in("ambiguity_margin", self.ambiguity_margin, 0.0, 1e6)
        _in("visibility_margin_m", self.visibility_margin_m, 0.0, 100.0)
        if self.robust_kernel not in ("none", "huber", "cauchy"):
            raise FieldError(
                "robust_kernel",
                f'must be one of "none", "huber", "cauchy", got {shown(self.robust_kernel)}',
            )
        _in("robust_kernel_param", self.robust_kernel_param, 1e-3, 1e3)
        if self.line_factor_form not in ("auto", "stacked"):
            raise FieldError(
                "line_factor_form",
                f'must be one of "auto", "stacked", got {shown(self.line_factor_form)}',
            )
        _in("map_sigma_alpha_deg", self.map_sigma_alpha_deg, 0.0, 90.0)
        _in("map_sigma_rho_m", self.map_sigma_rho_m, 0.0, 100.0)
        _off_or_in("map_sigma_alpha_deg", self.map_sigma_alpha_deg, 1e-6, 90.0)
        _off_or_in("map_sigma_rho_m", self.map_sigma_rho_m, 1e-6, 100.0)
        if (self.map_sigma_alpha_deg > 0) != (self.map_sigma_rho_m > 0):
            raise FieldError(
                "map_sigma_rho_m" if self.map_sigma_alpha_deg > 0 else "map_sigma_alpha_deg",
                "map_sigma_alpha_deg and map_sigma_rho_m must both be 0 (known map) or both > 0",
            )
        _in("initial_sigma_xy_m", self.initial_sigma_xy_m, 1e-6, 1e3)
        _in("initial_sigma_theta_deg", self.initial_sigma_theta_deg, 1e-6, 180.0)
        _in("relinearize_threshold", self.relinearize_threshold, 1e-9, 1e3)
        _in("relinearize_skip", self.relinearize_skip, 1, MAX_STOPS)
        seg = self.isam2_segment_steps
        # Checked here too, not only by the loader: True or 2.5 from code would pass `>= 0`.
        if isinstance(seg, bool) or not isinstance(seg, int | np.integer):
            raise FieldError("isam2_segment_steps", f"must be an integer, got {shown(seg)}")
        _in("isam2_segment_steps", seg, 0, MAX_STOPS)
        _in("fixed_lag_steps", self.fixed_lag_steps, 1, 100_000)
        _in("kidnap_nis_threshold", self.kidnap_nis_threshold, 1e-3, 1e6)
        _in("kidnap_steps", self.kidnap_steps, 1, MAX_STOPS)
        _in("recovery_sigma_xy_m", self.recovery_sigma_xy_m, 0.0, 1e3)
        _in("recovery_sigma_theta_deg", self.recovery_sigma_theta_deg, 0.0, 180.0)
        _off_or_in("recovery_sigma_xy_m", self.recovery_sigma_xy_m, 1e-6, 1e3)
        _off_or_in("recovery_sigma_theta_deg", self.recovery_sigma_theta_deg, 1e-6, 180.0)
        if (self.recovery_sigma_xy_m > 0) != (self.recovery_sigma_theta_deg > 0):
            raise FieldError(
                "recovery_sigma_theta_deg"
                if self.recovery_sigma_xy_m > 0
                else "recovery_sigma_xy_m",
                "recovery_sigma_xy_m and recovery_sigma_theta_deg must both be 0 (off) or both > 0",
            )

    @property
    def map_line_known(self) -> bool:
        """True when the map lines are exact (no line variables)."""
        return self.map_sigma_alpha_deg == 0.0

    @property
    def map_line_covariance(self) -> np.ndarray:
        """2x2 covariance of a map line ``[α_rad, ρ_m]`` (zeros for a known map)."""
        return np.diag([math.radians(self.map_sigma_alpha_deg) ** 2, self.map_sigma_rho_m**2])

    @property
    def initial_covariance(self) -> np.ndarray:
        """3x3 covariance of the initial pose in the Pose2 body tangent."""
        s_xy, s_th = self.initial_sigma_xy_m, math.radians(self.initial_sigma_theta_deg)
        return np.diag([s_xy**2, s_xy**2, s_th**2])


@dataclasses.dataclass(frozen=True)
class FaultsConfig:
    """Injected faults, all off by default (see ``graphloc.sensing.faults``).

    Steps are stop indices (0 is the start pose); a negative step turns a fault off.

    Attributes
    ----------
    dropout_start_step, dropout_steps
        The sonar returns nothing for ``dropout_steps`` stops from ``dropout_start_step``.
        ``dropout_start_step`` in ``[-1e6, 1e6]``, ``dropout_steps`` in ``[0, 1e6]``.
    ghost_rate
        Mean number of ghost walls (multipath: a real wall seen mirrored about another,
        at a longer range) added to each sweep's features, in [0, 100].
        ``ghost_rate`` in ``[0, 100]``.
    ghost_start_step, ghost_end_step
        The stops whose sweeps receive ghosts, inclusive (``ghost_end_step = -1``: to the
        last stop). ``ghost_start_step`` in ``[1, 1e6]``, ``ghost_end_step`` in ``[-1, 1e6]``.
    misclassification_rate
        Probability that a feature's class is flipped (wall reported as corner and back),
        in [0, 1]. ``misclassification_rate`` in ``[0, 1]``.
    misclassification_start_step, misclassification_end_step
        The stops whose features may be flipped, inclusive (``-1``: to the last stop).
        ``misclassification_start_step`` in ``[1, 1e6]``,
        ``misclassification_end_step`` in ``[-1, 1e6]``.
    slip_step, slip_m, slip_rad
        Wheel slip: at ``slip_step`` the odometry increment gains a forward error of
        ``slip_m`` metres and a heading error of ``slip_rad`` radians that the robot did
        not move.
        ``slip_step`` in ``[-1e6, 1e6]``, ``slip_m`` in ``[-100, 100]``,
        ``slip_rad`` in ``[-pi, pi]``.
    kidnap_step, kidnap_skip_steps
        Kidnapping: before ``kidnap_step`` the robot is carried ``kidnap_skip_steps`` stops
        ahead along its path; odometry reports only the ordinary step.
        ``kidnap_step`` in ``[-1e6, 1e6]``, ``kidnap_skip_steps`` in ``[0, 1e6]``.
    """

    dropout_start_step: int = -1
    dropout_steps: int = 0
    ghost_rate: float = 0.0
    ghost_start_step: int = 1
    ghost_end_step: int = -1
    misclassification_rate: float = 0.0
    misclassification_start_step: int = 1
    misclassification_end_step: int = -1
    slip_step: int = -1
    slip_m: float = 0.0
    slip_rad: float = 0.0
    kidnap_step: int = -1
    kidnap_skip_steps: int = 0

    def __post_init__(self) -> None:
        for name in ("dropout_start_step", "slip_step", "kidnap_step"):
            _in(name, getattr(self, name), -MAX_STOPS, MAX_STOPS)
        for name in ("ghost", "misclassification"):
            _in(f"{name}_start_step", getattr(self, f"{name}_start_step"), 1, MAX_STOPS)
            _in(f"{name}_end_step", getattr(self, f"{name}_end_step"), -1, MAX_STOPS)
        _in("dropout_steps", self.dropout_steps, 0, MAX_STOPS)
        _in("kidnap_skip_steps", self.kidnap_skip_steps, 0, MAX_STOPS)
        _in("ghost_rate", self.ghost_rate, 0.0, MAX_GHOST_RATE)
        _in("misclassification_rate", self.misclassification_rate, 0.0, 1.0)
        _in("slip_m", self.slip_m, -100.0, 100.0)
        _in("slip_rad", self.slip_rad, -math.pi, math.pi)
        if self.dropout_steps > 0 and self.dropout_start_step < 1:
            raise FieldError("dropout_start_step", "must be >= 1 when dropout_steps > 0")
        if self.kidnap_step == 0:
            raise FieldError("kidnap_step", "must be >= 1 (step 0 is the start pose)")
        if self.kidnap_step > 0 and self.kidnap_skip_steps < 1:
            raise FieldError("kidnap_skip_steps", "must be >= 1 when kidnap_step is set")
        for name in ("ghost", "misclassification"):
            first, last = getattr(self, f"{name}_start_step"), getattr(self, f"{name}_end_step")
            if first < 1:
                raise FieldError(
                    f"{name}_start_step", f"must be >= 1 (step 0 is the start pose), got {first}"
                )
            if last != -1 and last < first:
                raise FieldError(
                    f"{name}_end_step",
                    f"must be -1 (to the last stop) or >= {name}_start_step ({first}), got {last}",
                )

    @property
    def any_active(self) -> bool:
        """Whether any fault is switched on."""
        return (
            self.dropout_steps > 0
            or self.ghost_rate > 0
            or self.misclassification_rate > 0
            or (self.slip_step > 0 and (self.slip_m != 0 or self.slip_rad != 0))
            or self.kidnap_step > 0
        )


@dataclasses.dataclass(frozen=True)
class StartConfig:
    """What the estimators know of the start pose (the ``[start]`` table).

    Attributes
    ----------
    known
        ``true`` (default): from the true pose perturbed by the prior; ``false``: the map only.
    declare_weight
        Share of the weight that declares a hypothesis the pose, in ``[0.5, 1)``.
    relocalize
        After a declared kidnapping, find the pose again from the sweeps (``false``: stay lost).
    """

    known: bool = True
    declare_weight: float = 0.99
    relocalize: bool = False

    def __post_init__(self) -> None:
        _in("declare_weight", self.declare_weight, 0.5, 1.0, hi_open=True)
