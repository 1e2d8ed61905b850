"""graphloc: line-map robot localization from a rotary sonar and odometry on GTSAM."""

from graphloc.errors import GraphlocError as GraphlocError
from graphloc.world.map_io import load_map as load_map
from graphloc.world.scenario import load_scenario as load_scenario

__all__ = ["GraphlocError", "load_map", "load_scenario"]
__version__ = "0.1.0"
