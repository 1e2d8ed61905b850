"""Robot motion: stop-and-go path following and differential-drive odometry.

**Path.** The robot starts at the first waypoint facing the second and drives the
polyline leg by leg. A leg of length ``L`` is split into ``n = ceil(L / step_m)`` equal
steps (so no step exceeds ``step_m`` and every waypoint is a stop). At a waypoint the robot
turns in place towards the next leg as the first part of the next step. ``laps`` repeats
the waypoint list; a list that does not end at its first waypoint is closed by a leg back
to it between laps.

**Odometry.** One step from stop ``i`` to stop ``i+1`` (relative pose ``(dx, dy, dθ)`` in
the frame of stop ``i``) is driven as *turn φ1 in place, straight s, turn φ2 in place*,
``s = |(dx, dy)|``, ``φ1 = atan2(dy, dx)``, ``φ2 = dθ − φ1``. The real robot's wheels
(radius ``r(1 + e_R)``, ``r(1 + e_L)``, wheelbase ``b(1 + e_b)``) roll

    turn φ:  d_R = +b(1 + e_b) φ / 2,  d_L = −b(1 + e_b) φ / 2;     straight s:  d_R = d_L = s.

The encoders, read with the nominal radius, report ``d̃ = d / (1 + e) + w``, with a random
error ``w ~ N(0, k |d|)`` per wheel and portion (variance growing with the distance the
wheel rolls, ``k`` in m²/m). The odometry integrates each portion as a circular arc with
the nominal wheelbase,

    Δs = (d̃_R + d̃_L) / 2,   Δθ = (d̃_R − d̃_L) / b,
    Δx = Δs sin Δθ / Δθ,     Δy = Δs (1 − cos Δθ) / Δθ,

and composes the three arcs: ``Δ = A ⊕ B ⊕ C``. Finally a skid term ``Pose2(ξ)``,
``ξ = [ξx, ξy, 0] ~ N(0, k_slip · D · I₂)`` with ``D`` the mean distance the wheels rolled,
is composed on the right (it keeps the increment's covariance full rank: one arc alone has
Δy tied to Δθ).

**Covariance** in GTSAM's Pose2 tangent at the increment (``retract(δ) = Δ · Expmap(δ)``):
with ``J_P`` the body-tangent Jacobian of arc ``P`` w.r.t. its two wheel readings,

    J_A' = Ad((B ⊕ C)⁻¹) J_A,   J_B' = Ad(C⁻¹) J_B,   J_C' = J_C,
    Σ = Σ_P J_P' diag(k_R |d̃_R|, k_L |d̃_L|) J_P'ᵀ + k_slip D diag(1, 1, 0),

computed from the *measured* readings (what the robot knows). The systematic errors
``e_R``, ``e_L``, ``e_b`` are a bias this covariance does not model, as on a real robot.

**Calibration uncertainty.** A robot whose calibration is known only to within ``σ_r``
(each wheel radius's scale error, ``calibration_sigma_radius``) and ``σ_b`` (the
wheelbase's, ``calibration_sigma_wheelbase``) can let the covariance carry it:

    Σ += J_e diag(σ_r², σ_r², σ_b²) J_eᵀ,     J_e = Σ_P J_P' G_P,
    G_P = ∂(d̃_R, d̃_L)/∂(e_R, e_L, e_b) at e = 0 = [[−d̃_R, 0, τ_P d̃_R], [0, −d̃_L, τ_P d̃_L]],

with ``τ_P = 1`` for the two turns (their rolls scale with the real wheelbase) and 0 for
the straight: ``J_e`` (3 × 3, same tangent as ``Σ``) is how the reported increment would
move if the real radii and wheelbase differed from the nominal ones by those scale
factors. The bias is constant over a run, but each step's term treats it as drawn afresh,
independent of the other steps': every increment's covariance covers the bias's effect on
that step (matched to it per step), while over ``n`` steps the modelled errors add up as
``√n`` where the bias's grow as ``n``. It is not an exact model of a bias (that needs the
three errors as estimated states); it is a cheap one for filter consistency: the
estimators stop trusting the part of each increment the calibration leaves uncertain,
with no change to their state. Both sigmas 0 (the default): no term, ``Σ`` as above.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import gtsam
import numpy as np

from factors import wrap_angle
from graphloc.config import OdometryConfig
from graphloc.measurements import OdometryIncrement

__all__ = [
    "DiffDriveOdometry",
    "calibration_jacobian",
    "compose",
    "compose_increments",
    "path_legs",
    "plan_stops",
    "simulate_odometry",
    "turn_straight_turn",
    "wheel_arc",
]

_SERIES_EPS = 1e-4  # |Δθ| below this: Taylor series for sin t / t and (1 − cos t) / t
_COV_FLOOR = 1e-12  # added to the covariance diagonal so a standstill stays invertible
N_NORMALS_PER_STEP = 8
"""Standard normals drawn per step: 3 portions × (right, left) wheel, then skid x, y."""


def _pose(xyt: np.ndarray) -> gtsam.Pose2:
    return gtsam.Pose2(float(xyt[0]), float(xyt[1]), float(xyt[2]))


def _xyt(pose: gtsam.Pose2) -> np.ndarray:
    return np.array([pose.x(), pose.y(), pose.theta()])


def compose(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a ⊕ b`` for poses ``[x, y, θ]`` (``b`` expressed in the frame of ``a``)."""
    return _xyt(_pose(a).compose(_pose(b)))


def compose_increments(pose0: np.ndarray, increments: Sequence[OdometryIncrement]) -> np.ndarray:
    """Dead reckoning: ``pose0`` composed with each increment in turn, shape (n+1, 3)."""
    out = [np.asarray(pose0, dtype=float)]
    for inc in increments:
        out.append(compose(out[-1], inc.delta))
    return np.array(out)


def wheel_arc(
    d_right_m: float, d_left_m: float, wheelbase_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """The circular arc driven by two wheel displacements, and its Jacobian.

    Parameters
    ----------
    d_right_m, d_left_m
        Distances rolled by the right and left wheels, metres (negative: backwards).
    wheelbase_m
        Distance between the wheels, metres.

    Returns
    -------
    delta : numpy.ndarray
        ``[dx_m, dy_m, dθ_rad]`` in the frame at the arc's start, shape (3,).
    J_delta_wheels : numpy.ndarray
        Derivative of ``delta`` in the Pose2 body tangent at its end w.r.t.
        ``[d_right, d_left]``, shape (3, 2).
    """
    ds = 0.5 * (d_right_m + d_left_m)
    dth = (d_right_m - d_left_m) / wheelbase_m
    if abs(dth) < _SERIES_EPS:
        t2 = dth * dth
        c, s = 1.0 - t2 / 6.0, dth / 2.0 - dth * t2 / 24.0
        dc, ds_ = -dth / 3.0, 0.5 - t2 / 8.0
    else:
        c, s = math.sin(dth) / dth, (1.0 - math.cos(dth)) / dth
        dc = (dth * math.cos(dth) - math.sin(dth)) / (dth * dth)
        ds_ = (dth * math.sin(dth) - (1.0 - math.cos(dth))) / (dth * dth)
    delta = np.array([ds * c, ds * s, dth])
    # d[x, y, θ]/d[Δs, Δθ] in the start frame, then rotate the translation into the end frame.
    J_start = np.array([[c, ds * dc], [s, ds * ds_], [0.0, 1.0]])
    ct, st = math.cos(dth), math.sin(dth)
    rot_t = np.array([[ct, st, 0.0], [-st, ct, 0.0], [0.0, 0.0, 1.0]])
    J_twist_wheels = np.array([[0.5, 0.5], [1.0 / wheelbase_m, -1.0 / wheelbase_m]])
    return delta, rot_t @ J_start @ J_twist_wheels


def _integrate(
    readings: np.ndarray, wheelbase_m: float
) -> tuple[gtsam.Pose2, tuple[np.ndarray, np.ndarray, np.ndarray]]:
    """The three arcs composed, and each arc's wheel Jacobian in the end tangent."""
    (a, J_a), (b, J_b), (c, J_c) = (wheel_arc(right, left, wheelbase_m) for right, left in readings)
    pc = _pose(c)
    bc = _pose(b).compose(pc)
    # Each arc's tangent moved to the end of the increment: Ad(rest⁻¹).
    jacobians = (bc.inverse().AdjointMap() @ J_a, pc.inverse().AdjointMap() @ J_b, J_c)
    return _pose(a).compose(bc), jacobians


_TURN_PORTIONS = np.array([1.0, 0.0, 1.0])  # τ_P: rolls that scale with the real wheelbase


def _calibration_jacobian(readings: np.ndarray, jacobians: Sequence[np.ndarray]) -> np.ndarray:
    J_e = np.zeros((3, 3))
    for J, (right, left), turn in zip(jacobians, readings, _TURN_PORTIONS, strict=True):
        G = np.array([[-right, 0.0, turn * right], [0.0, -left, turn * left]])
        J_e += J @ G
    return J_e


def calibration_jacobian(readings: np.ndarray, wheelbase_m: float) -> np.ndarray:
    """How the reported increment moves with the robot's calibration errors.

    Parameters
    ----------
    readings
        The wheel readings of one step, ``[[d̃_R, d̃_L]] × (turn, straight, turn)``, metres,
        shape (3, 2).
    wheelbase_m
        Nominal wheelbase the odometry integrates with, metres.

    Returns
    -------
    numpy.ndarray
        ``J_e``: derivative of the increment, in the Pose2 tangent at the increment, w.r.t.
        the scale errors ``[e_R, e_L, e_b]`` at 0, shape (3, 3).
    """
    readings = np.asarray(readings, dtype=float).reshape(3, 2)
    _, jacobians = _integrate(readings, wheelbase_m)
    return _calibration_jacobian(readings, jacobians)


def turn_straight_turn(delta: np.ndarray) -> tuple[float, float, float]:
    """The step ``delta = [dx_m, dy_m, dθ_rad]`` driven as turn, straight, turn.

    Returns ``(φ₁_rad, s_m, φ₂_rad)``: turn on the spot towards the goal, drive the straight
    line, turn to the goal's heading (at a standstill the whole turn is ``φ₁``).
    """
    dx, dy, dth = (float(v) for v in delta)
    s = math.hypot(dx, dy)
    if s > 1e-12:
        phi1 = math.atan2(dy, dx)
        return phi1, s, wrap_angle(dth - phi1)
    return wrap_angle(dth), 0.0, 0.0


@dataclass(frozen=True)
class DiffDriveOdometry:
    """A differential-drive robot's wheel odometry with systematic and random errors.

    Parameters
    ----------
    config
        Nominal geometry, systematic scale errors and random-error rates.
    """

    config: OdometryConfig

    def wheel_rolls(self, delta_true: np.ndarray) -> np.ndarray:
        """True wheel displacements for one step, ``[[d_R, d_L]] × (turn, straight, turn)``.

        Parameters
        ----------
        delta_true
            True relative motion ``[dx_m, dy_m, dθ_rad]`` in the frame of the previous stop.

        Returns
        -------
        numpy.ndarray
            Shape (3, 2), metres, the real robot's geometry (with ``e_b``).
        """
        phi1, s, phi2 = turn_straight_turn(delta_true)
        half_b = 0.5 * self.config.wheelbase_m * (1.0 + self.config.wheelbase_error)
        return np.array([[half_b * phi1, -half_b * phi1], [s, s], [half_b * phi2, -half_b * phi2]])

    def measure(
        self, delta_true: np.ndarray, normals: np.ndarray | None = None
    ) -> OdometryIncrement:
        """The odometry increment the robot reports for one true step.

        Parameters
        ----------
        delta_true
            True relative motion ``[dx_m, dy_m, dθ_rad]`` in the frame of the previous stop.
        normals
            ``N_NORMALS_PER_STEP`` standard normals (wheel errors of the three portions,
            right then left, then skid x and y), or ``None`` for no random error (the
            systematic errors still apply).

        Returns
        -------
        OdometryIncrement
            The measured increment, its covariance (Pose2 body tangent) and the distance
            the robot's centre drove, metres.
        """
        cfg = self.config
        rolls_true = self.wheel_rolls(delta_true)
        scale = np.array(
            [1.0 / (1.0 + cfg.radius_error_right), 1.0 / (1.0 + cfg.radius_error_left)]
        )
        k = np.array([cfg.k_right_m2_per_m, cfg.k_left_m2_per_m])
        rolls = rolls_true * scale
        travel_m = float(np.abs(rolls_true).sum() / 2.0)
        if normals is not None:
            normals = np.asarray(normals, dtype=float).reshape(N_NORMALS_PER_STEP)
            rolls = rolls + np.sqrt(k * np.abs(rolls_true)) * normals[:6].reshape(3, 2)
        delta_pose, jacobians = _integrate(rolls, cfg.wheelbase_m)
        cov = np.zeros((3, 3))
        for J, roll in zip(jacobians, rolls, strict=True):
            cov += J @ np.diag(k * np.abs(roll)) @ J.T
        travel_meas = float(np.abs(rolls).sum() / 2.0)
        cov[0, 0] += cfg.k_slip_m2_per_m * travel_meas
        cov[1, 1] += cfg.k_slip_m2_per_m * travel_meas
        J_e = _calibration_jacobian(rolls, jacobians)
        sigma_r2, sigma_b2 = cfg.calibration_sigma_radius**2, cfg.calibration_sigma_wheelbase**2
        prior_c = np.diag([sigma_r2, sigma_r2, sigma_b2])
        random_cov = 0.5 * (cov + cov.T) + _COV_FLOOR * np.eye(3)
        if cfg.calibration_sigma_radius > 0.0 or cfg.calibration_sigma_wheelbase > 0.0:
            cov = cov + J_e @ prior_c @ J_e.T
        if normals is not None:
            skid = math.sqrt(cfg.k_slip_m2_per_m * travel_m) * normals[6:8]
            delta_pose = delta_pose.compose(gtsam.Pose2(float(skid[0]), float(skid[1]), 0.0))
        cov = 0.5 * (cov + cov.T) + _COV_FLOOR * np.eye(3)
        return OdometryIncrement(
            delta=_xyt(delta_pose),
            covariance=cov,
            distance_m=abs(float(rolls[1].mean())),
            calibration_jacobian=J_e,
            calibration_covariance=prior_c,
            random_covariance=random_cov,
            wheel_rolls_m=rolls,
        )


def simulate_odometry(
    true_poses: np.ndarray,
    config: OdometryConfig,
    rng: np.random.Generator | None,
) -> list[OdometryIncrement]:
    """Odometry increments between consecutive true poses.

    Parameters
    ----------
    true_poses
        Ground truth ``[x_m, y_m, θ_rad]`` per stop, world frame, shape (n, 3).
    config
        The odometry model.
    rng
        Draws ``(n − 1, N_NORMALS_PER_STEP)`` standard normals in one call (step-major);
        ``None``: no random error (systematic errors still apply).

    Returns
    -------
    list of OdometryIncrement
        ``n − 1`` increments; increment ``i`` is the motion from stop ``i`` to ``i + 1``.
    """
    poses = np.asarray(true_poses, dtype=float).reshape(-1, 3)
    n_steps = max(len(poses) - 1, 0)
    normals = None if rng is None else rng.standard_normal((n_steps, N_NORMALS_PER_STEP))
    robot = DiffDriveOdometry(config)
    return [
        robot.measure(
            _xyt(_pose(poses[i]).between(_pose(poses[i + 1]))),
            None if normals is None else normals[i],
        )
        for i in range(n_steps)
    ]


def path_legs(
    waypoints: Sequence[Sequence[float]], laps: int
) -> list[tuple[np.ndarray, np.ndarray]]:
    """The straight legs ``(from_xy, to_xy)`` the robot drives, laps included."""
    wps = [np.asarray(w, dtype=float) for w in waypoints]
    seq = list(wps)
    closed = np.hypot(*(wps[-1] - wps[0])) < 1e-9
    for _ in range(laps - 1):
        seq += wps[1:] if closed else wps
    return [
        (seq[i], seq[i + 1]) for i in range(len(seq) - 1) if np.hypot(*(seq[i + 1] - seq[i])) > 1e-9
    ]


def plan_stops(waypoints: Sequence[Sequence[float]], step_m: float, laps: int = 1) -> np.ndarray:
    """True poses of the stops of a stop-and-go run along the waypoints.

    Parameters
    ----------
    waypoints
        ``[[x_m, y_m], ...]``, world frame, at least two.
    step_m
        Longest distance between two stops, metres (legs split into equal steps).
    laps
        How many times the waypoint list is driven.

    Returns
    -------
    numpy.ndarray
        ``[x_m, y_m, θ_rad]`` per stop, shape (n, 3); the first is the first waypoint facing
        the second, each stop's heading is that of the leg it arrived on.
    """
    legs = path_legs(waypoints, laps)
    if not legs:
        raise ValueError("the path has no leg of non-zero length")
    a0, b0 = legs[0]
    poses = [np.array([a0[0], a0[1], math.atan2(b0[1] - a0[1], b0[0] - a0[0])])]
    for a, b in legs:
        d = b - a
        length = float(np.hypot(*d))
        heading = math.atan2(d[1], d[0])
        n = max(1, math.ceil(length / step_m - 1e-6))
        for j in range(1, n + 1):
            p = b if j == n else a + d * (j / n)
            poses.append(np.array([p[0], p[1], heading]))
    return np.array(poses)
