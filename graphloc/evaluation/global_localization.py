"""Figures of global localization: when the pose was found, whether it was right, the lost score.

A run is *wrong* at a step when the online position error exceeds ``WRONG_M`` (0.5 m).
``false_lock`` is a declaration made while wrong, or a wrong step after the declaration
that no declared kidnapping follows (a kidnapping is seen a few steps after it happens:
those steps are wrong and excused by the declaration that ends them).

The lost score is calibrated when, over many steps, the steps it scores at most ``p`` are
wrong at most a fraction ``p`` of the time; :func:`calibration_table` counts the steps and
the wrong ones in score bins.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.estimators.localization import GlobalStart

__all__ = [
    "CALIBRATION_EDGES",
    "LOST_END_M",
    "LOST_END_RAD",
    "RELOCALIZE_STEPS",
    "WRONG_M",
    "CalibrationBin",
    "GlobalStats",
    "GlobalSummary",
    "calibration_table",
    "global_record",
    "trial_lost",
    "wrong_steps",
]

#: Position error above which an estimate is wrong, metres.
WRONG_M = 0.5
#: Upper edges of the lost-score bins of the calibration table.
CALIBRATION_EDGES = (0.01, 0.1, 0.5, 1.0)


def wrong_steps(poses: np.ndarray, poses_true: np.ndarray) -> np.ndarray:
    """``(n,)`` bool: position error above :data:`WRONG_M`."""
    d = np.asarray(poses, dtype=float)[:, :2] - np.asarray(poses_true, dtype=float)[:, :2]
    return np.hypot(d[:, 0], d[:, 1]) > WRONG_M


@dataclass(frozen=True)
class GlobalSummary:
    """One estimator's global-localization figures over a run.

    Attributes
    ----------
    localized_step
        The first step declared localized (``None``: never).
    error_at_localized_m
        Position error at that step, metres (``None`` if never localized).
    false_lock
        See the module notes.
    kidnaps
        ``(declared_step, relocalized_step)`` per declared kidnapping.
    lost_score
        Per step, the probability that the estimate is wrong.
    """

    localized_step: int | None
    error_at_localized_m: float | None
    false_lock: bool
    kidnaps: tuple[tuple[int, int | None], ...]
    lost_score: tuple[float, ...]

    @classmethod
    def of(
        cls, start: GlobalStart, online_poses: np.ndarray, poses_true: np.ndarray
    ) -> GlobalSummary:
        """The figures of a run's :class:`GlobalStart` record against the truth."""
        wrong = wrong_steps(online_poses, poses_true)
        step = start.localized_step
        err = None
        false_lock = False
        if step is not None:
            d = online_poses[step, :2] - poses_true[step, :2]
            err = float(f"{float(np.hypot(d[0], d[1])):.10g}")
            declared = np.array([k[0] for k in start.kidnaps], dtype=int)
            found = [b for _, b in start.kidnaps if b is not None]
            for k in np.nonzero(wrong)[0].tolist():
                if k < step:
                    continue
                lost = any(a <= k and (b is None or k < b) for a, b in start.kidnaps)
                later = declared[declared >= k]
                # Excused: the next declaration ends this wrong stretch (no relocalization
                # between them, which would have been a declaration made while wrong).
                excused = later.size > 0 and not any(k < b <= later.min() for b in found)
                if not lost and not excused:
                    false_lock = True
                    break
        return cls(
            step,
            err,
            false_lock,
            tuple(start.kidnaps),
            tuple(float(f"{x:.4g}") for x in np.asarray(start.lost_score).tolist()),
        )

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> GlobalSummary:
        """Read a block written by :meth:`to_dict` back."""
        return cls(
            doc["localized_step"],
            doc["error_at_localized_m"],
            bool(doc["false_lock"]),
            tuple((k["declared_step"], k["relocalized_step"]) for k in doc["kidnaps"]),
            tuple(doc.get("lost_score", ())),
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``global`` block of an estimator in ``summary.json``."""
        return {
            "localized_step": self.localized_step,
            "error_at_localized_m": self.error_at_localized_m,
            "false_lock": self.false_lock,
            "kidnaps": [{"declared_step": a, "relocalized_step": b} for a, b in self.kidnaps],
            "lost_score": list(self.lost_score),
        }


@dataclass(frozen=True)
class CalibrationBin:
    """Steps whose lost score fell in ``(lo, hi]`` (``[0, hi]`` for the first bin).

    Attributes
    ----------
    lo, hi
        The bin's edges.
    steps, wrong
        Steps in the bin, and how many of them were wrong.
    """

    lo: float
    hi: float
    steps: int
    wrong: int

    @property
    def wrong_fraction(self) -> float | None:
        """``wrong / steps`` (``None`` for an empty bin)."""
        return self.wrong / self.steps if self.steps else None

    def to_dict(self) -> dict[str, Any]:
        """``{lo, hi, steps, wrong, wrong_fraction}``."""
        frac = self.wrong_fraction
        return {
            "lo": self.lo,
            "hi": self.hi,
            "steps": self.steps,
            "wrong": self.wrong,
            "wrong_fraction": None if frac is None else float(f"{frac:.4g}"),
        }


def calibration_table(
    scores: Sequence[np.ndarray], wrong: Sequence[np.ndarray]
) -> tuple[CalibrationBin, ...]:
    """Count steps and wrong steps per lost-score bin, over many runs.

    Parameters
    ----------
    scores, wrong
        Per run, ``(n,)`` lost scores and ``(n,)`` bool wrong flags.
    """
    s = np.concatenate([np.asarray(x, dtype=float) for x in scores]) if scores else np.zeros(0)
    w = np.concatenate([np.asarray(x, dtype=bool) for x in wrong]) if wrong else np.zeros(0, bool)
    out = []
    lo = 0.0
    for i, hi in enumerate(CALIBRATION_EDGES):
        inside = (s <= hi) if i == 0 else ((s > lo) & (s <= hi))
        out.append(CalibrationBin(lo, hi, int(inside.sum()), int((inside & w).sum())))
        lo = hi
    return tuple(out)


#: End error above which a compared trial counts as lost (position m, heading rad).
LOST_END_M, LOST_END_RAD = 0.1, float(np.radians(3.0))
#: Steps from a declared kidnapping within which relocalization counts as prompt.
RELOCALIZE_STEPS = 10


def trial_lost(end_error: Mapping[str, Any]) -> bool:
    """Whether a trial's end error (``{x_m, y_m, theta_rad}``) exceeds 0.1 m or 3°."""
    pos = float(np.hypot(end_error["x_m"] or 0.0, end_error["y_m"] or 0.0))
    return pos > LOST_END_M or abs(end_error["theta_rad"] or 0.0) > LOST_END_RAD


def global_record(g: GlobalSummary, wrong: np.ndarray) -> dict[str, Any]:
    """A compared trial's ``global`` block: the summary and the per-step wrong flags."""
    return {**g.to_dict(), "wrong": [bool(w) for w in np.asarray(wrong).tolist()]}


@dataclass(frozen=True)
class GlobalStats:
    """Global-localization figures over a comparison's trials.

    Attributes
    ----------
    localized_fraction
        Trials declared localized at some step, over all trials.
    steps_to_localize_median, steps_to_localize_p95
        Of the localized trials, the step of the first declaration.
    false_locks
        Trials with a false lock.
    relocalized_fraction
        Declared kidnappings relocalized within :data:`RELOCALIZE_STEPS` steps, over all
        declared kidnappings (``None`` without any).
    calibration
        The lost score's calibration table over every step of every trial.
    """

    localized_fraction: float | None
    steps_to_localize_median: float | None
    steps_to_localize_p95: float | None
    false_locks: int
    relocalized_fraction: float | None
    calibration: tuple[CalibrationBin, ...]

    @classmethod
    def of(cls, blocks: Sequence[Mapping[str, Any]]) -> GlobalStats:
        """The figures of the trials' ``global`` blocks (:func:`global_record`)."""
        steps = [b["localized_step"] for b in blocks if b["localized_step"] is not None]
        kidnaps = [k for b in blocks for k in b["kidnaps"]]
        prompt = [
            k
            for k in kidnaps
            if k["relocalized_step"] is not None
            and k["relocalized_step"] - k["declared_step"] <= RELOCALIZE_STEPS
        ]
        table = calibration_table(
            [np.asarray(b["lost_score"], dtype=float) for b in blocks],
            [np.asarray(b["wrong"], dtype=bool) for b in blocks],
        )

        def r(x: float) -> float:
            return float(f"{x:.6g}")

        return cls(
            r(len(steps) / len(blocks)) if blocks else None,
            r(float(np.median(steps))) if steps else None,
            r(float(np.percentile(steps, 95))) if steps else None,
            sum(1 for b in blocks if b["false_lock"]),
            r(len(prompt) / len(kidnaps)) if kidnaps else None,
            table,
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``global`` block of an estimator in ``results.json``."""
        return {
            "localized_fraction": self.localized_fraction,
            "steps_to_localize": {
                "median": self.steps_to_localize_median,
                "p95": self.steps_to_localize_p95,
            },
            "false_locks": self.false_locks,
            "relocalized_fraction": self.relocalized_fraction,
            "lost_score_calibration": [b.to_dict() for b in self.calibration],
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> GlobalStats:
        """The inverse of :meth:`to_dict`."""
        return cls(
            d["localized_fraction"],
            d["steps_to_localize"]["median"],
            d["steps_to_localize"]["p95"],
            int(d["false_locks"]),
            d["relocalized_fraction"],
            tuple(
                CalibrationBin(b["lo"], b["hi"], b["steps"], b["wrong"])
                for b in d["lost_score_calibration"]
            ),
        )
