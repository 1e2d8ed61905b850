"""Injected faults: each transformation does what the scenario's [faults] table says."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.config import FaultsConfig
from graphloc.config_loader import section_from_table
from graphloc.errors import GraphlocError
from graphloc.measurements import Feature, FeatureKind, OdometryIncrement, StepData
from graphloc.sensing.faults import apply_faults

SIGMA_PHI = math.radians(3.0)
SIGMA_R = 0.03


def _run(n: int = 12) -> tuple[StepData, ...]:
    steps = []
    for i in range(n):
        odo = (
            None if i == 0 else OdometryIncrement(np.array([1.0, 0.0, 0.0]), np.eye(3) * 1e-4, 1.0)
        )
        wall = Feature(
            FeatureKind.WALL,
            np.array([math.pi / 2, 1.0]),
            np.diag([SIGMA_PHI**2, SIGMA_R**2]),
            true_kind=FeatureKind.WALL,
        )
        corner = Feature(
            FeatureKind.CORNER, np.array([2.0, 1.0]), np.eye(2) * 1e-3, true_kind=FeatureKind.CORNER
        )
        steps.append(StepData(i, odo, (wall, corner), np.array([float(i), 0.0, 0.0])))
    return tuple(steps)


def _apply(faults: FaultsConfig, seed: int = 0):
    return apply_faults(
        _run(),
        faults,
        np.random.default_rng(seed),
        sigma_bearing_rad=SIGMA_PHI,
        sigma_range_m=SIGMA_R,
    )


def test_no_faults_is_identity() -> None:
    steps = _run()
    out, events = apply_faults(
        steps,
        FaultsConfig(),
        np.random.default_rng(0),
        sigma_bearing_rad=SIGMA_PHI,
        sigma_range_m=SIGMA_R,
    )
    assert out is steps and events == ()


def test_dropout_empties_exactly_the_span() -> None:
    out, events = _apply(FaultsConfig(dropout_start_step=3, dropout_steps=4))
    assert [len(s.features) == 0 for s in out] == [3 <= i <= 6 for i in range(len(out))]
    assert [(e.kind, e.step, e.end_step) for e in events] == [("dropout", 3, 6)]


def test_slip_composes_the_error_onto_one_increment() -> None:
    out, events = _apply(FaultsConfig(slip_step=5, slip_m=0.2, slip_rad=0.1))
    np.testing.assert_allclose(out[5].odometry.delta, [1.2, 0.0, 0.1])
    for i in (4, 6):
        np.testing.assert_allclose(out[i].odometry.delta, [1.0, 0.0, 0.0])
    assert events[0].kind == "slip" and events[0].step == 5


def test_kidnap_drops_the_skipped_stops_and_keeps_one_ordinary_odometry_step() -> None:
    clean = _run()
    out, events = _apply(FaultsConfig(kidnap_step=4, kidnap_skip_steps=3))
    assert len(out) == len(clean) - 3
    assert [s.index for s in out] == list(range(len(out)))
    # The robot was at x=3, the wheels report one 1 m step, the truth is x=7.
    assert out[3].pose_true[0] == 3.0 and out[4].pose_true[0] == 7.0
    np.testing.assert_allclose(out[4].odometry.delta, [1.0, 0.0, 0.0])
    assert events[0].kind == "kidnap" and events[0].step == 4


def test_misclassification_flips_geometry_consistently() -> None:
    out, _ = _apply(FaultsConfig(misclassification_rate=1.0))
    wall_as_corner, corner_as_wall = out[1].features
    assert (
        wall_as_corner.kind is FeatureKind.CORNER and wall_as_corner.true_kind is FeatureKind.WALL
    )
    np.testing.assert_allclose(wall_as_corner.z, [0.0, 1.0], atol=1e-12)  # the wall's foot point
    assert corner_as_wall.kind is FeatureKind.WALL
    np.testing.assert_allclose(corner_as_wall.z, [math.atan2(1, 2), math.hypot(1, 2)])
    np.testing.assert_allclose(corner_as_wall.covariance, np.diag([SIGMA_PHI**2, SIGMA_R**2]))


def test_ghosts_are_farther_than_their_wall_and_unlabelled() -> None:
    out, events = _apply(FaultsConfig(ghost_rate=2.0), seed=3)
    ghosts = [f for s in out for f in s.features if f.true_kind is None]
    assert ghosts, "a rate of 2 per sweep over 12 sweeps gives ghosts"
    assert all(1.3 <= g.z[1] <= 4.0 for g in ghosts)
    assert sum(len(s.features) - 2 for s in out) == len(ghosts)
    assert any(e.kind == "ghost" for e in events)


def test_same_seed_same_faults() -> None:
    a, _ = _apply(FaultsConfig(ghost_rate=1.0, misclassification_rate=0.3), seed=7)
    b, _ = _apply(FaultsConfig(ghost_rate=1.0, misclassification_rate=0.3), seed=7)
    assert [[f.z.tolist() for f in s.features] for s in a] == [
        [f.z.tolist() for f in s.features] for s in b
    ]


@pytest.mark.parametrize(
    ("table", "field"),
    [
        ({"misclassification_rate": 1.5}, "faults.misclassification_rate"),
        ({"ghost_rate": -1.0}, "faults.ghost_rate"),
        ({"dropout_steps": 3}, "faults.dropout_start_step"),
        ({"kidnap_step": 5}, "faults.kidnap_skip_steps"),
        ({"slip_stp": 5}, "faults.slip_stp"),
    ],
)
def test_bad_fault_settings_name_the_field(table: dict, field: str) -> None:
    with pytest.raises(GraphlocError, match=field.replace(".", r"\.")) as err:
        section_from_table(FaultsConfig, table, path="s.toml", section="faults")
    assert "s.toml" in str(err.value)


def test_simulated_run_applies_faults_without_disturbing_the_clean_draws() -> None:
    from graphloc.sensing.simulation import simulate_run
    from graphloc.world.scenario import bundled_datasets_dir, load_scenario

    scenario = load_scenario(bundled_datasets_dir() / "scenarios" / "corridor_short.toml")

    def sense(world_map, pose, config, rng):  # cheap stand-in for the sonar: one draw per stop
        return None, (Feature(FeatureKind.WALL, np.array([rng.normal(), 1.0]), np.eye(2)),)

    clean = simulate_run(scenario, sense=sense)
    faulty = simulate_run(
        scenario.with_overrides(
            faults={"kidnap_step": 5, "kidnap_skip_steps": 2, "slip_step": 8, "slip_m": 0.1}
        ),
        sense=sense,
    )
    assert [e.kind for e in faulty.faults] == ["kidnap", "slip"]
    assert len(faulty.steps) == len(clean.steps) - 2
    np.testing.assert_array_equal(faulty.poses_true, np.delete(clean.poses_true, [5, 6], axis=0))
    for a, b in zip(clean.steps[:5], faulty.steps[:5], strict=True):
        np.testing.assert_array_equal(a.features[0].z, b.features[0].z)
