r"""The as-built world: the true building, which differs from the map the estimators get.

A scenario's ``[world]`` table (:class:`WorldConfig`, all off by default) describes how:

- **Walls moved** (DESIGN §6). Each map wall's true line is the map's moved along its
  normal ``n = [cos α, sin α]`` by ``δρ ~ N(0, σρ)`` and turned about its midpoint by
  ``δα ~ N(0, σα)``. Endpoints shared by several walls then move to the intersection of
  the moved lines of two non-parallel walls among them, ``p = A⁻¹ ρ`` with
  ``A = [[cos α₁, sin α₁], [cos α₂, sin α₂]]``, so corners follow their walls and
  connected walls stay connected; joined collinear walls meet at the mean of their moved
  endpoints.
- **Missing walls**: ``round(f · n)`` map walls, drawn without replacement, are absent.
- **Clutter**: unmapped reflectors, short segments and square boxes, each placed beside a
  random stop of the path (0.5 to 1.2 m off the path, either side), kept only where it
  touches no wall or earlier object and keeps ``CLUTTER_CLEARANCE_M`` from every leg of
  the path. An object that finds no such place in ``_PLACEMENT_TRIES`` tries is left out
  (:attr:`AsBuiltWorld.n_clutter` counts those placed).

**Random stream.** ``SeedSequence(seed, spawn_key=(5,))``, beside the simulation's streams
(``graphloc.sensing.simulation``), so a seed's odometry and sonar draws stay the same. The
draws are made in a fixed order whatever the settings: the standard normals of every
wall's ``δρ`` and ``δα``, a permutation of the walls (its first ones are missing), then
the clutter.
"""

from __future__ import annotations

import dataclasses
import math

import numpy as np

from graphloc.config import PathConfig
from graphloc.config.ranges import check_in
from graphloc.errors import FieldError, shown
from graphloc.world.linemap import _JOIN_TOL_M, LineMap
from graphloc.world.motion import path_legs, plan_stops

__all__ = [
    "CLUTTER_CLEARANCE_M",
    "MAX_CLUTTER",
    "AsBuiltWorld",
    "WorldConfig",
    "as_built_world",
    "refined_line_map",
    "rejoined",
]

#: Most unmapped reflectors an as-built world may hold.
MAX_CLUTTER = 1000
#: Least distance, metres, between a clutter object and any leg of the path.
CLUTTER_CLEARANCE_M = 0.35
_PLACEMENT_TRIES = 50
_PARALLEL_DET = 1e-6  # |det A| below this: the two lines meet nowhere useful


@dataclasses.dataclass(frozen=True)
class WorldConfig:
    """How the true building differs from the map the estimators get (all off by default).

    Attributes
    ----------
    wall_sigma_rho_m
        Standard deviation of each true wall's shift along the map line's normal, metres.
        ``wall_sigma_rho_m`` in ``[0, 1]``.
    wall_sigma_alpha_deg
        Standard deviation of each true wall's turn about its midpoint, degrees.
        ``wall_sigma_alpha_deg`` in ``[0, 10]``.
    missing_walls
        Fraction of the map's walls absent from the truth (open doors, removed
        partitions). ``missing_walls`` in ``[0, 0.5]``.
    clutter
        Number of unmapped reflectors (short segments and boxes) near the path.
        ``clutter`` in ``[0, 1000]``.
    """

    wall_sigma_rho_m: float = 0.0
    wall_sigma_alpha_deg: float = 0.0
    missing_walls: float = 0.0
    clutter: int = 0

    def __post_init__(self) -> None:
        check_in("wall_sigma_rho_m", self.wall_sigma_rho_m, 0.0, 1.0)
        check_in("wall_sigma_alpha_deg", self.wall_sigma_alpha_deg, 0.0, 10.0)
        check_in("missing_walls", self.missing_walls, 0.0, 0.5)
        c = self.clutter
        if isinstance(c, bool) or not isinstance(c, int | np.integer):
            raise FieldError("clutter", f"must be an integer, got {shown(c)}")
        check_in("clutter", c, 0, MAX_CLUTTER)

    @property
    def active(self) -> bool:
        """Whether the true world differs from the map at all."""
        return bool(
            self.wall_sigma_rho_m or self.wall_sigma_alpha_deg or self.missing_walls or self.clutter
        )


@dataclasses.dataclass(frozen=True, eq=False)
class AsBuiltWorld:
    """The true world of a run and how its walls relate to the map's.

    Attributes
    ----------
    world
        The true walls: the map walls present (in map order, moved), then the clutter.
    map_wall
        ``(n_true,)`` the map wall index of each true wall, ``-1`` for clutter.
    moved
        The map with every wall moved (the missing ones included): ``moved.walls[j]`` is
        map wall ``j``'s true segment.
    missing
        Indices of the map walls absent from the truth, ascending.
    n_clutter
        Number of clutter objects placed.
    """

    world: LineMap
    map_wall: np.ndarray
    moved: LineMap
    missing: tuple[int, ...]
    n_clutter: int


def as_built_world(
    world_map: LineMap, config: WorldConfig, path: PathConfig, seed: int
) -> AsBuiltWorld:
    """Draw the true world of a run (see the module notes).

    Parameters
    ----------
    world_map
        The map the estimators get.
    config
        The scenario's ``[world]`` table.
    path
        The scenario's path (the clutter is placed beside it).
    seed
        The run's seed.

    Returns
    -------
    AsBuiltWorld
        The true walls, world frame, metres.
    """
    rng = np.random.default_rng(np.random.SeedSequence(int(seed), spawn_key=(5,)))
    n = len(world_map.walls)
    z = rng.standard_normal((n, 2))
    order = rng.permutation(n)
    d_rho = z[:, 0] * config.wall_sigma_rho_m
    d_alpha = z[:, 1] * math.radians(config.wall_sigma_alpha_deg)
    starts, ends = _moved_segments(world_map, d_rho, d_alpha)
    refl = [w.reflectivity for w in world_map.walls]
    moved = LineMap.from_segments(world_map.name, np.stack([starts, ends], 1), refl)
    missing = tuple(sorted(int(j) for j in order[: round(config.missing_walls * n)]))
    keep = np.setdiff1d(np.arange(n), missing)
    segs = [np.stack([starts[j], ends[j]]) for j in keep]
    kept = LineMap.from_segments(world_map.name, segs, [refl[j] for j in keep])
    clutter = _place_clutter(kept, path, config.clutter, rng)
    segs += [s for obj in clutter for s in obj]
    n_clutter_walls = len(segs) - len(keep)
    world = LineMap.from_segments(
        f"{world_map.name} (as built)",
        np.array(segs),
        [refl[j] for j in keep] + [None] * n_clutter_walls,
    )
    map_wall = np.concatenate([keep, -np.ones(n_clutter_walls, dtype=int)]).astype(int)
    map_wall.setflags(write=False)
    return AsBuiltWorld(world, map_wall, moved, missing, len(clutter))


def _moved_segments(
    world_map: LineMap, d_rho: np.ndarray, d_alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Every wall turned about its midpoint by ``d_alpha``, shifted by ``d_rho`` along its
    normal, and its joined endpoints moved to the joints of the moved walls."""
    s0, e0 = np.asarray(world_map.starts), np.asarray(world_map.ends)
    mid = 0.5 * (s0 + e0)
    c, s = np.cos(d_alpha)[:, None], np.sin(d_alpha)[:, None]

    def turned(p: np.ndarray) -> np.ndarray:
        v = p - mid
        return mid + np.concatenate([c * v[:, :1] - s * v[:, 1:], s * v[:, :1] + c * v[:, 1:]], 1)

    alpha = np.asarray(world_map.lines)[:, 0]
    shift = d_rho[:, None] * np.stack([np.cos(alpha), np.sin(alpha)], 1)
    starts, ends = turned(s0) + shift, turned(e0) + shift
    return rejoined(world_map, starts, ends, alpha + d_alpha)


def rejoined(
    world_map: LineMap, starts: np.ndarray, ends: np.ndarray, alpha: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Moved segments (on lines of directions ``alpha``) with the map's joined endpoints
    moved to the joints of the moved walls (see the module notes); arrays changed in place."""
    s0, e0 = np.asarray(world_map.starts), np.asarray(world_map.ends)
    rho = np.einsum("ij,ij->i", np.stack([np.cos(alpha), np.sin(alpha)], 1), starts)
    groups: dict[tuple[int, int], list[tuple[int, int]]] = {}
    for end_kind, pts in enumerate((s0, e0)):
        for j, p in enumerate(pts):
            key = (round(p[0] / _JOIN_TOL_M), round(p[1] / _JOIN_TOL_M))
            groups.setdefault(key, []).append((j, end_kind))
    for members in groups.values():
        if len(members) < 2:
            continue
        joint = _joint([j for j, _ in members], alpha, rho, starts, ends, members)
        for j, end_kind in members:
            (starts if end_kind == 0 else ends)[j] = joint
    return starts, ends


def refined_line_map(
    world_map: LineMap, lines: np.ndarray, sigmas: np.ndarray, seen: np.ndarray
) -> tuple[LineMap, np.ndarray]:
    """The map with every seen wall on its refined line (for ``refined_map.toml``).

    Each seen wall's endpoints are the map's projected onto its refined line ``[α, ρ]``,
    then joined endpoints moved to the joints of the refined walls; its ``line_sigma`` is
    ``sigmas`` (``(n, 2)`` ``[σ_α_rad, σ_ρ_m]``, the marginal σ about the wall's midpoint).
    Unseen walls stay as given (their stated σ, if any).

    Returns
    -------
    (LineMap, numpy.ndarray)
        The refined map and the ``(n,)`` seen mask to write beside it.
    """
    seen = np.asarray(seen, dtype=bool)
    alpha = np.where(seen, lines[:, 0], world_map.lines[:, 0])
    rho = np.where(seen, lines[:, 1], world_map.lines[:, 1])
    n = np.stack([np.cos(alpha), np.sin(alpha)], 1)

    def onto(p: np.ndarray) -> np.ndarray:
        return p - (np.einsum("ij,ij->i", n, p) - rho)[:, None] * n

    starts, ends = rejoined(
        world_map, onto(np.array(world_map.starts)), onto(np.array(world_map.ends)), alpha
    )
    # Unseen walls stay as given, but for an endpoint moved to a refined wall's joint.
    for moved, given_pts in ((starts, world_map.starts), (ends, world_map.ends)):
        same = ~seen & (np.hypot(*(moved - given_pts).T) < 1e-9)
        moved[same] = given_pts[same]
    given = world_map.line_sigma
    sigma = np.full((len(seen), 2), np.nan) if given is None else np.array(given, dtype=float)
    sigma[seen] = np.asarray(sigmas, dtype=float)[seen]
    out = LineMap.from_segments(
        world_map.name,
        np.stack([starts, ends], 1),
        [w.reflectivity for w in world_map.walls],
        line_sigma=None if np.isnan(sigma).all() else sigma,
    )
    return out, seen


def _joint(
    walls: list[int],
    alpha: np.ndarray,
    rho: np.ndarray,
    starts: np.ndarray,
    ends: np.ndarray,
    members: list[tuple[int, int]],
) -> np.ndarray:
    """Where walls joined at one map point meet once moved: two non-parallel walls'
    intersection, else the mean of their moved endpoints."""
    for a, i in enumerate(walls):
        for k in walls[a + 1 :]:
            A = np.array(
                [[math.cos(alpha[i]), math.sin(alpha[i])], [math.cos(alpha[k]), math.sin(alpha[k])]]
            )
            if abs(np.linalg.det(A)) > _PARALLEL_DET:
                return np.linalg.solve(A, np.array([rho[i], rho[k]]))
    return np.mean([(starts if e == 0 else ends)[j] for j, e in members], axis=0)


def _place_clutter(
    walls: LineMap, path: PathConfig, count: int, rng: np.random.Generator
) -> list[list[np.ndarray]]:
    """Up to ``count`` clutter objects (each a list of ``(2, 2)`` segments) beside the path."""
    if count == 0:
        return []
    stops = plan_stops(path.waypoints, path.step_m, path.laps)
    legs = [np.array(leg, dtype=float) for leg in path_legs(path.waypoints, path.laps)]
    placed: list[list[np.ndarray]] = []
    for _ in range(count):
        for _try in range(_PLACEMENT_TRIES):
            obj = _draw_object(stops[rng.integers(len(stops))], rng)
            if _fits(obj, walls, legs, placed):
                placed.append(obj)
                break
    return placed


def _draw_object(stop: np.ndarray, rng: np.random.Generator) -> list[np.ndarray]:
    """One segment (0.3 to 0.8 m) or square box (0.3 to 0.6 m a side) beside ``stop``."""
    side = 1.0 if rng.random() < 0.5 else -1.0
    off = rng.uniform(0.5, 1.2)
    th = float(stop[2])
    centre = stop[:2] + side * off * np.array([-math.sin(th), math.cos(th)])
    phi = rng.uniform(-math.pi, math.pi)
    u, v = np.array([math.cos(phi), math.sin(phi)]), np.array([-math.sin(phi), math.cos(phi)])
    if rng.random() < 0.5:
        half = 0.5 * rng.uniform(0.3, 0.8)
        return [np.stack([centre - half * u, centre + half * u])]
    h = 0.5 * rng.uniform(0.3, 0.6)
    corners = [centre + h * (a * u + b * v) for a, b in ((-1, -1), (1, -1), (1, 1), (-1, 1))]
    return [np.stack([corners[k], corners[(k + 1) % 4]]) for k in range(4)]


def _fits(
    obj: list[np.ndarray], walls: LineMap, legs: list[np.ndarray], placed: list[list[np.ndarray]]
) -> bool:
    """Whether ``obj`` touches no wall nor earlier object and keeps clear of the path."""
    others = [s for o in placed for s in o]
    for seg in obj:
        if walls.first_crossing(seg[0], seg[1]) >= 0:
            return False
        if any(_segment_distance(seg, leg) < CLUTTER_CLEARANCE_M for leg in legs):
            return False
        if any(_segment_distance(seg, o) < 0.05 for o in others):
            return False
    return True


def _point_segment_distance(p: np.ndarray, seg: np.ndarray) -> float:
    d = seg[1] - seg[0]
    t = float(np.clip(np.dot(p - seg[0], d) / max(float(np.dot(d, d)), 1e-300), 0.0, 1.0))
    return float(np.hypot(*(p - seg[0] - t * d)))


def _segment_distance(a: np.ndarray, b: np.ndarray) -> float:
    """Least distance between two segments ``(2, 2)``, metres (0 when they cross)."""

    def cross(u: np.ndarray, v: np.ndarray) -> float:
        return float(u[0] * v[1] - u[1] * v[0])

    da, db = a[1] - a[0], b[1] - b[0]
    den = cross(da, db)
    if abs(den) > 1e-15:
        t = cross(b[0] - a[0], db) / den
        u = cross(b[0] - a[0], da) / den
        if 0.0 <= t <= 1.0 and 0.0 <= u <= 1.0:
            return 0.0
    return min(
        _point_segment_distance(a[0], b),
        _point_segment_distance(a[1], b),
        _point_segment_distance(b[0], a),
        _point_segment_distance(b[1], a),
    )
