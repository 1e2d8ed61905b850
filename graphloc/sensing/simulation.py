"""A whole simulated run: true stops, odometry, and a sonar sweep with its features per stop.

**Random streams.** One ``numpy.random.Generator`` is made from the seed
(``default_rng(seed)``) and split with ``Generator.spawn(3)`` into

1. the odometry stream: ``simulate_odometry`` draws all steps' wheel and skid errors in
   one call (``(n − 1, 8)`` standard normals, step-major);
2. the sonar stream: one ``sense`` call per stop, in stop order, from stop 0;
3. the fault stream: :func:`graphloc.sensing.faults.apply_faults` on the clean run.

The streams are independent, so changing the sonar's settings leaves the odometry of a
seed unchanged, and switching a fault on leaves the clean run's draws untouched. Same
scenario and seed: bit-identical run.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.config import SonarConfig
from graphloc.measurements import Feature, StepData
from graphloc.sensing.faults import FaultEvent, apply_faults
from graphloc.world.linemap import LineMap
from graphloc.world.motion import plan_stops, simulate_odometry
from graphloc.world.scenario import Scenario

__all__ = ["SenseFn", "SimulatedRun", "sense_with_sonar", "simulate_run"]

SenseFn = Callable[
    [LineMap, np.ndarray, SonarConfig, np.random.Generator], tuple[Any, tuple[Feature, ...]]
]
"""``sense(world_map, pose_world, sonar_config, rng) -> (scan, features)`` at one stop."""


def sense_with_sonar(
    world_map: LineMap, pose_world: np.ndarray, config: SonarConfig, rng: np.random.Generator
) -> tuple[Any, tuple[Feature, ...]]:
    """One sweep of the simulated rotary sonar and the features extracted from it."""
    from graphloc.sensing.features import extract_features  # the sonar stack loads on first use
    from graphloc.sensing.sonar import simulate_scan

    scan = simulate_scan(world_map, pose_world, config, rng)
    return scan, tuple(extract_features(scan, config).features)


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
    fault_events
        The faults injected by the scenario's ``[faults]`` table, in step order.
    """

    scenario: Scenario
    steps: tuple[StepData, ...]
    poses_true: np.ndarray
    fault_events: tuple[FaultEvent, ...] = ()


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
        What the robot senses at a stop; default :func:`sense_with_sonar`.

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
    steps = []
    for i, pose in enumerate(poses):
        scan, features = sense(scenario.world_map, pose, scenario.sonar, sonar_rng)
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
    if events:
        poses = np.array([s.pose_true for s in faulty])
        poses.setflags(write=False)
    return SimulatedRun(scenario=scenario, steps=faulty, poses_true=poses, fault_events=events)
