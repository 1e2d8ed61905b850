"""The robust kernel's threshold when a setting leaves it out: the kernel's own."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from factors.line_factors import ROBUST_KERNEL_THRESHOLDS, kernel_weights
from graphloc.config import EstimatorsConfig
from graphloc.config_loader import section_from_table
from graphloc.errors import GraphlocError
from graphloc.runner import _estimator_config, simulate
from graphloc.world.scenario import load_scenario


def _loaded(table: dict) -> EstimatorsConfig:
    return section_from_table(EstimatorsConfig, table, path="s.toml", section="estimators")


@pytest.mark.parametrize(("kernel", "param"), [("huber", 1.345), ("cauchy", 2.3849)])
def test_a_kernel_without_its_parameter_takes_its_own(kernel, param):
    assert _loaded({"robust_kernel": kernel}).robust_kernel_param == param
    assert EstimatorsConfig(robust_kernel=kernel).robust_kernel_param == param


def test_cauchy_keeps_its_own_threshold_not_hubers():
    # Cauchy's weight 1/(1+(r/k)²) at a 1σ inlier: 0.85 with its own k = 2.3849, where
    # Huber's 1.345 turned it down to 0.64.
    k = EstimatorsConfig(robust_kernel="cauchy").robust_kernel_param
    assert k == ROBUST_KERNEL_THRESHOLDS["cauchy"]
    np.testing.assert_allclose(kernel_weights(np.array([1.0]), "cauchy", k), 1 / (1 + 1 / k**2))
    assert kernel_weights(np.array([1.0]), "cauchy", k)[0] > 0.84


@pytest.mark.parametrize("kernel", ["none", "huber", "cauchy"])
def test_a_parameter_the_user_sets_is_kept(kernel):
    assert _loaded({"robust_kernel": kernel, "robust_kernel_param": 1.5}).robust_kernel_param == 1.5


def test_no_kernel_reads_as_before():
    # Unused without a kernel: Huber's value, so the run folders' config.json is unchanged.
    assert EstimatorsConfig().robust_kernel_param == 1.345


@pytest.mark.parametrize("value", [0.0, -1.0, 1e4, float("nan")])
@pytest.mark.parametrize("kernel", ["huber", "cauchy"])
def test_a_bad_parameter_is_still_refused_naming_the_field(kernel, value):
    with pytest.raises(GraphlocError) as info:
        _loaded({"robust_kernel": kernel, "robust_kernel_param": value})
    assert info.value.field == "estimators.robust_kernel_param"
    assert "s.toml" in str(info.value)


def test_an_api_override_of_the_kernel_takes_that_kernels_threshold():
    scenario = load_scenario("datasets/scenarios/faults_slip.toml")  # Huber, no param
    run = simulate(scenario, 0)
    cfg = _estimator_config(run, {"robust_kernel": "cauchy"})
    assert cfg.robust_kernel_param == 2.3849
    kept = _estimator_config(run, {"robust_kernel": "cauchy", "robust_kernel_param": 1.0})
    assert kept.robust_kernel_param == 1.0
    # Replacing another field keeps the threshold the object holds.
    assert dataclasses.replace(cfg, fixed_lag_steps=5).robust_kernel_param == 2.3849


def test_a_scenario_override_of_the_kernel_takes_that_kernels_threshold():
    scenario = load_scenario("datasets/scenarios/faults_slip.toml")  # Huber, no param
    cauchy = scenario.with_overrides(estimators={"robust_kernel": "cauchy"})
    assert cauchy.estimators.robust_kernel_param == 2.3849
    kept = scenario.with_overrides(
        estimators={"robust_kernel": "cauchy", "robust_kernel_param": 1.0}
    )
    assert kept.estimators.robust_kernel_param == 1.0
    other = scenario.with_overrides(estimators={"fixed_lag_steps": 5})
    assert other.estimators.robust_kernel_param == scenario.estimators.robust_kernel_param
