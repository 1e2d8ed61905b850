"""Line maps: wall segments, their infinite lines, corners, visibility and ray casting.

This module holds the geometry; the map file format (reading, checking, writing TOML)
is :mod:`graphloc.world.map_io`.

A map is a set of finite wall segments in the world frame {W} (metres). Each segment
carries its infinite line in Hessian normal form ``[α, ρ]``,

    x cos α + y sin α − ρ = 0,   ρ ≥ 0,   α ∈ (−π, π],

with the unit normal ``n = [cos α, sin α]`` pointing from the origin towards the line
(for a line through the origin, ``n`` is the wall's left normal).

**Orientation.** A wall's *front* is its left-hand side walking from ``start`` to
``end``: list a room's walls counter-clockwise and its free space lies in front of every
wall. Walls reflect sound on both sides (specular echoes are seen from anywhere); the
front only decides how a corner is labelled.

**Corners.** Two walls that share an endpoint (within 1e-6 m) and are not collinear meet
at a corner. With ``u1``, ``u2`` the unit vectors from the corner along the two walls,
the *interior sector* is the one between them whose angle is below 180°. A sonar inside
that sector receives a double reflection (N = 2): seen from there the corner is concave.
``Corner.concave`` labels the corner as seen from the walls' front: concave when the
interior sector lies in front of the walls (the four corners of a room seen from inside),
convex when it lies behind them (the jamb edges of a door recess seen from the corridor).

**Visibility** (what a sonar at ``p`` can see). A wall is visible when the foot of the
perpendicular from ``p`` lies on the segment, within range, and no other wall crosses the
segment from ``p`` to the foot. A corner is visible when it is within range, ``p`` lies in
its interior sector and no wall crosses the line of sight.

**Ray casting.** A ray ``o + t d`` (``|d| = 1``) meets the segment ``s + u e`` at

    t = ((s − o) × e) / (d × e),   u = ((s − o) × d) / (d × e),   0 ≤ u ≤ 1,  t > 0,

with ``a × b = a_x b_y − a_y b_x``. All walls and rays are solved at once as arrays.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import weakref
from collections.abc import Callable, Iterable, Sequence
from typing import Any, TypeVar

import numpy as np
from scipy.spatial import cKDTree

from graphloc.world.grid_index import SegmentGrid, grid_cell_size

__all__ = [
    "DEFAULT_REFLECTIVITY",
    "INDEX_MIN_WALLS",
    "Corner",
    "LineMap",
    "Wall",
    "per_map",
]

DEFAULT_REFLECTIVITY: float | None = None
"""Reflectivity of a wall whose map gives none: ``None`` (the sonar's default Cr applies)."""

_JOIN_TOL_M = 1e-6  # endpoints closer than this are one corner
_PARALLEL_EPS = 1e-12  # |d × e| below this: ray parallel to the wall
_T_EPS = 1e-9  # intersections this close to a sight line's end belong to the target
#: Maps with at least this many walls answer their local queries from a grid of the walls.
INDEX_MIN_WALLS = 256

_T = TypeVar("_T")


def per_map(build: Callable[[LineMap], _T]) -> Callable[[LineMap], _T]:
    """``build(world_map)`` computed once per map object, for as long as the map lives.

    A map is immutable and compared by identity, so what is derived from it alone (arrays
    laid out for a kernel, lookup tables) can be kept beside it; the cache holds the maps
    weakly, so it never outlives them.
    """
    cache: weakref.WeakKeyDictionary[LineMap, _T] = weakref.WeakKeyDictionary()

    @functools.wraps(build)
    def cached(world_map: LineMap) -> _T:
        hit = cache.get(world_map)
        if hit is None:
            hit = cache[world_map] = build(world_map)
        return hit

    return cached


@dataclasses.dataclass(frozen=True, eq=False)
class Wall:
    """A wall segment and its infinite line.

    Attributes
    ----------
    start, end
        Endpoints ``[x_m, y_m]``, world frame, shape (2,).
    reflectivity
        Reflection coefficient Cr in (0, 1], or ``None`` (the sonar's default).
    line
        The infinite line ``[α_rad, ρ_m]``, normalised (ρ ≥ 0, α ∈ (−π, π]), shape (2,).
    """

    start: np.ndarray
    end: np.ndarray
    reflectivity: float | None
    line: np.ndarray

    @property
    def length_m(self) -> float:
        """Segment length, metres."""
        return float(np.hypot(*(self.end - self.start)))


@dataclasses.dataclass(frozen=True, eq=False)
class Corner:
    """Two walls meeting at a shared endpoint.

    Attributes
    ----------
    position
        The corner ``[x_m, y_m]``, world frame, shape (2,).
    walls
        Indices ``(i, j)``, ``i < j``, of the two walls.
    concave
        True when the interior sector (< 180°) lies in front of the walls.
    """

    position: np.ndarray
    walls: tuple[int, int]
    concave: bool


def _lines_of(starts: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Normalised ``[α, ρ]`` of the infinite lines through each segment, shape (n, 2)."""
    d = ends - starts
    normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / np.hypot(d[:, 0], d[:, 1])[:, None]
    rho = np.einsum("ij,ij->i", normal, starts)
    flip = rho < 0.0
    normal = np.where(flip[:, None], -normal, normal) + 0.0  # + 0.0: no negative zeros
    alpha = np.arctan2(normal[:, 1], normal[:, 0])
    alpha = np.where(alpha <= -math.pi, alpha + 2.0 * math.pi, alpha)  # (−π, π]
    return np.stack([alpha, np.abs(rho)], axis=1)


def _cross(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    return a[..., 0] * b[..., 1] - a[..., 1] * b[..., 0]


def _joined_endpoints(pts: np.ndarray) -> list[tuple[int, int]]:
    """Pairs ``(a, b)``, ``a < b`` in ascending order, of points closer than the join tolerance.

    A k-d tree finds the candidate pairs (memory and time about linear in the number of
    points, where the full distance matrix was quadratic); the exact test
    ``hypot(Δx, Δy) < _JOIN_TOL_M`` then decides, so the pairs are the matrix's.
    """
    if len(pts) < 2:
        return []
    tree = cKDTree(pts)
    pairs = tree.query_pairs(2.0 * _JOIN_TOL_M, output_type="ndarray")
    if pairs.size == 0:
        return []
    a, b = pairs.min(axis=1), pairs.max(axis=1)
    d = pts[a] - pts[b]
    keep = np.hypot(d[:, 0], d[:, 1]) < _JOIN_TOL_M
    a, b = a[keep], b[keep]
    order = np.lexsort((b, a))
    return [(int(i), int(j)) for i, j in zip(a[order], b[order], strict=True)]


def _find_corners(starts: np.ndarray, ends: np.ndarray) -> tuple[Corner, ...]:
    """Corners where two walls share an endpoint and are not collinear."""
    n = len(starts)
    pts = np.concatenate([starts, ends])  # endpoint k: wall k % n, at its start if k < n
    pairs = np.array(_joined_endpoints(pts), dtype=np.int64).reshape(-1, 2)
    a, b = pairs[:, 0], pairs[:, 1]
    i, j = a % n, b % n
    a, b, i, j = a[i != j], b[i != j], i[i != j], j[i != j]
    # Unit vectors from the corner along each wall, and the walls' front normals.
    di, dj = ends[i] - starts[i], ends[j] - starts[j]
    u1 = np.where((a < n)[:, None], di, -di)
    u2 = np.where((b < n)[:, None], dj, -dj)
    u1 = u1 / np.linalg.norm(u1, axis=1)[:, None]
    u2 = u2 / np.linalg.norm(u2, axis=1)[:, None]
    # Collinear (a straight continuation, or folded back): no corner.
    keep = np.abs(_cross(u1, u2)) >= 1e-9
    a, b, i, j, di, dj = a[keep], b[keep], i[keep], j[keep], di[keep], dj[keep]
    bisector = u1[keep] + u2[keep]
    front_i = np.stack([-di[:, 1], di[:, 0]], axis=1)
    front_j = np.stack([-dj[:, 1], dj[:, 0]], axis=1)
    # Interior sector in front of at least one wall: concave (a consistently oriented
    # map has it in front of both or of neither).
    concave = (np.einsum("ij,ij->i", bisector, front_i) > 0.0) | (
        np.einsum("ij,ij->i", bisector, front_j) > 0.0
    )
    lo, hi = np.minimum(i, j), np.maximum(i, j)
    position = 0.5 * (pts[a] + pts[b])
    order = np.lexsort((hi, lo))  # stable: pairs of the same walls keep their order
    return tuple(
        Corner(position=position[k], walls=(int(lo[k]), int(hi[k])), concave=bool(concave[k]))
        for k in order
    )


@dataclasses.dataclass(frozen=True, eq=False)
class LineMap:
    """A map of wall segments with vectorised views for the sonar and the estimators.

    Build it with :meth:`from_segments` or :func:`~graphloc.world.map_io.load_map`.

    Attributes
    ----------
    name
        The map's name.
    walls
        The wall segments, in file order.
    corners
        The corners, sorted by their wall indices.
    starts, ends
        Segment endpoints, world frame, shape (n, 2), metres.
    lines
        Normalised infinite lines ``[α_rad, ρ_m]``, shape (n, 2).
    reflectivity
        Cr per wall, shape (n,); NaN where the map gives none.
    corner_points
        Corner positions, world frame, shape (m, 2).
    corner_concave
        Concave label of each corner (see the module notes), shape (m,), bool.
    corner_walls
        The two wall indices of each corner, shape (m, 2), int.
    corner_dirs
        Unit vectors from each corner along its two walls, shape (m, 2, 2).
    line_sigma
        How well the map file says each line is known: ``[σ_α_rad, σ_ρ_m]`` per wall,
        shape (n, 2), NaN where it says nothing; ``None``: the file says nothing at all.
    """

    name: str
    walls: tuple[Wall, ...]
    corners: tuple[Corner, ...]
    starts: np.ndarray = dataclasses.field(init=False, repr=False)
    ends: np.ndarray = dataclasses.field(init=False, repr=False)
    lines: np.ndarray = dataclasses.field(init=False, repr=False)
    reflectivity: np.ndarray = dataclasses.field(init=False, repr=False)
    corner_points: np.ndarray = dataclasses.field(init=False, repr=False)
    corner_concave: np.ndarray = dataclasses.field(init=False, repr=False)
    corner_walls: np.ndarray = dataclasses.field(init=False, repr=False)
    corner_dirs: np.ndarray = dataclasses.field(init=False, repr=False)
    _edges: np.ndarray = dataclasses.field(init=False, repr=False)
    _edge_len2: np.ndarray = dataclasses.field(init=False, repr=False)
    line_sigma: np.ndarray | None = dataclasses.field(default=None, repr=False)

    def __post_init__(self) -> None:
        def frozen(a: Any, dtype: Any = float) -> np.ndarray:
            a = np.array(a, dtype=dtype)
            a.setflags(write=False)
            return a

        starts = frozen([w.start for w in self.walls]).reshape(-1, 2)
        ends = frozen([w.end for w in self.walls]).reshape(-1, 2)
        set_ = object.__setattr__
        set_(self, "starts", starts)
        set_(self, "ends", ends)
        set_(self, "lines", frozen([w.line for w in self.walls]).reshape(-1, 2))
        refl = [np.nan if w.reflectivity is None else w.reflectivity for w in self.walls]
        set_(self, "reflectivity", frozen(refl))
        set_(self, "corner_points", frozen([c.position for c in self.corners]).reshape(-1, 2))
        set_(self, "corner_concave", frozen([c.concave for c in self.corners], bool))
        set_(self, "corner_walls", frozen([c.walls for c in self.corners], int).reshape(-1, 2))
        cw = self.corner_walls
        pos = self.corner_points[:, None, :]  # (m, 1, 2) against the two walls (m, 2, 2)
        at_start = np.hypot(*(starts[cw] - pos).transpose(2, 0, 1)) < _JOIN_TOL_M
        v = np.where(at_start[..., None], ends[cw], starts[cw]) - pos
        dirs = v / np.hypot(v[..., 0], v[..., 1])[..., None]
        set_(self, "corner_dirs", frozen(dirs))
        set_(self, "_edges", frozen(ends - starts))
        set_(self, "_edge_len2", frozen(np.einsum("ij,ij->i", ends - starts, ends - starts)))
        if self.line_sigma is not None:
            set_(self, "line_sigma", frozen(self.line_sigma).reshape(-1, 2))

    @classmethod
    def from_segments(
        cls,
        name: str,
        segments: Iterable[Sequence[Sequence[float]]],
        reflectivity: Sequence[float | None] | None = None,
        line_sigma: np.ndarray | None = None,
    ) -> LineMap:
        """Build a map from ``[[x0, y0], [x1, y1]]`` segments (no input validation).

        Parameters
        ----------
        name
            The map's name.
        segments
            Wall endpoints, world frame, metres: ``(n, 2, 2)`` or any nested sequence.
        reflectivity
            Cr per wall (``None`` entries: the sonar's default), or ``None`` for all.
        line_sigma
            ``(n, 2)`` ``[σ_α_rad, σ_ρ_m]`` per wall (NaN: not stated), or ``None``.
        """
        seg = np.asarray(segments, dtype=float).reshape(-1, 2, 2)
        starts, ends = seg[:, 0, :].copy(), seg[:, 1, :].copy()
        refl = [None] * len(seg) if reflectivity is None else list(reflectivity)
        lines = _lines_of(starts, ends)
        walls = tuple(
            Wall(start=starts[k], end=ends[k], reflectivity=refl[k], line=lines[k])
            for k in range(len(seg))
        )
        return cls(
            name=name, walls=walls, corners=_find_corners(starts, ends), line_sigma=line_sigma
        )

    # ----------------------------------------------------------------- geometry queries
    @property
    def bounds(self) -> tuple[float, float, float, float]:
        """Bounding box of all walls ``(x_min, y_min, x_max, y_max)``, metres."""
        pts = np.concatenate([self.starts, self.ends])
        lo, hi = pts.min(axis=0), pts.max(axis=0)
        return float(lo[0]), float(lo[1]), float(hi[0]), float(hi[1])

    @property
    def indexed(self) -> bool:
        """Whether local queries go through the grid of walls (``INDEX_MIN_WALLS`` or more)."""
        return len(self.walls) >= INDEX_MIN_WALLS

    @functools.cached_property
    def _grids(self) -> tuple[SegmentGrid, SegmentGrid]:
        # The pad covers the exact tests' tolerances (1e-9 of a wall's length, 1e-6 m)
        # and their rounding at these coordinates, with room to spare.
        x0, y0, x1, y1 = self.bounds
        pad_m = 1e-3 + 1e-9 * max(abs(x0), abs(y0), abs(x1), abs(y1))
        cell_m = grid_cell_size(self.starts, self.ends)
        corners = self.corner_points
        return (
            SegmentGrid(self.starts, self.ends, cell_m, pad_m),
            SegmentGrid(corners, corners, cell_m, pad_m),
        )

    @property
    def grid_cell_m(self) -> float:
        """Side of the cells of the grid of walls on an :attr:`indexed` map, metres."""
        return self._grids[0].cell_m

    def walls_near(self, lo_xy: np.ndarray, hi_xy: np.ndarray) -> np.ndarray:
        """Ascending indices of walls that may come inside the box ``[lo_xy, hi_xy]``.

        A superset of the walls with a point in the box (every wall on maps that are not
        :attr:`indexed`), so exact tests on it agree with the same tests on all walls.
        """
        if not self.indexed:
            return np.arange(len(self.walls))
        return self._grids[0].query_box(lo_xy, hi_xy)

    def corners_near(self, lo_xy: np.ndarray, hi_xy: np.ndarray) -> np.ndarray:
        """Ascending indices of corners that may lie in the box (as :meth:`walls_near`)."""
        if not self.indexed:
            return np.arange(len(self.corners))
        return self._grids[1].query_box(lo_xy, hi_xy)

    def _blocked(
        self,
        origin_xy: np.ndarray,
        targets: np.ndarray,
        exclude: np.ndarray | None = None,
        walls: np.ndarray | None = None,
    ) -> np.ndarray:
        """Whether any wall crosses each sight line ``origin → target`` before the target.

        ``exclude`` (k, j) lists walls each sight line ignores (``-1`` for none);
        ``walls`` restricts the test to those walls (default: all).
        """
        o = np.asarray(origin_xy, dtype=float)
        starts, ends = self.starts, self.ends
        if walls is not None:
            starts, ends = starts[walls], ends[walls]
        d = targets - o  # (k, 2), not unit: t in [0, 1] along the sight line
        e = ends - starts  # (n, 2)
        so = starts - o  # (n, 2)
        denom = _cross(d[:, None, :], e[None, :, :])  # (k, n)
        ok = np.abs(denom) > _PARALLEL_EPS
        safe = np.where(ok, denom, 1.0)
        t = _cross(so[None, :, :], e[None, :, :]) / safe
        u = _cross(so[None, :, :], d[:, None, :]) / safe
        hit = ok & (t > _T_EPS) & (t < 1.0 - _T_EPS) & (u >= -_T_EPS) & (u <= 1.0 + _T_EPS)
        if exclude is not None:
            cols = (np.arange(len(e)) if walls is None else walls)[None, None, :]
            hit &= ~(exclude[:, :, None] == cols).any(axis=1)
        return hit.any(axis=1)

    def _near(self, p: np.ndarray, radius_m: float) -> tuple[np.ndarray | None, np.ndarray | None]:
        """Walls and corners that may lie within ``radius_m`` of ``p`` (``None``: all)."""
        if not self.indexed:
            return None, None
        lo, hi = p - radius_m, p + radius_m
        return self.walls_near(lo, hi), self.corners_near(lo, hi)

    def visible_walls(self, position_xy: np.ndarray, max_range_m: float) -> np.ndarray:
        """Walls a sonar at ``position_xy`` can see specularly.

        On an :attr:`indexed` map only the walls near the position are tested: a visible
        wall's foot and every wall that could block the way to it lie within the range.

        Parameters
        ----------
        position_xy
            Sensor position ``[x_m, y_m]``, world frame.
        max_range_m
            Maximum perpendicular range, metres.

        Returns
        -------
        numpy.ndarray
            Indices (int, ascending) of walls whose perpendicular foot from the position
            lies on the segment, at a range in ``(0, max_range_m]``, with no other wall
            crossing the path to the foot.
        """
        p = np.asarray(position_xy, dtype=float)
        near, _ = self._near(p, max_range_m)
        starts, ends = (self.starts, self.ends) if near is None else (
            self.starts[near], self.ends[near])  # fmt: skip
        e = ends - starts
        u = np.einsum("ij,ij->i", p - starts, e) / np.einsum("ij,ij->i", e, e)
        foot = starts + u[:, None] * e
        dist = np.hypot(*(foot - p).T)
        cand = np.nonzero((u >= 0.0) & (u <= 1.0) & (dist > 0.0) & (dist <= max_range_m))[0]
        if cand.size == 0:
            return cand
        ids = cand if near is None else near[cand]
        blocked = self._blocked(p, foot[cand], exclude=ids[:, None], walls=near)
        return ids[~blocked]

    def visible_corners(self, position_xy: np.ndarray, max_range_m: float) -> np.ndarray:
        """Corners that look concave from ``position_xy`` and are in line of sight.

        Parameters
        ----------
        position_xy
            Sensor position ``[x_m, y_m]``, world frame.
        max_range_m
            Maximum range to the corner, metres.

        Returns
        -------
        numpy.ndarray
            Indices (int, ascending) of corners within range, whose interior sector
            (< 180°) strictly contains the position, with no wall crossing the sight line.
            In a map oriented as the module notes describe, these are concave corners.
        """
        p = np.asarray(position_xy, dtype=float)
        if len(self.corners) == 0:
            return np.zeros(0, dtype=int)
        near, corners = self._near(p, max_range_m)
        points, dirs = self.corner_points, self.corner_dirs
        if corners is not None:
            points, dirs = points[corners], dirs[corners]
        v = p - points
        dist = np.hypot(v[:, 0], v[:, 1])
        u1, u2 = dirs[:, 0], dirs[:, 1]
        side = np.sign(_cross(u1, u2))  # orientation of the interior sector
        inside = (side * _cross(u1, v) > 0.0) & (side * _cross(v, u2) > 0.0)
        cand = np.nonzero(inside & (dist > 0.0) & (dist <= max_range_m))[0]
        if cand.size == 0:
            return cand
        ids = cand if corners is None else corners[cand]
        blocked = self._blocked(p, points[cand], exclude=self.corner_walls[ids], walls=near)
        return ids[~blocked]

    def first_hit(
        self,
        origin_xy: np.ndarray,
        directions: np.ndarray,
        max_range_m: float = math.inf,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Cast rays from one origin against every wall.

        Parameters
        ----------
        origin_xy
            Ray origin ``[x_m, y_m]``, world frame.
        directions
            Ray directions, world frame, shape (k, 2) (normalised here).
        max_range_m
            Walls farther than this from the origin are skipped (a speed-up; hits beyond
            it may still be reported if their wall comes nearer elsewhere), metres.

        Returns
        -------
        distance_m : numpy.ndarray
            Distance to the nearest wall along each ray, shape (k,), ``inf`` if none.
        wall_index : numpy.ndarray
            Index of that wall, shape (k,), ``-1`` if none.
        """
        o = np.asarray(origin_xy, dtype=float)
        d = np.asarray(directions, dtype=float).reshape(-1, 2)
        d = d / np.hypot(d[:, 0], d[:, 1])[:, None]
        walls = np.arange(len(self.walls))
        if math.isfinite(max_range_m):
            walls = walls[self.distance_to_walls(o) <= max_range_m]
        if walls.size == 0:
            return np.full(len(d), np.inf), np.full(len(d), -1, dtype=int)
        e = self._edges[walls]
        so = self.starts[walls] - o
        denom = np.outer(d[:, 0], e[:, 1]) - np.outer(d[:, 1], e[:, 0])  # (k, n)
        with np.errstate(divide="ignore", invalid="ignore"):
            t = (so[:, 0] * e[:, 1] - so[:, 1] * e[:, 0]) / denom
            u = (np.outer(d[:, 1], so[:, 0]) - np.outer(d[:, 0], so[:, 1])) / denom
        valid = (np.abs(denom) > _PARALLEL_EPS) & (t > 0.0) & (u >= 0.0) & (u <= 1.0)
        t = np.where(valid, t, np.inf)
        idx = np.argmin(t, axis=1)
        dist = t[np.arange(len(d)), idx]
        return dist, np.where(np.isfinite(dist), walls[idx], -1)

    def distance_to_walls(self, position_xy: np.ndarray) -> np.ndarray:
        """Euclidean distance from a point to each wall segment, shape (n,), metres."""
        p = np.asarray(position_xy, dtype=float)
        e = self._edges
        u = np.clip(np.einsum("ij,ij->i", p - self.starts, e) / self._edge_len2, 0.0, 1.0)
        q = self.starts + u[:, None] * e - p
        return np.hypot(q[:, 0], q[:, 1])

    def first_crossing(self, a_xy: Sequence[float], b_xy: Sequence[float]) -> int:
        """Index of a wall the segment ``a → b`` touches or crosses, ``-1`` if none.

        Used to check that a path does not pass through (or end on) a wall.
        """
        a = np.asarray(a_xy, dtype=float)
        d = np.asarray(b_xy, dtype=float) - a
        e = self.ends - self.starts
        so = self.starts - a
        denom = _cross(d[None, :], e)
        ok = np.abs(denom) > _PARALLEL_EPS
        safe = np.where(ok, denom, 1.0)
        t = _cross(so, e) / safe
        u = _cross(so, d[None, :]) / safe
        hit = ok & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)
        # A path running along a wall (parallel and on its line) also counts.
        dn = d / max(float(np.hypot(*d)), 1e-300)
        on_line = ~ok & (np.abs(_cross(so, dn[None, :])) < _JOIN_TOL_M)
        if on_line.any():
            s0 = so @ dn
            s1 = (self.ends - a) @ dn
            length = float(np.hypot(*d))
            overlap = (np.maximum(s0, s1) >= 0.0) & (np.minimum(s0, s1) <= length)
            hit |= on_line & overlap
        # A wall that ends on the path: crossing exactly through a joint of two walls,
        # rounding can put the path just past the end of both.
        length2 = float(d @ d)
        for pts in (self.starts, self.ends):
            rel = pts - a
            s = np.clip((rel @ d) / max(length2, 1e-300), 0.0, 1.0)
            gap = rel - s[:, None] * d[None, :]
            hit |= np.hypot(gap[:, 0], gap[:, 1]) < _JOIN_TOL_M
        found = np.nonzero(hit)[0]
        return int(found[0]) if found.size else -1

    def behind_walls(self, position_xy: Sequence[float], n_rays: int = 72) -> bool:
        """Whether every wall seen from the position is seen from behind.

        A wall's front is its left side from ``start`` to ``end`` (module notes): in a map
        so oriented, a point that sees only the backs of walls, along ``n_rays`` rays all
        round, lies inside solid (a pillar, a block of rooms) or outside the building. A
        free-standing wall seen from behind does not count when other walls face the point.
        """
        p = np.asarray(position_xy, dtype=float)
        angles = np.arange(n_rays) * (2.0 * math.pi / n_rays)
        dirs = np.stack([np.cos(angles), np.sin(angles)], axis=1)
        _, wall = self.first_hit(p, dirs)
        seen = wall >= 0
        if not seen.any():
            return False
        e = self._edges[wall[seen]]
        front = np.stack([-e[:, 1], e[:, 0]], axis=1)  # left normal: towards free space
        # A ray meeting a wall from its front travels against the front normal.
        return bool((np.einsum("ij,ij->i", dirs[seen], front) > 0.0).all())
