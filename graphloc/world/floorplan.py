"""Generated floor plans: a grid of square rooms joined by doors, for maps of any size.

A real building's floor plan (from a DXF drawing) has thousands of walls; this module makes
maps of that size to test and time graphloc on. :func:`room_grid` lays ``rows × cols``
square rooms of side ``room_m`` side by side, from the world origin along +x and +y.
Every wall between two rooms has a door of width ``door_m`` in its middle, so it is two
segments, from the grid vertex to the door's jamb; the outer boundary is one segment per
room side, listed counter-clockwise (free space in front). The wall count is

    n_walls = 2 · (rows · (cols − 1) + cols · (rows − 1)) + 2 · (rows + cols),

10,000 for a 50 × 50 grid. Room ``(i, j)`` (row ``i`` along +y, column ``j`` along +x)
has its centre at ``((j + ½) · room_m, (i + ½) · room_m)``; a straight path along a row or a
column of centres passes through the middle of every door on it.
"""

from __future__ import annotations

import numpy as np

from graphloc.world.linemap import LineMap

__all__ = ["room_centre", "room_grid", "room_grid_walls"]


def room_grid_walls(rows: int, cols: int, room_m: float = 4.0, door_m: float = 1.0) -> np.ndarray:
    """The wall segments of :func:`room_grid`, shape ``(n_walls, 2, 2)``, metres.

    Parameters
    ----------
    rows, cols
        Rooms along +y and along +x, each >= 1.
    room_m
        Side of a room, metres, > ``door_m``.
    door_m
        Width of a door, metres, > 0.
    """
    if rows < 1 or cols < 1 or not 0.0 < door_m < room_m:
        raise ValueError("need rows, cols >= 1 and 0 < door_m < room_m")
    half_gap = 0.5 * (room_m - door_m)  # a wall piece from the grid vertex to the jamb
    width, height = cols * room_m, rows * room_m
    segs: list[tuple[tuple[float, float], tuple[float, float]]] = []
    # Outer boundary, counter-clockwise, one segment per room side.
    segs += [((j * room_m, 0.0), ((j + 1) * room_m, 0.0)) for j in range(cols)]
    segs += [((width, i * room_m), (width, (i + 1) * room_m)) for i in range(rows)]
    segs += [(((j + 1) * room_m, height), (j * room_m, height)) for j in reversed(range(cols))]
    segs += [((0.0, (i + 1) * room_m), (0.0, i * room_m)) for i in reversed(range(rows))]
    # Inner walls with a door in the middle: vertical ones at x = j·room_m, then horizontal.
    for j in range(1, cols):
        x = j * room_m
        for i in range(rows):
            y0, y1 = i * room_m, (i + 1) * room_m
            segs += [((x, y0), (x, y0 + half_gap)), ((x, y1 - half_gap), (x, y1))]
    for i in range(1, rows):
        y = i * room_m
        for j in range(cols):
            x0, x1 = j * room_m, (j + 1) * room_m
            segs += [((x0, y), (x0 + half_gap, y)), ((x1 - half_gap, y), (x1, y))]
    return np.asarray(segs, dtype=float)


def room_grid(
    rows: int, cols: int, room_m: float = 4.0, door_m: float = 1.0, *, name: str = "room_grid"
) -> LineMap:
    """A ``rows × cols`` grid of square rooms joined by doors (see the module notes).

    Parameters
    ----------
    rows, cols, room_m, door_m
        As in :func:`room_grid_walls`.
    name
        The map's name.
    """
    return LineMap.from_segments(name, room_grid_walls(rows, cols, room_m, door_m))


def room_centre(row: int, col: int, room_m: float = 4.0) -> tuple[float, float]:
    """The centre ``(x_m, y_m)`` of room ``(row, col)``, world frame."""
    return ((col + 0.5) * room_m, (row + 0.5) * room_m)
