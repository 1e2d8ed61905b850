"""graphloc: line-map robot localization from a rotary sonar and odometry on GTSAM."""

from graphloc._version import __version__ as __version__
from graphloc.errors import GraphlocError as GraphlocError
from graphloc.world.map_io import load_map as load_map
from graphloc.world.scenario import load_scenario as load_scenario

__all__ = ["GraphlocError", "load_map", "load_scenario"]
