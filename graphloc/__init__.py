"""graphloc: line-map robot localization from a rotary sonar and odometry on GTSAM.

The library in a few calls; poses in and out are numpy arrays ``[x_m, y_m, θ_rad]``
(world frame), covariances ``(3, 3)`` in the Pose2 body tangent ``[dx_body, dy_body, dθ]``::

    import graphloc
    run = graphloc.simulate("corridor", seed=2007)     # a bundled name, a file, a Scenario
    loc = graphloc.localize(run, estimator="isam2")    # the run, step by step
    graphloc.metrics.ate_rmse(loc.poses, run.poses_true)
    result = graphloc.run("corridor", estimator="batch", seed=3)   # computes, writes nothing
    result.write("runs/x")                                          # the run folder
    cmp = graphloc.compare("corridor", trials=10, jobs=2)           # typed results
    cmp.write("runs/cmp")

Step by step, for online use::

    est = graphloc.estimator("isam2", world_map, config)
    est.initialize(pose_world, covariance)
    estimate = est.step(step_data)
"""

from graphloc._version import __version__ as __version__
from graphloc.comparison import ComparisonResult as ComparisonResult
from graphloc.comparison import compare as compare
from graphloc.config import EstimatorsConfig as EstimatorsConfig
from graphloc.config import SonarConfig as SonarConfig
from graphloc.errors import GraphlocError as GraphlocError
from graphloc.estimators import ESTIMATOR_NAMES as ESTIMATOR_NAMES
from graphloc.estimators import create as estimator
from graphloc.estimators.localization import Localization as Localization
from graphloc.evaluation import metrics as metrics
from graphloc.evaluation.run_summary import RunSummary as RunSummary
from graphloc.measurements import StepData as StepData
from graphloc.runner import RunResult as RunResult
from graphloc.runner import bundled_scenarios as bundled_scenarios
from graphloc.runner import localize as localize
from graphloc.runner import run as run
from graphloc.runner import run_from_log as run_from_log
from graphloc.runner import simulate as simulate
from graphloc.sensing.simulation import SimulatedRun as SimulatedRun
from graphloc.world.map_io import load_map as load_map
from graphloc.world.scenario import Scenario as Scenario
from graphloc.world.scenario import load_scenario as load_scenario

__all__ = [
    "ESTIMATOR_NAMES",
    "ComparisonResult",
    "EstimatorsConfig",
    "GraphlocError",
    "Localization",
    "RunResult",
    "RunSummary",
    "Scenario",
    "SimulatedRun",
    "SonarConfig",
    "StepData",
    "__version__",
    "bundled_scenarios",
    "compare",
    "estimator",
    "load_map",
    "load_scenario",
    "localize",
    "metrics",
    "run",
    "run_from_log",
    "simulate",
]
