"""The wide-prior rule: a start prior is searched when a map feature's gate holds another."""

from __future__ import annotations

import math

import numpy as np
import pytest

from graphloc.association.gate import gate_threshold
from graphloc.association.prior_search import prior_width
from graphloc.evaluation.global_localization import GlobalSummary, wrong_steps
from graphloc.runner import localize_many, resolve_scenario, simulate
from graphloc.world.linemap import LineMap

SIGMA_PHI, SIGMA_R, GATE = math.radians(3.0), 0.03, gate_threshold(0.99)


def _width(world_map, pose, sigma_xy, sigma_theta, max_range_m=6.0):
    cov = np.diag([sigma_xy**2, sigma_xy**2, sigma_theta**2])
    return prior_width(
        world_map,
        np.asarray(pose, dtype=float),
        cov,
        sigma_bearing_rad=SIGMA_PHI,
        sigma_range_m=SIGMA_R,
        max_range_m=max_range_m,
        gate=GATE,
    )


@pytest.fixture(scope="module")
def square_room():
    pts = [(0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0)]
    return LineMap.from_segments("sq", [(pts[i], pts[(i + 1) % 4]) for i in range(4)])


@pytest.mark.parametrize("sigma_theta_deg", [1.0, 20.0, 29.0, 30.0, 45.0])
def test_walls_at_right_angles_are_told_apart_by_the_heading_prior(square_room, sigma_theta_deg):
    # From the centre every wall is 5 m off (corners out of range): two walls at right
    # angles differ by π/2 in α and not in ρ, so d² = (π/2)² / (σ_θ² + σ_φ²).
    sigma_theta = math.radians(sigma_theta_deg)
    w = _width(square_room, [5.0, 5.0, 0.3], 0.1, sigma_theta)
    assert w.min_d2 == pytest.approx((math.pi / 2) ** 2 / (sigma_theta**2 + SIGMA_PHI**2))
    assert w.wide is (w.min_d2 < GATE)
    assert w.wide is (sigma_theta_deg >= 30.0)


@pytest.mark.parametrize("depth_m", [0.05, 0.1, 0.25])
@pytest.mark.parametrize("sigma_xy", [0.05, 0.1])
def test_parallel_walls_are_told_apart_by_the_position_prior(depth_m, sigma_xy):
    # A wall with a step: two segments of one direction depth_m apart, each 5 cm off the
    # foot of the perpendicular from the robot (inside the prior's 3σ margin).
    segments = [((0.0, 0.0), (0.0, 3.95)), ((depth_m, 4.05), (depth_m, 8.0))]
    m = LineMap.from_segments("step", segments)
    w = _width(m, [-1.0, 4.0, 0.0], sigma_xy, math.radians(1.0), max_range_m=8.0)
    # Same α, Δρ = depth: d² = Δρ² / (σ_xy² + σ_r²) from either wall's gate.
    assert w.min_d2 == pytest.approx(depth_m**2 / (sigma_xy**2 + SIGMA_R**2))
    assert w.wide is (depth_m**2 < GATE * (sigma_xy**2 + SIGMA_R**2))


def test_the_default_prior_is_narrow_and_a_metre_wide_one_is_not_on_the_bundled_maps():
    for name in ("corridor", "office"):
        sc = resolve_scenario(name)
        run = simulate(sc)
        narrow = _width(sc.world_map, run.initial_pose, 0.02, math.radians(1.0), 8.0)
        wide = _width(sc.world_map, run.initial_pose, 1.0, math.radians(30.0), 8.0)
        assert not narrow.wide and wide.wide


def test_a_wide_prior_is_searched_without_being_asked():
    sc = resolve_scenario("office").with_overrides(
        estimators={"initial_sigma_xy_m": 1.0, "initial_sigma_theta_deg": 30.0}
    )
    assert not sc.start.relocalize
    sim = simulate(sc, 2)
    loc = localize_many(sim, ["ekf"])["ekf"]
    g = GlobalSummary.of(loc.global_start, loc.online_poses, sim.poses_true)
    assert g.localized_step is not None and g.localized_step > 0  # searched, then declared
    assert not g.false_lock
    k = g.localized_step
    assert not wrong_steps(loc.online_poses[k:], sim.poses_true[k:]).any()


def test_a_sweep_whose_candidates_each_explain_one_feature_gives_no_hypothesis():
    # The paper's model (walls only, eq. 7) on this seed of the wide-prior office meets a
    # sweep whose candidate poses, within the prior, each explain fewer than two of its
    # features: the search must find nothing there and go on, not fail.
    from graphloc.runner import localize
    from graphloc.world.scenario import paper_model

    sc = paper_model(resolve_scenario("office_wide_prior"))
    loc = localize(simulate(sc, 65), "ekf")
    assert np.isfinite(loc.poses).all()
