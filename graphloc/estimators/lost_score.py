r"""The lost score of a step: the probability that its estimate is wrong.

While pose hypotheses are tracked it is ``1 − w_best``, the weight the heaviest one lacks.
Once an estimator runs from a declared hypothesis (``w_best = 1``), a step whose
nearest-candidate ``d²`` statistic ``s`` exceeds the kidnap test's threshold ``t`` scores
``min(1, s / 2t)``: a step the χ² test finds far off is likely wrong.
"""

from __future__ import annotations

import math

__all__ = ["lost_score"]


def lost_score(weight_best: float, innovation_stat: float, threshold: float) -> float:
    """The probability that a step's estimate is wrong.

    Parameters
    ----------
    weight_best
        The declared hypothesis's weight (1 once an estimator runs from it).
    innovation_stat
        The step's median nearest-candidate ``d²`` (``nan`` with too few features).
    threshold
        The kidnap test's threshold on that statistic.

    Returns
    -------
    float
        ``1 − weight_best`` raised to ``min(1, stat / (2 threshold))`` once the statistic
        exceeds the threshold: a step the χ² test finds far off is likely wrong.
    """
    score = 1.0 - weight_best
    if math.isfinite(innovation_stat) and innovation_stat > threshold:
        score = max(score, min(1.0, innovation_stat / (2.0 * threshold)))
    return float(min(1.0, max(0.0, score)))
