"""Maps from other formats: occupancy grids (ROS map_server) and DXF, both ways, bad files."""

from __future__ import annotations

import math

import ezdxf
import numpy as np
import pytest
import yaml
from PIL import Image

from graphloc.cli import main
from graphloc.errors import GraphlocError
from graphloc.outputs.map_render import rasterize_map
from graphloc.world.linemap import LineMap
from graphloc.world.map_import import import_dxf, import_grid, import_map
from graphloc.world.map_io import load_map, load_map_uncertainty
from graphloc.world.scenario import bundled_datasets_dir

MAPS = sorted((bundled_datasets_dir() / "maps").glob("*.toml"))
CELL_M = 0.02
ANGLE_TOL_RAD = math.radians(0.5)
INVENTED_MAX_M = 0.3


def _point_segment_m(p: np.ndarray, a: np.ndarray, b: np.ndarray) -> float:
    d = b - a
    u = min(max(float((p - a) @ d) / float(d @ d), 0.0), 1.0)
    return float(np.hypot(*(a + u * d - p)))


def _angle_diff_rad(a: LineMap, i: int, b: LineMap, j: int) -> float:
    """Difference of two walls' directions, modulo 180°."""
    da, db = a.ends[i] - a.starts[i], b.ends[j] - b.starts[j]
    t = math.atan2(da[1], da[0]) - math.atan2(db[1], db[0])
    return abs((t + math.pi / 2) % math.pi - math.pi / 2)


def _covered(wall: int, by: LineMap, of: LineMap, tol_m: float) -> bool:
    """Whether some wall of ``by`` lies along ``of``'s wall: both its ends within
    ``tol_m`` of that wall, directions within 0.5°."""
    for j in range(len(by.walls)):
        if _angle_diff_rad(of, wall, by, j) > ANGLE_TOL_RAD:
            continue
        ends = (of.starts[wall], of.ends[wall])
        if all(_point_segment_m(p, by.starts[j], by.ends[j]) <= tol_m for p in ends):
            return True
    return False


def _round_trip(world_map: LineMap, tmp_path, resolution_m: float = CELL_M):
    grid = rasterize_map(world_map, resolution_m, margin_m=0.5)
    yaml_path, _ = grid.write(tmp_path / f"{world_map.name}.yaml")
    return import_grid(yaml_path)


@pytest.mark.parametrize("map_path", MAPS, ids=[p.stem for p in MAPS])
def test_bundled_map_survives_a_2cm_grid(map_path, tmp_path):
    truth = load_map(map_path)
    imported = _round_trip(truth, tmp_path)
    back = imported.world_map
    # Every wall comes back within one cell and 0.5°.
    missing = [i for i in range(len(truth.walls)) if not _covered(i, back, truth, CELL_M)]
    assert missing == []
    # Every imported wall longer than 0.3 m lies along a true wall.
    invented = [
        j
        for j in range(len(back.walls))
        if back.walls[j].length_m > INVENTED_MAX_M and not _covered(j, truth, back, CELL_M)
    ]
    assert invented == []
    # The corners come back, with their labels (the walls are oriented as the map's).
    assert len(back.corners) == len(truth.corners)
    assert int(back.corner_concave.sum()) == int(truth.corner_concave.sum())


def test_imported_grid_file_carries_its_sigma(tmp_path):
    imported = _round_trip(load_map(MAPS[0]), tmp_path, resolution_m=0.05)
    out = tmp_path / "imported.toml"
    out.write_text(imported.to_toml())
    sigma_rho, sigma_alpha = load_map_uncertainty(out)
    assert sigma_rho == pytest.approx(0.025)  # half a cell
    lengths = [w.length_m for w in imported.world_map.walls]
    assert sigma_alpha == pytest.approx(math.degrees(math.sqrt(2) * 0.025 / np.median(lengths)))
    assert len(load_map(out).walls) == len(imported.world_map.walls)


def test_grid_origin_resolution_and_negate_are_read(tmp_path):
    """A wall two cells thick drawn by hand in a 10 cm grid, the image's y axis down."""
    img = np.full((20, 30), 254, dtype=np.uint8)
    img[20 - 1 - 6 : 20 - 1 - 4, 3:25] = 0  # rows 5 and 6 from the bottom, columns 3..24
    Image.fromarray(255 - img).save(tmp_path / "m.png")  # negate: white is occupied
    doc = {"image": "m.png", "resolution": 0.1, "origin": [-1.0, 2.0, 0.0], "negate": 1}
    (tmp_path / "m.yaml").write_text(yaml.safe_dump(doc))
    walls = import_map(tmp_path / "m.yaml", min_wall_m=0.5).world_map
    # A wall two cells thick keeps both faces: the bottom edge of row 5, the top of row 6.
    assert sorted(walls.lines[:, 1]) == pytest.approx([2.0 + 0.5, 2.0 + 0.7])
    assert walls.lines[:, 0] == pytest.approx([math.pi / 2] * 2)
    for w in walls.walls:  # columns 3..24: x from -0.7 to 1.5, within the corner rounding
        assert sorted([w.start[0], w.end[0]]) == pytest.approx([-1.0 + 0.3, -1.0 + 2.5], abs=0.2)


def _write_dxf(path, units=6, scale=1.0):
    doc = ezdxf.new()
    doc.header["$INSUNITS"] = units
    doc.layers.add("walls")
    doc.layers.add("furniture")
    msp = doc.modelspace()
    lines = [((0.1, 0.2), (4.3, 0.2)), ((4.3, 0.2), (4.3, 3.7))]
    for a, b in lines:
        msp.add_line([v * scale for v in a], [v * scale for v in b], dxfattribs={"layer": "walls"})
    poly = [(4.3, 3.7), (0.1, 3.7), (0.1, 0.2)]
    msp.add_lwpolyline([(x * scale, y * scale) for x, y in poly], dxfattribs={"layer": "walls"})
    box = [(1.0, 1.0), (2.0, 1.0), (2.0, 1.5)]
    msp.add_polyline2d(
        [(x * scale, y * scale) for x, y in box], close=True, dxfattribs={"layer": "furniture"}
    )
    msp.add_circle((2 * scale, 2 * scale), 0.3 * scale, dxfattribs={"layer": "furniture"})
    doc.saveas(path)
    walls = [*lines, ((4.3, 3.7), (0.1, 3.7)), ((0.1, 3.7), (0.1, 0.2))]
    furniture = [((1.0, 1.0), (2.0, 1.0)), ((2.0, 1.0), (2.0, 1.5)), ((2.0, 1.5), (1.0, 1.0))]
    return walls, furniture


def _segments(world_map: LineMap) -> set[tuple[float, ...]]:
    return {(*w.start, *w.end) for w in world_map.walls}


def test_dxf_reads_back_exactly(tmp_path):
    walls, furniture = _write_dxf(tmp_path / "plan.dxf")
    got = import_dxf(tmp_path / "plan.dxf").world_map
    assert _segments(got) == {(*a, *b) for a, b in walls + furniture}
    only_walls = import_dxf(tmp_path / "plan.dxf", layers=("WALLS",)).world_map
    assert _segments(only_walls) == {(*a, *b) for a, b in walls}
    assert len(only_walls.corners) == 4


def test_dxf_units_come_from_the_header(tmp_path):
    walls, _ = _write_dxf(tmp_path / "mm.dxf", units=4, scale=1000.0)  # millimetres
    got = import_dxf(tmp_path / "mm.dxf", layers=("walls",)).world_map
    expected = np.array(sorted((*a, *b) for a, b in walls))
    assert np.array(sorted(_segments(got))) == pytest.approx(expected, abs=1e-12)


def test_dxf_unknown_layer_is_named(tmp_path):
    _write_dxf(tmp_path / "plan.dxf")
    with pytest.raises(GraphlocError, match=r"no layer 'doors'.*furniture, walls"):
        import_dxf(tmp_path / "plan.dxf", layers=("doors",))


def _cli_error(capsys, argv) -> str:
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and err.startswith("graphloc: error: ")
    return err


def test_yaml_without_an_image(tmp_path, capsys):
    (tmp_path / "map.yaml").write_text("resolution: 0.05\norigin: [0, 0, 0]\n")
    out = tmp_path / "out.toml"
    err = _cli_error(capsys, ["map", "import", str(tmp_path / "map.yaml"), "--out", str(out)])
    assert "map.yaml: image: missing" in err
    assert not out.exists()


def test_pgm_of_the_wrong_size(tmp_path, capsys):
    # The header promises 100 x 100 pixels, the file holds 50 x 100.
    (tmp_path / "map.pgm").write_bytes(b"P5\n100 100\n255\n" + bytes(5000))
    doc = {"image": "map.pgm", "resolution": 0.05, "origin": [0.0, 0.0, 0.0]}
    (tmp_path / "map.yaml").write_text(yaml.safe_dump(doc))
    out = tmp_path / "out.toml"
    err = _cli_error(capsys, ["map", "import", str(tmp_path / "map.yaml"), "--out", str(out)])
    assert "map.pgm: not a readable image" in err
    assert not out.exists()


def test_dxf_without_lines(tmp_path, capsys):
    doc = ezdxf.new()
    doc.modelspace().add_circle((0, 0), 1.0)
    doc.saveas(tmp_path / "circle.dxf")
    out = tmp_path / "out.toml"
    err = _cli_error(capsys, ["map", "import", str(tmp_path / "circle.dxf"), "--out", str(out)])
    assert "circle.dxf: no LINE, LWPOLYLINE or POLYLINE segments" in err
    assert not out.exists()


def test_not_a_dxf(tmp_path, capsys):
    (tmp_path / "plan.dxf").write_text("hello\n")
    err = _cli_error(
        capsys, ["map", "import", str(tmp_path / "plan.dxf"), "--out", str(tmp_path / "o.toml")]
    )
    assert "plan.dxf: not a readable DXF file" in err


def test_map_file_sigma_keys_are_checked(tmp_path):
    path = tmp_path / "m.toml"
    # One of the two alone states that one (a wall may state the other).
    path.write_text("sigma_rho_m = 0.01\n[[walls]]\nstart = [0.0, 0.0]\nend = [1.0, 0.0]\n")
    assert load_map_uncertainty(path) == (0.01, 0.0)
    path.write_text("sigma_rho_m = -1.0\n[[walls]]\nstart = [0.0, 0.0]\nend = [1.0, 0.0]\n")
    with pytest.raises(GraphlocError, match=r"sigma_rho_m: must be a number in \[1e-06, 100\]"):
        load_map(path)


def test_cli_import_export_show(tmp_path, capsys):
    yaml_path = tmp_path / "nav2" / "office.yaml"
    yaml_path.parent.mkdir()
    assert main(["map", "export", str(MAPS[-1]), "--yaml", str(yaml_path)]) == 0
    doc = yaml.safe_load(yaml_path.read_text())
    assert doc["image"] == "office.pgm" and doc["resolution"] == 0.05
    assert set(doc) == {
        "image", "mode", "resolution", "origin", "negate", "occupied_thresh", "free_thresh"
    }  # fmt: skip
    # A point of a wall is an occupied pixel where map_server puts it.
    truth = load_map(MAPS[-1])
    with Image.open(yaml_path.parent / "office.pgm") as img:
        pix = np.asarray(img)
    p = 0.5 * (truth.starts[0] + truth.ends[0])
    col = math.floor((p[0] - doc["origin"][0]) / 0.05)
    row = pix.shape[0] - 1 - math.floor((p[1] - doc["origin"][1]) / 0.05)
    assert pix[row, col] == 0
    out = tmp_path / "office.toml"
    assert main(["map", "import", str(yaml_path), "--out", str(out)]) == 0
    assert len(load_map(out).walls) == len(truth.walls)
    png = tmp_path / "office.png"
    assert main(["map", "show", str(out), "--png", str(png)]) == 0
    with Image.open(png) as img:
        assert img.format == "PNG" and img.width > 100
