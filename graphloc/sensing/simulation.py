"""A whole simulated run: true stops, odometry, and a sonar sweep with its features per stop.

**Random streams.** One ``numpy.random.Generator`` is made from the seed
(``default_rng(seed)``) and split with ``Generator.spawn(3)`` into

1. the odometry stream: ``simulate_odometry`` draws all steps' wheel and skid errors in
   one call (``(n − 1, 8)`` standard normals, step-major);
2. the sonar stream: one ``sense`` call per stop, in stop order, from stop 0 (with
   ``[path] continuous``, one sweep taken while driving per stop instead:
   :mod:`graphloc.sensing.moving`);
3. the fault stream: :func:`graphloc.sensing.faults.apply_faults` on the clean run;

and the start pose the estimators are told comes from a fourth,
``SeedSequence(seed, spawn_key=(3,))`` (:func:`initial_estimate`); the walls' persistent
surface errors, when ``[sonar]`` switches them on, from a fifth,
``SeedSequence(seed, spawn_key=(4,))`` (:class:`SurfaceErrors`).

The features' covariances are the estimators' noise model: the simulator's ``[sonar]``
σφ, σr, or the calibration file ``[estimators] sonar_noise`` names
(:func:`with_noise_model`), while the sweeps keep the
simulator's own noise.
When the scenario's
``[world]`` table makes the true building differ from the map, the true world is drawn
from a sixth, ``SeedSequence(seed, spawn_key=(5,))``
(:func:`graphloc.world.as_built.as_built_world`); the sonar senses the true world, the
estimators get the map.

The streams are independent, so changing the sonar's settings leaves the odometry of a
seed unchanged, and switching a fault on leaves the clean run's draws untouched. Same
scenario and seed: bit-identical run.
"""

from __future__ import annotations

import dataclasses
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Any

import gtsam
import numpy as np

from factors import corner_covariances_from_polar
from graphloc.config import SonarConfig
from graphloc.measurements import Feature, FeatureKind, StepData
from graphloc.sensing.faults import FaultEvent, apply_faults
from graphloc.world.as_built import AsBuiltWorld, as_built_world
from graphloc.world.linemap import LineMap
from graphloc.world.motion import plan_stops, simulate_odometry
from graphloc.world.scenario import Scenario
from graphloc.world.sonar_noise import SonarNoise

__all__ = [
    "SenseFn",
    "SimulatedRun",
    "SurfaceErrors",
    "initial_estimate",
    "sense_with_sonar",
    "simulate_run",
    "with_noise_model",
]

SenseFn = Callable[
    [LineMap, np.ndarray, SonarConfig, np.random.Generator], tuple[Any, tuple[Feature, ...]]
]
"""``sense(world_map, pose_world, sonar_config, rng) -> (scan, features)`` at one stop."""


def sense_with_sonar(
    world_map: LineMap,
    pose_world: np.ndarray,
    config: SonarConfig,
    rng: np.random.Generator,
    wall_offset_m: np.ndarray | None = None,
) -> tuple[Any, tuple[Feature, ...]]:
    """One sweep of the simulated rotary sonar and the features extracted from it.

    ``wall_offset_m``: the walls' persistent range errors at this stop (``None``: none).
    """
    from graphloc.sensing.features import extract_features  # the sonar stack loads on first use
    from graphloc.sensing.sonar import simulate_scan

    scan = simulate_scan(world_map, pose_world, config, rng, wall_offset_m)
    return scan, tuple(extract_features(scan, config).features)


class SurfaceErrors:
    """The persistent per-wall range errors of a run, one stop at a time.

    Parameters
    ----------
    n_walls
        Walls in the map.
    config
        ``surface_offset_sigma_m`` (σ_o), ``surface_ar_sigma_m`` (σ_e) and
        ``surface_ar_coefficient`` (a).
    rng
        A generator of the surface errors' own: ``n_walls`` normals for the offsets, then
        ``n_walls`` per stop for the AR(1).
    """

    def __init__(self, n_walls: int, config: SonarConfig, rng: np.random.Generator) -> None:
        self._rng = rng
        self._a = config.surface_ar_coefficient
        self._sigma = config.surface_ar_sigma_m
        self._offset = config.surface_offset_sigma_m * rng.standard_normal(n_walls)
        self._state: np.ndarray | None = None

    def next_stop(self) -> np.ndarray:
        """``(n_walls,)`` every wall's range error at the next stop, metres."""
        w = self._rng.standard_normal(self._offset.shape[0])
        if self._state is None:
            self._state = self._sigma * w
        else:
            self._state = self._a * self._state + math.sqrt(1.0 - self._a**2) * self._sigma * w
        return self._offset + self._state


@dataclass(frozen=True, eq=False)
class SimulatedRun:
    """A simulated stop-and-go run.

    Attributes
    ----------
    scenario
        The scenario it was simulated from (its ``seed`` is the seed actually used).
    steps
        One ``StepData`` per stop; step 0 has no odometry.
    poses_true
        Ground truth ``[x_m, y_m, θ_rad]`` per stop, world frame, shape (n, 3).
    initial_pose
        ``(3,)`` ``[x_m, y_m, θ_rad]``, the start pose the estimators are given: the true
        first pose perturbed by a draw from their prior (:func:`initial_estimate`).
    faults
        The faults injected by the scenario's ``[faults]`` table, in step order.
    as_built
        The true world when the scenario's ``[world]`` table makes it differ from the map
        (``None``: the world is the map).
    """

    scenario: Scenario
    steps: tuple[StepData, ...]
    poses_true: np.ndarray
    initial_pose: np.ndarray
    faults: tuple[FaultEvent, ...] = ()
    as_built: AsBuiltWorld | None = None

    @property
    def world_true(self) -> LineMap:
        """The walls the sonar sensed: the true world, or the map when they are the same."""
        return self.scenario.world_map if self.as_built is None else self.as_built.world

    @property
    def initial_covariance(self) -> np.ndarray:
        """``(3, 3)`` the body-tangent covariance of :attr:`initial_pose`."""
        return np.asarray(self.scenario.estimators.initial_covariance, dtype=float)

    @property
    def distance_m(self) -> float:
        """Distance driven: the odometry's, or the true path's length without odometry."""
        d = sum(float(s.odometry.distance_m or 0.0) for s in self.steps if s.odometry is not None)
        if d == 0.0:
            p = np.asarray(self.poses_true)[:, :2]
            d = float(np.sum(np.hypot(*np.diff(p, axis=0).T)))
        return d


def with_noise_model(steps: Sequence[StepData], noise: SonarNoise) -> tuple[StepData, ...]:
    """The steps with every feature's covariance from ``noise`` (the estimators' model).

    Walls get ``diag(σφ², σr²)`` of ``noise.walls``; a corner ``q`` gets
    ``G diag(σφ², σr²) Gᵀ`` of ``noise.corners`` at its own bearing and range. Values,
    truth and scans are untouched.
    """
    w, c = noise.walls, noise.corners
    R_wall = np.diag([w.sigma_phi_rad**2, w.sigma_r_m**2])
    out = []
    for step in steps:
        feats = []
        for f in step.features:
            if f.kind == FeatureKind.CORNER:
                z = np.asarray(f.z, dtype=float)
                b, r = np.array([math.atan2(z[1], z[0])]), np.array([math.hypot(z[0], z[1])])
                cov = corner_covariances_from_polar(b, r, c.sigma_phi_rad, c.sigma_r_m)[0]
            else:
                cov = R_wall.copy()
            feats.append(dataclasses.replace(f, covariance=cov))
        out.append(dataclasses.replace(step, features=tuple(feats)))
    return tuple(out)


def initial_estimate(pose_true: np.ndarray, cov0: np.ndarray, seed: int) -> np.ndarray:
    """The start pose the estimators are given: the truth perturbed by the prior.

    ``x̂₀ = x₀ · Exp(e)⁻¹`` with ``e ~ N(0, P₀)``, so ``x̂₀.localCoordinates(x₀) = e``:
    the prior ``(x̂₀, P₀)`` is then exactly as uncertain as it claims, which a Monte Carlo
    consistency test needs. The draw comes from its own stream,
    ``SeedSequence(seed, spawn_key=(3,))``, beside the simulation's.

    Returns
    -------
    numpy.ndarray
        ``(3,)`` ``[x_m, y_m, θ_rad]``, world frame.
    """
    rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(3,)))
    e = rng.multivariate_normal(np.zeros(3), np.asarray(cov0, dtype=float))
    x0 = gtsam.Pose2(float(pose_true[0]), float(pose_true[1]), float(pose_true[2]))
    est = x0.compose(gtsam.Pose2.Expmap(e).inverse())
    return np.array([est.x(), est.y(), est.theta()])


def _sense_moving(
    scenario: Scenario,
    world: LineMap,
    poses: np.ndarray,
    odometry: list[Any],
    stop: int,
    rng: np.random.Generator,
) -> tuple[Any, tuple[Feature, ...]]:
    """The sweep around a stop taken while driving (``[path] continuous``), of ``world``."""
    from graphloc.sensing.moving import sense_while_moving

    return sense_while_moving(
        world, poses, odometry, stop, scenario.path, scenario.sonar, rng, scenario.odometry
    )


def simulate_run(
    scenario: Scenario, seed: int | None = None, sense: SenseFn | None = None
) -> SimulatedRun:
    """Simulate a whole run of a scenario.

    Parameters
    ----------
    scenario
        The scenario (map, path, sonar and odometry settings).
    seed
        Seed of the run's generator; ``None``: ``scenario.seed``.
    sense
        What the robot senses at a stop; default :func:`sense_with_sonar`. With surface
        errors on, it is called with ``wall_offset_m=`` the walls' errors at the stop.

    Returns
    -------
    SimulatedRun
        The steps (odometry from the previous stop, features, truth, raw scan).
    """
    seed = scenario.seed if seed is None else int(seed)
    if seed != scenario.seed:
        scenario = scenario.with_overrides(seed=seed)
    sense = sense_with_sonar if sense is None else sense
    odo_rng, sonar_rng, fault_rng = np.random.default_rng(seed).spawn(3)
    poses = plan_stops(scenario.path.waypoints, scenario.path.step_m, scenario.path.laps)
    poses.setflags(write=False)
    odometry = simulate_odometry(poses, scenario.odometry, odo_rng)
    surface = None
    if scenario.sonar.surface_offset_sigma_m > 0 or scenario.sonar.surface_ar_sigma_m > 0:
        surface_rng = np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(4,)))
        surface = SurfaceErrors(len(scenario.world_map.walls), scenario.sonar, surface_rng)
    as_built = None
    if scenario.world.active:
        as_built = as_built_world(scenario.world_map, scenario.world, scenario.path, seed)
    world = scenario.world_map if as_built is None else as_built.world
    steps = []
    for i, pose in enumerate(poses):
        if scenario.path.continuous:
            scan, features = _sense_moving(scenario, world, poses, odometry, i, sonar_rng)
        elif surface is None:
            scan, features = sense(world, pose, scenario.sonar, sonar_rng)
        else:
            scan, features = sense(
                world, pose, scenario.sonar, sonar_rng, wall_offset_m=surface.next_stop()
            )
        steps.append(
            StepData(
                index=i,
                odometry=None if i == 0 else odometry[i - 1],
                features=tuple(features),
                pose_true=pose,
                scan=scan,
            )
        )
    faulty, events = apply_faults(
        tuple(steps),
        scenario.faults,
        fault_rng,
        sigma_bearing_rad=scenario.sonar.sigma_bearing_rad,
        sigma_range_m=scenario.sonar.sigma_range_m,
    )
    if scenario.sonar_noise is not None:
        faulty = with_noise_model(faulty, scenario.sonar_noise)
    if events:
        poses = np.array([s.pose_true for s in faulty])
        poses.setflags(write=False)
    x0 = initial_estimate(poses[0], scenario.estimators.initial_covariance, seed)
    return SimulatedRun(scenario, faulty, poses, x0, events, as_built)
