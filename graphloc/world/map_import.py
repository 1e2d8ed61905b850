"""Line maps from what users have: ROS ``map_server`` occupancy grids and DXF floor plans.

**Occupancy grids** (``map.yaml``, ROS 1 ``map_server`` and ROS 2 Nav2 alike). The YAML
names the ``image`` (PGM, PNG or any 8-bit format Pillow reads, relative to the YAML), its
``resolution`` (metres per cell), ``origin`` ``[x_m, y_m, yaw_rad]`` (the world pose of the
image's lower-left pixel), ``negate`` and ``occupied_thresh``; other keys are ignored. A
pixel of value ``v`` (the mean of its colour channels) has occupancy
``p = (255 − v) / 255`` (``v / 255`` with ``negate``), and is occupied when
``p > occupied_thresh``; unknown and free cells are alike here, as only walls matter. The
occupied cells' outlines become walls (:mod:`graphloc.world.grid_vectorize`: outlines,
straight pieces, collinear pieces merged, short ones dropped, corners restored).

A grid knows its walls only to its resolution ``res``: the map written carries
``sigma_rho_m = res / 2`` (a wall may lie anywhere across its cell) and
``sigma_alpha_deg``, the angle that ``√2 σρ`` subtends over the median wall length (the
two ends' errors, independent), as top-level keys of the map file.

**DXF floor plans** (through ``ezdxf``). ``LINE`` entities, and the straight segments of
``LWPOLYLINE`` and 2-D/3-D ``POLYLINE`` entities (closed ones include their closing
segment; arc segments, with a bulge, are skipped and counted) of the model space, on the
chosen layers (default: all), become walls, z dropped. Lengths are scaled to metres from
the header's ``$INSUNITS`` (unitless drawings are read as metres unless ``units`` says
otherwise). Zero-length and repeated segments are dropped. A DXF map is exact: no σ.

:func:`import_map` dispatches on the file's suffix and returns an :class:`ImportedMap`;
:meth:`ImportedMap.to_toml` is the map file (:mod:`graphloc.world.map_io`'s format).
"""

from __future__ import annotations

import itertools
import math
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

import numpy as np

from graphloc.errors import GraphlocError
from graphloc.world.grid_vectorize import VectorizeSettings, vectorize_grid
from graphloc.world.linemap import LineMap
from graphloc.world.map_io import map_to_toml

__all__ = [
    "DXF_UNITS",
    "ImportedMap",
    "import_dxf",
    "import_grid",
    "import_map",
    "read_grid",
]

#: Length units a DXF drawing may be read in, metres per unit.
DXF_UNITS: dict[str, float] = {
    "m": 1.0,
    "cm": 0.01,
    "mm": 0.001,
    "in": 0.0254,
    "ft": 0.3048,
}
_MAX_GRID_CELLS = 400_000_000


@dataclass(frozen=True)
class ImportedMap:
    """A map imported from another format.

    Attributes
    ----------
    world_map
        The walls, world frame, metres.
    source
        The file it came from.
    kind
        ``"grid"`` or ``"dxf"``.
    sigma_rho_m, sigma_alpha_deg
        How well the source knows the walls (0 and 0: exactly).
    resolution_m
        The grid's cell size, metres (``None`` for a DXF).
    skipped
        What was left out and why, one line each (for the user).
    """

    world_map: LineMap
    source: Path
    kind: Literal["grid", "dxf"]
    sigma_rho_m: float = 0.0
    sigma_alpha_deg: float = 0.0
    resolution_m: float | None = None
    skipped: tuple[str, ...] = field(default=())

    def to_toml(self) -> str:
        """The map file: a comment naming the source, the σ keys if any, the walls."""
        what = f"occupancy grid, {self.resolution_m} m cells" if self.kind == "grid" else "DXF"
        body = map_to_toml(self.world_map).splitlines()
        head = [f"# Imported from {self.source.name} ({what}).", body[0]]
        if self.sigma_rho_m > 0.0:
            head += [
                f"sigma_rho_m = {self.sigma_rho_m!r}",
                f"sigma_alpha_deg = {self.sigma_alpha_deg!r}",
            ]
        return "\n".join([*head, *body[1:]]) + "\n"


# ------------------------------------------------------------------------ occupancy grids
@dataclass(frozen=True)
class _GridYaml:
    image: Path
    resolution_m: float
    origin: tuple[float, float, float]
    negate: bool
    occupied_thresh: float


def _yaml_number(doc: dict[str, Any], key: str, path: Path, default: float | None) -> float:
    value = doc.get(key, default)
    if value is None:
        raise GraphlocError("missing", path=path, field=key)
    if isinstance(value, bool) or not isinstance(value, int | float) or not math.isfinite(value):
        raise GraphlocError(f"must be a finite number, got {value!r}", path=path, field=key)
    return float(value)


def _read_grid_yaml(path: Path) -> _GridYaml:
    import yaml

    try:
        doc = yaml.safe_load(path.read_text(encoding="utf-8"))
    except FileNotFoundError:
        raise GraphlocError("file not found", path=path) from None
    except OSError as err:
        raise GraphlocError(f"cannot read file ({err.strerror})", path=path) from None
    except UnicodeDecodeError as err:
        raise GraphlocError(f"not UTF-8 text ({err.reason})", path=path) from None
    except yaml.YAMLError as err:
        raise GraphlocError(f"invalid YAML: {' '.join(str(err).split())}", path=path) from None
    if not isinstance(doc, dict):
        raise GraphlocError("must be a YAML mapping (image, resolution, origin...)", path=path)
    image = doc.get("image")
    if image is None:
        raise GraphlocError("missing (the occupancy image file)", path=path, field="image")
    if not isinstance(image, str) or not image.strip():
        raise GraphlocError(f"must be a file name, got {image!r}", path=path, field="image")
    resolution = _yaml_number(doc, "resolution", path, None)
    if not resolution > 0:
        raise GraphlocError(f"must be > 0, got {resolution}", path=path, field="resolution")
    origin = doc.get("origin")
    if not isinstance(origin, list) or len(origin) != 3:
        raise GraphlocError(
            f"must be [x, y, yaw] (metres, radians), got {origin!r}", path=path, field="origin"
        )
    xyz = tuple(_yaml_number({"origin": v}, "origin", path, None) for v in origin)
    negate = doc.get("negate", 0)
    if negate not in (0, 1):  # True and False compare equal to 1 and 0
        raise GraphlocError(f"must be 0 or 1, got {negate!r}", path=path, field="negate")
    occ = _yaml_number(doc, "occupied_thresh", path, 0.65)
    if not 0.0 <= occ < 1.0:
        raise GraphlocError(f"must lie in [0, 1), got {occ}", path=path, field="occupied_thresh")
    img = Path(image)
    return _GridYaml(
        image=img if img.is_absolute() else path.parent / img,
        resolution_m=resolution,
        origin=(xyz[0], xyz[1], xyz[2]),
        negate=bool(negate),
        occupied_thresh=occ,
    )


def _read_image(path: Path) -> np.ndarray:
    """The image's grey values, ``(rows, cols)`` float in [0, 255], row 0 at the top."""
    from PIL import Image

    try:
        with Image.open(path) as img:
            if img.width * img.height > _MAX_GRID_CELLS:
                raise GraphlocError(
                    f"{img.width} x {img.height} pixels is more than {_MAX_GRID_CELLS:,}",
                    path=path,
                )
            if img.mode not in ("1", "L", "LA", "P", "RGB", "RGBA"):
                raise GraphlocError(
                    f"{img.mode} images are not supported (use 8-bit grey or colour)", path=path
                )
            img.load()
            if img.mode in ("1", "P"):
                img = img.convert("L")
            arr = np.asarray(img, dtype=float)
    except FileNotFoundError:
        raise GraphlocError("image file not found", path=path, field="image") from None
    except (OSError, ValueError, SyntaxError, Image.DecompressionBombError) as err:
        # Pillow reports a short or inconsistent file (wrong size in the header) this way.
        raise GraphlocError(
            f"not a readable image ({' '.join(str(err).split())})", path=path
        ) from None
    if arr.ndim == 3:
        arr = arr[:, :, : 3 if arr.shape[2] >= 3 else 1].mean(axis=2)
    if arr.size == 0:
        raise GraphlocError("the image has no pixels", path=path)
    return arr


def read_grid(yaml_path: str | Path) -> tuple[np.ndarray, float, tuple[float, float, float]]:
    """Read a ``map_server`` map: occupied cells, resolution and origin.

    Returns
    -------
    occupied : numpy.ndarray
        ``(rows, cols)`` bool, row 0 at the *bottom* (the origin's row).
    resolution_m : float
        Cell side, metres.
    origin_world : tuple of float
        ``(x_m, y_m, yaw_rad)`` of the lower-left corner of the bottom-left cell.

    Raises
    ------
    GraphlocError
        Naming the file and key: a missing or unreadable YAML or image, a missing
        ``image``, ``resolution`` or ``origin``, a value out of range, an image that is not
        what its header says.
    """
    path = Path(yaml_path)
    spec = _read_grid_yaml(path)
    grey = _read_image(spec.image)
    occupancy = grey / 255.0 if spec.negate else (255.0 - grey) / 255.0
    occupied = (occupancy > spec.occupied_thresh)[::-1]
    return np.ascontiguousarray(occupied), spec.resolution_m, spec.origin


def import_grid(
    yaml_path: str | Path, *, min_wall_m: float | None = None, name: str | None = None
) -> ImportedMap:
    """Import a ``map_server`` occupancy grid as a line map (see the module notes).

    Parameters
    ----------
    yaml_path
        The ``map.yaml``.
    min_wall_m
        Shortest wall kept, metres; default ``max(0.1, 4 · resolution)``.
    name
        The map's name; default the YAML's stem.

    Raises
    ------
    GraphlocError
        As :func:`read_grid`, and when no wall is found.
    """
    path = Path(yaml_path)
    occupied, res, origin = read_grid(path)
    min_wall = max(0.1, 4.0 * res) if min_wall_m is None else float(min_wall_m)
    seg = vectorize_grid(occupied, res, origin, VectorizeSettings(min_wall_m=min_wall))
    if len(seg) == 0:
        raise GraphlocError(
            f"no wall of {min_wall:g} m or more among the occupied cells", path=path
        )
    world_map = LineMap.from_segments(name or path.stem, seg)
    lengths = np.hypot(*(seg[:, 1] - seg[:, 0]).T)
    sigma_rho = 0.5 * res
    sigma_alpha = math.degrees(math.sqrt(2.0) * sigma_rho / float(np.median(lengths)))
    return ImportedMap(world_map, path, "grid", sigma_rho, sigma_alpha, res)


# ------------------------------------------------------------------------------------ DXF
def _dxf_units(doc: Any, units: str | None, path: Path) -> float:
    """Metres per drawing unit: ``units`` if given, else the header's ``$INSUNITS``."""
    import ezdxf.units

    if units is not None:
        if units not in DXF_UNITS:
            raise GraphlocError(
                f"must be one of {', '.join(DXF_UNITS)}, got {units!r}", field="units"
            )
        return DXF_UNITS[units]
    code = int(doc.header.get("$INSUNITS", 0))
    if code == 0:
        return 1.0
    try:
        return float(ezdxf.units.conversion_factor(code, ezdxf.units.M))
    except (KeyError, ValueError, ZeroDivisionError):
        raise GraphlocError(
            f"unknown drawing units (code {code}); give the units explicitly",
            path=path,
            field="$INSUNITS",
        ) from None


def _polyline_segments(points: list[tuple[float, float, float]], closed: bool) -> tuple[list, int]:
    """Straight segments of a polyline ``(x, y, bulge)``; and how many arcs were skipped."""
    pts = list(points) + ([points[0]] if closed and len(points) > 2 else [])
    out, arcs = [], 0
    for (x0, y0, bulge), (x1, y1, _) in itertools.pairwise(pts):
        if abs(bulge) > 1e-12:
            arcs += 1
        else:
            out.append(((x0, y0), (x1, y1)))
    return out, arcs


def _entity_segments(e: Any) -> tuple[list, int]:
    kind = e.dxftype()
    if kind == "LINE":
        s, t = e.dxf.start, e.dxf.end
        return [((s.x, s.y), (t.x, t.y))], 0
    if kind == "LWPOLYLINE":
        ocs = e.ocs()
        pts = []
        for x, y, b in e.get_points("xyb"):
            w = ocs.to_wcs((x, y, e.dxf.elevation))
            pts.append((w.x, w.y, b))
        return _polyline_segments(pts, e.closed)
    if kind == "POLYLINE" and (e.is_2d_polyline or e.is_3d_polyline):
        verts = list(e.points_in_wcs()) if e.is_2d_polyline else list(e.points())
        bulges = [float(v.dxf.get("bulge", 0.0)) for v in e.vertices]
        pts = [(v.x, v.y, b) for v, b in zip(verts, bulges, strict=True)]
        return _polyline_segments(pts, e.is_closed)
    return [], 0


def import_dxf(
    dxf_path: str | Path,
    *,
    layers: tuple[str, ...] | None = None,
    units: str | None = None,
    name: str | None = None,
) -> ImportedMap:
    """Import a DXF floor plan's lines as a map (see the module notes).

    Parameters
    ----------
    dxf_path
        The drawing.
    layers
        Layers to read (case-insensitive, as in DXF); default all.
    units
        Drawing units (a key of :data:`DXF_UNITS`), overriding the header's.
    name
        The map's name; default the file's stem.

    Raises
    ------
    GraphlocError
        Naming the file: missing, not a DXF, a layer it does not hold, unknown units, no
        line on the chosen layers.
    """
    import ezdxf

    path = Path(dxf_path)
    try:
        doc = ezdxf.readfile(path)
    except FileNotFoundError:
        raise GraphlocError("file not found", path=path) from None
    except (OSError, ezdxf.DXFError, UnicodeDecodeError, ValueError) as err:
        raise GraphlocError(
            f"not a readable DXF file ({' '.join(str(err).split())})", path=path
        ) from None
    scale = _dxf_units(doc, units, path)
    wanted = None
    if layers:
        known = {layer.dxf.name.lower(): layer.dxf.name for layer in doc.layers}
        for layer in layers:
            if layer.lower() not in known:
                names = ", ".join(sorted(known.values()))
                raise GraphlocError(
                    f"no layer {layer!r} in the drawing (layers: {names})",
                    path=path,
                    field="layer",
                )
        wanted = {layer.lower() for layer in layers}
    segments, arcs = [], 0
    for e in doc.modelspace().query("LINE LWPOLYLINE POLYLINE"):
        if wanted is not None and e.dxf.layer.lower() not in wanted:
            continue
        seg, n_arcs = _entity_segments(e)
        segments += seg
        arcs += n_arcs
    kept = _distinct_segments(segments, scale)
    if not kept:
        where = f" on layers {', '.join(layers)}" if layers else ""
        raise GraphlocError(f"no LINE, LWPOLYLINE or POLYLINE segments{where}", path=path)
    skipped = (f"{arcs} arc segment(s) of polylines",) if arcs else ()
    world_map = LineMap.from_segments(name or path.stem, kept)
    return ImportedMap(world_map, path, "dxf", skipped=skipped)


def _distinct_segments(segments: list, scale: float) -> list:
    """Segments in metres, without zero-length ones or repeats (in either direction)."""
    kept, seen = [], set()
    for (x0, y0), (x1, y1) in segments:
        a = (float(x0) * scale, float(y0) * scale)
        b = (float(x1) * scale, float(y1) * scale)
        if math.hypot(b[0] - a[0], b[1] - a[1]) < 1e-6:
            continue
        ka, kb = tuple(round(v, 7) for v in a), tuple(round(v, 7) for v in b)
        key = ka + kb if ka <= kb else kb + ka
        if key in seen:
            continue
        seen.add(key)
        kept.append((a, b))
    return kept


def import_map(
    path: str | Path,
    *,
    layers: tuple[str, ...] | None = None,
    units: str | None = None,
    min_wall_m: float | None = None,
    name: str | None = None,
) -> ImportedMap:
    """Import a map from a ``map.yaml`` (occupancy grid) or a ``.dxf`` floor plan.

    Raises
    ------
    GraphlocError
        On a suffix that is neither, options that do not apply to the format, and
        whatever :func:`import_grid` or :func:`import_dxf` refuses.
    """
    path = Path(path)
    suffix = path.suffix.lower()
    if suffix in (".yaml", ".yml"):
        if layers or units:
            raise GraphlocError(
                "layers and units apply to DXF drawings, not to an occupancy grid", path=path
            )
        return import_grid(path, min_wall_m=min_wall_m, name=name)
    if suffix == ".dxf":
        if min_wall_m is not None:
            raise GraphlocError(
                "the shortest wall applies to occupancy grids, not to a DXF", path=path
            )
        return import_dxf(path, layers=layers, units=units, name=name)
    raise GraphlocError(
        "unknown map format (give a map_server map.yaml or a .dxf drawing)", path=path
    )
