r"""The results of a comparison over Monte Carlo trials, as frozen dataclasses.

A :class:`ComparisonSummary` holds every figure of a comparison
(:func:`graphloc.evaluation.aggregation.aggregate` computes it from the trials' records);
its :meth:`~ComparisonSummary.to_dict` is the content of ``results.json`` and
:meth:`~ComparisonSummary.from_dict` reads one back. Attributes are named as the JSON keys,
except ``pass`` (``NeesStats.passed``) and ``finish_ms.median``
(``EstimatorStats.finish_ms_median``). Figures are ``None`` where they are not finite.

Layout: ``schema_version`` (1, the first typed layout; the keys are those written before
it), the scenario, the trials requested and completed, their seeds, the steps and distance of
a run; per estimator (:class:`EstimatorStats`) the end errors, the ATE, the pose NEES and
its verdict, the wall times and the kidnapping alarms; the Cramér–Rao bound of batch
smoothing (:class:`CramerRaoStats`); with the map refined, the ATE of ``batch_refine``
against known-map ``batch`` and the floor its Cramér–Rao bound sets on that ratio
(:class:`RefineGain`); feature statistics (:class:`FeatureStats`); the faults
injected; the paper's Table 1 and the accuracy claims judged against it (:class:`Checks`);
whether an interrupt stopped the trials.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from typing import Any

from graphloc.errors import GraphlocError
from graphloc.evaluation.global_localization import GlobalStats
from graphloc.evaluation.map_accuracy import MapSummary
from graphloc.sensing.faults import FaultEvent

__all__ = [
    "SCHEMA_VERSION",
    "Checks",
    "ComparisonSummary",
    "CramerRaoStats",
    "EndErrorStats",
    "EstimatorStats",
    "FeatureStats",
    "NeesStats",
    "RefineGain",
    "StepTimeStats",
    "TrialStats",
]

#: Version of the layout of ``results.json``.
SCHEMA_VERSION = 1

#: A two-sided band (low, high), dimensionless; ``None`` where not finite.
Band = tuple[float | None, float | None]


def _band(values: Sequence[Any]) -> Band:
    return (values[0], values[1])


@dataclass(frozen=True)
class TrialStats:
    """Median, mean and 95th percentile of one figure over the trials (its unit)."""

    median: float | None
    mean: float | None
    p95: float | None

    def to_dict(self) -> dict[str, float | None]:
        """``{"median", "mean", "p95"}``."""
        return {"median": self.median, "mean": self.mean, "p95": self.p95}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> TrialStats:
        """The inverse of :meth:`to_dict`."""
        return cls(d["median"], d["mean"], d["p95"])


@dataclass(frozen=True)
class EndErrorStats:
    """Absolute end-point errors over the trials: εx, εy (m), εθ (rad), ‖(εx, εy)‖ (m)."""

    x_m: TrialStats
    y_m: TrialStats
    theta_rad: TrialStats
    position_m: TrialStats

    def to_dict(self) -> dict[str, Any]:
        """``{"x_m", "y_m", "theta_rad", "position_m"}``, each :meth:`TrialStats.to_dict`."""
        return {
            "x_m": self.x_m.to_dict(),
            "y_m": self.y_m.to_dict(),
            "theta_rad": self.theta_rad.to_dict(),
            "position_m": self.position_m.to_dict(),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EndErrorStats:
        """The inverse of :meth:`to_dict`."""
        return cls(*(TrialStats.from_dict(d[k]) for k in ("x_m", "y_m", "theta_rad", "position_m")))


@dataclass(frozen=True)
class NeesStats:
    """Pose NEES (3 dof, dimensionless) over the trials and its verdict."""

    mean: float | None
    """Mean over the trials and the steps."""
    band_95: Band
    """Two-sided 95 % band of a mean of ``N`` χ²_3 values (the per-step band)."""
    passed: bool
    """The verdict (``"pass"`` in the JSON)."""
    steps_in_band: float | None
    """Fraction of the steps whose mean over the trials lies in ``band_95``."""
    steps_in_band_min: float | None
    """The fraction a consistent estimator reaches with probability 99 %."""
    mean_band: Band
    """The 99 % band of ``mean`` for a consistent estimator."""
    effective_steps: float | None
    """``K_eff``, the number of independent steps the correlated ones are worth."""
    per_step_mean: tuple[float | None, ...]
    """``ANEES_k``: the mean over the trials at each step."""

    def to_dict(self) -> dict[str, Any]:
        """The ``nees`` block of an estimator in ``results.json``."""
        return {
            "mean": self.mean,
            "band_95": list(self.band_95),
            "pass": self.passed,
            "steps_in_band": self.steps_in_band,
            "steps_in_band_min": self.steps_in_band_min,
            "mean_band": list(self.mean_band),
            "effective_steps": self.effective_steps,
            "per_step_mean": list(self.per_step_mean),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> NeesStats:
        """The inverse of :meth:`to_dict`."""
        return cls(
            mean=d["mean"],
            band_95=_band(d["band_95"]),
            passed=bool(d["pass"]),
            steps_in_band=d["steps_in_band"],
            steps_in_band_min=d["steps_in_band_min"],
            mean_band=_band(d["mean_band"]),
            effective_steps=d["effective_steps"],
            per_step_mean=tuple(d["per_step_mean"]),
        )


@dataclass(frozen=True)
class StepTimeStats:
    """Wall time of an online step, ms: median over trials of the medians, largest p99."""

    median: float | None
    p99: float | None

    def to_dict(self) -> dict[str, float | None]:
        """``{"median", "p99"}``."""
        return {"median": self.median, "p99": self.p99}


@dataclass(frozen=True)
class CalibrationCoverage:
    """How often an estimator's calibration interval held the truth, over the trials."""

    coverage_2sigma: tuple[float | None, float | None, float | None]
    """For ``e_R``, ``e_L``, ``e_b``: the fraction of trials whose ``estimate ± 2 sigma``
    holds the true scale error (a consistent estimator: about 0.954)."""
    trials: int
    """Trials with a calibration estimate."""

    def to_dict(self) -> dict[str, Any]:
        """The ``odometry_calibration`` block of an estimator in ``results.json``."""
        return {"coverage_2sigma": list(self.coverage_2sigma), "trials": self.trials}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CalibrationCoverage:
        """The inverse of :meth:`to_dict`."""
        a, b, c = d["coverage_2sigma"]
        return cls((a, b, c), int(d["trials"]))


@dataclass(frozen=True)
class EstimatorStats:
    """One estimator's figures over the trials."""

    end_error: EndErrorStats
    ate_rmse_m: TrialStats
    """RMSE of the position over all poses, no alignment, m."""
    nees: NeesStats
    step_ms: StepTimeStats
    finish_ms_median: float | None
    """Median over the trials of the final solve's wall time, ms."""
    kidnap_trials: int
    """Trials in which the estimator declared a kidnapping (a false alarm without one)."""
    odometry_calibration: CalibrationCoverage | None = None
    """With ``calibrate_odometry``: the coverage of its calibration estimates."""
    lost_trials: int = 0
    """Trials whose end error exceeds 0.1 m or 3°."""
    global_localization: GlobalStats | None = None
    """Global-localization figures, for a comparison whose start is unknown (or relocalizes)."""

    def to_dict(self) -> dict[str, Any]:
        """The estimator's block in ``results.json``."""
        block = {
            "end_error": self.end_error.to_dict(),
            "ate_rmse_m": self.ate_rmse_m.to_dict(),
            "nees": self.nees.to_dict(),
            "step_ms": self.step_ms.to_dict(),
            "finish_ms": {"median": self.finish_ms_median},
            "kidnap_trials": self.kidnap_trials,
            "lost_trials": self.lost_trials,
            **(
                {}
                if self.global_localization is None
                else {"global": self.global_localization.to_dict()}
            ),
        }
        if self.odometry_calibration is not None:
            block["odometry_calibration"] = self.odometry_calibration.to_dict()
        return block

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> EstimatorStats:
        """The inverse of :meth:`to_dict`."""
        return cls(
            end_error=EndErrorStats.from_dict(d["end_error"]),
            ate_rmse_m=TrialStats.from_dict(d["ate_rmse_m"]),
            nees=NeesStats.from_dict(d["nees"]),
            step_ms=StepTimeStats(d["step_ms"]["median"], d["step_ms"]["p99"]),
            finish_ms_median=d["finish_ms"]["median"],
            kidnap_trials=int(d["kidnap_trials"]),
            odometry_calibration=(
                CalibrationCoverage.from_dict(d["odometry_calibration"])
                if "odometry_calibration" in d
                else None
            ),
            lost_trials=int(d.get("lost_trials", 0)),
            global_localization=None
            if d.get("global") is None
            else GlobalStats.from_dict(d["global"]),
        )


@dataclass(frozen=True)
class CramerRaoStats:
    """The Cramér–Rao bound of batch smoothing over the trials: predicted position RMSE, m.

    Each trial's bound comes from the information matrix at the true poses
    (:func:`graphloc.estimators.batch.cramer_rao_bound`), over all poses and at the end.
    """

    ate_rmse_m: TrialStats
    end_m: TrialStats

    def to_dict(self) -> dict[str, Any]:
        """``{"ate_rmse_m", "end_m"}``."""
        return {"ate_rmse_m": self.ate_rmse_m.to_dict(), "end_m": self.end_m.to_dict()}


@dataclass(frozen=True)
class RefineGain:
    r"""What refining the map gains in ATE over known-map batch smoothing, and its floor.

    Medians over the trials of each run's ATE (position RMSE over all poses, m) and of
    each run's Cramér–Rao bound of ``batch_refine`` (map prior included). Per run no
    unbiased smoother beats the bound, ``E[ATE²] ≥ tr P̄`` with ``P̄`` the bound's mean
    position covariance, so ``bound_ratio`` is the floor of ``ate_ratio``: a target ratio
    below it cannot be met by refining the map with this prior and these measurements
    (the medians compare the two distributions approximately, not as an inequality).
    """

    ate_ratio: float | None
    """``batch_refine``'s ATE median / ``batch``'s ATE median."""
    bound_ratio: float | None
    """``batch_refine``'s Cramér–Rao bound median / ``batch``'s ATE median."""
    ate_over_bound: float | None
    """``batch_refine``'s ATE median / its bound's median (1: as good as the bound)."""

    def to_dict(self) -> dict[str, float | None]:
        """``{"ate_ratio", "bound_ratio", "ate_over_bound"}``."""
        return {
            "ate_ratio": self.ate_ratio,
            "bound_ratio": self.bound_ratio,
            "ate_over_bound": self.ate_over_bound,
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> RefineGain:
        """The inverse of :meth:`to_dict`."""
        return cls(d["ate_ratio"], d["bound_ratio"], d["ate_over_bound"])


@dataclass(frozen=True)
class FeatureStats:
    """Features per run on average; classification rates pooled over the trials."""

    extracted_per_run: float | None
    associated_per_run: float | None
    """Associated by the primary line estimator."""
    gated_out_per_run: float | None
    wall_rate: float | None
    """Fraction of the true walls classified as walls."""
    corner_rate: float | None
    """Fraction of the true corners classified as corners."""

    def to_dict(self) -> dict[str, float | None]:
        """The ``features`` block of ``results.json``."""
        return {
            "extracted_per_run": self.extracted_per_run,
            "associated_per_run": self.associated_per_run,
            "gated_out_per_run": self.gated_out_per_run,
            "wall_rate": self.wall_rate,
            "corner_rate": self.corner_rate,
        }


@dataclass(frozen=True)
class Checks:
    """The accuracy claims, each against the paper's Table 1 or its abstract.

    ``None`` where the comparison lacks the estimator a claim is about.
    """

    odometry_end_x_within_2x_of_paper: bool | None
    ekf_end_x_at_or_below_paper: bool | None
    isam2_online_no_worse_than_ekf: bool | None
    batch_ate_below_1cm: bool | None

    def to_dict(self) -> dict[str, bool | None]:
        """The ``checks`` block of ``results.json``, in the order above."""
        return {
            "odometry_end_x_within_2x_of_paper": self.odometry_end_x_within_2x_of_paper,
            "ekf_end_x_at_or_below_paper": self.ekf_end_x_at_or_below_paper,
            "isam2_online_no_worse_than_ekf": self.isam2_online_no_worse_than_ekf,
            "batch_ate_below_1cm": self.batch_ate_below_1cm,
        }


def _crb_from_dict(crb: Mapping[str, Any] | None) -> CramerRaoStats | None:
    if crb is None:
        return None
    return CramerRaoStats(
        TrialStats.from_dict(crb["ate_rmse_m"]), TrialStats.from_dict(crb["end_m"])
    )


def _fault_dict(ev: FaultEvent) -> dict[str, Any]:
    return {"step": ev.step, "end_step": ev.end_step, "kind": ev.kind, "detail": ev.detail}


@dataclass(frozen=True)
class ComparisonSummary:
    """Everything ``results.json`` holds: the comparison's figures over its finished trials.

    ``estimators`` is keyed by estimator name, in the order the trials list them; the
    smoothers' online estimates appear as ``isam2_online`` and ``fixed_lag_online``.
    ``features``, ``paper`` and ``checks`` are ``None`` when no trial finished;
    ``cramer_rao_batch`` when batch smoothing did not run, ``cramer_rao_batch_refine``
    and ``refine_gain`` when ``batch_refine`` did not (or ``batch`` did not, for the
    latter); ``map`` when the world was the map (its figures are
    the medians over the trials of each run's, see
    :mod:`graphloc.evaluation.map_accuracy`).
    """

    scenario: str
    trials_requested: int
    trials_completed: int
    seeds: tuple[int, ...]
    steps: int
    distance_m: float | None
    """Path length of a run, mean over the trials, m."""
    estimators: Mapping[str, EstimatorStats]
    cramer_rao_batch: CramerRaoStats | None = None
    features: FeatureStats | None = None
    faults: tuple[FaultEvent, ...] = ()
    """The faults injected in the first trial (every trial has the same table)."""
    paper: Mapping[str, Mapping[str, float | None]] | None = None
    """The paper's Table 1, as the claims used it."""
    checks: Checks | None = None
    interrupted: bool = False
    """True when an interrupt stopped the trials before all of them finished."""
    cramer_rao_batch_refine: CramerRaoStats | None = None
    map: MapSummary | None = None
    refine_gain: RefineGain | None = None

    def to_dict(self) -> dict[str, Any]:
        """The content of ``results.json`` (``schema_version`` first)."""
        out: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "scenario": self.scenario,
            "trials_requested": self.trials_requested,
            "trials_completed": self.trials_completed,
            "seeds": list(self.seeds),
            "steps": self.steps,
            "distance_m": self.distance_m,
            "estimators": {name: e.to_dict() for name, e in self.estimators.items()},
        }
        if self.cramer_rao_batch is not None:
            out["cramer_rao_batch"] = self.cramer_rao_batch.to_dict()
        if self.cramer_rao_batch_refine is not None:
            out["cramer_rao_batch_refine"] = self.cramer_rao_batch_refine.to_dict()
        if self.refine_gain is not None:
            out["refine_gain"] = self.refine_gain.to_dict()
        if self.map is not None:
            out["map"] = self.map.to_dict()
        if self.features is not None:
            out["features"] = self.features.to_dict()
        if self.faults:
            out["faults"] = [_fault_dict(ev) for ev in self.faults]
        if self.paper is not None:
            out["paper"] = {name: dict(row) for name, row in self.paper.items()}
        if self.checks is not None:
            out["checks"] = self.checks.to_dict()
        out["interrupted"] = self.interrupted
        return out

    @staticmethod
    def from_dict(d: Mapping[str, Any]) -> ComparisonSummary:
        """Read back :meth:`to_dict`'s content (a loaded ``results.json``).

        Raises
        ------
        GraphlocError
            If ``schema_version`` is not one this version reads.
        """
        version = d.get("schema_version", SCHEMA_VERSION)
        if version != SCHEMA_VERSION:
            raise GraphlocError(
                f"is {version!r}; this graphloc reads {SCHEMA_VERSION}", field="schema_version"
            )
        crb, feats, checks = d.get("cramer_rao_batch"), d.get("features"), d.get("checks")
        return ComparisonSummary(
            scenario=d["scenario"],
            trials_requested=d["trials_requested"],
            trials_completed=d["trials_completed"],
            seeds=tuple(d["seeds"]),
            steps=d["steps"],
            distance_m=d["distance_m"],
            estimators={n: EstimatorStats.from_dict(e) for n, e in d["estimators"].items()},
            cramer_rao_batch=_crb_from_dict(crb),
            cramer_rao_batch_refine=_crb_from_dict(d.get("cramer_rao_batch_refine")),
            map=MapSummary.from_dict(d["map"]) if "map" in d else None,
            refine_gain=RefineGain.from_dict(d["refine_gain"]) if "refine_gain" in d else None,
            features=None if feats is None else FeatureStats(**feats),
            faults=tuple(FaultEvent(**ev) for ev in d.get("faults", ())),
            paper=d.get("paper"),
            checks=None if checks is None else Checks(**checks),
            interrupted=bool(d.get("interrupted", False)),
        )
