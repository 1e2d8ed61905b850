r"""Per-step scores of a run: the lost score, the innovation test, the search, the error.

One :class:`StepScores` row per step and estimator, the rows of ``steps.jsonl``. Per
estimator and step:

- ``lost_score``: the probability that the estimate is wrong, as the estimator computed it
  (:func:`graphloc.estimators.multi_hypothesis.lost_score`); ``None`` for an estimator that
  ran from a trusted start and does not score its steps;
- ``nis_mean`` and ``n_matched``: the mean NIS of the step's ``n`` matched features and
  ``n``; every feature (wall ``[φ, r]`` or corner ``[x, y]``) is 2-dimensional, so with a
  consistent filter the summed NIS ``S = n · nis_mean`` is χ² with ``2n`` degrees of
  freedom, and ``nis_p_value = P(χ²_{2n} ≥ S)`` is the probability of a step as far off
  by chance (``None`` without a match);
- ``n_hypotheses``: pose hypotheses tracked (1 once declared; for ``mcl``, its particles);
- ``status``: ``"searching"`` (no pose declared yet), ``"localized"`` (an estimator runs
  from a declared or trusted pose) or ``"lost"`` (a kidnapping was declared and the pose
  not yet found again; for an estimator that does not search, which widens its
  covariance and goes on, the step of the declaration only);
- ``position_error_m`` and ``heading_error_rad`` of the online estimate, where the run
  has ground truth.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.estimators.localization import Localization
from graphloc.evaluation import metrics

__all__ = ["STATUSES", "STEP_FIELDS", "EstimatorStep", "StepScores", "step_scores"]

#: The values of ``status``.
STATUSES = ("searching", "localized", "lost")

#: Each per-estimator field of a step and its unit (the header of ``steps.jsonl``).
STEP_FIELDS: dict[str, str] = {
    "lost_score": "probability that the estimate is wrong, [0, 1]; null: not scored",
    "nis_mean": "mean NIS of the matched features, dimensionless; null: no match",
    "n_matched": "features matched, count",
    "nis_p_value": "P(chi2 with 2 n_matched dof >= n_matched nis_mean); null: no match",
    "n_hypotheses": "pose hypotheses tracked (mcl: particles), count",
    "status": "searching | localized | lost",
    "position_error_m": "online position error, metres; null: no ground truth",
    "heading_error_rad": "online heading error |wrap(θ̂ − θ)|, radians; null: no ground truth",
}


def _opt(value: float) -> float | None:
    return float(value) if math.isfinite(value) else None


@dataclass(frozen=True)
class EstimatorStep:
    """One estimator at one step (the fields of :data:`STEP_FIELDS`)."""

    lost_score: float | None
    nis_mean: float | None
    n_matched: int
    nis_p_value: float | None
    n_hypotheses: int
    status: str
    position_error_m: float | None = None
    heading_error_rad: float | None = None

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of this estimator's step."""
        return {
            "lost_score": self.lost_score,
            "nis_mean": self.nis_mean,
            "n_matched": self.n_matched,
            "nis_p_value": self.nis_p_value,
            "n_hypotheses": self.n_hypotheses,
            "status": self.status,
            "position_error_m": self.position_error_m,
            "heading_error_rad": self.heading_error_rad,
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> EstimatorStep:
        """The inverse of :meth:`to_dict`."""
        return cls(**{k: doc[k] for k in STEP_FIELDS})


@dataclass(frozen=True)
class StepScores:
    """One step of a run: its index and each estimator's :class:`EstimatorStep`."""

    index: int
    estimators: Mapping[str, EstimatorStep]

    def to_dict(self) -> dict[str, Any]:
        """The JSON object of the step (one line of ``steps.jsonl``)."""
        return {
            "index": self.index,
            "estimators": {n: e.to_dict() for n, e in self.estimators.items()},
        }

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> StepScores:
        """The inverse of :meth:`to_dict`."""
        ests = {n: EstimatorStep.from_dict(e) for n, e in doc["estimators"].items()}
        return cls(int(doc["index"]), ests)


def _statuses(loc: Localization, indices: np.ndarray) -> list[str]:
    """Each step's status from the declarations (plain estimators start localized)."""
    g = loc.global_start
    localized_step = 0 if g is None else g.localized_step
    # Without a search, a declared kidnapping widens the covariance and the run goes on.
    kidnaps = [(k, k + 1) for k in loc.kidnap_steps] if g is None else list(g.kidnaps)
    out = []
    for idx in indices.tolist():
        if localized_step is None or idx < localized_step:
            out.append("searching")
            continue
        lost = any(a <= idx and (b is None or idx < b) for a, b in kidnaps)
        out.append("lost" if lost else "localized")
    return out


def _p_values(nis_mean: np.ndarray, n_matched: np.ndarray) -> list[float | None]:
    from scipy import stats  # about 0.5 s to import: only a run folder's writer needs it

    out: list[float | None] = []
    for m, n in zip(nis_mean.tolist(), n_matched.tolist(), strict=True):
        ok = n > 0 and math.isfinite(m)
        out.append(float(stats.chi2.sf(n * m, 2 * n)) if ok else None)
    return out


def step_scores(
    indices: Sequence[int],
    localizations: Mapping[str, Localization],
    poses_true: np.ndarray | None = None,
) -> tuple[StepScores, ...]:
    """Every step's scores, per estimator.

    Parameters
    ----------
    indices
        ``(n,)`` the steps' indices.
    localizations
        Each estimator's output over the run, ``n`` steps each.
    poses_true
        ``(n, 3)`` true poses ``[x_m, y_m, θ_rad]``, world frame; ``None``: no ground truth.

    Returns
    -------
    tuple of StepScores
        One per step, in order.
    """
    idx = np.asarray(indices, dtype=int)
    columns: dict[str, list[EstimatorStep]] = {}
    for name, loc in localizations.items():
        n = idx.size
        g = loc.global_start
        score = [None] * n if g is None else [_opt(v) for v in g.lost_score.tolist()]
        n_hyp = [1] * n if g is None else [int(v) for v in g.n_hypotheses.tolist()]
        pos_err: list[float | None] = [None] * n
        head_err: list[float | None] = [None] * n
        if poses_true is not None:
            truth = np.asarray(poses_true, dtype=float).reshape(-1, 3)
            pos_err = [float(v) for v in metrics.position_errors(loc.online_poses, truth)]
            head_err = [float(v) for v in metrics.heading_errors(loc.online_poses, truth)]
        matched = np.asarray(loc.n_accepted, dtype=int)
        rows = zip(
            score,
            loc.nis_mean.tolist(),
            matched.tolist(),
            _p_values(loc.nis_mean, matched),
            n_hyp,
            _statuses(loc, idx),
            pos_err,
            head_err,
            strict=True,
        )
        columns[name] = [
            EstimatorStep(s, _opt(m), int(k), p, h, st, e, a) for s, m, k, p, h, st, e, a in rows
        ]
    return tuple(
        StepScores(int(i), {name: col[k] for name, col in columns.items()})
        for k, i in enumerate(idx.tolist())
    )
