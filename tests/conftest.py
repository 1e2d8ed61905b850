"""Test helpers shared by several test modules: the noiseless sonar and the recess room.

Plain functions (modules use them at import time, in constants and parametrizations);
each call builds a new frozen object.
"""

from __future__ import annotations

from graphloc.config import SonarConfig
from graphloc.world.linemap import LineMap

__all__ = ["exact_sonar_config", "recess_room_map"]


def exact_sonar_config() -> SonarConfig:
    """A nearly noise-free sonar: no jitter, no misses, no spurious echoes, the geometry alone.

    The bearing and range sigmas are 1e-6 (deg, m) rather than zero: they are divisors.
    """
    return SonarConfig(
        reflectivity_jitter=0.0,
        sigma_bearing_deg=1e-6,
        sigma_range_m=1e-6,
        amplitude_noise_rel=0.0,
        amplitude_noise_abs=0.0,
        range_noise_m=0.0,
        miss_rate=0.0,
        spurious_rate=0.0,
    )


def recess_room_map() -> LineMap:
    """A 6 m x 4 m room with a door recess (1 m wide, 0.3 m deep) in its bottom wall.

    The recess bottom gives two concave corners; the walls run counter-clockwise.
    """
    return LineMap.from_segments(
        "room",
        [
            [[0, 0], [2, 0]],
            [[2, 0], [2, -0.3]],
            [[2, -0.3], [3, -0.3]],
            [[3, -0.3], [3, 0]],
            [[3, 0], [6, 0]],
            [[6, 0], [6, 4]],
            [[6, 4], [0, 4]],
            [[0, 4], [0, 0]],
        ],
    )
