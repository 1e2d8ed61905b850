"""The figures of one run (``summary.json``, the terminal table): typed, computed once.

Per estimator, of its final trajectory and, for a smoother, of its online estimates too:
the end-point error (the paper's Table 1: ``εx, εy`` metres, ``εθ`` radians, absolute),
the ATE (position RMSE over all poses, no alignment) and the mean pose NEES
(:mod:`graphloc.evaluation.metrics`); the median and 99th percentile of its step times
and its final solve's time; with ``calibrate_odometry``, its estimate of the odometry's
scale errors with their standard deviations and the truth. For the run: the feature
counts of the chosen estimator's association and the classification rates against the
simulator's truth (the fraction of true walls classified as walls, of true corners as
corners), and the injected faults.

Every figure is held as the JSON outputs print it, to ten significant digits
(:func:`round_significant`; timings to four), so that a table rendered from the object and
one rendered from the file read the same.
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping, Sequence
from dataclasses import dataclass
from typing import Any

import numpy as np

from graphloc.config import OdometryConfig
from graphloc.errors import GraphlocError
from graphloc.estimators.localization import Localization
from graphloc.evaluation import metrics
from graphloc.evaluation.global_localization import GlobalSummary
from graphloc.evaluation.map_accuracy import MapSummary, summarize_map
from graphloc.measurements import FeatureKind, StepData
from graphloc.sensing.faults import FaultEvent
from graphloc.sensing.log_steps import LoggedRun
from graphloc.sensing.simulation import SimulatedRun

__all__ = [
    "SCHEMA_VERSION",
    "EstimatorSummary",
    "FeatureStatistics",
    "OdometryCalibration",
    "RunSummary",
    "TrajectoryAccuracy",
    "calibration_truth",
    "round_significant",
    "summarize_run",
]

#: Version of the JSON documents' layout (``summary.json``, ``results.json``, ``bench.json``).
SCHEMA_VERSION = 1


def round_significant(x: float, digits: int = 10) -> float | None:
    """``x`` to ``digits`` significant digits for the JSON outputs; ``None`` if not finite.

    Significant digits, not decimals: errors of 1e-4 m keep their precision.
    """
    if not math.isfinite(x):
        return None
    return float(f"{x:.{digits}g}")


@dataclass(frozen=True)
class TrajectoryAccuracy:
    """End error, ATE and mean NEES of one trajectory against the truth.

    Attributes
    ----------
    end_error
        Absolute error of the last pose (metres, metres, radians).
    ate_rmse_m
        Position RMSE over all poses, no alignment, metres.
    nees_mean
        Mean pose NEES (3 dof; ``None`` if not finite).
    """

    end_error: metrics.EndError
    ate_rmse_m: float | None
    nees_mean: float | None

    @classmethod
    def of(
        cls, poses: np.ndarray, covariances: np.ndarray, poses_true: np.ndarray | None
    ) -> TrajectoryAccuracy:
        """The figures of ``(n, 3)`` world poses with ``(n, 3, 3)`` body-tangent covariances.

        Without true poses (a recorded run with no ground truth) every figure is ``None``.
        """
        if poses_true is None:
            return cls(metrics.EndError(None, None, None), None, None)  # type: ignore[arg-type]
        end = metrics.end_error(poses, poses_true)
        nees = metrics.nees(poses, covariances, poses_true)
        return cls(
            metrics.EndError(
                round_significant(end.x_m),
                round_significant(end.y_m),
                round_significant(end.theta_rad),
            ),
            round_significant(metrics.ate_rmse(poses, poses_true)),
            round_significant(float(np.mean(nees))),
        )

    @staticmethod
    def _fields_from(doc: Mapping[str, Any]) -> tuple[metrics.EndError, Any, Any]:
        e = doc["end_error"]
        return (
            metrics.EndError(e["x_m"], e["y_m"], e["theta_rad"]),
            doc["ate_rmse_m"],
            doc["nees_mean"],
        )

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> TrajectoryAccuracy:
        """Read a block written by :meth:`to_dict` back."""
        return cls(*TrajectoryAccuracy._fields_from(doc))

    def to_dict(self) -> dict[str, Any]:
        """The ``summary.json`` block: ``end_error`` {``x_m``, ``y_m``, ``theta_rad``}, ..."""
        e = self.end_error
        return {
            "end_error": {"x_m": e.x_m, "y_m": e.y_m, "theta_rad": e.theta_rad},
            "ate_rmse_m": self.ate_rmse_m,
            "nees_mean": self.nees_mean,
        }


def calibration_truth(odometry: OdometryConfig) -> np.ndarray:
    """The true ``c = [e_R, e_L, e_b]`` of a run: the odometry's systematic scale errors."""
    return np.array(
        [odometry.radius_error_right, odometry.radius_error_left, odometry.wheelbase_error]
    )


@dataclass(frozen=True)
class OdometryCalibration:
    """An estimator's estimate of the odometry's scale errors, and the truth beside it.

    Attributes
    ----------
    estimate
        ``[e_R, e_L, e_b]``: wheel-radius (right, left) and wheelbase scale errors, real /
        nominal − 1, dimensionless.
    sigma
        Their standard deviations (square roots of the covariance's diagonal).
    truth
        The simulated errors (``odometry.radius_error_right``, ``radius_error_left``,
        ``wheelbase_error``).
    """

    estimate: tuple[float | None, float | None, float | None]
    sigma: tuple[float | None, float | None, float | None]
    truth: tuple[float | None, float | None, float | None]

    @classmethod
    def of(
        cls, estimate: np.ndarray, covariance: np.ndarray, truth: np.ndarray
    ) -> OdometryCalibration:
        """From an estimate, its ``(3, 3)`` covariance and the truth."""
        sigma = np.sqrt(np.clip(np.diag(np.asarray(covariance, dtype=float)), 0.0, None))

        def three(v: np.ndarray) -> tuple[Any, Any, Any]:
            a, b, c = (round_significant(float(x)) for x in np.asarray(v).reshape(3))
            return a, b, c

        return cls(three(estimate), three(sigma), three(truth))

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> OdometryCalibration:
        """Read a block written by :meth:`to_dict` back."""
        return cls(*(tuple(doc[k]) for k in ("estimate", "sigma", "truth")))

    def to_dict(self) -> dict[str, Any]:
        """The ``odometry_calibration`` block: ``estimate``, ``sigma``, ``truth``."""
        return {
            "estimate": list(self.estimate),
            "sigma": list(self.sigma),
            "truth": list(self.truth),
        }

    def covers(self, k: float = 2.0) -> tuple[bool, bool, bool]:
        """Whether each ``estimate ± k sigma`` holds the truth."""
        out = [
            e is not None and s is not None and t is not None and abs(e - t) <= k * s
            for e, s, t in zip(self.estimate, self.sigma, self.truth, strict=True)
        ]
        return out[0], out[1], out[2]


@dataclass(frozen=True)
class EstimatorSummary(TrajectoryAccuracy):
    """One estimator's figures over a run (its final trajectory's accuracy, and more).

    Attributes
    ----------
    name
        The estimator.
    step_ms_median, step_ms_p99
        Wall time per ``step`` call, milliseconds.
    finish_ms
        Wall time of the final solve, milliseconds.
    online
        The accuracy of the online estimates when they differ from the final trajectory
        (the smoothers); ``None`` otherwise.
    kidnap_steps
        Steps at which it declared a kidnapping.
    odometry_calibration
        Its final estimate of the odometry's scale errors when it held them as states
        (``calibrate_odometry``), with the truth; ``None`` otherwise.
    global_localization
        How it found its pose when the start was unknown (``None`` otherwise).
    """

    name: str = ""
    step_ms_median: float | None = None
    step_ms_p99: float | None = None
    finish_ms: float | None = None
    online: TrajectoryAccuracy | None = None
    kidnap_steps: tuple[int, ...] = ()
    odometry_calibration: OdometryCalibration | None = None
    global_localization: GlobalSummary | None = None

    @classmethod
    def of_localization(
        cls,
        loc: Localization,
        poses_true: np.ndarray | None,
        calibration_true: np.ndarray | None = None,
    ) -> EstimatorSummary:
        """The summary of an estimator's output against the true poses (``None``: none)
        and the true odometry calibration."""
        calib = None
        if loc.calibration is not None and calibration_true is not None:
            calib = OdometryCalibration.of(
                loc.calibration, loc.calibration_covariance, calibration_true
            )
        acc = TrajectoryAccuracy.of(loc.poses, loc.covariances, poses_true)
        t = metrics.timing_stats(loc.step_s)
        online = None
        if loc.smoothed:
            online = TrajectoryAccuracy.of(loc.online_poses, loc.online_covariances, poses_true)
        return cls(
            acc.end_error,
            acc.ate_rmse_m,
            acc.nees_mean,
            name=loc.name,
            step_ms_median=round_significant(t.median_ms, 4),
            step_ms_p99=round_significant(t.p99_ms, 4),
            finish_ms=round_significant(loc.finish_s * 1e3, 4),
            online=online,
            kidnap_steps=tuple(loc.kidnap_steps),
            odometry_calibration=calib,
            global_localization=None
            if loc.global_start is None
            else GlobalSummary.of(loc.global_start, loc.online_poses, poses_true),
        )

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any], name: str = "") -> EstimatorSummary:
        """Read a block written by :meth:`to_dict` back (wall times ``None`` if left out)."""
        step_ms = doc.get("step_ms") or {}
        online = doc.get("online")
        return cls(
            *TrajectoryAccuracy._fields_from(doc),
            name=name,
            step_ms_median=step_ms.get("median"),
            step_ms_p99=step_ms.get("p99"),
            finish_ms=doc.get("finish_ms"),
            online=None if online is None else TrajectoryAccuracy.from_dict(online),
            kidnap_steps=tuple(doc.get("kidnap_steps", ())),
            odometry_calibration=(
                OdometryCalibration.from_dict(doc["odometry_calibration"])
                if "odometry_calibration" in doc
                else None
            ),
            global_localization=None
            if doc.get("global") is None
            else GlobalSummary.from_dict(doc["global"]),
        )

    def to_dict(self, timing: bool = True) -> dict[str, Any]:
        """The estimator's ``summary.json`` block; ``timing=False`` leaves the wall times out."""
        block = super().to_dict()
        if timing:
            block["step_ms"] = {"median": self.step_ms_median, "p99": self.step_ms_p99}
            block["finish_ms"] = self.finish_ms
        if self.online is not None:
            block["online"] = self.online.to_dict()
        if self.kidnap_steps:
            block["kidnap_steps"] = list(self.kidnap_steps)
        if self.odometry_calibration is not None:
            block["odometry_calibration"] = self.odometry_calibration.to_dict()
        if self.global_localization is not None:
            block["global"] = self.global_localization.to_dict()
        return block


@dataclass(frozen=True)
class FeatureStatistics:
    """Extraction, association and classification counts of one run.

    Attributes
    ----------
    extracted, walls, corners
        Features extracted, and of them classified as walls and as corners.
    associated, gated_out, ambiguous
        The chosen estimator's association counts over the run.
    spurious
        Features with no true reflector (multipath, clutter).
    true_walls, true_corners
        Features whose true reflector is a wall, a corner.
    wall_rate, corner_rate
        Fraction of true walls classified as walls, of true corners as corners
        (``None`` without any).
    """

    extracted: int
    walls: int
    corners: int
    associated: int
    gated_out: int
    ambiguous: int
    spurious: int
    true_walls: int
    true_corners: int
    wall_rate: float | None
    corner_rate: float | None

    @classmethod
    def of(cls, steps: Iterable[StepData], primary: Localization | None) -> FeatureStatistics:
        """Count the features of ``steps``; ``primary`` gives the association counts."""
        n = n_wall_true = n_wall_ok = n_corner_true = n_corner_ok = n_spurious = 0
        n_walls = n_corners = 0
        for data in steps:
            for f in data.features:
                n += 1
                n_walls += f.kind is FeatureKind.WALL
                n_corners += f.kind is FeatureKind.CORNER
                if f.true_kind is FeatureKind.WALL:
                    n_wall_true += 1
                    n_wall_ok += f.kind is FeatureKind.WALL
                elif f.true_kind is FeatureKind.CORNER:
                    n_corner_true += 1
                    n_corner_ok += f.kind is FeatureKind.CORNER
                else:
                    n_spurious += 1
        return cls(
            extracted=n,
            walls=n_walls,
            corners=n_corners,
            associated=int(primary.n_accepted.sum()) if primary is not None else 0,
            gated_out=int(primary.n_gated.sum()) if primary is not None else 0,
            ambiguous=int(primary.n_ambiguous.sum()) if primary is not None else 0,
            spurious=n_spurious,
            true_walls=n_wall_true,
            true_corners=n_corner_true,
            wall_rate=round_significant(n_wall_ok / n_wall_true) if n_wall_true else None,
            corner_rate=round_significant(n_corner_ok / n_corner_true) if n_corner_true else None,
        )

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> FeatureStatistics:
        """Read a block written by :meth:`to_dict` back."""
        c = doc["classification"]
        counts = ("extracted", "walls", "corners", "associated", "gated_out", "ambiguous")
        return cls(
            *(doc[k] for k in counts),
            spurious=doc["spurious"],
            true_walls=c["true_walls"],
            true_corners=c["true_corners"],
            wall_rate=c["wall_rate"],
            corner_rate=c["corner_rate"],
        )

    def to_dict(self) -> dict[str, Any]:
        """The ``features`` block of ``summary.json``."""
        return {
            "extracted": self.extracted,
            "walls": self.walls,
            "corners": self.corners,
            "associated": self.associated,
            "gated_out": self.gated_out,
            "ambiguous": self.ambiguous,
            "spurious": self.spurious,
            "classification": {
                "true_walls": self.true_walls,
                "true_corners": self.true_corners,
                "wall_rate": self.wall_rate,
                "corner_rate": self.corner_rate,
            },
        }


@dataclass(frozen=True)
class RunSummary:
    """The figures of one run.

    Attributes
    ----------
    scenario, seed
        The scenario's name and the seed the run used.
    steps
        Number of stops.
    distance_m
        Distance driven, metres.
    estimators
        Per estimator, in the order of the outputs (dead reckoning first).
    features
        The feature counts of the chosen estimator.
    faults
        The injected faults, in step order.
    map
        How good the map was, and each refining estimator's, when the world differs from
        the map (:mod:`graphloc.evaluation.map_accuracy`); ``None`` otherwise.
    """

    scenario: str
    seed: int
    steps: int
    distance_m: float | None
    estimators: Mapping[str, EstimatorSummary]
    features: FeatureStatistics
    faults: tuple[FaultEvent, ...] = ()
    map: MapSummary | None = None

    @classmethod
    def from_dict(cls, doc: Mapping[str, Any]) -> RunSummary:
        """Read a ``summary.json`` document back.

        Raises
        ------
        GraphlocError
            For a document of another ``schema_version``.
        """
        version = doc.get("schema_version")
        if version != SCHEMA_VERSION:
            raise GraphlocError(
                f"schema_version {version!r}, this graphloc reads {SCHEMA_VERSION}",
                field="schema_version",
            )
        return cls(
            scenario=doc["scenario"],
            seed=doc["seed"],
            steps=doc["steps"],
            distance_m=doc["distance_m"],
            estimators={n: EstimatorSummary.from_dict(e, n) for n, e in doc["estimators"].items()},
            features=FeatureStatistics.from_dict(doc["features"]),
            faults=tuple(
                FaultEvent(f["step"], f["kind"], f["detail"], f["end_step"])
                for f in doc.get("faults", ())
            ),
            map=MapSummary.from_dict(doc["map"]) if "map" in doc else None,
        )

    def to_dict(self, timing: bool = True) -> dict[str, Any]:
        """The ``summary.json`` document; ``timing=False`` makes it reproducible byte for byte."""
        doc: dict[str, Any] = {
            "schema_version": SCHEMA_VERSION,
            "scenario": self.scenario,
            "seed": self.seed,
            "steps": self.steps,
            "distance_m": self.distance_m,
            "estimators": {n: e.to_dict(timing) for n, e in self.estimators.items()},
            "features": self.features.to_dict(),
        }
        if self.faults:
            doc["faults"] = [
                {"step": ev.step, "end_step": ev.end_step, "kind": ev.kind, "detail": ev.detail}
                for ev in self.faults
            ]
        if self.map is not None:
            doc["map"] = self.map.to_dict()
        return doc


def summarize_run(
    run: SimulatedRun | LoggedRun,
    localizations: Mapping[str, Localization],
    ordered: Sequence[str],
    primary: str,
) -> RunSummary:
    """The figures of a run.

    Parameters
    ----------
    run
        The simulated run, or a run from a log (its truth, if any, steps and faults).
    localizations
        Each estimator's output, by name.
    ordered
        The estimators in the order of their blocks.
    primary
        The estimator whose association counts are the feature statistics.
    """
    truth = None
    if run.poses_true is not None:
        truth = np.asarray(run.poses_true, dtype=float).reshape(-1, 3)
    odometry = run.scenario.odometry
    c_true = None if odometry is None else calibration_truth(odometry)
    return RunSummary(
        scenario=run.scenario.name,
        seed=run.scenario.seed,
        steps=len(run.steps),
        distance_m=round_significant(run.distance_m),
        estimators={
            n: EstimatorSummary.of_localization(localizations[n], truth, c_true) for n in ordered
        },
        features=FeatureStatistics.of(run.steps, localizations[primary]),
        faults=tuple(run.faults),
        map=summarize_map(run, localizations),
    )
