"""The accuracy claims of a comparison, each against the paper's Table 1 or its abstract."""

from __future__ import annotations

import pytest

from graphloc.evaluation.aggregation import EQUAL_WITHIN_M, PAPER_TABLE1, judge_claims
from graphloc.evaluation.comparison_results import (
    EndErrorStats,
    EstimatorStats,
    NeesStats,
    StepTimeStats,
    TrialStats,
)


def _block(x: float = 0.0, pos: float = 0.0, ate: float = 0.0) -> EstimatorStats:
    # Only the medians enter the claims; the rest is filler.
    none = TrialStats(None, None, None)
    return EstimatorStats(
        end_error=EndErrorStats(TrialStats(x, None, None), none, none, TrialStats(pos, None, None)),
        ate_rmse_m=TrialStats(ate, None, None),
        nees=NeesStats(3.0, (2.5, 3.5), True, 1.0, 0.9, (2.8, 3.2), 10.0, ()),
        step_ms=StepTimeStats(None, None),
        finish_ms_median=None,
        kidnap_trials=0,
    )


def _est(odo_x: float, ekf_x: float, ekf_pos: float, isam_pos: float, batch_ate: float):
    return {
        "odometry": _block(x=odo_x),
        "ekf": _block(x=ekf_x, pos=ekf_pos),
        "isam2_online": _block(pos=isam_pos),
        "batch": _block(ate=batch_ate),
    }


def test_a_zero_median_is_a_figure_not_a_missing_one():
    # iSAM2 online ends exactly on the truth while the final iSAM2 block is worse than the
    # EKF: the online figure is the one judged.
    est = _est(0.63, 0.0067, 0.0084, 0.0, 0.0067)
    est["isam2"] = _block(pos=1.0)
    assert judge_claims(est).isam2_online_no_worse_than_ekf is True
    del est["isam2_online"]
    assert judge_claims(est).isam2_online_no_worse_than_ekf is False


def test_the_paper_figures_come_from_table_1():
    est = _est(0.63, 0.0067, 0.0084, 0.0084, 0.0067)
    paper = {
        "odometry": {**PAPER_TABLE1["odometry"], "x_m": 0.2},
        "ekf": {**PAPER_TABLE1["ekf"], "x_m": 0.005},
    }
    c = judge_claims(est, paper)
    assert c.odometry_end_x_within_2x_of_paper is False  # 0.63 > 2 × 0.2
    assert c.ekf_end_x_at_or_below_paper is False  # 0.0067 > 0.005
    assert judge_claims(est).odometry_end_x_within_2x_of_paper is True  # 0.631 by default


def test_a_missing_estimator_leaves_its_claim_undecided():
    est = _est(0.63, 0.0067, 0.0084, 0.0084, 0.0067)
    del est["batch"]
    c = judge_claims(est)
    assert c.batch_ate_below_1cm is None
    assert c.odometry_end_x_within_2x_of_paper is True


@pytest.mark.parametrize(
    ("figures", "claim"),
    [
        ((0.30, 0.0067, 0.0084, 0.0084, 0.0067), "odometry_end_x_within_2x_of_paper"),
        ((1.30, 0.0067, 0.0084, 0.0084, 0.0067), "odometry_end_x_within_2x_of_paper"),
        ((0.63, 0.036, 0.0084, 0.0084, 0.0067), "ekf_end_x_at_or_below_paper"),
        (
            (0.63, 0.0067, 0.0084, 0.0084 + 2 * EQUAL_WITHIN_M, 0.0067),
            "isam2_online_no_worse_than_ekf",
        ),
        ((0.63, 0.0067, 0.0084, 0.0084, 0.0100), "batch_ate_below_1cm"),
    ],
)
def test_each_claim_fails_on_its_own(figures, claim):
    c = judge_claims(_est(*figures)).to_dict()
    assert c[claim] is False
    assert all(v for k, v in c.items() if k != claim)
