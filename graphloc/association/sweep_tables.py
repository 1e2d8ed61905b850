r"""Per-map tables of global localization, and visibility from many poses at once.

:func:`map_tables` computes once per map what every sweep's hypotheses read: the map's
distinct infinite lines (with their normals, and their ranges sorted for a search),
its concave corners with a k-d tree over them, and the distances and directions of every
pair of those corners.

:func:`visible_counts` counts, for each of many positions, the distinct lines and the
corners a sonar sees there: the tests of :meth:`LineMap.visible_walls` and
:meth:`LineMap.visible_corners` (a wall's perpendicular foot on the segment within range, a
corner whose interior sector holds the position, no other wall across the sight line)
evaluated for all positions in one set of array operations, with the same expressions, so
that the counts are the per-position calls' (held equal by the tests).
"""

from __future__ import annotations

from typing import NamedTuple

import numpy as np
from scipy.spatial import cKDTree

from graphloc.association.candidates import line_representatives
from graphloc.world.linemap import _PARALLEL_EPS, _T_EPS, LineMap, per_map

__all__ = ["MapTables", "map_tables", "near_any", "slice_pairs", "visible_counts"]


class MapTables(NamedTuple):
    """What global localization reads of one map.

    Attributes
    ----------
    lines
        ``(L, 2)`` ``[α_rad, ρ_m]`` of the distinct infinite lines (collinear walls once).
    normals
        ``(L, 2)`` ``[cos α, sin α]``.
    rho_sorted, rho_line
        The lines' ``ρ`` ascending (``(L,)``) and the line of each: the lines within a
        distance of a range are one slice.
    corners
        ``(C, 2)`` the concave corners, world frame, metres.
    tree
        k-d tree over ``corners`` (``None`` without corners).
    pair_dist_m, pair_angle_rad
        ``(C, C)`` ``‖p₂ − p₁‖`` and the direction of ``p₂ − p₁`` for ``p₁ = corners[i]``,
        ``p₂ = corners[j]``.
    """

    lines: np.ndarray
    normals: np.ndarray
    rho_sorted: np.ndarray
    rho_line: np.ndarray
    corners: np.ndarray
    tree: cKDTree | None
    pair_dist_m: np.ndarray
    pair_angle_rad: np.ndarray


@per_map
def map_tables(world_map: LineMap) -> MapTables:
    """The map's :class:`MapTables`, computed on the first call for that map object."""
    rep = line_representatives(world_map)
    lines = np.asarray(world_map.lines, dtype=float).reshape(-1, 2)
    if rep is not None:
        lines = lines[np.unique(rep)]
    normals = np.stack([np.cos(lines[:, 0]), np.sin(lines[:, 0])], axis=1)
    order = np.argsort(lines[:, 1], kind="stable")
    corners = np.asarray(world_map.corner_points, dtype=float).reshape(-1, 2)
    if corners.size:
        corners = corners[np.asarray(world_map.corner_concave, dtype=bool)]
    dp = corners[None, :, :] - corners[:, None, :]  # (C, C, 2): p2 − p1
    tables = MapTables(
        lines,
        normals,
        lines[order, 1],
        order,
        corners,
        cKDTree(corners) if corners.shape[0] else None,
        np.hypot(dp[..., 0], dp[..., 1]),
        np.arctan2(dp[..., 1], dp[..., 0]),
    )
    return tables


def slice_pairs(lo: np.ndarray, count: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pairs ``(i, lo[i] + k)`` for ``k < count[i]``: the ragged slices as flat arrays."""
    who = np.repeat(np.arange(count.size), count)
    first = np.cumsum(count) - count
    return who, lo[who] + (np.arange(who.size) - first[who])


def near_any(points: np.ndarray, targets: np.ndarray, radius_m: float) -> np.ndarray:
    """``(M,)`` whether some target lies closer than ``radius_m`` to each point.

    The nearest-neighbour test ``cKDTree(targets).query(points, distance_upper_bound=r)[0]
    < r`` by a grid of cells ``r`` wide: a target within ``r`` of a point lies in the
    point's cell or one of its eight neighbours, so only those are measured.
    """
    pts = np.asarray(points, dtype=float).reshape(-1, 2)
    out = np.zeros(pts.shape[0], dtype=bool)
    if targets.shape[0] == 0 or pts.shape[0] == 0:
        return out
    origin = targets.min(axis=0) - radius_m
    cells = np.floor((targets - origin) / radius_m).astype(np.int64)  # >= 1 on each axis
    nx, ny = (cells.max(axis=0) + 2).tolist()
    # Each target in its cell's 3 x 3 neighbourhood, as lists per cell (CSR).
    shift = np.array([(i, j) for i in (-1, 0, 1) for j in (-1, 0, 1)])
    around = (cells[:, None, :] + shift[None, :, :]).reshape(-1, 2)
    flat = around[:, 0] * ny + around[:, 1]
    order = np.argsort(flat, kind="stable")
    ids = np.repeat(np.arange(targets.shape[0]), shift.shape[0])[order]
    offsets = np.searchsorted(flat[order], np.arange(nx * ny + 1))
    ij = np.floor((pts - origin) / radius_m)
    inside = (ij[:, 0] >= 0) & (ij[:, 0] < nx) & (ij[:, 1] >= 0) & (ij[:, 1] < ny)
    k = np.nonzero(inside)[0]
    cell = ij[k, 0].astype(np.int64) * ny + ij[k, 1].astype(np.int64)
    who, slot = slice_pairs(offsets[cell], offsets[cell + 1] - offsets[cell])
    d = targets[ids[slot]] - pts[k[who]]
    close = np.sqrt(d[:, 0] * d[:, 0] + d[:, 1] * d[:, 1]) < radius_m
    out[k[who[close]]] = True
    return out


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _blocked(
    o: np.ndarray, targets: np.ndarray, starts: np.ndarray, e: np.ndarray, exclude: np.ndarray
) -> np.ndarray:
    """``(P,)`` whether a wall crosses each sight line ``o[p] → targets[p]``.

    ``exclude`` ``(P, m)``: the walls sight line ``p`` ignores (``-1`` for none).
    """
    d = targets - o  # (P, 2)
    so = starts[None, :, :] - o[:, None, :]  # (P, w, 2)
    denom = _cross(d[:, None, :], e[None, :, :])  # (P, w)
    ok = np.abs(denom) > _PARALLEL_EPS
    safe = np.where(ok, denom, 1.0)
    t = _cross(so, e[None, :, :]) / safe
    u = _cross(so, d[:, None, :]) / safe
    hit = ok & (t > _T_EPS) & (t < 1.0 - _T_EPS) & (u >= -_T_EPS) & (u <= 1.0 + _T_EPS)
    hit &= ~(exclude[:, :, None] == np.arange(e.shape[0])[None, None, :]).any(axis=1)
    return hit.any(axis=1)


def _per_position(
    world_map: LineMap, xy: np.ndarray, max_range_m: float, rep: np.ndarray | None
) -> tuple[np.ndarray, np.ndarray]:
    n_walls, n_corners = np.zeros(len(xy), dtype=int), np.zeros(len(xy), dtype=int)
    for k, p in enumerate(xy):
        walls = world_map.visible_walls(p, max_range_m)
        if rep is not None and walls.size:
            walls = np.unique(rep[walls])
        n_walls[k] = walls.size
        n_corners[k] = world_map.visible_corners(p, max_range_m).size
    return n_walls, n_corners


def visible_counts(
    world_map: LineMap, positions_xy: np.ndarray, max_range_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """Distinct lines and corners visible from each position.

    Parameters
    ----------
    world_map
        The map.
    positions_xy
        ``(K, 2)`` sensor positions ``[x_m, y_m]``, world frame.
    max_range_m
        Sonar range, metres.

    Returns
    -------
    n_lines, n_corners : numpy.ndarray
        ``(K,)`` ints: how many distinct infinite lines have a visible wall
        (``visible_walls``, collinear walls once) and how many corners are visible
        (``visible_corners``) from each position.
    """
    xy = np.asarray(positions_xy, dtype=float).reshape(-1, 2)
    rep = line_representatives(world_map)
    if world_map.indexed or xy.shape[0] == 0:  # a large map: each position's near walls
        return _per_position(world_map, xy, max_range_m, rep)
    starts, ends = world_map.starts, world_map.ends
    e = ends - starts
    rel = xy[:, None, :] - starts[None, :, :]
    u = np.einsum("kij,ij->ki", rel, e) / np.einsum("ij,ij->i", e, e)[None, :]
    foot = starts[None, :, :] + u[:, :, None] * e[None, :, :]
    dist = np.hypot(foot[..., 0] - xy[:, None, 0], foot[..., 1] - xy[:, None, 1])
    seen = (u >= 0.0) & (u <= 1.0) & (dist > 0.0) & (dist <= max_range_m)
    k, j = np.nonzero(seen)  # only the walls in range are tested for occlusion
    seen[k, j] = ~_blocked(xy[k], foot[k, j], starts, e, j[:, None])
    if rep is None:
        n_lines = seen.sum(axis=1)
    else:  # collinear walls are one line: mark each seen wall's representative
        k, j = np.nonzero(seen)
        lines_seen = np.zeros(seen.shape, dtype=bool)
        lines_seen[k, rep[j]] = True
        n_lines = lines_seen.sum(axis=1)
    if len(world_map.corners) == 0:
        return n_lines, np.zeros(xy.shape[0], dtype=int)
    points, dirs = world_map.corner_points, world_map.corner_dirs
    v = xy[:, None, :] - points[None, :, :]
    cdist = np.hypot(v[..., 0], v[..., 1])
    u1, u2 = dirs[None, :, 0], dirs[None, :, 1]
    side = np.sign(_cross(dirs[:, 0], dirs[:, 1]))[None, :]
    inside = (side * _cross(u1, v) > 0.0) & (side * _cross(v, u2) > 0.0)
    cseen = inside & (cdist > 0.0) & (cdist <= max_range_m)
    k, j = np.nonzero(cseen)
    walls = np.asarray(world_map.corner_walls).reshape(-1, 2)[j]
    cseen[k, j] = ~_blocked(xy[k], points[j], starts, e, walls)
    return n_lines, cseen.sum(axis=1)
