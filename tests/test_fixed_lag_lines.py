"""The fixed-lag smoother with the map's walls as variables: marginalizing is exact.

Without relinearization (a threshold above any update) iSAM2 and the fixed-lag smoother
solve the same linearized system, and marginalizing the departing poses of a linear
Gaussian system leaves the window's marginals as they were: the fixed-lag smoother's
online pose and covariance equal iSAM2's at every step, whatever the lag, when every wall
stays one variable. A wall marginalized once unseen and re-created with the map's prior
at its next sighting would count that prior twice there and tighten the covariance.
"""

from __future__ import annotations

import numpy as np
import pytest

from factors.lines import wrap_angle
from graphloc import estimators
from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.sensing.synthetic import room_map, synthetic_run

# A 5 m sonar in the 12 m x 8 m room: walls leave sight for longer than a short lag and
# come back on the next lap (40 stops a lap).
_SONAR = SonarConfig(max_range_m=5.0)


def _online(name: str, cfg: EstimatorsConfig, seed: int):
    steps, _, pose0, cov0 = synthetic_run(
        90, np.random.default_rng(seed), corners=True, sonar=_SONAR
    )
    est = estimators.create(name, room_map(), cfg, _SONAR)
    est.initialize(pose0, cov0)
    online = [est.step(s) for s in steps]
    return est, online, est.finish()


@pytest.mark.parametrize("kernel", ["none", "cauchy"])
@pytest.mark.parametrize("lag", [3, 200])
def test_fixed_lag_refine_online_marginals_equal_isam2_refine(kernel, lag):
    base = EstimatorsConfig(
        map_sigma_alpha_deg=1.0,
        map_sigma_rho_m=0.05,
        robust_kernel=kernel,
        relinearize_threshold=1e3,  # the linearization points stay the predictions
        fixed_lag_steps=lag,
    )
    _, on_i, _ = _online("isam2_refine", base, 6)
    fl, on_f, tr_f = _online("fixed_lag_refine", base, 6)
    # Equal but for rounding: the two group the measurements into factors differently and
    # eliminate in different orders (1e-9 m and 1e-8 of the largest entry measured; a wall
    # re-created with its prior after a lag of 3 moved the poses by 6 cm and the position
    # variance by 60 % on this run).
    for a, b in zip(on_i, on_f, strict=True):
        d = np.asarray(a.pose) - np.asarray(b.pose)
        d[2] = wrap_angle(d[2])
        assert np.abs(d).max() < 1e-7
        scale = np.abs(a.covariance).max()
        np.testing.assert_allclose(b.covariance, a.covariance, rtol=0, atol=1e-6 * scale)
    # Each wall seen is one variable from its first sighting to the end.
    assert sorted(fl.builder.line_key_of) == [j for j in range(4) if tr_f.map_sightings[j]]
