"""The arguments of ``qtree-planner plan`` and ``qtree-planner inspect``, and how each is read.

Apart from :mod:`app.cli.commands`, which runs them: building the parser, for
``--help`` or to serve, imports none of the commands' modules (the HTTP client, the
drawing, the planner processes' cost tables).
"""

from __future__ import annotations

import argparse
from collections.abc import Callable
from pathlib import Path
from typing import Any

from mapio import InvalidValueError, parse_float, parse_int
from planner_core import CostParameters

__all__ = ["FORMATS", "add_commands", "cell_argument", "number_argument", "xy_argument"]

FORMATS = {"plan": "plan", "nav-path": "nav_path"}
"""``--format`` choices and the API's names for them."""


def _numbers(text: str, parse: Callable[[str], float], shape: str) -> tuple[Any, ...]:
    """Two or three comma-separated numbers (a 2-D map's point, or a voxel map's)."""
    parts = text.split(",")
    if len(parts) not in (2, 3):
        raise argparse.ArgumentTypeError(f"expected {shape}, got {text!r}")
    try:
        return tuple(parse(part) for part in parts)
    except InvalidValueError as exc:
        raise argparse.ArgumentTypeError(f"expected {shape}: {exc.reason}") from None


def cell_argument(text: str) -> tuple[int, ...]:
    """``row,col``, or a voxel ``x,y,z``: non-negative integers."""
    return _numbers(
        text, lambda part: parse_int(part, "cell", minimum=0), "row,col (x,y,z on a voxel map)"
    )


def xy_argument(text: str) -> tuple[float, ...]:
    """``x,y``, or ``x,y,z`` on a voxel map: numbers, metres."""
    return _numbers(
        text, lambda part: parse_float(part, "point"), "x,y (x,y,z on a voxel map; metres)"
    )


def number_argument(text: str) -> float:
    """A finite decimal number (no ``inf`` or ``nan``)."""
    try:
        return parse_float(text, "value")
    except InvalidValueError as exc:
        raise argparse.ArgumentTypeError(exc.reason) from None


def _map_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("map", metavar="MAP", type=Path, help="the map file (any format)")
    parser.add_argument(
        "--yaml", type=Path, help="the ROS map_server YAML of an image MAP (its world frame)"
    )


def _endpoint(parser: argparse.ArgumentParser, name: str) -> None:
    group = parser.add_mutually_exclusive_group(required=True)
    group.add_argument(
        f"--{name}",
        type=cell_argument,
        metavar="ROW,COL",
        help=f"{name} cell (a voxel X,Y,Z on a voxel map)",
    )
    group.add_argument(
        f"--{name}-xy",
        type=xy_argument,
        metavar="X,Y",
        help=f"{name} in metres, on maps with a world frame (negative: --{name}-xy=-2,-0.5; "
        "X,Y,Z on a voxel map)",
    )


def add_commands(commands: argparse._SubParsersAction) -> None:
    """Add ``plan`` and ``inspect`` to the ``qtree-planner`` parser's commands."""
    plan = commands.add_parser(
        "plan",
        help="plan on a map file, in this process or on a service",
        description="Plan on a map file and print the last plan as JSON (the schema of "
        "POST /maps/{id}/plan) on stdout, a progress line per refinement on stderr. A 3-D "
        "voxel map (.3dmap, OctoMap .ot or .bt) takes voxels --start X,Y,Z --goal X,Y,Z, or "
        "metres --start-xy X,Y,Z on an OctoMap, and is not drawn (no --out).",
    )
    _map_arguments(plan)
    _endpoint(plan, "start")
    _endpoint(plan, "goal")
    defaults = CostParameters()
    for name, meaning in (
        ("epsilon", "occupancy above which a cell is an obstacle"),
        ("lambda1", "weight of path length"),
        ("lambda2", "weight of occupancy"),
    ):
        plan.add_argument(
            f"--{name}",
            type=number_argument,
            help=f"{meaning} (default {getattr(defaults, name):g})",
        )
    plan.add_argument(
        "--deadline",
        type=number_argument,
        metavar="SECONDS",
        help="stop with the best path so far after this long",
    )
    plan.add_argument(
        "--server", metavar="URL", help="plan on this service (the map is uploaded, then deleted)"
    )
    plan.add_argument(
        "--out", type=Path, metavar="PNG", help="draw the map, tree and path here (2-D maps)"
    )
    plan.add_argument(
        "--format",
        choices=list(FORMATS),
        default="plan",
        help="the path as blocks (plan) or as a nav_msgs/Path (nav-path; maps with a world "
        "frame only)",
    )
    plan.add_argument(
        "--waypoints", action="store_true", help="the path reduced to its ends and turns"
    )

    inspect = commands.add_parser(
        "inspect",
        help="what a map file holds and what preparing it costs",
        description="Say what was read from a map file: size, format, world frame, "
        "occupancy histogram, quadtree levels and tiles, preparation time and memory. Of a "
        "3-D voxel map (.3dmap, OctoMap .ot or .bt): its blocks and how many of its octree "
        "tiles hold more than one value.",
    )
    _map_arguments(inspect)
