"""Request inputs turned into planner inputs: cells from points, cost parameters.

Every route that plans takes a start and a goal (cells, or points in metres on
maps with a world frame) and the cost parameters of Problem 1; this module is
the one place that checks them against a map.
"""

from __future__ import annotations

from typing import Annotated

from fastapi import Query

from app.problems import InputError, Location, planner_inputs
from app.schemas import (
    EPSILON_DOC,
    LAMBDA1_DOC,
    LAMBDA2_DOC,
    Epsilon,
    Lambda1,
    Lambda2,
    PathFormat,
    PathShape,
    WorldPoint,
)
from app.store import MapEntry
from planner_core import CostParameters, PlanningProblem

Endpoint = tuple[int, int] | WorldPoint
"""A start or goal as the request gave it: a cell, or a point in metres."""


def frame_problem(entry: MapEntry) -> str | None:
    """Why a map has no positions in metres; None when it has them."""
    frame = entry.frame
    if frame is None:
        return (
            f"map {entry.info.id!r} ({entry.info.source_format}) has no world frame (no resolution)"
        )
    if not frame.converts_points:
        return (
            f"map {entry.info.id!r} has an origin yaw of {frame.origin[2]:g} rad and only yaw 0 "
            "is supported for coordinates in metres"
        )
    return None


def metres_problem(entry: MapEntry) -> str | None:
    """Why points in metres cannot be used on a map; None when they can."""
    problem = frame_problem(entry)
    return None if problem is None else f"{problem}; give cells as row, col"


def _world_cell(
    entry: MapEntry, name: str, point: WorldPoint, location: Location
) -> tuple[int, int]:
    """The cell holding a point in metres; 422 naming ``name`` if it has none."""
    problem = metres_problem(entry)
    if problem is not None:
        raise InputError.at(name, f"{name} is given in metres, but {problem}", location)
    assert entry.frame is not None
    cell = entry.frame.to_cell(point.x, point.y)
    if cell is None:
        x0, x1, y0, y1 = entry.frame.extent
        raise InputError.at(
            name,
            f"{name} ({point.x:g}, {point.y:g}) m is outside the map, which covers "
            f"x in [{x0:g}, {x1:g}) and y in [{y0:g}, {y1:g}) m",
            location,
        )
    return cell


def cell_of(entry: MapEntry, name: str, point: Endpoint, location: Location) -> tuple[int, int]:
    """A start or goal as a cell of the map (422 naming ``name`` when it is off the map)."""
    if isinstance(point, WorldPoint):
        return _world_cell(entry, name, point, location)
    height, width = entry.info.height, entry.info.width
    row, col = int(point[0]), int(point[1])
    if not (0 <= row < height and 0 <= col < width):
        raise InputError.at(
            name, f"{name} {(row, col)} is outside the map of {height} x {width} cells", location
        )
    return row, col


def planning_problem(
    entry: MapEntry,
    start: Endpoint,
    goal: Endpoint,
    params: CostParameters,
    location: Location,
    names: tuple[str, str] = ("start", "goal"),
) -> PlanningProblem:
    """The planning problem of a request; ``names`` are the fields start and goal came in."""
    start_cell = cell_of(entry, names[0], start, location)
    goal_cell = cell_of(entry, names[1], goal, location)
    return PlanningProblem(start=start_cell, goal=goal_cell, params=params)


def cost_parameters(
    epsilon: float, lambda1: float, lambda2: float, location: Location
) -> CostParameters:
    """Problem 1's parameters, checked by planner_core (422 naming the one at fault)."""
    with planner_inputs(location):
        return CostParameters(epsilon=epsilon, lambda1=lambda1, lambda2=lambda2)


async def cost_query(
    epsilon: Annotated[Epsilon, Query(description=EPSILON_DOC)] = 0.5,
    lambda1: Annotated[Lambda1, Query(description=LAMBDA1_DOC)] = 0.001,
    lambda2: Annotated[Lambda2, Query(description=LAMBDA2_DOC)] = 1.0,
) -> CostParameters:
    """The cost parameters of a query string (a dependency)."""
    return cost_parameters(epsilon, lambda1, lambda2, "query")


FORMAT_DOC = (
    "plan: each path a list of **Block**; nav_path: each path a nav_msgs/Path (**NavPath**: "
    "a pose at each block's centre, frame 'map'), on maps with a world frame only."
)
WAYPOINTS_DOC = (
    "Send each path as its waypoints: its ends and the blocks where it turns (the same path "
    "and cost; the blocks between two waypoints run straight from one to the other)."
)


def path_shape(entry: MapEntry, path_format: PathFormat, waypoints: bool) -> PathShape:
    """How the request wants its paths; 422 naming ``format`` for nav_path on a map without
    a world frame."""
    if path_format == "nav_path":
        problem = frame_problem(entry)
        if problem is not None:
            raise InputError.at(
                "format",
                f"nav_path needs positions in metres, but {problem}; ask for format=plan",
                "query",
            )
    return PathShape(format=path_format, waypoints=waypoints)
