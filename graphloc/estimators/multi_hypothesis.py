r"""Global localization: track pose hypotheses until one holds the weight, then run as usual.

Each hypothesis is an EKF of its own (:class:`~graphloc.estimators.ekf.EkfEstimator`'s
equations) started at a pose from :func:`~graphloc.association.hypotheses.sweep_hypotheses`;
the filters are stepped together, one stacked prediction and update for all of them
(:class:`~graphloc.estimators.filter_bank.FilterBank`; one ``EkfEstimator`` each for the
settings the bank does not cover). At every step each filter predicts, associates and
updates (never refitted from a widened covariance, the recovery of a declared estimator: a
step its prediction cannot explain is evidence against it), and its log-weight grows by the
step's log-likelihood

.. math::

    \ln ℓ = −½ τ Σ_{matched} \min(d², γ) + n_{unexplained} \ln p_c,

``γ`` the gate, ``τ`` a tempering factor (< 1: the as-built walls differ from the map, so
two places the map makes alike differ by chance in their ``d²``; the tempered sum keeps
that chance from deciding) and ``ln p_c`` the clutter penalty; a step costs a hypothesis at
most a fixed floor against the step's best, so that only evidence repeated over steps
separates two places. The weights are the normalized ``exp`` of the log-weights. While no
hypothesis is declared, every sweep also proposes hypotheses, each scored on the sweep
(``ln ℓ_s``: its tempered ``d²``, unexplained features, visible map features nothing
measured, and the prior it is searched within). A proposed pose within the merge radius of
a tracked hypothesis (before or after its first update) is that hypothesis, already
weighed, and is not born again; nor is one within the merge radius of a hypothesis pruned
in the last :data:`BURIED_STEPS` steps, its pose moved on by the odometry since (that place
was tried and found wanting, and the evidence against it outlives its filter). The others
join at

.. math::

    \ln w_{new} = \ln w_{lead} + \ln f_s(new) − \max(\ln f_s(lead), \max_{born} \ln f_s)
    + \ln π(new) − \ln π(lead) − \ln β,

``lead`` the heaviest tracked hypothesis, ``ln f_s(lead)`` the fit of its own pose proposed
on the same sweep (``ln ℓ_s`` without the carry prior below), ``π`` the carry prior at a
hypothesis's pose (1 without one) and ``ln β`` the birth penalty: a newborn is weighed
against how well the leader explains the sweep, so a look-alike place that fits worse than
the leader takes little weight however often it is proposed, and one that fits better by
chance does not overtake it. The carry prior's ratio is not capped: it is known, not drawn
by chance, and in a point-symmetric map it is all that tells a place from its twin (a twin
tracked first would otherwise keep the true place, proposed a sweep later, below itself).
A start prior searched within is part of the fit: its mean, dead-reckoned from a guess,
drifts off the places it was first weighed at. Of hypotheses within the merge radius of
each other the heaviest is kept (one place found twice counts once), those more than the
prune ratio below the best are dropped, and at most :data:`MAX_HYPOTHESES` are kept.

A hypothesis holding at least ``declare_weight`` of the weight, tracked for at least
:data:`MIN_STEPS` steps, is declared the pose: the chosen estimator starts from its filter's
prediction to that step (not the mixture, whose spread is the rivals' places) and fuses the
step's sweep itself, so that sweep counts once. When it declares a kidnapping, tracking
starts again from the sweeps, each new hypothesis weighed also by a Gaussian prior of scale
``_CARRY_M`` about the last pose before the kidnap test's run of suspicious steps, moved by
the odometry since (a carried robot is more likely near where it would have been).

The lost score of a step is the probability that the estimate is wrong: ``1 − w_best``
while hypotheses are tracked; once declared, the probability that the step's nearest
``d²`` statistic exceeds χ²₂'s quantile by chance is folded in (see :func:`lost_score`),
and half of the previous step's score carries over (doubt outlives one bad step).
"""

from __future__ import annotations

import dataclasses
import math
from dataclasses import dataclass, field

import gtsam
import numpy as np

from factors.lines import wrap_angle
from graphloc.association.gate import gate_threshold
from graphloc.association.hypotheses import HypothesisSettings, PoseHypothesis, sweep_hypotheses
from graphloc.config import EstimatorsConfig, SonarConfig, StartConfig
from graphloc.estimators.base import Estimator, StepEstimate, Trajectory
from graphloc.estimators.ekf import EkfEstimator
from graphloc.estimators.filter_bank import FilterBank, bank_supported
from graphloc.estimators.localization import GlobalStart
from graphloc.estimators.lost_score import lost_score
from graphloc.estimators.prediction import pose_to_array, predict_pose
from graphloc.measurements import StepData
from graphloc.world.linemap import LineMap

__all__ = ["GlobalLocalizer", "HypothesisTracker", "Kidnap", "TrackerStep"]

_TEMPER = 0.25
_BIRTH_LOG_PENALTY = 4.0
_PRUNE_LOG_RATIO = 14.0
_STEP_LOG_FLOOR = 3.0
#: Scale of how far a robot is carried when kidnapped, metres (the relocalization prior).
_CARRY_M = 5.0
#: Share of a step's lost score carried to the next step once declared.
_DOUBT_DECAY = 0.5
#: χ²₃ 0.999 quantile: the region of a wide start prior searched for hypotheses.
_PRIOR_D2 = 16.27
#: A start prior wider than this (σ, metres and radians) is searched, not trusted.
_WIDE_XY_M, _WIDE_THETA_RAD = 0.25, math.radians(5.0)
#: Most hypotheses tracked at once.
MAX_HYPOTHESES = 50
#: Steps a hypothesis is tracked before it may be declared.
MIN_STEPS = 3
#: Steps a pruned hypothesis's pose keeps the same place from being born again.
BURIED_STEPS = 20


@dataclass(frozen=True)
class TrackerStep:
    """The hypotheses after one step.

    Attributes
    ----------
    index
        The step's index.
    poses
        ``(k, 3)`` ``[x_m, y_m, θ_rad]`` world frame, heaviest first.
    weights
        ``(k,)`` their normalized weights.
    pose, covariance
        The heaviest hypothesis and the mixture's covariance about it (Pose2 body tangent).
    declared
        Whether the heaviest hypothesis is declared the pose at this step.
    start
        When declared: the heaviest hypothesis's own filter predicted to this step, before
        its sweep (pose world frame, covariance Pose2 body tangent). A declared estimator
        starts there and fuses the sweep itself, so the sweep counts once; the mixture's
        spread is the rivals', not its own.
    """

    index: int
    poses: np.ndarray
    weights: np.ndarray
    pose: np.ndarray
    covariance: np.ndarray
    declared: bool = False
    start: tuple[np.ndarray, np.ndarray] | None = None


@dataclass
class _Buried:
    """A hypothesis pruned for its weight: its pose, moved on by the odometry since."""

    pose: np.ndarray
    age: int = 0


def _compose(pose: np.ndarray, delta: np.ndarray) -> np.ndarray:
    """``pose ⊕ delta``: a body-frame motion ``[dx_m, dy_m, dθ_rad]`` applied to a pose."""
    c, s = math.cos(pose[2]), math.sin(pose[2])
    x, y, th = pose
    return np.array(
        [x + c * delta[0] - s * delta[1], y + s * delta[0] + c * delta[1], th + delta[2]]
    )


class _Hypothesis:
    """One tracked hypothesis: its filter's state (``ekf`` when it has its own estimator),
    and ``before``, its ``(pose, cov)`` at the last step."""

    __slots__ = ("age", "before", "cov", "ekf", "log_w", "pose")

    def __init__(self, ekf: EkfEstimator | None, log_w: float, pose: np.ndarray, cov: np.ndarray):
        self.ekf, self.log_w, self.pose, self.cov, self.age = ekf, log_w, pose, cov, 0
        self.before: tuple[np.ndarray, np.ndarray] | None = None


def _step_log_likelihood(nis: np.ndarray, n_gated: int, gate: float, clutter: float) -> float:
    d2 = np.minimum(np.asarray(nis, dtype=float), gate)
    # An ambiguous feature is explained (by two lines alike), so only gated ones count.
    return -0.5 * _TEMPER * float(d2.sum()) + n_gated * clutter


def _mixture_covariance(poses: np.ndarray, weights: np.ndarray, covs: np.ndarray) -> np.ndarray:
    """The mixture's covariance about the heaviest pose, in that pose's body tangent."""
    ref = poses[0]
    d = poses - ref
    d[:, 2] = wrap_angle(d[:, 2])
    c, s = math.cos(ref[2]), math.sin(ref[2])
    rot = np.array([[c, s, 0.0], [-s, c, 0.0], [0.0, 0.0, 1.0]])  # world → body of ref
    d = d @ rot.T
    spread = np.einsum("k,ki,kj->ij", weights, d, d)
    cov = np.einsum("k,kij->ij", weights, covs) + spread
    return 0.5 * (cov + cov.T)


class HypothesisTracker:
    """A bank of EKFs, one per pose hypothesis, weighed by their measurement likelihoods.

    Parameters
    ----------
    world_map, config, sonar
        As for :func:`graphloc.estimators.create`.
    start
        The declaration threshold.
    settings
        Hypothesis generation settings.
    """

    def __init__(
        self,
        world_map: LineMap,
        config: EstimatorsConfig,
        sonar: SonarConfig,
        start: StartConfig,
        settings: HypothesisSettings | None = None,
    ):
        # A step a hypothesis's prediction cannot explain weighs against it: it is not fitted
        # again from a widened covariance (the declared estimator's recovery), whose d² would
        # count as evidence a fit reached only by letting the pose jump.
        config = dataclasses.replace(config, recovery_sigma_xy_m=0.0, recovery_sigma_theta_deg=0.0)
        self.world_map, self.config, self.sonar, self.start = world_map, config, sonar, start
        self.settings = settings or HypothesisSettings(max_hypotheses=MAX_HYPOTHESES)
        self.gate = gate_threshold(config.gate_probability)
        # One batched step of all the filters where the settings allow, else one EKF each.
        self.bank = FilterBank(world_map, config, sonar) if bank_supported(config) else None
        self.hyps: list[_Hypothesis] = []
        # Poses of hypotheses pruned for their weight, moved on by the odometry since.
        self.buried: list[_Buried] = []
        self.prior: np.ndarray | None = None
        self.prior_cov: np.ndarray | None = None

    def reset(
        self, prior_pose: np.ndarray | None = None, prior_cov: np.ndarray | None = None
    ) -> None:
        """Forget every hypothesis; ``prior_pose``: the last pose known good, ``[x, y, θ]``.

        From then on the prior follows the odometry (dead reckoning from that pose). With
        ``prior_cov`` (world frame, 3x3) new hypotheses are searched only within its χ²₃
        0.999 region and weighed by it; without, by the isotropic carry prior.
        """
        self.hyps = []
        self.buried = []
        self.prior = None if prior_pose is None else np.asarray(prior_pose, dtype=float).copy()
        self.prior_cov = prior_cov

    def _dead_reckon(self, data: StepData) -> None:
        if data.odometry is None:
            self.buried = []
            return
        d = np.asarray(data.odometry.delta, dtype=float)
        if self.prior is not None:
            self.prior = _compose(self.prior, d)
        for b in self.buried:
            b.pose, b.age = _compose(b.pose, d), b.age + 1
        self.buried = [b for b in self.buried if b.age <= BURIED_STEPS]

    def _births(self, data: StepData) -> None:
        s = self.settings
        region = None
        if self.prior is not None and self.prior_cov is not None:
            region = (self.prior, self.prior_cov, _PRIOR_D2)
        found = sweep_hypotheses(
            data.features,
            self.world_map,
            max_range_m=self.sonar.max_range_m,
            settings=s,
            prior=region,
        )
        if not found.hypotheses:
            return
        top = max((h.log_w for h in self.hyps), default=None)
        first = dataclasses.replace(data, odometry=None)
        cov0 = np.diag(
            [s.verify_sigma_xy_m**2, s.verify_sigma_xy_m**2, s.verify_sigma_theta_rad**2]
        )
        # Every proposed pose is scored, those on tracked places too: the heaviest
        # hypothesis's own fit to this sweep is what a newborn is weighed against.
        scored = [
            (hyp, self._sweep_fit(h, nis) + self._start_log(hyp.pose))
            for h, (hyp, nis) in zip(
                found.hypotheses, self._first_steps(first, found.hypotheses, cov0), strict=True
            )
        ]
        lead = max(self.hyps, key=lambda h: h.log_w, default=None)
        lead_fit = max(
            (f for hyp, f in scored if lead is not None and self._near(hyp.pose, [lead])),
            default=-math.inf,
        )
        born = [(hyp, f, self._carry_log(hyp.pose)) for hyp, f in scored]
        born = [b for b in born if self._untracked(b[0].pose)]
        if not born:
            return
        if top is None or lead is None:
            best_ll = max(f + p for _, f, p in born)
            for h, f, p in born:
                h.log_w = f + p - best_ll
                self.hyps.append(h)
            return
        # The fit is capped at the best (a look-alike that fits better by chance does not
        # overtake the leader); the carry prior's ratio is not: it is known, not by chance.
        best_fit = max(max(f for _, f, _ in born), lead_fit)
        lead_prior = self._carry_log(lead.pose)
        for h, f, p in born:
            h.log_w = top + f - best_fit + p - lead_prior - _BIRTH_LOG_PENALTY
            self.hyps.append(h)

    def _sweep_fit(self, h: PoseHypothesis, nis: np.ndarray) -> float:
        """A proposed pose's log-likelihood on its sweep, without the prior (``ln f_s``).

        ``h`` is the verified candidate (its unexplained and missing feature counts), ``nis``
        the ``d²`` of its filter's first update.
        """
        s = self.settings
        # The counts from the verification, the d² from the filter's own update: two
        # candidates of one place drawn from different pairs of features score alike.
        d2 = np.minimum(np.asarray(nis, dtype=float), self.gate)
        return (
            -0.5 * _TEMPER * float(d2.sum())
            + h.n_unexplained * s.clutter_log_penalty
            + h.n_missing * s.miss_log_penalty
        )

    def _start_log(self, pose_world: np.ndarray) -> float:
        """The log of the start prior searched within at a pose ``[x_m, y_m, θ_rad]`` (0: none).

        Part of a sweep's fit: its mean, dead-reckoned from a guess up to the prior's width
        off, drifts from the place a hypothesis was born at, so the ratio at two poses later
        is not the one they started with.
        """
        if self.prior is None or self.prior_cov is None:
            return 0.0
        dev = pose_world - self.prior
        dev[2] = wrap_angle(dev[2])
        return -0.5 * float(dev @ np.linalg.solve(self.prior_cov, dev))

    def _carry_log(self, pose_world: np.ndarray) -> float:
        """The log of the carry prior at a pose ``[x_m, y_m, θ_rad]`` (0: none, or searched).

        Its ``_CARRY_M`` scale is far above what the dead reckoning drifts over the steps of
        a relocalization, so its ratio at two tracked poses holds from their births on.
        """
        if self.prior is None or self.prior_cov is not None:
            return 0.0
        return -0.5 * float(np.sum((pose_world[:2] - self.prior[:2]) ** 2)) / _CARRY_M**2

    def _first_steps(
        self, first: StepData, found: list, cov0: np.ndarray
    ) -> list[tuple[_Hypothesis, np.ndarray]]:
        """Each new hypothesis's filter after its first step (no odometry), with its ``d²``."""
        if not found:
            return []
        if self.bank is not None:
            poses = np.array([h.pose_world for h in found], dtype=float)
            out = self.bank.step(first, poses, np.broadcast_to(cov0, (len(found), 3, 3)))
            return [
                (_Hypothesis(None, 0.0, out.poses[i], out.covariances[i]), a.nis)
                for i, a in enumerate(out.associations)
            ]
        made = []
        for h in found:
            ekf = EkfEstimator(self.world_map, self.config, self.sonar)
            ekf.initialize(h.pose_world, cov0)
            est = ekf.step(first)
            made.append((_Hypothesis(ekf, 0.0, est.pose, est.covariance), est.nis))
        return made

    def _advance(self, data: StepData) -> np.ndarray:
        """Every tracked filter through one step; returns each step's log-likelihood."""
        gate, clutter = self.gate, self.settings.clutter_log_penalty
        if self.bank is not None:
            poses = np.array([h.pose for h in self.hyps])
            out = self.bank.step(data, poses, np.array([h.cov for h in self.hyps]))
            lls = np.empty(len(self.hyps))
            for i, (h, a) in enumerate(zip(self.hyps, out.associations, strict=True)):
                h.before = (h.pose, h.cov)
                h.pose, h.cov, h.age = out.poses[i], out.covariances[i], h.age + 1
                lls[i] = _step_log_likelihood(a.nis, a.n_gated, gate, clutter)
            return lls
        lls = np.empty(len(self.hyps))
        for i, h in enumerate(self.hyps):
            est = h.ekf.step(data)
            h.before = (h.pose, h.cov)
            h.pose, h.cov, h.age = est.pose, est.covariance, h.age + 1
            lls[i] = _step_log_likelihood(est.nis, est.n_gated, gate, clutter)
        return lls

    def _near(self, pose: np.ndarray, others: list) -> bool:
        s = self.settings
        return any(
            math.hypot(h.pose[0] - pose[0], h.pose[1] - pose[1]) < s.merge_xy_m
            and abs(wrap_angle(h.pose[2] - pose[2])) < s.merge_theta_rad
            for h in others
        )

    def _untracked(self, pose: np.ndarray) -> bool:
        """Whether a proposed pose is neither tracked nor a pruned pose moved on."""
        return not self._near(pose, self.hyps) and not self._near(pose, self.buried)

    def _merge_and_prune(self) -> None:
        self.hyps.sort(key=lambda h: -h.log_w)
        kept: list[_Hypothesis] = []
        for h in self.hyps:
            if self._near(h.pose, kept):  # the same place found twice counts once
                continue
            if not kept or h.log_w > kept[0].log_w - _PRUNE_LOG_RATIO:
                kept.append(h)
            else:  # found wanting: the same place proposed again later is not born again
                self.buried.append(_Buried(h.pose.copy()))
        self.hyps = kept[:MAX_HYPOTHESES]

    def step(self, data: StepData) -> TrackerStep | None:
        """Track the hypotheses through one step; ``None`` while there are none."""
        self._dead_reckon(data)
        if data.odometry is not None and self.hyps:
            lls = self._advance(data)
            # One step can cost a hypothesis at most _STEP_LOG_FLOOR against the step's best:
            # a filter that drifted once, or two features gated by chance, do not decide.
            lls = np.maximum(lls, lls.max() - _STEP_LOG_FLOOR)
            for h, ll in zip(self.hyps, lls.tolist(), strict=True):
                h.log_w += ll
        else:
            self.hyps = []
        self._births(data)
        if not self.hyps:
            return None
        self._merge_and_prune()
        log_w = np.array([h.log_w for h in self.hyps])
        w = np.exp(log_w - log_w.max())
        w /= w.sum()
        poses = np.array([h.pose for h in self.hyps])
        covs = np.array([h.cov for h in self.hyps])
        cov = _mixture_covariance(poses, w, covs)
        lead = self.hyps[0]
        if not (w[0] >= self.start.declare_weight and lead.age >= MIN_STEPS):
            return TrackerStep(data.index, poses, w, poses[0].copy(), cov)
        pose, P = predict_pose(gtsam.Pose2(*lead.before[0].tolist()), lead.before[1], data.odometry)
        start = (pose_to_array(pose), P)
        return TrackerStep(data.index, poses, w, poses[0].copy(), cov, True, start)


def _wide(cov: np.ndarray) -> bool:
    sd = np.sqrt(np.maximum(np.diag(cov), 0.0))
    return bool(max(sd[0], sd[1]) > _WIDE_XY_M or sd[2] > _WIDE_THETA_RAD)


@dataclass(frozen=True)
class Kidnap:
    """A declared kidnapping and the step the pose was declared again (``None``: never)."""

    declared_step: int
    relocalized_step: int | None = None


@dataclass
class _Segment:
    estimator: Estimator
    first_step: int
    rows: list[int] = field(default_factory=list)


class GlobalLocalizer:
    """An estimator that starts without a pose: it tracks hypotheses, then runs ``inner``.

    With a known start it runs ``inner`` from the given pose at once (unless the prior is
    wide: then it searches within it), and tracks hypotheses only after a declared
    kidnapping.

    Parameters
    ----------
    inner
        The name of the estimator to run once a hypothesis is declared.
    world_map, config, sonar, start
        As for :class:`HypothesisTracker`.
    factory
        ``factory(name)`` builds a fresh ``inner`` estimator.
    wide
        ``wide(pose_world, covariance)``: whether a known start's prior (body tangent) is
        searched within (default: σ over ``_WIDE_XY_M`` or ``_WIDE_THETA_RAD``).
    """

    def __init__(self, inner, world_map, config, sonar, start, factory, wide=None):
        self.wide = wide or (lambda _pose, cov: _wide(cov))
        # A known start finds its pose again after a kidnapping only when asked to.
        self.relocalize = start.relocalize or not start.known
        self.name = inner
        self.tracker = HypothesisTracker(world_map, config, sonar, start)
        self.factory = factory
        self.threshold = config.kidnap_nis_threshold
        self.kidnap_steps = config.kidnap_steps
        self.known = start.known
        self._reset()

    def _reset(self) -> None:
        self.tracker.reset()
        self.active: Estimator | None = None
        self.localized_step: int | None = None
        self.kidnaps: list[Kidnap] = []
        self.lost_scores: list[float] = []
        self.n_hypotheses: list[int] = []
        self._poses: list[np.ndarray] = []
        self._covs: list[np.ndarray] = []
        self._indices: list[int] = []
        self._segments: list[_Segment] = []

    def initialize(self, pose_world: np.ndarray, covariance: np.ndarray) -> None:
        """Start a run: from the pose when the start is known, else from the sweeps alone.

        A known start whose prior is wide (``wide``) is searched for hypotheses within the
        prior instead.
        """
        self._reset()
        cov = np.asarray(covariance, dtype=float)
        if self.known and self.wide(pose_world, cov):  # nearest neighbour cannot bear it
            c, s = math.cos(float(pose_world[2])), math.sin(float(pose_world[2]))
            rot = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])  # body → world
            self.tracker.reset(np.asarray(pose_world, dtype=float), rot @ cov @ rot.T)
        elif self.known:
            est = self.factory(self.name)
            est.initialize(pose_world, covariance)
            self.active, self.localized_step = est, 0
            self._segments.append(_Segment(est, 0))

    def _tracked(self, data: StepData) -> StepEstimate:
        ts = self.tracker.step(data)
        last = self._poses[-1] if self._poses else np.zeros(3)
        if ts is None:  # nothing to go on: keep the last pose, say it is lost
            cov = np.diag([1e4, 1e4, math.pi**2])
            self.lost_scores.append(1.0)
            self.n_hypotheses.append(0)
            return StepEstimate(data.index, last.copy(), cov)
        self.n_hypotheses.append(int(ts.weights.size))
        if not ts.declared:
            self.lost_scores.append(float(1.0 - ts.weights[0]))
            return StepEstimate(data.index, ts.pose, ts.covariance)
        est = self.factory(self.name)
        est.initialize(*ts.start)
        self.active = est
        self._segments.append(_Segment(est, len(self._indices)))
        if self.localized_step is None:
            self.localized_step = data.index
        elif self.kidnaps and self.kidnaps[-1].relocalized_step is None:
            self.kidnaps[-1] = Kidnap(self.kidnaps[-1].declared_step, data.index)
        self.tracker.reset()
        s = est.step(dataclasses.replace(data, odometry=None))
        self.lost_scores.append(float(1.0 - ts.weights[0]))
        return s

    def step(self, data: StepData) -> StepEstimate:
        """One step: track hypotheses, or run the declared estimator."""
        if self.active is None:
            s = self._tracked(data)
        else:
            s = self.active.step(data)
            self.n_hypotheses.append(1)
            now = lost_score(1.0, s.innovation_stat, self.threshold)
            # A step the χ² test found far off casts doubt on the next few: a filter that
            # has locked onto a look-alike place matches again at once, and is still wrong.
            prev = self.lost_scores[-1] if self.lost_scores else 0.0
            self.lost_scores.append(max(now, _DOUBT_DECAY * prev))
            if s.kidnap_detected and not self.relocalize:  # the estimator recovers alone
                self.kidnaps.append(Kidnap(data.index))
            elif s.kidnap_detected:
                self.kidnaps.append(Kidnap(data.index))
                self.active = None
                # The last pose before the kidnap test's run of suspicious steps.
                back = min(len(self._poses), self.kidnap_steps + 1)
                self.tracker.reset(self._poses[-back] if back else None)
        self._indices.append(data.index)
        self._poses.append(np.asarray(s.pose, dtype=float))
        self._covs.append(np.asarray(s.covariance, dtype=float))
        return s

    def record(self) -> GlobalStart:
        """How the pose was found over the run so far."""
        return GlobalStart(
            self.localized_step,
            tuple((k.declared_step, k.relocalized_step) for k in self.kidnaps),
            np.asarray(self.lost_scores, dtype=float),
            np.asarray(self.n_hypotheses, dtype=int),
        )

    def finish(self) -> Trajectory:
        """Every step: the tracked estimates, and each declared estimator's own trajectory."""
        poses, covs = np.array(self._poses).reshape(-1, 3), np.array(self._covs).reshape(-1, 3, 3)
        for seg in self._segments:
            traj = seg.estimator.finish()
            n = len(traj.indices)
            poses[seg.first_step : seg.first_step + n] = traj.poses
            covs[seg.first_step : seg.first_step + n] = traj.covariances
        return Trajectory(
            self.name,
            np.asarray(self._indices, dtype=int),
            poses,
            covs,
            tuple(k.declared_step for k in self.kidnaps),
        )
