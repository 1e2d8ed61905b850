"""Time `import_grid` on a 2,000 x 2,000 occupancy grid (a 40 m x 40 m floor of rooms at 2 cm).

    python tools/map_import_speed.py

Draws 10 x 10 rooms of 4 m with a 1 m door in every wall, rasterizes them at 2 cm with
0.2 % of the cells set at random (sensor speckle), writes map.yaml and its PGM to a
temporary folder and prints the wall count and the import's wall time.
"""

from __future__ import annotations

import tempfile
import time
from pathlib import Path

import numpy as np

from graphloc.outputs.map_render import rasterize_map
from graphloc.world.linemap import LineMap
from graphloc.world.map_import import import_grid


def main() -> None:
    room, n, segs = 4.0, 10, []
    for i in range(n + 1):
        for j in range(n):
            a, b = j * room, (j + 1) * room
            segs += [[[a, i * room], [a + 1.5, i * room]], [[a + 2.5, i * room], [b, i * room]]]
            segs += [[[i * room, a], [i * room, a + 1.5]], [[i * room, a + 2.5], [i * room, b]]]
    grid = rasterize_map(LineMap.from_segments("rooms", segs), 0.02, margin_m=0.0)
    image = grid.image.copy()
    rng = np.random.default_rng(0)
    image[rng.random(image.shape) < 0.002] = 0
    grid = type(grid)(image, grid.resolution_m, grid.origin_world, grid.name)
    with tempfile.TemporaryDirectory() as tmp:
        yaml_path, _ = grid.write(Path(tmp) / "map.yaml")
        import_grid(yaml_path)  # loads scikit-image once
        t0 = time.perf_counter()
        imported = import_grid(yaml_path)
        elapsed = time.perf_counter() - t0
    rows, cols = image.shape
    print(f"{cols} x {rows} cells: {len(imported.world_map.walls)} walls in {elapsed:.2f} s")


if __name__ == "__main__":
    main()
