"""How a benchmark row is measured: the loop's settings, per-step figures, graph keys.

Shared by our rows (:mod:`graphloc.bench.rows`) and GTSAM's floor
(:mod:`graphloc.bench.floor`), so that both run the same settings and are summarized the
same way. The loop workload is :func:`graphloc.sensing.synthetic.octagon_loop_steps`.
"""

from __future__ import annotations

import gtsam
import numpy as np

from graphloc.config import EstimatorsConfig, SonarConfig
from graphloc.sensing.synthetic import OCTAGON_SONAR

__all__ = ["loop_config", "pose_key", "step_stats"]


def loop_config(line_factor_form: str = "auto") -> tuple[EstimatorsConfig, SonarConfig]:
    """Estimator and sonar settings of the loop rows: the defaults, the octagon's sonar range.

    Parameters
    ----------
    line_factor_form
        ``estimators.line_factor_form`` (``"auto"``, ``"stacked"``).
    """
    return EstimatorsConfig(line_factor_form=line_factor_form), OCTAGON_SONAR


def step_stats(t_s: np.ndarray) -> dict[str, float]:
    """The per-step figures of a timed loop.

    Parameters
    ----------
    t_s
        ``(n,)`` the time of each step, seconds.

    Returns
    -------
    dict
        ``median_ms``, ``p99_ms``, ``first10_ms`` and ``last10_ms`` (medians of the first
        and last 10 % of the steps), ``growth`` (their ratio), ``total_s`` and
        ``slope_ns_per_pose`` (how much a step grows per pose already in the graph).
    """
    t = np.asarray(t_s, dtype=float) * 1e3
    k = max(1, len(t) // 10)
    first, last = float(np.median(t[:k])), float(np.median(t[-k:]))
    return {
        "median_ms": float(np.median(t)),
        "p99_ms": float(np.percentile(t, 99)),
        "first10_ms": first,
        "last10_ms": last,
        "growth": last / first if first > 0 else float("nan"),
        "total_s": float(t.sum() / 1e3),
        # Growth per pose already in the graph: the first and last 10 % are 0.9 n apart.
        "slope_ns_per_pose": (last - first) * 1e6 / (0.9 * len(t)) if len(t) >= 10 else 0.0,
    }


def pose_key(i: int) -> int:
    """GTSAM key of pose ``i`` in the graphs the rows build themselves.

    Parameters
    ----------
    i
        Pose number.

    Returns
    -------
    int
        ``gtsam.symbol("x", i)``.
    """
    return gtsam.symbol("x", i)
