"""The data subcommands: run logs from ROS bags, bags from run folders, maps in and out.

- ``graphloc import-bag BAG --out LOG``: :func:`graphloc.sensing.bag_import.import_bag`;
- ``graphloc export-bag RUN --out BAG``: :func:`graphloc.outputs.bag_export.export_run_folder`;
- ``graphloc map import|show|export``: :func:`graphloc.world.map_import.import_map`,
  :func:`graphloc.outputs.map_render.draw_map_png`,
  :func:`graphloc.outputs.map_render.rasterize_map`;
- the sources of ``graphloc calibrate``: simulated runs of a scenario, or run logs with
  truth (:func:`calibration_of_arguments`).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from graphloc.cli.arguments import Parser, finite_float, non_negative_float, positive_float
from graphloc.errors import GraphlocError

__all__ = ["DATA_COMMANDS"]

EXIT_OK = 0


def _cmd_map_import(args: argparse.Namespace) -> int:
    from graphloc.atomic import ensure_writable_dir, write_text
    from graphloc.world.map_import import import_map
    from graphloc.world.map_io import load_map

    if args.out.is_dir():
        raise GraphlocError("the output path is a folder, not a file", path=args.out, field="--out")
    ensure_writable_dir(args.out.parent if str(args.out.parent) else Path("."), field="--out")
    imported = import_map(
        args.file,
        layers=tuple(args.layer) if args.layer else None,
        units=args.units,
        min_wall_m=args.min_wall,
        name=args.name,
    )
    write_text(args.out, imported.to_toml())
    load_map(args.out)  # what was written reads back as a map
    m = imported.world_map
    sigma = (
        f", sigma_rho_m {imported.sigma_rho_m:g}, sigma_alpha_deg {imported.sigma_alpha_deg:.3g}"
        if imported.sigma_rho_m > 0
        else ""
    )
    print(f"{args.out}: {len(m.walls)} walls, {len(m.corners)} corners{sigma}")
    for line in imported.skipped:
        print(f"skipped: {line}")
    return EXIT_OK


def _cmd_map_show(args: argparse.Namespace) -> int:
    from graphloc.atomic import ensure_writable_dir
    from graphloc.outputs.map_render import draw_map_png
    from graphloc.world.map_io import load_map

    world_map = load_map(args.map)
    ensure_writable_dir(args.png.parent if str(args.png.parent) else Path("."), field="--png")
    print(draw_map_png(world_map, args.png))
    return EXIT_OK


def _cmd_map_export(args: argparse.Namespace) -> int:
    from graphloc.atomic import ensure_writable_dir
    from graphloc.outputs.map_render import rasterize_map
    from graphloc.world.map_io import load_map

    world_map = load_map(args.map)
    ensure_writable_dir(args.yaml.parent if str(args.yaml.parent) else Path("."), field="--yaml")
    grid = rasterize_map(world_map, args.resolution, args.margin)
    yaml_path, image_path = grid.write(args.yaml)
    rows, cols = grid.image.shape
    print(f"{yaml_path}, {image_path}: {cols} x {rows} cells of {grid.resolution_m:g} m")
    return EXIT_OK


def _add_map(sub: Any) -> None:
    map_ = sub.add_parser("map", help="import, draw or export a map")
    msub = map_.add_subparsers(dest="map_command", metavar="ACTION", parser_class=Parser)
    msub.required = True
    imp = msub.add_parser("import", help="a map_server map.yaml or a DXF drawing to a map file")
    imp.add_argument("file", type=Path, metavar="FILE", help="map.yaml (with its image) or .dxf")
    imp.add_argument("--out", type=Path, required=True, metavar="MAP.toml", help="map file")
    imp.add_argument(
        "--layer", action="append", metavar="NAME", help="DXF layer to read (repeatable)"
    )
    imp.add_argument("--units", metavar="U", help="DXF units: m, cm, mm, in or ft")
    imp.add_argument(
        "--min-wall",
        type=positive_float,
        metavar="M",
        help="grid: shortest wall kept, metres (default max(0.1, 4 cells))",
    )
    imp.add_argument("--name", metavar="NAME", help="the map's name (default: the file's stem)")
    imp.set_defaults(handler=_cmd_map_import)
    show = msub.add_parser("show", help="draw a map to a PNG for checking")
    show.add_argument("map", type=Path, metavar="MAP", help="map TOML file")
    show.add_argument("--png", type=Path, required=True, metavar="FILE", help="picture to write")
    show.set_defaults(handler=_cmd_map_show)
    exp = msub.add_parser("export", help="rasterize a map for Nav2 (map.yaml + PGM)")
    exp.add_argument("map", type=Path, metavar="MAP", help="map TOML file")
    exp.add_argument("--yaml", type=Path, required=True, metavar="FILE", help="map.yaml to write")
    exp.add_argument(
        "--resolution",
        type=positive_float,
        default=0.05,
        metavar="M",
        help="cell side, metres (default 0.05)",
    )
    exp.add_argument(
        "--margin",
        type=non_negative_float,
        default=0.5,
        metavar="M",
        help="free border around the walls, metres (default 0.5)",
    )
    exp.set_defaults(handler=_cmd_map_export)


def _cmd_import_bag(args: argparse.Namespace) -> int:
    from graphloc.atomic import ensure_writable_dir
    from graphloc.sensing.bag_import import BagTopics, import_bag

    if len(args.wheel_joints) != 2:
        raise GraphlocError("give two joint names, LEFT,RIGHT", field="--wheel-joints")
    topics = BagTopics(
        scan=args.scan_topic,
        odom=args.odom_topic,
        truth=args.truth_topic,
        bearing=args.bearing_topic,
        bearing_joint=args.bearing_joint,
        wheel_joints=(args.wheel_joints[0], args.wheel_joints[1]),
        wheel_radius_m=args.wheel_radius,
        wheelbase_m=args.wheelbase,
    )
    out = ensure_writable_dir(args.out, field="--out")
    log = import_bag(args.bag, topics, map_file=args.map, initial_pose=args.initial_pose)
    files = log.write(out)
    if not args.quiet:
        print(f"wrote {out}/: {', '.join(sorted(files))} ({len(log.pings):,} pings)")
    return EXIT_OK


def _cmd_export_bag(args: argparse.Namespace) -> int:
    from graphloc.outputs.bag_export import export_run_folder

    out = export_run_folder(args.run, args.out, ros=args.ros)
    if not args.quiet:
        print(f"wrote {out}")
    return EXIT_OK


def _add_import_bag(sub: Any) -> None:
    from graphloc.sensing.bag_import import DEFAULT_TRUTH_TOPIC, BagTopics

    d = BagTopics()
    imp = sub.add_parser("import-bag", help="read a ROS 1 or ROS 2 bag into a run log")
    imp.add_argument("bag", type=Path, metavar="BAG", help="a ROS 1 .bag file or ROS 2 bag folder")
    imp.add_argument("--out", type=Path, required=True, metavar="LOG", help="the log folder")
    imp.add_argument(
        "--scan-topic",
        default=d.scan,
        metavar="TOPIC",
        help=f"LaserScan or Range topic (default {d.scan})",
    )
    imp.add_argument(
        "--odom-topic",
        default=d.odom,
        metavar="TOPIC",
        help=f"Odometry or wheel JointState topic (default {d.odom})",
    )
    imp.add_argument(
        "--truth-topic",
        metavar="TOPIC",
        help=f"PoseStamped ground truth (default {DEFAULT_TRUTH_TOPIC}, if the bag has it)",
    )
    imp.add_argument(
        "--bearing-topic",
        default=d.bearing,
        metavar="TOPIC",
        help=f"JointState with the transducer's bearing, for Range pings (default {d.bearing})",
    )
    imp.add_argument(
        "--bearing-joint",
        default=d.bearing_joint,
        metavar="NAME",
        help=f"the transducer's joint (default {d.bearing_joint})",
    )
    imp.add_argument(
        "--wheel-joints",
        type=lambda t: t.split(","),
        default=list(d.wheel_joints),
        metavar="LEFT,RIGHT",
        help=f"wheel joints, for JointState odometry (default {','.join(d.wheel_joints)})",
    )
    imp.add_argument(
        "--wheel-radius",
        type=positive_float,
        default=d.wheel_radius_m,
        metavar="M",
        help=f"wheel radius, metres (default {d.wheel_radius_m})",
    )
    imp.add_argument(
        "--wheelbase",
        type=positive_float,
        default=d.wheelbase_m,
        metavar="M",
        help=f"distance between the wheels, metres (default {d.wheelbase_m})",
    )
    imp.add_argument("--map", type=Path, metavar="MAP", help="the map, copied into the log")
    imp.add_argument(
        "--initial-pose",
        type=finite_float,
        nargs=3,
        metavar=("X", "Y", "THETA"),
        help="start pose, metres and radians (default: the first true, else odometry, pose)",
    )
    imp.add_argument("--quiet", "-q", action="store_true", help="no file list")
    imp.set_defaults(handler=_cmd_import_bag)


def _add_export_bag(sub: Any) -> None:
    exp = sub.add_parser("export-bag", help="a run folder's estimates as a ROS bag")
    exp.add_argument("run", type=Path, metavar="RUN", help="a run folder (graphloc run --out)")
    exp.add_argument("--out", type=Path, required=True, metavar="BAG", help="the bag to write")
    exp.add_argument(
        "--ros", type=int, choices=(1, 2), default=2, help="ROS 1 .bag or ROS 2 folder (default 2)"
    )
    exp.add_argument("--quiet", "-q", action="store_true", help="no file name")
    exp.set_defaults(handler=_cmd_export_bag)


#: The subcommands' parser builders, in the order ``graphloc --help`` lists them.
def calibration_of_arguments(args: argparse.Namespace) -> tuple[Any, Any]:
    """``graphloc calibrate``: the calibration the arguments ask for (simulated runs of a
    SCENARIO, or ``--log`` folders), and the scenario simulated (``None``: logs)."""
    from graphloc.runner import resolve_scenario
    from graphloc.sensing.calibration import calibrate
    from graphloc.sensing.log_calibration import calibrate_logs

    if args.log:
        if args.scenario is not None:
            raise GraphlocError("give a SCENARIO or --log LOG, not both", field="--log")
        for option, value in (("--trials", args.trials), ("--seed", args.seed)):
            if value is not None:
                raise GraphlocError("goes with a SCENARIO, not with --log", field=option)
        return calibrate_logs(args.log, args.map), None
    if args.map is not None:
        raise GraphlocError("--map goes with --log (a scenario names its own map)", field="--map")
    scenario = resolve_scenario(args.scenario)
    trials = 10 if args.trials is None else args.trials
    return calibrate(scenario, trials, args.seed), scenario


DATA_COMMANDS: tuple[Callable[[Any], None], ...] = (_add_import_bag, _add_export_bag, _add_map)
