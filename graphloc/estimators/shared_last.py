r"""Poses first, shared variables last: the elimination of a graph with lines or ``c``.

A graph whose poses form a chain (odometry links ``X(n−1)`` and ``X(n)`` only) and whose
other variables — the walls' lines ``L(j)``, the odometry's calibration ``c`` — are each
linked to many poses is eliminated poses first, the shared variables last: eliminating a
shared variable early would join every pose it touches into one clique. COLAMD finds
about the same, but computing its ordering of such a graph (the shared variables are dense
columns) costs as much as several eliminations.

The poses go in cyclic-reduction order: pose ``i`` at level ``t(i)``, the number of
trailing zero bits of ``i + 1``, by level and then by index. Level 0 (every other pose)
goes first, each leaving a factor on its two neighbours and the shared variables; the poses
left form a chain again, and so on. Each conditional has at most two poses and the shared
variables as parents, the elimination tree is ``log₂ N`` levels deep, and the shared
variables' information is summed along that tree. In chain order instead (``X(0), X(1),
…``) it is summed over ``N`` poses one after the other: on the 10,000-step loop the
rounding left its Gauss–Newton steps a few ``1e-6`` off, and the smoother took 7 iterations
where COLAMD's ordering took 4.

The marginals come from one elimination, a Bayes net
``p(x_i | π_i) = N(R_i⁻¹(d_i − S_i π_i), R_i⁻¹R_i⁻ᵀ)``, walked from its last variable to its
first. The parents ``π_i`` are among the variables of the conditional of the first of them
eliminated (its parent in the elimination tree), whose joint covariance is known by then;
with ``G_i = R_i⁻¹ S_i``,

    Cov(x_i, π_i) = −G_i Σ_{π_i},      Cov(x_i) = R_i⁻¹R_i⁻ᵀ + G_i Σ_{π_i} G_iᵀ,

which is the joint covariance of ``x_i`` and ``π_i`` that its own children need. This is
the marginal ``gtsam.Marginals`` reads from its Bayes tree, from the same information
matrix in another ordering: the two agree to the rounding that matrix's condition number
allows.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import gtsam
import numpy as np

__all__ = ["GraphMarginals", "poses_first_ordering", "shared_keys"]


def shared_keys(values: gtsam.Values, pose_keys: set[int]) -> list[int]:
    """The keys of ``values`` that are not poses, in increasing order.

    Parameters
    ----------
    values
        The graph's values.
    pose_keys
        The keys of the pose variables.

    Returns
    -------
    list of int
        The lines', the calibration's (any variable that is not a pose).
    """
    return sorted(int(k) for k in values.keys() if int(k) not in pose_keys)


def poses_first_ordering(pose_keys: list[int], shared: list[int]) -> gtsam.Ordering:
    """The elimination ordering of the module notes: the poses in cyclic-reduction order,
    then ``shared``.

    Parameters
    ----------
    pose_keys
        The pose keys in chain order (``X(0)`` first).
    shared
        The other variables' keys.

    Returns
    -------
    gtsam.Ordering
        Every key once.
    """
    ordering = gtsam.Ordering()
    for i in sorted(range(len(pose_keys)), key=lambda i: (_level(i + 1), i)):
        ordering.push_back(pose_keys[i])
    for key in shared:
        ordering.push_back(key)
    return ordering


def _level(m: int) -> int:
    """Number of trailing zero bits of ``m > 0``."""
    return (m & -m).bit_length() - 1


@dataclass(frozen=True)
class GraphMarginals:
    """Every variable's marginal covariance from one elimination (see the module notes).

    Attributes
    ----------
    covariances
        Key → marginal covariance, in the variable's tangent space (a ``Pose2``: the
        body tangent ``[dx_body, dy_body, dθ]``; a line: ``[α_rad, ρ_m]``).
    """

    covariances: Mapping[int, np.ndarray]

    @classmethod
    def from_linear(
        cls, linear: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering
    ) -> GraphMarginals:
        """Eliminate ``linear`` in ``ordering`` and walk its Bayes net back.

        Parameters
        ----------
        linear
            The graph linearized at the point whose marginals are wanted.
        ordering
            The elimination ordering (:func:`poses_first_ordering`).

        Returns
        -------
        GraphMarginals

        Raises
        ------
        RuntimeError
            When the information matrix is singular (GTSAM's elimination says so).
        """
        net = linear.eliminateSequential(ordering)
        conditionals = [net.at(i) for i in range(net.size())]
        return cls(_walk_back(conditionals))

    def marginalCovariance(self, key: int) -> np.ndarray:
        """The marginal covariance of ``key`` (as ``gtsam.Marginals.marginalCovariance``)."""
        return self.covariances[int(key)]


def _walk_back(conditionals: list[gtsam.GaussianConditional]) -> dict[int, np.ndarray]:
    """Each variable's marginal covariance, from the last conditional to the first (one
    frontal variable each: a sequential elimination's Bayes net)."""
    keys = [[int(k) for k in cond.keys()] for cond in conditionals]
    row = {ks[0]: i for i, ks in enumerate(keys)}
    R_inv = _inverses([cond.R() for cond in conditionals])
    dim = {ks[0]: len(R_inv[i]) for i, ks in enumerate(keys)}
    # Each conditional's parent in the elimination tree (its first-eliminated parent
    # variable): its parents are among that conditional's variables.
    up = [min((row[k] for k in ks[1:]), default=-1) for ks in keys]
    waiting = [0] * len(keys)  # children whose walk still needs this conditional's joint
    for j in up:
        if j >= 0:
            waiting[j] += 1
    joint: dict[int, tuple[dict[int, int], np.ndarray]] = {}  # C_j's offsets and Σ
    index_of: dict[tuple[int, ...], np.ndarray] = {}
    out: dict[int, np.ndarray] = {}
    for i in range(len(keys) - 1, -1, -1):
        frontal, parents = keys[i][0], keys[i][1:]
        Ri = R_inv[i]
        d = len(Ri)
        own = Ri @ Ri.T
        offsets = {frontal: 0}
        if parents:
            j = up[i]
            at, sigma_j = joint[j]
            blocks = tuple((at[k], dim[k]) for k in parents)
            idx = index_of.get(blocks)
            if idx is None:
                idx = index_of[blocks] = np.concatenate([np.arange(a, a + n) for a, n in blocks])
            P = sigma_j[idx][:, idx]  # joint covariance of the parents
            G = Ri @ conditionals[i].S()
            cross = -G @ P  # Cov(x_i, parents)
            own -= cross @ G.T
            own = 0.5 * (own + own.T)
            sigma = np.empty((d + len(P), d + len(P)))
            sigma[:d, :d], sigma[:d, d:], sigma[d:, :d], sigma[d:, d:] = own, cross, cross.T, P
            offset = d
            for k in parents:
                offsets[k] = offset
                offset += dim[k]
            waiting[j] -= 1
            if not waiting[j]:
                del joint[j]
        else:
            own = 0.5 * (own + own.T)
            sigma = own
        out[frontal] = own
        if waiting[i]:
            joint[i] = (offsets, sigma)
    return out


def _inverses(R: list[np.ndarray]) -> list[np.ndarray]:
    """``R_i⁻¹`` of every conditional, inverted in stacks of one size."""
    out: list[np.ndarray] = [np.zeros((0, 0))] * len(R)
    by_dim: dict[int, list[int]] = {}
    for i, r in enumerate(R):
        by_dim.setdefault(len(r), []).append(i)
    for rows in by_dim.values():
        for i, inv in zip(rows, np.linalg.inv(np.stack([R[i] for i in rows])), strict=True):
            out[i] = inv
    return out
