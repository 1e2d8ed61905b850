r"""Poses first, shared variables last: the elimination of a graph with lines or ``c``.

A graph whose poses form a chain (odometry links ``X(n−1)`` and ``X(n)`` only) and whose
other variables — the walls' lines ``L(j)``, the odometry's calibration ``c`` — are each
linked to many poses is eliminated in the order ``X(0), X(1), …, X(N−1)``, then the shared
variables. Eliminating ``X(i)`` leaves a factor on ``X(i+1)`` and the shared variables seen
so far, so every conditional has at most ``3 + Σ dim`` parents and the elimination is
linear in ``N``; COLAMD reaches about the same fill, but computing its ordering costs as
much as several eliminations here (the shared variables are dense columns), and eliminating
a shared variable early would join every pose it touches into one clique.

The marginals come from that one elimination, a Bayes net
``p(x_i | π_i) = N(R_i⁻¹(d_i − S_i π_i), R_i⁻¹R_i⁻ᵀ)``, walked from its last variable to its
first: with ``Σ_F`` the joint covariance of the variables ``F`` already visited that a later
step still needs, and ``G_i = R_i⁻¹ S_i``,

    Cov(x_i, F) = −G_i Σ_{π_i F},      Cov(x_i) = R_i⁻¹R_i⁻ᵀ + G_i Σ_{π_i π_i} G_iᵀ,

then ``x_i`` joins ``F`` and each variable no earlier conditional has as a parent leaves it.
On the chain ``F`` holds one pose and the shared variables, so each step is a few small
products. This is the marginal ``gtsam.Marginals`` reads from its Bayes tree, from the same
information matrix in another ordering: the two agree to the rounding that matrix's
condition number allows.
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
    """The elimination ordering of the module notes: the poses in order, then ``shared``.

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
    for key in (*pose_keys, *shared):
        ordering.push_back(key)
    return ordering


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
    def from_linear(cls, linear: gtsam.GaussianFactorGraph, ordering: gtsam.Ordering):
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
    # The first conditional that has a variable as a parent: the walk needs it until there.
    needed_until: dict[int, int] = {}
    for i, ks in enumerate(keys):
        for key in ks[1:]:
            needed_until.setdefault(key, i)
    R_inv = _inverses([cond.R() for cond in conditionals])
    # Σ_F lives in slots: a variable's rows and columns stay put while F needs it, and a
    # leaving variable's slot goes to the next variable of its size (on the chain: pose
    # i+1's to pose i), so Σ_F is updated in place and the index arrays repeat.
    slot: dict[int, int] = {}  # key → first row of its block in Σ_F
    free: dict[int, list[int]] = {}  # dim → free slots
    sigma = np.zeros((0, 0))
    index_of: dict[tuple[int, ...], np.ndarray] = {}
    out: dict[int, np.ndarray] = {}
    for i in range(len(conditionals) - 1, -1, -1):
        frontal, parents = keys[i][0], keys[i][1:]
        Ri = R_inv[i]
        d = len(Ri)
        own = Ri @ Ri.T
        cross = None
        if parents:
            starts = tuple(slot[k] for k in parents)
            idx = index_of.get(starts)
            if idx is None:
                dims = [len(out[k]) for k in parents]
                blocks = zip(starts, dims, strict=True)
                idx = np.concatenate([np.arange(a, a + n) for a, n in blocks])
                index_of[starts] = idx
            G = Ri @ conditionals[i].S()
            cross = -G @ sigma[idx, :]  # Cov(x_i, F)
            own -= cross[:, idx] @ G.T
        own = 0.5 * (own + own.T)
        out[frontal] = own
        for k in parents:
            if needed_until[k] == i:  # no earlier conditional needs it
                free.setdefault(len(out[k]), []).append(slot.pop(k))
        if needed_until.get(frontal, i) >= i:
            continue  # not a parent of any earlier conditional
        if free.get(d):
            s = free[d].pop()
        else:
            s = len(sigma)
            sigma = np.pad(sigma, ((0, d), (0, d)))
            if cross is not None:
                cross = np.pad(cross, ((0, 0), (0, d)))
        if cross is not None:
            sigma[s : s + d, :] = cross
            sigma[:, s : s + d] = cross.T
        sigma[s : s + d, s : s + d] = own
        slot[frontal] = s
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
