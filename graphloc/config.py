"""The typed configuration tree: one frozen dataclass per scenario-file table.

A scenario file holds top-level keys (``name``, ``map``, ``seed``) and the tables
``[path]``, ``[sonar]``, ``[odometry]``, ``[estimators]`` and ``[faults]``; each table
maps onto one frozen dataclass below, whose defaults are the documented defaults. Degrees
appear only here, at the edge (fields ending ``_deg``); every section exposes radians.

Each section checks its own ranges in ``__post_init__`` (raising
:class:`~graphloc.errors.FieldError`); :mod:`graphloc.config_loader` builds a section
from a TOML table, checks keys, types and finiteness, and names the file and the dotted
field of any failure.
"""

from __future__ import annotations

import dataclasses
import math
from typing import Literal

import numpy as np

from graphloc.errors import FieldError

__all__ = [
    "EstimatorsConfig",
    "FaultsConfig",
    "OdometryConfig",
    "PathConfig",
    "SonarConfig",
]

#: Most bearings a sweep may have (0.01° steps).
MAX_BEARINGS = 36_000
#: Most multipath ghosts a sweep may receive on average.
MAX_GHOST_RATE = 100.0


def _positive(name: str, value: float) -> None:
    if not value > 0:
        raise FieldError(name, f"must be > 0, got {value}")


def _non_negative(name: str, value: float) -> None:
    if not value >= 0:
        raise FieldError(name, f"must be >= 0, got {value}")


def _probability(name: str, value: float, *, open_interval: bool = False) -> None:
    ok = 0 < value < 1 if open_interval else 0 <= value <= 1
    if not ok:
        interval = "(0, 1)" if open_interval else "[0, 1]"
        raise FieldError(name, f"must lie in {interval}, got {value}")


@dataclasses.dataclass(frozen=True)
class PathConfig:
    """Stop-and-go path: the robot starts at the first waypoint facing the second.

    Attributes
    ----------
    waypoints
        ``[[x_m, y_m], ...]`` in the world frame, at least two.
    step_m
        Distance driven between two stops (sonar sweeps), metres.
    laps
        How many times the waypoint list is driven from start to end.
    continuous
        False (default): the robot stops for every sweep. True: it drives on while the
        sonar sweeps, each ping taken at its own pose and time
        (:mod:`graphloc.sensing.moving`); the stops become the sweeps' middles.
    speed_mps
        Driving speed during a sweep when ``continuous``, m/s, in (0, 5].
    sweep_s
        Duration of one sweep when ``continuous``, seconds, in (0, 60]. One sweep's
        distance, ``speed_mps · sweep_s``, may not exceed ``step_m`` (sweeps would overlap).
    deskew
        When ``continuous``, correct every feature for the motion during its sweep
        (default True; False measures what the correction is worth).
    """

    waypoints: tuple[tuple[float, float], ...] = ()
    step_m: float = 1.5
    laps: int = 1
    continuous: bool = False
    speed_mps: float = 0.3
    sweep_s: float = 2.0
    deskew: bool = True

    def __post_init__(self) -> None:
        if len(self.waypoints) < 2:
            raise FieldError("waypoints", "needs at least two [x, y] points")
        for i, w in enumerate(self.waypoints):
            if len(w) != 2:
                raise FieldError(f"waypoints[{i}]", f"must be [x, y], got {list(w)}")
        for i in range(1, len(self.waypoints)):
            a, b = self.waypoints[i - 1], self.waypoints[i]
            if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-9:
                raise FieldError(f"waypoints[{i}]", "repeats the previous waypoint")
        _positive("step_m", self.step_m)
        if self.laps < 1:
            raise FieldError("laps", f"must be >= 1, got {self.laps}")
        if not 0 < self.speed_mps <= 5.0:
            raise FieldError("speed_mps", f"must lie in (0, 5], got {self.speed_mps}")
        if not 0 < self.sweep_s <= 60.0:
            raise FieldError("sweep_s", f"must lie in (0, 60], got {self.sweep_s}")
        if self.continuous and self.speed_mps * self.sweep_s > self.step_m:
            raise FieldError(
                "sweep_s",
                f"a sweep drives {self.speed_mps * self.sweep_s:g} m, more than step_m "
                f"({self.step_m:g} m): sweeps would overlap",
            )


@dataclasses.dataclass(frozen=True)
class SonarConfig:
    """Rotary sonar, feature extraction and classification settings.

    The simulator (``graphloc.sensing.sonar``), the extractor
    (``graphloc.sensing.features``) and the classifiers (``graphloc.sensing.classify``) read
    this section. Degrees only at this edge: each ``*_deg`` field has a ``*_rad`` property.

    Attributes
    ----------
    n_bearings
        Bearings per 360° sweep (200: a 1.8° stepper), >= 3.
    max_range_m
        No echo is received beyond this range, metres.
    min_range_m
        Blind zone of the transducer (ringing after emission): no echo nearer, metres.
    sigma_bearing_deg, sigma_range_m
        Standard deviations of a wall feature's ``[φ, r]`` (paper eq. 11: 3°, 0.03 m).
        The simulator perturbs each reflector's apparent normal direction and range once
        per sweep with these (surface irregularity, sound-speed changes, stepper
        backlash), so the extracted features carry exactly this error; the estimators use
        ``R = diag(σφ², σr²)``.
    beam_width_deg
        θ0 of the beam pattern ``exp(−(4θ/θ0)²)``, degrees (amplitude falls to e⁻¹ at
        θ = θ0/4, to e⁻⁴ at θ0/2).
    a0
        Transducer constant A0 of eq. 6, receiver units × metre.
    attenuation_per_m
        Air attenuation α1 of eq. 6 (amplitude, one way), nepers per metre.
    reflectivity
        Reflection coefficient Cr in (0, 1) of walls whose map gives none, and the nominal
        Cr the classifiers assume (eq. 7 divides by ln Cr, so Cr = 1 is refused here; a
        wall's own reflectivity in the map may be 1).
    reflectivity_jitter
        Standard deviation of ln Cr drawn per bounce per sweep (the spot a beam hits
        differs from stop to stop; a corner's two bounces draw independently),
        dimensionless, in [0, 1].
    detection_threshold
        Receiver threshold: weaker echoes are not detected, receiver units, > 0.
    n_pulses
        Pulses per bearing whose echoes the receiver averages (16): amplitude noise is the
        single-pulse noise divided by ``√n_pulses``.
    amplitude_noise_rel
        Relative amplitude noise of one pulse (speckle, interference), std, >= 0.
    amplitude_noise_abs
        Additive receiver noise of one pulse, std, receiver units, >= 0.
    range_noise_m
        Time-of-flight noise of one bearing's range (on top of the per-sweep range
        perturbation), std, metres, >= 0.
    miss_rate
        Probability that a bearing's echo is lost, in [0, 1].
    spurious_rate
        Probability that a bearing receives a spurious echo (multipath, crosstalk) at a
        random range, in [0, 1].
    range_tolerance_m
        Extraction: consecutive bearings whose ranges differ by less than this belong to
        one region of constant depth, metres, > 0.
    max_gap_bearings
        Extraction: a region survives this many consecutive bearings without a consistent
        echo (missed or spurious) inside it, >= 0.
    min_group_bearings
        Extraction: regions with fewer echoes are dropped (isolated spurious echoes), >= 1.
    valley_ratio
        Extraction: a region is split where its amplitude dips below both its maxima on
        either side divided by this (two reflectors at about the same range), > 1.
    peak_fit_half_width
        Extraction: bearings each side of the amplitude peak used to refine it by the
        parabola fit of ln A, >= 1.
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
        if not 3 <= self.n_bearings <= MAX_BEARINGS:
            raise FieldError(
                "n_bearings", f"must be >= 3 and <= {MAX_BEARINGS}, got {self.n_bearings}"
            )
        _positive("max_range_m", self.max_range_m)
        _non_negative("min_range_m", self.min_range_m)
        if not self.min_range_m < self.max_range_m:
            raise FieldError(
                "min_range_m", f"must be < max_range_m ({self.max_range_m}), got {self.min_range_m}"
            )
        _positive("sigma_bearing_deg", self.sigma_bearing_deg)
        _positive("sigma_range_m", self.sigma_range_m)
        _positive("beam_width_deg", self.beam_width_deg)
        if not self.beam_width_deg <= 360.0:
            raise FieldError("beam_width_deg", f"must be <= 360, got {self.beam_width_deg}")
        _positive("a0", self.a0)
        _non_negative("attenuation_per_m", self.attenuation_per_m)
        if not 0.0 < self.reflectivity <= 1.0:
            raise FieldError("reflectivity", f"must lie in (0, 1], got {self.reflectivity}")
        if self.reflectivity == 1.0:  # a map's wall may have Cr = 1; the nominal may not
            raise FieldError(
                "reflectivity",
                "must be < 1: the classifiers tell a corner (N = 2) from a wall (N = 1) by "
                "N ln Cr (eq. 7 divides by ln Cr), which is 0 at Cr = 1; give a perfect "
                "reflector its own reflectivity in the map instead",
            )
        _non_negative("reflectivity_jitter", self.reflectivity_jitter)
        if not self.reflectivity_jitter <= 1.0:  # e^±3 already spans Cr over a factor 400
            raise FieldError(
                "reflectivity_jitter",
                f"must be <= 1 (a std of ln Cr), got {self.reflectivity_jitter}",
            )
        _positive("detection_threshold", self.detection_threshold)
        if self.n_pulses < 1:
            raise FieldError("n_pulses", f"must be >= 1, got {self.n_pulses}")
        _non_negative("amplitude_noise_rel", self.amplitude_noise_rel)
        _non_negative("amplitude_noise_abs", self.amplitude_noise_abs)
        _non_negative("range_noise_m", self.range_noise_m)
        _probability("miss_rate", self.miss_rate)
        _probability("spurious_rate", self.spurious_rate)
        _positive("range_tolerance_m", self.range_tolerance_m)
        if self.max_gap_bearings < 0:
            raise FieldError("max_gap_bearings", f"must be >= 0, got {self.max_gap_bearings}")
        if self.min_group_bearings < 1:
            raise FieldError("min_group_bearings", f"must be >= 1, got {self.min_group_bearings}")
        if not self.valley_ratio > 1.0:
            raise FieldError("valley_ratio", f"must be > 1, got {self.valley_ratio}")
        if self.peak_fit_half_width < 1:
            raise FieldError("peak_fit_half_width", f"must be >= 1, got {self.peak_fit_half_width}")
        if self.classifier not in ("eq7", "profile"):
            raise FieldError(
                "classifier", f"must be one of 'eq7', 'profile', got {self.classifier!r}"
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
        Nominal wheel radius the odometry assumes, metres.
    wheelbase_m
        Nominal distance between the wheels the odometry assumes, metres.
    radius_error_right, radius_error_left
        Systematic wheel-radius scale errors, real radius / nominal − 1 (dimensionless,
        in (−0.5, 0.5)): the encoders under-report the distance of a larger wheel.
    wheelbase_error
        Systematic wheelbase scale error, real / nominal − 1 (dimensionless, in
        (−0.5, 0.5)): a wider real wheelbase makes in-place turns read too large.
    k_right_m2_per_m, k_left_m2_per_m
        Random error of each wheel's reading: variance per metre the wheel rolls, m²/m,
        > 0.
    k_slip_m2_per_m
        Random skid of the robot's centre, forward and sideways: variance per metre the
        wheels roll, m²/m, > 0.
    calibration_sigma_radius
        How well the robot's wheel radii are known: the standard deviation of each wheel's
        radius scale error as the estimators believe it (dimensionless, >= 0). It only
        widens the increments' covariance; the simulated errors are
        ``radius_error_right`` and ``radius_error_left``. 0: the covariance models the
        random error alone.
    calibration_sigma_wheelbase
        The same for the wheelbase scale error (dimensionless, >= 0; the simulated error
        is ``wheelbase_error``).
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
        _positive("wheel_radius_m", self.wheel_radius_m)
        _positive("wheelbase_m", self.wheelbase_m)
        for name in ("radius_error_right", "radius_error_left", "wheelbase_error"):
            if not -0.5 < getattr(self, name) < 0.5:
                raise FieldError(name, f"must lie in (-0.5, 0.5), got {getattr(self, name)}")
        _positive("k_right_m2_per_m", self.k_right_m2_per_m)
        _positive("k_left_m2_per_m", self.k_left_m2_per_m)
        _positive("k_slip_m2_per_m", self.k_slip_m2_per_m)
        _non_negative("calibration_sigma_radius", self.calibration_sigma_radius)
        _non_negative("calibration_sigma_wheelbase", self.calibration_sigma_wheelbase)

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
        χ²₂ quantile of the validation gate (0.99 → d² < 9.21).
    ambiguity_margin
        A feature whose two best map candidates are both inside the gate with squared
        Mahalanobis distances less than this apart is rejected as ambiguous.
    visibility_margin_m
        Candidate walls are those visible from the predicted position within the sonar range
        plus this margin, and walls whose perpendicular foot misses the segment by less.
    robust_kernel
        ``"none"``, ``"huber"`` or ``"cauchy"`` on the sonar factors.
    robust_kernel_param
        The kernel's threshold in whitened units (standard deviations).
    line_factor_form
        ``"auto"``: a step's wall measurements become built-in pose priors with the same
        linearization where that is exact (no kernel, diagonal covariances, known map),
        the stacked custom factor otherwise. ``"stacked"``: always the stacked factor.
    map_sigma_alpha_deg, map_sigma_rho_m
        Standard deviations of every map line's ``[α, ρ]``. Both 0: the map is known
        exactly. Both > 0: the graph estimators make the lines variables with this prior
        and refine them; the EKF adds the line covariance to each innovation (eq. 5).
    initial_sigma_xy_m, initial_sigma_theta_deg
        Standard deviations of the initial pose (prior on the first pose).
    relinearize_threshold
        iSAM2 relinearizes a variable whose tangent update exceeds this.
    relinearize_skip
        iSAM2 checks for relinearization every this many updates.
    isam2_segment_steps
        With a known map, iSAM2 starts a fresh Bayes tree every this many steps, seeded
        with a prior from the last pose's estimate and marginal, so an update's cost stays
        bounded (see ``graphloc.estimators.isam2``); ``finish`` still smooths the whole
        graph. An integer >= 0; 0: one tree for the whole run.
    fixed_lag_steps
        Window of the fixed-lag smoother, in steps.
    kidnap_nis_threshold
        A step is suspicious when the median over its features of the nearest candidate's
        squared Mahalanobis distance exceeds this (χ²₂ at 0.999 → 13.8).
    kidnap_steps
        A kidnapping is declared after this many consecutive suspicious steps.
    recovery_sigma_xy_m, recovery_sigma_theta_deg
        A suspicious step is re-associated with the odometry noise inflated by these
        standard deviations (a wheel slip the odometry did not see); both 0: off.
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
        _probability("gate_probability", self.gate_probability, open_interval=True)
        _non_negative("ambiguity_margin", self.ambiguity_margin)
        _non_negative("visibility_margin_m", self.visibility_margin_m)
        if self.robust_kernel not in ("none", "huber", "cauchy"):
            raise FieldError(
                "robust_kernel",
                f"must be one of 'none', 'huber', 'cauchy', got {self.robust_kernel!r}",
            )
        _positive("robust_kernel_param", self.robust_kernel_param)
        if self.line_factor_form not in ("auto", "stacked"):
            raise FieldError(
                "line_factor_form",
                f"must be one of 'auto', 'stacked', got {self.line_factor_form!r}",
            )
        _non_negative("map_sigma_alpha_deg", self.map_sigma_alpha_deg)
        _non_negative("map_sigma_rho_m", self.map_sigma_rho_m)
        if (self.map_sigma_alpha_deg > 0) != (self.map_sigma_rho_m > 0):
            raise FieldError(
                "map_sigma_rho_m" if self.map_sigma_alpha_deg > 0 else "map_sigma_alpha_deg",
                "map_sigma_alpha_deg and map_sigma_rho_m must both be 0 (known map) or both > 0",
            )
        _positive("initial_sigma_xy_m", self.initial_sigma_xy_m)
        _positive("initial_sigma_theta_deg", self.initial_sigma_theta_deg)
        _positive("relinearize_threshold", self.relinearize_threshold)
        if self.relinearize_skip < 1:
            raise FieldError("relinearize_skip", f"must be >= 1, got {self.relinearize_skip}")
        seg = self.isam2_segment_steps
        # Checked here too, not only by the loader: True or 2.5 from code would pass `>= 0`.
        if isinstance(seg, bool) or not isinstance(seg, int | np.integer):
            raise FieldError(
                "isam2_segment_steps", f"must be an integer, got {type(seg).__name__} {seg!r}"
            )
        if seg < 0:
            raise FieldError("isam2_segment_steps", f"must be >= 0, got {seg}")
        if self.fixed_lag_steps < 1:
            raise FieldError("fixed_lag_steps", f"must be >= 1, got {self.fixed_lag_steps}")
        _positive("kidnap_nis_threshold", self.kidnap_nis_threshold)
        if self.kidnap_steps < 1:
            raise FieldError("kidnap_steps", f"must be >= 1, got {self.kidnap_steps}")
        _non_negative("recovery_sigma_xy_m", self.recovery_sigma_xy_m)
        _non_negative("recovery_sigma_theta_deg", self.recovery_sigma_theta_deg)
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
    ghost_rate
        Mean number of ghost walls (multipath: a real wall seen mirrored about another,
        at a longer range) added to each sweep's features, in [0, 100].
    ghost_start_step, ghost_end_step
        The stops whose sweeps receive ghosts, inclusive (``ghost_end_step = -1``: to the
        last stop).
    misclassification_rate
        Probability that a feature's class is flipped (wall reported as corner and back),
        in [0, 1].
    misclassification_start_step, misclassification_end_step
        The stops whose features may be flipped, inclusive (``-1``: to the last stop).
    slip_step, slip_m, slip_rad
        Wheel slip: at ``slip_step`` the odometry increment gains a forward error of
        ``slip_m`` metres and a heading error of ``slip_rad`` radians that the robot did
        not move.
    kidnap_step, kidnap_skip_steps
        Kidnapping: before ``kidnap_step`` the robot is carried ``kidnap_skip_steps`` stops
        ahead along its path; odometry reports only the ordinary step.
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
        _non_negative("dropout_steps", self.dropout_steps)
        _non_negative("ghost_rate", self.ghost_rate)
        if not self.ghost_rate <= MAX_GHOST_RATE:
            raise FieldError(
                "ghost_rate",
                f"must be <= {MAX_GHOST_RATE:g} ghosts per sweep, got {self.ghost_rate}",
            )
        _probability("misclassification_rate", self.misclassification_rate)
        _non_negative("kidnap_skip_steps", self.kidnap_skip_steps)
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
