r"""Wall segments from an occupancy grid: cell boundaries → straight pieces → merged walls.

The grid is a boolean array ``occupied[i, j]`` with row ``i`` growing *upwards* (world
+y) and column ``j`` along world +x; cell ``(i, j)`` has its centre at
``origin + resolution · (j + ½, i + ½)`` (before the grid's yaw, applied last).

1. **Boundaries.** The outlines of the occupied cells, by marching squares at level ½
   (``skimage.measure.find_contours`` on the grid padded with free cells, so every
   outline is closed; diagonally touching cells count as one region).
2. **Pieces.** Each outline is simplified by Douglas–Peucker
   (``skimage.measure.approximate_polygon``, tolerance ``simplify_cells`` cells); each edge
   of the simplified polygon is one piece, and the outline points between its two
   vertices are its support. Pieces shorter than ``2.5`` cells (the caps of a thin wall,
   the steps of a staircase) are dropped.
3. **Lines.** A piece's line is the total-least-squares fit to its support: through the
   centroid ``c`` along the principal eigenvector ``u`` of the points' scatter. A wall made
   of pieces ``k`` runs through the centroid of all their points (``Σ n_k c_k / Σ n_k``)
   along their mean direction, averaged as doubled angles (``Σ n_k [cos 2θ_k, sin 2θ_k]``,
   halved back) so that a direction and its reverse agree.
4. **Merging.** Pieces are taken longest first; a piece joins a wall when their
   directions differ by less than ``angle_tol_deg`` (modulo 180°), the piece's ends lie
   within ``offset_cells`` of the wall's line and the two extents along the line overlap
   or leave a gap of at most ``gap_cells``. The two sides of a thin wall (one cell
   thick) are such collinear pieces and merge into its centre line; the two sides of a
   thick wall stay apart, each facing its own free space. Merging repeats over the walls
   until nothing changes. A wall's extent is the union of its pieces' projections onto
   its line.
5. **Short walls** (below ``min_wall_m``) are dropped.
6. **Corners.** Two walls whose ends lie within ``snap_cells`` cells of each other and
   whose directions differ by more than 10° meet at a corner: both ends move to the
   intersection of their lines, so the map's corners (shared end points) come back.
7. **Orientation.** A map's walls have a front, their left side (start → end), which labels
   its corners concave or convex (:mod:`graphloc.world.linemap`). Walls meeting at corners
   are chained head to tail; a closed chain is turned counter-clockwise when it lies
   inside an even number of other closed chains (an outer wall) and clockwise when inside
   an odd number (a block inside it), the bundled maps' convention: free space on the left.
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass

import numpy as np

__all__ = ["VectorizeSettings", "vectorize_grid"]

_MIN_PIECE_CELLS = 2.5  # shorter pieces: caps and staircase steps, no direction worth fitting
_CORNER_MIN_ANGLE_RAD = math.radians(10.0)  # flatter joins are not corners


@dataclass(frozen=True)
class VectorizeSettings:
    """Tolerances of the grid vectorisation (see the module notes).

    Attributes
    ----------
    min_wall_m
        Walls shorter than this are dropped, metres.
    simplify_cells
        Douglas–Peucker tolerance, cells.
    angle_tol_deg
        Largest direction difference of pieces merged into one wall, degrees.
    offset_cells
        Largest distance of a piece's ends from the wall's line for merging, cells.
    gap_cells
        Largest gap along the line bridged by merging, cells.
    snap_cells
        Largest distance between two walls' ends that makes them a corner, cells.
    """

    min_wall_m: float = 0.1
    simplify_cells: float = 1.0
    angle_tol_deg: float = 3.0
    offset_cells: float = 1.6
    gap_cells: float = 2.0
    snap_cells: float = 3.0


@dataclass
class _Wall:
    """A wall being merged: point moments, direction and extent along its line (cells)."""

    n: float
    s: np.ndarray  # Σp, (2,)
    dir2: np.ndarray  # Σ n_k [cos 2θ_k, sin 2θ_k] over the pieces: direction without sign
    centre: np.ndarray
    direction: np.ndarray
    lo: float
    hi: float

    @classmethod
    def from_points(cls, pts: np.ndarray) -> _Wall:
        n = float(len(pts))
        c = pts.mean(axis=0)
        vals, vecs = np.linalg.eigh((pts - c).T @ (pts - c))
        u = vecs[:, int(np.argmax(vals))]
        theta = math.atan2(u[1], u[0])
        dir2 = n * np.array([math.cos(2 * theta), math.sin(2 * theta)])
        w = cls(n, pts.sum(axis=0), dir2, c, u, 0.0, 0.0)
        w.refit(pts)
        return w

    def refit(self, ends: np.ndarray) -> None:
        """Line through the centroid along the pieces' mean direction; extent of ``ends``."""
        theta = 0.5 * math.atan2(self.dir2[1], self.dir2[0])
        u = np.array([math.cos(theta), math.sin(theta)])
        c = self.s / self.n
        t = (ends - c) @ u
        self.centre, self.direction = c, u
        self.lo, self.hi = float(t.min()), float(t.max())

    def ends(self) -> np.ndarray:
        return self.centre + np.outer([self.lo, self.hi], self.direction)

    def absorb(self, other: _Wall) -> None:
        """Merge ``other`` in.

        The direction is the pieces' weighted mean, not a fit to all points: the two sides
        of a thin wall are offset along it, and one fit through both would tilt.
        """
        ends = np.vstack([self.ends(), other.ends()])
        self.n += other.n
        self.s = self.s + other.s
        self.dir2 = self.dir2 + other.dir2
        self.refit(ends)


def _pieces(occupied: np.ndarray, simplify_cells: float) -> list[_Wall]:
    """Straight pieces of the occupied cells' outlines (steps 1–2), in cell units."""
    from skimage.measure import approximate_polygon, find_contours

    padded = np.pad(occupied.astype(np.uint8), 1)
    pieces: list[_Wall] = []
    for contour in find_contours(padded, 0.5, fully_connected="high"):
        pts = contour[:, ::-1] - 1.0 + 0.5  # (row, col) → (x, y) in cells, centres at +½
        poly = approximate_polygon(pts, tolerance=simplify_cells)
        # Vertex positions along the outline (approximate_polygon keeps original points).
        idx = _vertex_indices(pts, poly)
        for a, b in itertools.pairwise(idx):
            if np.hypot(*(pts[b] - pts[a])) < _MIN_PIECE_CELLS:
                continue
            support = pts[a : b + 1]
            if len(support) > 4:  # the corner points belong to the neighbouring piece too
                support = support[1:-1]
            pieces.append(_Wall.from_points(support))
    pieces.sort(key=lambda w: w.lo - w.hi)  # longest first
    return pieces


def _vertex_indices(pts: np.ndarray, poly: np.ndarray) -> list[int]:
    """Indices in ``pts`` of the simplified polygon's vertices, in order."""
    out, k = [], 0
    for v in poly:
        while k < len(pts) and not (pts[k, 0] == v[0] and pts[k, 1] == v[1]):
            k += 1
        out.append(min(k, len(pts) - 1))
    return out


class _Walls:
    """The walls merged so far, with their lines as arrays for a vectorised join test."""

    def __init__(self, capacity: int) -> None:
        self.items: list[_Wall] = []
        self.centre = np.zeros((capacity, 2))
        self.direction = np.zeros((capacity, 2))
        self.extent = np.zeros((capacity, 2))

    def _store(self, k: int) -> None:
        w = self.items[k]
        self.centre[k], self.direction[k], self.extent[k] = w.centre, w.direction, (w.lo, w.hi)

    def add(self, piece: _Wall, cos_tol: float, settings: VectorizeSettings) -> bool:
        """Merge ``piece`` into the first wall it joins, or keep it as a new wall.

        A piece joins a wall when their directions agree within ``cos_tol`` (modulo 180°),
        both its ends lie within ``offset_cells`` of the wall's line and the extents
        along the line overlap or leave at most ``gap_cells``. Returns whether it merged.
        """
        n = len(self.items)
        c, d = self.centre[:n], self.direction[:n]
        ends = piece.ends()
        ok = np.abs(d @ piece.direction) >= cos_tol
        rel0, rel1 = ends[0] - c, ends[1] - c  # (n, 2)
        off0 = np.abs(rel0[:, 0] * d[:, 1] - rel0[:, 1] * d[:, 0])
        off1 = np.abs(rel1[:, 0] * d[:, 1] - rel1[:, 1] * d[:, 0])
        ok &= np.maximum(off0, off1) <= settings.offset_cells
        t0, t1 = np.einsum("ij,ij->i", rel0, d), np.einsum("ij,ij->i", rel1, d)
        gap = np.maximum(
            np.minimum(t0, t1) - self.extent[:n, 1], self.extent[:n, 0] - np.maximum(t0, t1)
        )
        ok &= gap <= settings.gap_cells
        hit = np.flatnonzero(ok)
        if hit.size:
            k = int(hit[0])
            self.items[k].absorb(piece)
            self._store(k)
            return True
        self.items.append(piece)
        self._store(n)
        return False


def _merge(pieces: list[_Wall], settings: VectorizeSettings) -> list[_Wall]:
    """Collinear pieces merged into walls (step 4), until nothing changes."""
    cos_tol = math.cos(math.radians(settings.angle_tol_deg))
    walls = pieces
    changed = True
    while changed:
        merged = _Walls(len(walls))
        changed = False
        for piece in walls:
            changed |= merged.add(piece, cos_tol, settings)
        walls = merged.items
    return walls


def _snap_corners(segments: np.ndarray, snap: float) -> np.ndarray:
    """Ends of non-parallel walls closer than ``snap`` moved to their lines' crossing."""
    seg = segments.copy()
    n = len(seg)
    if n < 2:
        return seg
    ends = seg.reshape(-1, 2)  # end k: wall k // 2, side k % 2
    from scipy.spatial import cKDTree

    pairs = cKDTree(ends).query_pairs(snap, output_type="ndarray")
    d = seg[:, 1] - seg[:, 0]
    d = d / np.hypot(d[:, 0], d[:, 1])[:, None]
    for a, b in pairs:
        i, j = a // 2, b // 2
        cross = d[i, 0] * d[j, 1] - d[i, 1] * d[j, 0]
        if i == j or abs(cross) < math.sin(_CORNER_MIN_ANGLE_RAD):
            continue
        # seg[i, 0] + s d_i = seg[j, 0] + t d_j
        w = seg[j, 0] - seg[i, 0]
        s = (w[0] * d[j, 1] - w[1] * d[j, 0]) / cross
        p = seg[i, 0] + s * d[i]
        if np.hypot(*(p - ends[a])) <= 2 * snap and np.hypot(*(p - ends[b])) <= 2 * snap:
            seg[i, a % 2] = p
            seg[j, b % 2] = p
    return seg


def _chains(seg: np.ndarray) -> list[tuple[list[int], bool]]:
    """Walls chained head to tail through shared ends: ``(walls, closed)``; orients ``seg``."""
    at: dict[tuple[float, float], list[int]] = {}
    for k, p in enumerate(seg.reshape(-1, 2)):
        at.setdefault((float(p[0]), float(p[1])), []).append(k)

    def other(key: np.ndarray, wall: int) -> int | None:
        ks = at.get((float(key[0]), float(key[1])), [])
        walls = [k // 2 for k in ks if k // 2 != wall]
        return walls[0] if len(ks) == 2 and walls else None

    seen = np.zeros(len(seg), dtype=bool)
    out = []
    for first in range(len(seg)):
        if seen[first]:
            continue
        seen[first] = True
        chain, closed = [first], False
        for forward in (True, False):
            w = first
            while True:
                key = seg[w, 1] if forward else seg[w, 0]
                nxt = other(key, w)
                if nxt is None:
                    break
                if nxt == first:
                    closed = True
                    break
                if seen[nxt]:
                    break
                # Turn nxt so that it continues the chain at key.
                joins_at_start = np.array_equal(seg[nxt, 0], key)
                if joins_at_start != forward:
                    seg[nxt] = seg[nxt, ::-1].copy()
                seen[nxt] = True
                chain = [*chain, nxt] if forward else [nxt, *chain]
                w = nxt
            if closed:
                break
        out.append((chain, closed))
    return out


def _orient(seg: np.ndarray) -> np.ndarray:
    """Walls chained and closed chains turned by their nesting (step 7)."""
    from matplotlib.path import Path as _Polygon

    seg = seg.copy()
    chains = _chains(seg)
    rings = [(walls, _Polygon(seg[walls, 0])) for walls, closed in chains if closed]
    for walls, _ in rings:
        pts = seg[walls, 0]
        area = 0.5 * float(
            np.sum(pts[:, 0] * np.roll(pts[:, 1], -1) - np.roll(pts[:, 0], -1) * pts[:, 1])
        )
        depth = sum(1 for w2, other in rings if w2 is not walls and other.contains_point(pts[0]))
        if (area > 0) != (depth % 2 == 0):
            seg[walls] = seg[walls, ::-1].copy()
    return seg


def vectorize_grid(
    occupied: np.ndarray,
    resolution_m: float,
    origin_world: tuple[float, float, float] = (0.0, 0.0, 0.0),
    settings: VectorizeSettings | None = None,
) -> np.ndarray:
    """Wall segments of an occupancy grid's occupied cells.

    Parameters
    ----------
    occupied
        ``(rows, cols)`` bool, row 0 at the *bottom* (lowest y).
    resolution_m
        Cell side, metres.
    origin_world
        ``[x_m, y_m, yaw_rad]``: the world pose of the lower-left corner of cell (0, 0).
    settings
        Tolerances; default :class:`VectorizeSettings`.

    Returns
    -------
    numpy.ndarray
        ``(n, 2, 2)`` segments ``[[x0, y0], [x1, y1]]``, world frame, metres.
    """
    settings = VectorizeSettings() if settings is None else settings
    occupied = np.asarray(occupied, dtype=bool)
    walls = _merge(_pieces(occupied, settings.simplify_cells), settings)
    min_cells = settings.min_wall_m / resolution_m
    seg = np.array([w.ends() for w in walls if w.hi - w.lo >= min_cells]).reshape(-1, 2, 2)
    seg = _snap_corners(seg, settings.snap_cells)
    seg = _orient(seg[np.hypot(*(seg[:, 1] - seg[:, 0]).T) >= min_cells])
    x0, y0, yaw = origin_world
    c, s = math.cos(yaw), math.sin(yaw)
    rot = np.array([[c, -s], [s, c]])
    return (seg * resolution_m) @ rot.T + np.array([x0, y0])
