"""A line map drawn for checking (PNG) and rasterized for ROS 2 Nav2 (``map.yaml`` + PGM).

**Rasterizing.** The grid covers the map's bounding box plus ``margin_m`` on every side,
in cells of ``resolution_m``; its origin (the world position of the lower-left corner of
the bottom-left cell, ROS ``map_server``'s convention) is the box's corner less the margin.
A world point ``p`` falls in column ``⌊(p_x − o_x) / res⌋`` and row (from the top)
``rows − 1 − ⌊(p_y − o_y) / res⌋``; each wall is drawn from cell centre to cell centre with
Pillow's ``ImageDraw.line`` (one cell wide, 8-connected), so every occupied cell lies
within one cell of its wall. Occupied cells are 0 (black), free ones 254, the PGM values
``map_server`` reads as occupied and free with ``negate: 0``, ``occupied_thresh: 0.65``,
``free_thresh: 0.25`` (occupancy ``p = (255 − v) / 255``). Nothing is unknown: the map
knows only its walls.

:func:`rasterize_map` computes the grid; :meth:`OccupancyGrid.write` writes the YAML and
its image; :func:`draw_map_png` draws the walls, their corners and their front normals.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from graphloc.errors import GraphlocError
from graphloc.world.linemap import LineMap

__all__ = ["OccupancyGrid", "draw_map_png", "rasterize_map"]

OCCUPIED_VALUE = 0
FREE_VALUE = 254
OCCUPIED_THRESH = 0.65
FREE_THRESH = 0.25
MAX_CELLS = 400_000_000  # a grid beyond this is a typo in the resolution, not a map


@dataclass(frozen=True)
class OccupancyGrid:
    """A rasterized map in ROS ``map_server``'s layout.

    Attributes
    ----------
    image
        ``(rows, cols)`` uint8, row 0 at the top (highest y), 0 occupied, 254 free.
    resolution_m
        Cell side, metres.
    origin_world
        ``(x_m, y_m, yaw_rad)`` of the lower-left corner of the bottom-left cell.
    name
        The map's name.
    """

    image: np.ndarray = field(repr=False)
    resolution_m: float
    origin_world: tuple[float, float, float]
    name: str

    def yaml_text(self, image_name: str) -> str:
        """The ``map.yaml`` document pointing at ``image_name`` (relative to the YAML)."""
        import yaml

        doc = {
            "image": image_name,
            "mode": "trinary",
            "resolution": float(self.resolution_m),
            "origin": [float(v) for v in self.origin_world],
            "negate": 0,
            "occupied_thresh": OCCUPIED_THRESH,
            "free_thresh": FREE_THRESH,
        }
        return yaml.safe_dump(doc, sort_keys=False)

    def write(self, yaml_path: str | Path) -> tuple[Path, Path]:
        """Write ``yaml_path`` and its PGM image beside it (same stem), each whole or not.

        Returns
        -------
        tuple of Path
            The YAML file and the image file.
        """
        import io

        from PIL import Image

        from graphloc.atomic import write_bytes, write_text

        yaml_path = Path(yaml_path)
        image_path = yaml_path.with_suffix(".pgm")
        buf = io.BytesIO()
        Image.fromarray(self.image).save(buf, format="PPM")
        write_bytes(image_path, buf.getvalue())
        write_text(yaml_path, self.yaml_text(image_path.name))
        return yaml_path, image_path


def rasterize_map(
    world_map: LineMap, resolution_m: float = 0.05, margin_m: float = 0.5
) -> OccupancyGrid:
    """Rasterize a map's walls into an occupancy grid (see the module notes).

    Parameters
    ----------
    world_map
        The map.
    resolution_m
        Cell side, metres (> 0).
    margin_m
        Free border around the walls' bounding box, metres (>= 0).

    Raises
    ------
    GraphlocError
        On a resolution that is not > 0, a negative margin, or a grid of more than
        ``MAX_CELLS`` cells.
    """
    from PIL import Image, ImageDraw

    if not (math.isfinite(resolution_m) and resolution_m > 0):
        raise GraphlocError(f"must be > 0, got {resolution_m}", field="resolution")
    if not (math.isfinite(margin_m) and margin_m >= 0):
        raise GraphlocError(f"must be >= 0, got {margin_m}", field="margin")
    x_min, y_min, x_max, y_max = world_map.bounds
    ox, oy = x_min - margin_m, y_min - margin_m
    cols = math.ceil((x_max + margin_m - ox) / resolution_m) + 1
    rows = math.ceil((y_max + margin_m - oy) / resolution_m) + 1
    if rows * cols > MAX_CELLS:
        raise GraphlocError(
            f"{cols} x {rows} cells is more than {MAX_CELLS:,}; use a coarser resolution",
            field="resolution",
        )
    img = Image.new("L", (cols, rows), FREE_VALUE)
    draw = ImageDraw.Draw(img)

    def pixel(p: np.ndarray) -> tuple[int, int]:
        col = math.floor((float(p[0]) - ox) / resolution_m)
        row = rows - 1 - math.floor((float(p[1]) - oy) / resolution_m)
        return col, row

    for w in world_map.walls:
        draw.line([pixel(w.start), pixel(w.end)], fill=OCCUPIED_VALUE, width=1)
    return OccupancyGrid(
        image=np.asarray(img, dtype=np.uint8).copy(),
        resolution_m=float(resolution_m),
        origin_world=(float(ox), float(oy), 0.0),
        name=world_map.name,
    )


def draw_map_png(world_map: LineMap, path: str | Path, *, dpi: int = 150) -> Path:
    """Draw a map for checking: walls, their front normals and corners, to a PNG.

    Each wall is a black segment with a short tick from its midpoint along its front
    normal (its left side, start → end: where the free space should be); concave corners
    are red dots, convex ones blue.
    """
    import io

    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    from graphloc.atomic import write_bytes

    x_min, y_min, x_max, y_max = world_map.bounds
    span = max(x_max - x_min, y_max - y_min, 1e-9)
    width = max(x_max - x_min, span / 20)
    height = max(y_max - y_min, span / 20)
    scale = 10.0 / max(width, height)
    fig, ax = plt.subplots(figsize=(max(width * scale, 3.0), max(height * scale, 3.0) + 0.5))
    try:
        seg = np.stack([world_map.starts, world_map.ends], axis=1)
        from matplotlib.collections import LineCollection

        ax.add_collection(LineCollection(seg, colors="black", linewidths=1.2))
        d = world_map.ends - world_map.starts
        length = np.hypot(d[:, 0], d[:, 1])
        normal = np.stack([-d[:, 1], d[:, 0]], axis=1) / length[:, None]
        tick = 0.02 * span
        mid = 0.5 * (world_map.starts + world_map.ends)
        ticks = np.stack([mid, mid + tick * normal], axis=1)
        ax.add_collection(LineCollection(ticks, colors="0.5", linewidths=0.8))
        pts = world_map.corner_points
        if len(pts):
            concave = world_map.corner_concave
            ax.plot(*pts[concave].T, "o", color="tab:red", ms=2.5, label="concave corner")
            ax.plot(*pts[~concave].T, "o", color="tab:blue", ms=2.5, label="convex corner")
            ax.legend(loc="upper right", fontsize="small")
        ax.set_aspect("equal")
        ax.autoscale()
        ax.set_xlabel("x (m)")
        ax.set_ylabel("y (m)")
        ax.set_title(
            f"{world_map.name}: {len(world_map.walls)} walls, {len(world_map.corners)} corners"
        )
        buf = io.BytesIO()
        fig.savefig(buf, format="png", dpi=dpi, bbox_inches="tight")
    finally:
        plt.close(fig)
    path = Path(path)
    write_bytes(path, buf.getvalue())
    return path
