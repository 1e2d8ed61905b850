"""A state or solve the estimators must refuse names the estimator (and, from a run, the
scenario file): ``file: estimators.<name>: ...``."""

from __future__ import annotations

import dataclasses

import gtsam
import numpy as np
import pytest

from graphloc import estimators
from graphloc.config import EstimatorsConfig
from graphloc.errors import GraphlocError
from graphloc.measurements import OdometryIncrement
from graphloc.runner import localize_many
from graphloc.sensing.simulation import simulate_run
from graphloc.sensing.synthetic import room_map, synthetic_run
from graphloc.world.scenario import default_scenario_path, load_scenario


@pytest.mark.parametrize("name", estimators.ESTIMATOR_NAMES)
def test_a_broken_state_names_the_estimator(name):
    _, _, pose0, cov0 = synthetic_run(3, np.random.default_rng(1))
    est = estimators.create(name, room_map(), EstimatorsConfig())
    with pytest.raises(GraphlocError, match="positive definite at step 0") as err:
        est.initialize(pose0, -cov0)
    assert err.value.field == f"estimators.{name}"


def test_a_failed_batch_solve_names_the_batch(monkeypatch):
    steps, _, pose0, cov0 = synthetic_run(4, np.random.default_rng(2))
    est = estimators.create("batch", room_map(), EstimatorsConfig())
    est.initialize(pose0, cov0)
    for s in steps:
        est.step(s)

    def singular(*_args):
        raise RuntimeError("Indeterminate linear system")

    monkeypatch.setattr(gtsam, "Marginals", singular)
    with pytest.raises(GraphlocError, match="final solve") as err:
        est.finish()
    assert err.value.field == "estimators.batch"


@pytest.mark.filterwarnings("ignore:overflow:RuntimeWarning", "ignore:invalid:RuntimeWarning")
def test_a_run_names_the_scenario_file_and_the_estimator():
    scenario = load_scenario(default_scenario_path())
    run = simulate_run(scenario, seed=3)
    odo = run.steps[1].odometry
    # Finite, but so far that the propagated covariance overflows: the state goes inf.
    far = OdometryIncrement(np.array([1e300, 1e300, 0.0]), odo.covariance, odo.distance_m)
    steps = (run.steps[0], dataclasses.replace(run.steps[1], odometry=far))
    short = dataclasses.replace(run, steps=steps, poses_true=run.poses_true[:2])
    with pytest.raises(GraphlocError, match="non-finite at step 1") as err:
        localize_many(short, ["ekf"])
    assert err.value.field == "estimators.ekf"
    assert err.value.path == scenario.file
    assert str(err.value).startswith(f"{scenario.file}: estimators.ekf: ")
