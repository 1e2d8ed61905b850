"""``[estimators]``: the estimators' settings, and the checks across sections."""

from __future__ import annotations

import dataclasses
import math
from typing import Any, Literal

import numpy as np

from factors.line_factors import ROBUST_KERNEL_THRESHOLDS
from graphloc.config.odometry import OdometryConfig
from graphloc.config.ranges import (
    MAX_STOPS,
    check_in,
    check_off_or_in,
)
from graphloc.errors import FieldError, shown, toml_type

__all__ = ["DEFAULT_KERNEL_PARAM", "EstimatorsConfig", "check_calibration_prior"]

#: ``robust_kernel_param`` when a setting leaves it out: each kernel's threshold of 95 %
#: efficiency under Gaussian noise (Huber 1.345, Cauchy 2.3849). Without a kernel the value
#: is unused; it reads as Huber's.
DEFAULT_KERNEL_PARAM: dict[str, float] = {
    **ROBUST_KERNEL_THRESHOLDS,
    "none": ROBUST_KERNEL_THRESHOLDS["huber"],
}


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
        The kernel's threshold in whitened units (standard deviations); left out
        (``None``): the kernel's own, :data:`DEFAULT_KERNEL_PARAM` (the object then holds
        that number). ``robust_kernel_param`` in ``[0.001, 1000]``.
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
    calibrate_odometry
        ``true``: the estimators estimate the odometry's scale errors
        ``c = [e_R, e_L, e_b]`` (wheel radii, wheelbase) as states, with a prior from
        ``odometry.calibration_sigma_radius`` and ``calibration_sigma_wheelbase``: the
        graph estimators hold one variable ``c`` linked to every odometry factor, the EKF
        a six-dimensional state (see ``factors.odometry_factors``); the increments'
        covariance then leaves out the term those sigmas otherwise add to it. A bool.
    sonar_noise
        A ``graphloc calibrate`` file (relative to the scenario file) whose σφ, σr the
        features' covariances use instead of ``[sonar]``'s; ``""``: ``[sonar]``'s.
    use_corners, ekf_frame
        Fuse corners (``False``: walls only); the EKF's covariance frame, ``"body"`` (the
        Pose2 tangent) or ``"world"`` (the paper's equations in ``[x, y, θ]``).
    preset
        ``"paper"``: walls only, the world-frame EKF, the eq. 7 classifier; or ``"none"``.
    """

    gate_probability: float = 0.99
    ambiguity_margin: float = 1.0
    visibility_margin_m: float = 0.3
    robust_kernel: Literal["none", "huber", "cauchy"] = "none"
    robust_kernel_param: float | None = None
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
    calibrate_odometry: bool = False
    sonar_noise: str = ""
    use_corners: bool = True
    ekf_frame: Literal["body", "world"] = "body"
    preset: Literal["none", "paper"] = "none"

    def with_changes(self, **changes: Any) -> EstimatorsConfig:
        """A copy with some fields replaced (``dataclasses.replace``, checked the same way).

        A kernel set without its threshold takes that kernel's own
        (:data:`DEFAULT_KERNEL_PARAM`), not the threshold this object holds for its kernel.
        """
        if "robust_kernel" in changes:
            changes.setdefault("robust_kernel_param", None)
        return dataclasses.replace(self, **changes)

    def __post_init__(self) -> None:
        for name, allowed in (("ekf_frame", ("body", "world")), ("preset", ("none", "paper"))):
            if getattr(self, name) not in allowed:
                raise FieldError(
                    name, f"must be one of {allowed}, got {shown(getattr(self, name))}"
                )
        if self.preset == "paper" and (self.use_corners or self.ekf_frame != "world"):
            field = "use_corners" if self.use_corners else "ekf_frame"
            raise FieldError(field, "preset 'paper' needs use_corners = false, ekf_frame = 'world'")
        check_in("gate_probability", self.gate_probability, 0.0, 1.0, lo_open=True, hi_open=True)
        if not isinstance(self.calibrate_odometry, bool | np.bool_):
            raise FieldError(
                "calibrate_odometry",
                f"must be true or false, got {toml_type(self.calibrate_odometry)} "
                f"{shown(self.calibrate_odometry)}",
            )
        check_in("ambiguity_margin", self.ambiguity_margin, 0.0, 1e6)
        check_in("visibility_margin_m", self.visibility_margin_m, 0.0, 100.0)
        if self.robust_kernel not in ("none", "huber", "cauchy"):
            raise FieldError(
                "robust_kernel",
                f'must be one of "none", "huber", "cauchy", got {shown(self.robust_kernel)}',
            )
        if self.robust_kernel_param is None:
            # Set once here: the frozen object and its config.json hold the value used.
            object.__setattr__(
                self, "robust_kernel_param", DEFAULT_KERNEL_PARAM[self.robust_kernel]
            )
        check_in("robust_kernel_param", self.robust_kernel_param, 1e-3, 1e3)
        if self.line_factor_form not in ("auto", "stacked"):
            raise FieldError(
                "line_factor_form",
                f'must be one of "auto", "stacked", got {shown(self.line_factor_form)}',
            )
        check_in("map_sigma_alpha_deg", self.map_sigma_alpha_deg, 0.0, 90.0)
        check_in("map_sigma_rho_m", self.map_sigma_rho_m, 0.0, 100.0)
        check_off_or_in("map_sigma_alpha_deg", self.map_sigma_alpha_deg, 1e-6, 90.0)
        check_off_or_in("map_sigma_rho_m", self.map_sigma_rho_m, 1e-6, 100.0)
        if (self.map_sigma_alpha_deg > 0) != (self.map_sigma_rho_m > 0):
            raise FieldError(
                "map_sigma_rho_m" if self.map_sigma_alpha_deg > 0 else "map_sigma_alpha_deg",
                "map_sigma_alpha_deg and map_sigma_rho_m must both be 0 (known map) or both > 0",
            )
        check_in("initial_sigma_xy_m", self.initial_sigma_xy_m, 1e-6, 1e3)
        check_in("initial_sigma_theta_deg", self.initial_sigma_theta_deg, 1e-6, 180.0)
        check_in("relinearize_threshold", self.relinearize_threshold, 1e-9, 1e3)
        check_in("relinearize_skip", self.relinearize_skip, 1, MAX_STOPS)
        seg = self.isam2_segment_steps
        # Checked here too, not only by the loader: True or 2.5 from code would pass `>= 0`.
        if isinstance(seg, bool) or not isinstance(seg, int | np.integer):
            raise FieldError("isam2_segment_steps", f"must be an integer, got {shown(seg)}")
        check_in("isam2_segment_steps", seg, 0, MAX_STOPS)
        check_in("fixed_lag_steps", self.fixed_lag_steps, 1, 100_000)
        check_in("kidnap_nis_threshold", self.kidnap_nis_threshold, 1e-3, 1e6)
        check_in("kidnap_steps", self.kidnap_steps, 1, MAX_STOPS)
        check_in("recovery_sigma_xy_m", self.recovery_sigma_xy_m, 0.0, 1e3)
        check_in("recovery_sigma_theta_deg", self.recovery_sigma_theta_deg, 0.0, 180.0)
        check_off_or_in("recovery_sigma_xy_m", self.recovery_sigma_xy_m, 1e-6, 1e3)
        check_off_or_in("recovery_sigma_theta_deg", self.recovery_sigma_theta_deg, 1e-6, 180.0)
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


def check_calibration_prior(odometry: OdometryConfig, estimators: EstimatorsConfig) -> None:
    """Refuse ``calibrate_odometry`` with a calibration sigma of 0.

    The calibration state's prior is ``diag(σ_r², σ_r², σ_b²)``: both sigmas must be > 0.

    Raises
    ------
    FieldError
        Naming ``odometry.calibration_sigma_radius`` or ``calibration_sigma_wheelbase``.
    """
    if not estimators.calibrate_odometry:
        return
    for name in ("calibration_sigma_radius", "calibration_sigma_wheelbase"):
        if not getattr(odometry, name) > 0:
            raise FieldError(
                f"odometry.{name}",
                f"must be > 0 when estimators.calibrate_odometry is true (the prior of the "
                f"calibration state), got {getattr(odometry, name)}",
            )
