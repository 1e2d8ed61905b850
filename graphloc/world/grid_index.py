"""A uniform grid over wall segments (or points): which of them may lie near a place.

A map of a real building has thousands of walls, of which a sonar sees the few within
its range. :class:`SegmentGrid` bins every segment's bounding box, padded by ``pad_m``,
into square cells of side ``cell_m`` (compressed rows: one sorted index list per cell,
cells in row-major order), so that :meth:`SegmentGrid.query_box` returns, in ascending
order, every segment whose padded bounding box meets an axis-aligned box: a *superset* of
the segments with a point inside the box, never missing one. Callers run their exact
tests on that subset; because the subset is ascending and the tests act per segment,
they give the same answers as on the whole map.

Building costs O(n + cells) time and memory; a query O(cells met + segments returned).
Segments whose box would cover more than ``MAX_CELLS_PER_SEGMENT`` cells (a long diagonal
wall) are kept aside and returned by every query. Points are segments of zero length.
"""

from __future__ import annotations

import math

import numpy as np

__all__ = ["MAX_CELLS_PER_SEGMENT", "SegmentGrid", "grid_cell_size"]

#: A segment covering more cells than this is returned by every query instead.
MAX_CELLS_PER_SEGMENT = 4096
_MAX_CELLS_PER_AXIS = 4096


def grid_cell_size(starts: np.ndarray, ends: np.ndarray) -> float:
    """A cell side for ``n`` segments over their bounding box: about two mean spacings.

    ``2 √(area / n)``, at least 1/4096 of the box's larger side (so the grid has at most
    4096 cells a side) and at least 1 mm; metres.
    """
    pts = np.concatenate([starts, ends])
    extent = pts.max(axis=0) - pts.min(axis=0)
    n = max(len(starts), 1)
    area = max(float(extent[0]) * float(extent[1]), float(extent.max()) ** 2 / n, 1e-6)
    return max(2.0 * math.sqrt(area / n), float(extent.max()) / _MAX_CELLS_PER_AXIS, 1e-3)


class SegmentGrid:
    """Segments ``starts[k] → ends[k]`` binned into a uniform grid (see the module notes).

    Parameters
    ----------
    starts, ends
        Segment endpoints, shape (n, 2), metres.
    cell_m
        Side of a cell, metres, > 0.
    pad_m
        Each segment's bounding box is grown by this on every side before binning, metres,
        >= 0 (covers the tolerances of the exact tests run on a query's result).
    """

    def __init__(self, starts: np.ndarray, ends: np.ndarray, cell_m: float, pad_m: float):
        starts = np.asarray(starts, dtype=float).reshape(-1, 2)
        ends = np.asarray(ends, dtype=float).reshape(-1, 2)
        lo = np.minimum(starts, ends) - pad_m
        hi = np.maximum(starts, ends) + pad_m
        self.n = len(starts)
        self.cell_m = float(cell_m)
        self.origin = lo.min(axis=0) if self.n else np.zeros(2)
        top = hi.max(axis=0) if self.n else np.zeros(2)
        self.shape = tuple(int(v) + 1 for v in np.floor((top - self.origin) / self.cell_m))
        c0, c1 = self._cells(lo), self._cells(hi)
        size = c1 - c0 + 1
        count = size[:, 0] * size[:, 1]
        big = count > MAX_CELLS_PER_SEGMENT
        #: Segments returned by every query (their box covers too many cells), ascending.
        self.always = np.nonzero(big)[0]
        count = np.where(big, 0, count)
        seg = np.repeat(np.arange(self.n), count)
        first = np.repeat(np.cumsum(count) - count, count)
        off = np.arange(int(count.sum())) - first
        ix = c0[seg, 0] + off % size[seg, 0]
        iy = c0[seg, 1] + off // size[seg, 0]
        cell = iy * self.shape[0] + ix
        order = np.argsort(cell, kind="stable")  # stable: ascending segments in each cell
        self.indices = seg[order]
        self.indptr = np.searchsorted(cell[order], np.arange(self.shape[0] * self.shape[1] + 1))

    def _cells(self, xy: np.ndarray) -> np.ndarray:
        c = np.floor((np.asarray(xy, dtype=float) - self.origin) / self.cell_m)
        return np.clip(c, 0, np.array(self.shape) - 1).astype(np.int64)

    def query_box(self, lo_xy: np.ndarray, hi_xy: np.ndarray) -> np.ndarray:
        """Ascending indices of the segments whose padded box meets ``[lo_xy, hi_xy]``.

        A superset: it may hold segments in cells the box touches that stay outside it.
        """
        lo, hi = np.asarray(lo_xy, dtype=float), np.asarray(hi_xy, dtype=float)
        top = self.origin + np.array(self.shape) * self.cell_m
        if self.n == 0 or (hi < self.origin).any() or (lo > top).any():
            return self.always.copy()
        (x0, y0), (x1, y1) = self._cells(lo), self._cells(hi)
        nx = self.shape[0]
        # The cells of one grid row are contiguous in the compressed rows: one slice a row.
        parts = [self.indices[self.indptr[y * nx + x0] : self.indptr[y * nx + x1 + 1]]
                 for y in range(y0, y1 + 1)]  # fmt: skip
        parts.append(self.always)
        return np.unique(np.concatenate(parts))

    def query_disc(self, xy: np.ndarray, radius_m: float) -> np.ndarray:
        """Ascending indices of the segments whose padded box meets the square around a disc."""
        p = np.asarray(xy, dtype=float)
        return self.query_box(p - radius_m, p + radius_m)
