"""The accuracy claims of a comparison, each against the paper's Table 1 or its abstract."""

from __future__ import annotations

import pytest

from graphloc.compare import EQUAL_WITHIN_M, _checks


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


def test_claims_hold_on_the_measured_corridor_figures():
    # The 100-run medians on the corridor: iSAM2 online 2 µm behind the EKF (relinearization).
    c = _checks(_est(0.6456, 0.0067, 0.0084407, 0.0084425, 0.0067))
    assert all(c.values())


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
