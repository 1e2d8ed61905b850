"""graphloc: line-map robot localization from a rotary sonar and odometry on GTSAM."""

from graphloc.errors import GraphlocError as GraphlocError

__all__ = ["GraphlocError"]
__version__ = "0.1.0"
