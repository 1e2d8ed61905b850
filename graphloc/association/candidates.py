"""Candidates: the map walls and corners a sonar may see from a predicted pose.

Candidates are the walls a sonar can see specularly from the predicted position
(``LineMap.visible_walls``, within the sonar's range plus a margin) and the near misses
whose perpendicular foot falls off the segment by less than the margin, so that pose
uncertainty does not hide the right wall.
Collinear segments share one infinite line; they are one candidate, not an ambiguity.

:func:`candidate_walls` and :func:`candidate_corners` are the NumPy reference; the compiled
association kernel (``graphloc.native``) computes the same candidates in its one call.
"""

from __future__ import annotations

import math
from typing import Any, NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from factors.lines import wrap_angle
from graphloc.world.linemap import LineMap, per_map

__all__ = [
    "LocalMap",
    "candidate_corners",
    "candidate_walls",
    "line_representatives",
    "local_kernel_map",
]


@per_map
def _wall_geometry(world_map: LineMap) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Per-map constants, computed once: wall vectors, lengths, and line representatives.

    ``rep[i]`` is the lowest wall index on the same infinite line as wall ``i`` (``None``
    when no two walls share a line).
    """
    e = np.asarray(world_map.ends, dtype=float) - np.asarray(world_map.starts, dtype=float)
    length = np.hypot(e[:, 0], e[:, 1])
    lines = np.asarray(world_map.lines, dtype=float).reshape(-1, 2)
    rep = _line_representatives(lines)
    rep = None if np.array_equal(rep, np.arange(len(rep))) else rep  # no collinear walls
    return e, length, rep


def _line_representatives(lines: np.ndarray) -> np.ndarray:
    """``rep[i]``: ``rep[j]`` of the first ``j < i`` on the same line as ``i``, else ``i``.

    Two lines are the same when ``|wrap(α_j − α_i)| < 1e-9`` and ``|ρ_j − ρ_i| < 1e-9``. A
    k-d tree over ``(α, ρ)`` (angles near π also entered at ``α − 2π``) proposes the pairs
    within twice that, the exact test decides: the result of comparing every pair.
    """
    n = len(lines)
    rep = np.arange(n)
    if n < 2:
        return rep
    wraps = np.nonzero(lines[:, 0] > np.pi - 1e-8)[0]
    pts = np.concatenate([lines, lines[wraps] - [2.0 * np.pi, 0.0]])
    owner = np.concatenate([np.arange(n), wraps])
    pairs = cKDTree(pts).query_pairs(2e-9, p=np.inf, output_type="ndarray")
    if pairs.size == 0:
        return rep
    a, b = owner[pairs[:, 0]], owner[pairs[:, 1]]
    j, i = np.minimum(a, b), np.maximum(a, b)
    keep = (j < i) & (np.abs(wrap_angle(lines[j, 0] - lines[i, 0])) < 1e-9)
    keep &= np.abs(lines[j, 1] - lines[i, 1]) < 1e-9
    first: dict[int, int] = {}
    for jj, ii in zip(j[keep].tolist(), i[keep].tolist(), strict=True):
        first[ii] = min(first.get(ii, jj), jj)
    for ii in sorted(first):
        rep[ii] = rep[first[ii]]
    return rep


def line_representatives(world_map: LineMap) -> np.ndarray | None:
    """Each wall's representative on its infinite line: collinear walls are one line.

    Parameters
    ----------
    world_map
        A ``graphloc.world.linemap.LineMap``.

    Returns
    -------
    numpy.ndarray or None
        ``(n_walls,)`` ``rep[i]``, the lowest wall index on the same infinite line as wall
        ``i``; ``None`` when no two walls share a line. Computed once per map.
    """
    _, _, rep = _wall_geometry(world_map)
    return rep


def candidate_walls(
    world_map: LineMap, position_xy: np.ndarray, max_range_m: float, margin_m: float
) -> np.ndarray:
    """Walls visible from the position, plus near misses within a margin.

    A near miss is a wall whose perpendicular foot falls off its segment by at most
    ``margin_m`` (the pose uncertainty could put it on); occlusion is not tested for those,
    the gate decides. Of collinear walls (one infinite line) only the lowest-index
    candidate is kept.

    Parameters
    ----------
    world_map
        A ``graphloc.world.linemap.LineMap``.
    position_xy
        Predicted robot position, world frame, metres.
    max_range_m
        Sonar range; the margin is added to it.
    margin_m
        Position uncertainty allowance, metres (0: ``visible_walls`` alone).

    Returns
    -------
    numpy.ndarray
        Sorted unique wall indices, one per infinite line.
    """
    p = np.asarray(position_xy, dtype=float)
    reach = max_range_m + margin_m
    cand = np.asarray(world_map.visible_walls(p, reach), dtype=int)
    if len(world_map.walls) == 0:
        return cand
    e, length, rep = _wall_geometry(world_map)
    if margin_m > 0.0:
        rel = p - world_map.starts
        if world_map.indexed:  # a near miss lies within reach + margin of the position
            ids = world_map.walls_near(p - reach - margin_m, p + reach + margin_m)
            e, length, rel = e[ids], length[ids], rel[ids]
        along = (rel[:, 0] * e[:, 0] + rel[:, 1] * e[:, 1]) / length
        dist = np.abs(rel[:, 0] * e[:, 1] - rel[:, 1] * e[:, 0]) / length
        off = np.maximum(-along, along - length)
        near = np.nonzero((off > 0.0) & (off <= margin_m) & (dist > 0.0) & (dist <= reach))[0]
        if world_map.indexed:
            near = ids[near]
        if near.size:
            cand = np.union1d(cand, near)
    if cand.size > 1 and rep is not None:
        _, first = np.unique(rep[cand], return_index=True)
        if first.size < cand.size:
            cand = np.sort(cand[first])
    return cand


def candidate_corners(
    world_map: LineMap, position_xy: np.ndarray, max_range_m: float, margin_m: float
) -> np.ndarray:
    """Concave corners visible from the position within the range plus the margin.

    Parameters are those of :func:`candidate_walls`.
    """
    if len(world_map.corners) == 0:
        return np.zeros(0, dtype=int)
    p = np.asarray(position_xy, dtype=float)
    return np.asarray(world_map.visible_corners(p, max_range_m + margin_m), dtype=int)


class LocalMap(NamedTuple):
    """The walls and corners near one grid cell, as the association kernel reads them.

    Attributes
    ----------
    arrays
        The kernel's map arrays restricted to ``walls`` and ``corners`` (the same
        ``NamedTuple`` type it was built from); ``rep`` keeps the map's wall indices and
        ``corner_walls`` point into the restricted walls.
    walls, corners
        Map indices of the restricted walls and corners, ascending.
    """

    arrays: Any
    walls: np.ndarray
    corners: np.ndarray

    def map_index(self, rows: np.ndarray, index: np.ndarray, n_wall_rows: int) -> np.ndarray:
        """The map indices of the kernel's matches (rows below ``n_wall_rows`` are walls)."""
        out = np.empty_like(index)
        w = rows < n_wall_rows
        out[w] = self.walls[index[w]]
        out[~w] = self.corners[index[~w]]
        return out


_LOCAL: dict[tuple[int, int, int, float], tuple[object, LocalMap]] = {}
_LOCAL_MAX = 4096  # cached cells, over all maps (each a few kB)


def local_kernel_map(
    world_map: LineMap, position_xy: tuple[float, float], radius_m: float, arrays: Any
) -> LocalMap | None:
    """The kernel's arrays for what may lie within ``radius_m`` of a position, or ``None``.

    On a map that is not ``indexed`` (fewer than ``INDEX_MIN_WALLS`` walls): ``None``, the
    kernel reads the whole map. Otherwise the walls and corners that may come within
    ``radius_m`` of any point of the position's grid cell (``LineMap.walls_near``), cached
    per cell and radius. Everything the kernel tests from the position lies within the
    radius (``reach + margin``): the candidate walls and corners and every wall that could
    block a sight line to them, so its candidates are those of the whole map, and its loops
    over ascending indices give the same ones in the same order.

    Parameters
    ----------
    world_map
        The map.
    position_xy
        Predicted robot position, world frame, metres.
    radius_m
        The kernel's reach plus its margin, metres.
    arrays
        The kernel's arrays of the whole map (fields ``starts``, ``edges``, ``len2``,
        ``lines``, ``rep``, ``corners``, ``corner_dirs``, ``corner_walls``).
    """
    if not world_map.indexed:
        return None
    cell_m = world_map.grid_cell_m
    ix, iy = math.floor(position_xy[0] / cell_m), math.floor(position_xy[1] / cell_m)
    key = (id(world_map), ix, iy, float(radius_m))
    hit = _LOCAL.get(key)
    if hit is not None and hit[0] is world_map:
        return hit[1]
    lo = np.array([ix * cell_m - radius_m, iy * cell_m - radius_m])
    hi = np.array([(ix + 1) * cell_m + radius_m, (iy + 1) * cell_m + radius_m])
    walls, corners = world_map.walls_near(lo, hi), world_map.corners_near(lo, hi)
    # A corner's walls touch it, so they are among the walls near it; -1 would be ignored.
    pos = np.searchsorted(walls, arrays.corner_walls[corners])
    pos = np.minimum(pos, max(len(walls) - 1, 0))
    found = walls[pos] == arrays.corner_walls[corners] if len(walls) else np.zeros(pos.shape, bool)
    local = LocalMap(
        arrays._replace(
            starts=np.ascontiguousarray(arrays.starts[walls]),
            edges=np.ascontiguousarray(arrays.edges[walls]),
            len2=np.ascontiguousarray(arrays.len2[walls]),
            lines=np.ascontiguousarray(arrays.lines[walls]),
            rep=np.ascontiguousarray(arrays.rep[walls]),
            corners=np.ascontiguousarray(arrays.corners[corners]),
            corner_dirs=np.ascontiguousarray(arrays.corner_dirs[corners]),
            corner_walls=np.ascontiguousarray(np.where(found, pos, -1), dtype=np.int64),
        ),
        walls,
        corners,
    )
    if len(_LOCAL) >= _LOCAL_MAX:
        _LOCAL.clear()
    _LOCAL[key] = (world_map, local)
    return local
