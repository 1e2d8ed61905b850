r"""Monte Carlo localization on the raw sonar sweep: the particle-filter baseline ``mcl``.

Particles ``x⁽ⁱ⁾ = [x, y, θ]`` (world frame) move by the odometry increment with noise drawn
from its covariance ``Q`` (body tangent). A sweep's echoes (bearing ``b`` sensor frame,
range ``r``; bearings without an echo are skipped) are weighed with a likelihood field: the
echo's point ``x + r [cos(θ + b), sin(θ + b)]`` lies at a distance ``d`` from the nearest
wall (a grid computed once per map), and

.. math::

    \ln w⁽ⁱ⁾ \mathrel{+}= τ Σ_b \ln\big(z_{hit} e^{−d_b²/2σ²} + z_{rand}\big),

``σ`` wide enough for the sonar's beam (an echo returns from anywhere inside it), ``τ < 1``
because neighbouring beams see the same wall and their errors are not independent. The
particles are resampled (low variance, then roughened by a small jitter) when the effective
sample size falls below half;
their number follows the KLD bound (Fox 2003): with ``k`` occupied histogram bins,
``n = (k − 1)/(2ε) (1 − 2/(9(k−1)) + z √(2/(9(k−1))))³`` between ``N_MIN`` and ``N_MAX``.
As in AMCL, short- and long-term averages of the mean likelihood decide how many
particles are replaced by uniform draws (recovery from a kidnapping). A run with an
unknown start begins from uniform draws over the map's free space.

The estimate is the weighted mean (circular in θ) and the covariance the weighted spread
about it, in the mean's body tangent. The lost score of a step is the weight of the
particles farther than 0.5 m from the estimate.
"""

from __future__ import annotations

import math

import gtsam
import numpy as np

from factors.lines import wrap_angle
from graphloc.estimators.base import Estimator, StepUpdate
from graphloc.estimators.localization import GlobalStart
from graphloc.estimators.prediction import odometry_covariance
from graphloc.measurements import StepData
from graphloc.world.linemap import LineMap

__all__ = ["MclEstimator", "distance_grid"]

N_MIN, N_MAX, N_START, N_GLOBAL = 300, 20000, 2000, 20000
_CELL_M = 0.1
_SIGMA_HIT_M = 0.25
_Z_HIT, _Z_RAND = 0.8, 0.2
_MAX_BEAMS = 200
_TEMPER = 0.3  # neighbouring beams see the same wall: their errors are not independent
_KLD_EPS, _KLD_Z = 0.05, 2.326
_BIN = (0.5, 0.5, math.radians(10.0))
_ALPHA_SLOW, _ALPHA_FAST = 0.001, 0.1
_JITTER = (0.03, 0.03, math.radians(1.0))
_WRONG_M = 0.5
_DECLARE_WEIGHT = 0.99
_GRIDS: dict[int, tuple[object, np.ndarray, np.ndarray]] = {}


def distance_grid(world_map: LineMap, cell_m: float = _CELL_M) -> tuple[np.ndarray, np.ndarray]:
    """Distance to the nearest wall on a grid over the map's bounds (plus 1 m).

    Returns
    -------
    origin : numpy.ndarray
        ``(2,)`` world position of cell ``[0, 0]``'s centre, metres.
    dist : numpy.ndarray
        ``(nx, ny)`` distances, metres.
    """
    hit = _GRIDS.get(id(world_map))
    if hit is not None and hit[0] is world_map:
        return hit[1], hit[2]
    x0, y0, x1, y1 = world_map.bounds
    xs = np.arange(x0 - 1.0, x1 + 1.0 + cell_m, cell_m)
    ys = np.arange(y0 - 1.0, y1 + 1.0 + cell_m, cell_m)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    a, e = world_map.starts, world_map.ends - world_map.starts
    dist = np.full(pts.shape[0], np.inf)
    for k in range(a.shape[0]):  # one wall at a time keeps the memory to one grid
        rel = pts - a[k]
        u = np.clip(rel @ e[k] / max(float(e[k] @ e[k]), 1e-12), 0.0, 1.0)
        d = np.hypot(rel[:, 0] - u * e[k, 0], rel[:, 1] - u * e[k, 1])
        np.minimum(dist, d, out=dist)
    origin = np.array([xs[0], ys[0]])
    grid = dist.reshape(gx.shape)
    if len(_GRIDS) > 8:
        _GRIDS.clear()
    _GRIDS[id(world_map)] = (world_map, origin, grid)
    return origin, grid


def _kld_count(particles: np.ndarray) -> int:
    bins = np.floor(particles / np.asarray(_BIN)).astype(np.int64)
    k = np.unique(bins, axis=0).shape[0]
    if k <= 1:
        return N_MIN
    c = 2.0 / (9.0 * (k - 1))
    n = (k - 1) / (2.0 * _KLD_EPS) * (1.0 - c + math.sqrt(c) * _KLD_Z) ** 3
    return int(min(N_MAX, max(N_MIN, math.ceil(n))))


class MclEstimator(Estimator):
    """Monte Carlo localization with a likelihood field on the raw sweep."""

    name = "mcl"
    #: Start from uniform draws over the free space (set for a run whose start is unknown).
    uniform_start: bool = False

    def _reset(self) -> None:
        self.rng = np.random.default_rng(0)
        self.origin, self.grid = distance_grid(self.world_map)
        # Each cell's beam log-likelihood, once: a step then only gathers and sums.
        field = _Z_HIT * np.exp(-0.5 * (self.grid / _SIGMA_HIT_M) ** 2) + _Z_RAND
        self.beam_ll = np.log(field / (_Z_HIT + _Z_RAND))
        if self.uniform_start:
            self.particles = self._uniform(N_GLOBAL)
        else:
            chol = np.linalg.cholesky(self.cov0 + 1e-12 * np.eye(3))
            body = self.rng.standard_normal((N_START, 3)) @ chol.T
            self.particles = _compose(self.pose0, body)
        self.log_w = np.zeros(self.particles.shape[0])
        self.w_slow = self.w_fast = 0.0
        self.lost_scores: list[float] = []
        self.counts: list[int] = []
        self.localized_step: int | None = None

    def _uniform(self, n: int) -> np.ndarray:
        x0, y0, x1, y1 = self.world_map.bounds
        out = np.empty((0, 3))
        while out.shape[0] < n:
            p = self.rng.uniform([x0, y0, -math.pi], [x1, y1, math.pi], size=(2 * n, 3))
            out = np.concatenate([out, p[self._lookup(p[:, :2]) > 0.2]])
        return out[:n]

    def _lookup(self, xy: np.ndarray) -> np.ndarray:
        ij = np.rint((xy - self.origin) / _CELL_M).astype(np.int64)
        nx, ny = self.grid.shape
        inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
        out = np.full(xy.shape[0], 1.0)  # outside the grid: as far as a metre from a wall
        out[inside] = self.grid[ij[inside, 0], ij[inside, 1]]
        return out

    def _move(self, data: StepData) -> None:
        u = data.odometry
        Q = odometry_covariance(u)
        chol = np.linalg.cholesky(Q + 1e-12 * np.eye(3))
        n = self.particles.shape[0]
        delta = np.asarray(u.delta, dtype=float) + self.rng.standard_normal((n, 3)) @ chol.T
        th = self.particles[:, 2]
        c, s = np.cos(th), np.sin(th)
        self.particles = np.column_stack(
            [
                self.particles[:, 0] + c * delta[:, 0] - s * delta[:, 1],
                self.particles[:, 1] + s * delta[:, 0] + c * delta[:, 1],
                wrap_angle(th + delta[:, 2]),
            ]
        )

    def _weigh(self, data: StepData) -> float | None:
        scan = data.scan
        if scan is None:
            return None
        r = np.asarray(scan.range_m, dtype=float)
        ok = np.isfinite(r) & (r > 0.0)
        b, r = np.asarray(scan.bearings_rad, dtype=float)[ok], r[ok]
        if b.size == 0:
            return None
        if b.size > _MAX_BEAMS:
            keep = np.linspace(0, b.size - 1, _MAX_BEAMS).astype(int)
            b, r = b[keep], r[keep]
        p = self.particles
        ang = p[:, 2:3] + b[None, :]
        nx, ny = self.beam_ll.shape
        # Beyond the grid (a metre past the map) the edge cells stand in: as far from a wall.
        ix = np.rint((p[:, 0:1] + r * np.cos(ang) - self.origin[0]) / _CELL_M).astype(np.intp)
        iy = np.rint((p[:, 1:2] + r * np.sin(ang) - self.origin[1]) / _CELL_M).astype(np.intp)
        np.clip(ix, 0, nx - 1, out=ix)
        np.clip(iy, 0, ny - 1, out=iy)
        ll = self.beam_ll[ix, iy].sum(axis=1)  # 0 for a perfect fit
        self.log_w = self.log_w + _TEMPER * ll
        return float(np.mean(np.exp(ll / b.size)))  # per-beam mean likelihood, in (0, 1]

    def _resample(self, mean_lik: float | None) -> None:
        w = np.exp(self.log_w - self.log_w.max())
        w /= w.sum()
        if 1.0 / float(np.sum(w * w)) > 0.5 * w.size:
            return
        n = _kld_count(self.particles)
        u = (self.rng.random() + np.arange(n)) / n
        idx = np.minimum(np.searchsorted(np.cumsum(w), u), w.size - 1)
        new = self.particles[idx]
        if mean_lik is not None:
            self.w_slow += _ALPHA_SLOW * (mean_lik - self.w_slow)
            self.w_fast += _ALPHA_FAST * (mean_lik - self.w_fast)
            frac = max(0.0, 1.0 - self.w_fast / self.w_slow) if self.w_slow > 0 else 0.0
            m = int(frac * n)
            if m:
                new[self.rng.choice(n, m, replace=False)] = self._uniform(m)
        # Roughening: copies of one particle would stay one particle under small odometry noise.
        new = new + self.rng.standard_normal(new.shape) * np.asarray(_JITTER)
        new[:, 2] = wrap_angle(new[:, 2])
        self.particles = new
        self.log_w = np.zeros(n)

    def _estimate(self) -> tuple[gtsam.Pose2, np.ndarray]:
        w = np.exp(self.log_w - self.log_w.max())
        w /= w.sum()
        p = self.particles
        th = math.atan2(float(w @ np.sin(p[:, 2])), float(w @ np.cos(p[:, 2])))
        mean = np.array([float(w @ p[:, 0]), float(w @ p[:, 1]), th])
        d = p - mean
        d[:, 2] = wrap_angle(d[:, 2])
        c, s = math.cos(th), math.sin(th)
        body = np.column_stack([c * d[:, 0] + s * d[:, 1], -s * d[:, 0] + c * d[:, 1], d[:, 2]])
        cov = np.einsum("n,ni,nj->ij", w, body, body) + 1e-9 * np.eye(3)
        # The lost score: the weight of the particles farther than 0.5 m from the estimate.
        self.lost_scores.append(float(w @ (np.hypot(body[:, 0], body[:, 1]) > _WRONG_M)))
        self.counts.append(int(p.shape[0]))
        return gtsam.Pose2(*mean.tolist()), 0.5 * (cov + cov.T)

    def _step(self, data: StepData) -> StepUpdate:
        if data.odometry is not None:
            self._move(data)
        mean_lik = self._weigh(data)
        pose, cov = self._estimate()
        if self.localized_step is None and self.lost_scores[-1] <= 1.0 - _DECLARE_WEIGHT:
            self.localized_step = data.index
        self._resample(mean_lik)
        return StepUpdate(pose, cov, None)

    def record(self) -> GlobalStart:
        """Global localization as the particle cloud saw it (``localized_step``: the first
        step with at least 0.99 of the weight within 0.5 m of the estimate)."""
        return GlobalStart(
            self.localized_step, (), np.asarray(self.lost_scores), np.asarray(self.counts)
        )


def _compose(pose: gtsam.Pose2, body: np.ndarray) -> np.ndarray:
    """``pose ⊕ body`` for each row of body-tangent offsets (first order in the offset)."""
    c, s = math.cos(pose.theta()), math.sin(pose.theta())
    return np.column_stack(
        [
            pose.x() + c * body[:, 0] - s * body[:, 1],
            pose.y() + s * body[:, 0] + c * body[:, 1],
            wrap_angle(pose.theta() + body[:, 2]),
        ]
    )
