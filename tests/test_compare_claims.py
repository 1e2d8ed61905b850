"""The accuracy claims of a comparison, each against the paper's Table 1 or its abstract."""

from __future__ import annotations

import pytest

from graphloc.comparison import EQUAL_WITHIN_M, _checks
from graphloc.outputs.report import PAPER_TABLE1


def _est(odo_x: float, ekf_x: float, ekf_pos: float, isam_pos: float, batch_ate: float):
    def block(x: float = 0.0, pos: float = 0.0, ate: float = 0.0) -> dict:
        return {
            "end_error": {"x_m": {"median": x}, "position_m": {"median": pos}},
            "ate_rmse_m": {"median": ate},
        }

    return {
        "odometry": block(x=odo_x),
        "ekf": block(x=ekf_x, pos=ekf_pos),
        "isam2_online": block(pos=isam_pos),
        "batch": block(ate=batch_ate),
    }


def test_a_zero_median_is_a_figure_not_a_missing_one():
    # iSAM2 online ends exactly on the truth while the final iSAM2 block is worse than the
    # EKF: the online figure is the one judged.
    est = _est(0.63, 0.0067, 0.0084, 0.0, 0.0067)
    est["isam2"] = {"end_error": {"position_m": {"median": 1.0}}}
    assert _checks(est)["isam2_online_no_worse_than_ekf"] is True
    del est["isam2_online"]
    assert _checks(est)["isam2_online_no_worse_than_ekf"] is False


def test_the_paper_figures_come_from_table_1(monkeypatch):
    est = _est(0.63, 0.0067, 0.0084, 0.0084, 0.0067)
    monkeypatch.setitem(PAPER_TABLE1, "odometry", {**PAPER_TABLE1["odometry"], "x_m": 0.2})
    monkeypatch.setitem(PAPER_TABLE1, "ekf", {**PAPER_TABLE1["ekf"], "x_m": 0.005})
    c = _checks(est)
    assert c["odometry_end_x_within_2x_of_paper"] is False  # 0.63 > 2 × 0.2
    assert c["ekf_end_x_at_or_below_paper"] is False  # 0.0067 > 0.005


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
    c = _checks(_est(*figures))
    assert c[claim] is False
    assert all(v for k, v in c.items() if k != claim)
