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

import numpy as np

from factors.lines import wrap_angle
from graphloc.world.linemap import LineMap

__all__ = ["candidate_corners", "candidate_walls", "line_representatives"]


_GEOMETRY: dict[int, tuple[object, np.ndarray, np.ndarray, np.ndarray | None]] = {}


def _wall_geometry(world_map: LineMap) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
    """Per-map constants, computed once: wall vectors, lengths, and line representatives.

    ``rep[i]`` is the lowest wall index on the same infinite line as wall ``i`` (``None``
    when no two walls share a line).
    """
    hit = _GEOMETRY.get(id(world_map))
    if hit is not None and hit[0] is world_map:
        return hit[1], hit[2], hit[3]
    e = np.asarray(world_map.ends, dtype=float) - np.asarray(world_map.starts, dtype=float)
    length = np.hypot(e[:, 0], e[:, 1])
    lines = np.asarray(world_map.lines, dtype=float).reshape(-1, 2)
    rep = np.arange(len(lines))
    for i in range(len(lines)):
        d_alpha = np.abs(wrap_angle(lines[:i, 0] - lines[i, 0]))
        same = np.nonzero((d_alpha < 1e-9) & (np.abs(lines[:i, 1] - lines[i, 1]) < 1e-9))[0]
        if same.size:
            rep[i] = rep[same[0]]
    if len(_GEOMETRY) > 16:  # a few maps per process; keep the cache small
        _GEOMETRY.clear()
    rep = None if np.array_equal(rep, np.arange(len(rep))) else rep  # no collinear walls
    _GEOMETRY[id(world_map)] = (world_map, e, length, rep)
    return e, length, rep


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
        along = (rel[:, 0] * e[:, 0] + rel[:, 1] * e[:, 1]) / length
        dist = np.abs(rel[:, 0] * e[:, 1] - rel[:, 1] * e[:, 0]) / length
        off = np.maximum(-along, along - length)
        near = np.nonzero((off > 0.0) & (off <= margin_m) & (dist > 0.0) & (dist <= reach))[0]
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
