"""``[odometry]``: the differential-drive wheels and their errors."""

from __future__ import annotations

import dataclasses

from graphloc.config.ranges import (
    check_in,
)

__all__ = ["OdometryConfig"]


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
        random error alone. With ``estimators.calibrate_odometry`` it is instead the
        prior of the estimated radius errors (then > 0), and the covariance carries the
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
        check_in("wheel_radius_m", self.wheel_radius_m, 1e-3, 10.0)
        check_in("wheelbase_m", self.wheelbase_m, 1e-3, 100.0)
        for name in ("radius_error_right", "radius_error_left", "wheelbase_error"):
            check_in(name, getattr(self, name), -0.5, 0.5, lo_open=True, hi_open=True)
        for name in ("k_right_m2_per_m", "k_left_m2_per_m", "k_slip_m2_per_m"):
            check_in(name, getattr(self, name), 1e-15, 1.0)
        check_in("calibration_sigma_radius", self.calibration_sigma_radius, 0.0, 0.5)
        check_in("calibration_sigma_wheelbase", self.calibration_sigma_wheelbase, 0.0, 0.5)

    @property
    def systematic(self) -> bool:
        """Whether any systematic (bias) error is set."""
        return any((self.radius_error_right, self.radius_error_left, self.wheelbase_error))
