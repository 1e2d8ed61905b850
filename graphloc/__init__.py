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

from __future__ import annotations

import importlib

from graphloc._version import __version__

# Not typing.TYPE_CHECKING: importing typing costs the command line's first moments.
TYPE_CHECKING = False

# The names are imported on first use (PEP 562): the command line starts without loading
# GTSAM, numpy and matplotlib, so that it can answer an interrupt from its first moment.
_EXPORTS: dict[str, tuple[str, str | None]] = {
    "ComparisonResult": ("graphloc.comparison", "ComparisonResult"),
    "compare": ("graphloc.comparison", "compare"),
    "EstimatorsConfig": ("graphloc.config", "EstimatorsConfig"),
    "SonarConfig": ("graphloc.config", "SonarConfig"),
    "GraphlocError": ("graphloc.errors", "GraphlocError"),
    "ESTIMATOR_NAMES": ("graphloc.estimators", "ESTIMATOR_NAMES"),
    "estimator": ("graphloc.estimators", "create"),
    "Localization": ("graphloc.estimators.localization", "Localization"),
    "metrics": ("graphloc.evaluation.metrics", None),
    "RunSummary": ("graphloc.evaluation.run_summary", "RunSummary"),
    "StepData": ("graphloc.measurements", "StepData"),
    "RunResult": ("graphloc.runner", "RunResult"),
    "bundled_scenarios": ("graphloc.runner", "bundled_scenarios"),
    "localize": ("graphloc.runner", "localize"),
    "run": ("graphloc.runner", "run"),
    "run_from_log": ("graphloc.runner", "run_from_log"),
    "simulate": ("graphloc.runner", "simulate"),
    "SimulatedRun": ("graphloc.sensing.simulation", "SimulatedRun"),
    "load_map": ("graphloc.world.map_io", "load_map"),
    "Scenario": ("graphloc.world.scenario", "Scenario"),
    "load_scenario": ("graphloc.world.scenario", "load_scenario"),
}

if TYPE_CHECKING:
    from typing import Any

    from graphloc.comparison import ComparisonResult, compare
    from graphloc.config import EstimatorsConfig, SonarConfig
    from graphloc.errors import GraphlocError
    from graphloc.estimators import ESTIMATOR_NAMES
    from graphloc.estimators import create as estimator
    from graphloc.estimators.localization import Localization
    from graphloc.evaluation import metrics
    from graphloc.evaluation.run_summary import RunSummary
    from graphloc.measurements import StepData
    from graphloc.runner import (
        RunResult,
        bundled_scenarios,
        localize,
        run,
        run_from_log,
        simulate,
    )
    from graphloc.sensing.simulation import SimulatedRun
    from graphloc.world.map_io import load_map
    from graphloc.world.scenario import Scenario, load_scenario


def __getattr__(name: str) -> Any:
    """Import a public name (or a subpackage) the first time it is asked for."""
    if name in _EXPORTS:
        module, attr = _EXPORTS[name]
        value = importlib.import_module(module)
        if attr is not None:
            value = getattr(value, attr)
        globals()[name] = value
        return value
    if not name.startswith("_"):
        try:
            return importlib.import_module(f"{__name__}.{name}")
        except ModuleNotFoundError as err:
            if err.name != f"{__name__}.{name}":
                raise
    raise AttributeError(f"module {__name__!r} has no attribute {name!r}")


def __dir__() -> list[str]:
    return sorted(set(globals()) | set(__all__))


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
