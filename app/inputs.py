"""Request inputs turned into planner inputs: cells from points, cost parameters.

Every route that plans takes a start and a goal (cells, or points in metres on
maps with a world frame) and the cost parameters of Problem 1; this module is
the one place that checks them against a map, the service's and the command
line's alike: a map is only its geometry here (:class:`MapGeometry`).
"""

from __future__ import annotations

from collections.abc import Iterator
from contextlib import contextmanager
from dataclasses import dataclass

from app.errors import InputError, Location
from app.schemas import PathFormat, PathShape, WorldPoint
from mapio import WorldFrame
from planner_core import CostParameters, InvalidInputError, PlanningProblem

Endpoint = tuple[int, int] | WorldPoint
"""A start or goal as the request gave it: a cell, or a point in metres."""


@dataclass(frozen=True)
class MapGeometry:
    """What a request's points are checked against: a map's size and world frame, and the id
    and format that messages name it by."""

    map_id: str
    source_format: str
    height: int
    width: int
    frame: WorldFrame | None


def frame_problem(geometry: MapGeometry) -> str | None:
    """Why a map has no positions in metres; None when it has them."""
    frame = geometry.frame
    if frame is None:
        return (
            f"map {geometry.map_id!r} ({geometry.source_format}) has no world frame (no resolution)"
        )
    if not frame.converts_points:
        return (
            f"map {geometry.map_id!r} has an origin yaw of {frame.origin[2]:g} rad and only "
            "yaw 0 is supported for coordinates in metres"
        )
    return None


def world_cell(
    geometry: MapGeometry,
    name: str,
    point: WorldPoint,
    location: Location,
    instead: str = "give cells as row, col",
) -> tuple[int, int]:
    """The ``(row, col)`` of the cell holding a point in metres (:meth:`WorldFrame.to_cell`);
    422 naming ``name`` if the map has no such cell, saying to ``instead`` on a map without
    positions in metres."""
    problem = frame_problem(geometry)
    frame = geometry.frame
    if problem is not None or frame is None:
        raise InputError.at(name, f"{name} is given in metres, but {problem}; {instead}", location)
    cell = frame.to_cell(point.x, point.y)
    if cell is None:
        x0, x1, y0, y1 = frame.extent
        raise InputError.at(
            name,
            f"{name} ({point.x:g}, {point.y:g}) m is outside the map, which covers "
            f"x in [{x0:g}, {x1:g}) and y in [{y0:g}, {y1:g}) m",
            location,
        )
    return cell


def cell_of(
    geometry: MapGeometry, name: str, point: Endpoint, location: Location
) -> tuple[int, int]:
    """A start or goal as a cell of the map (422 naming ``name`` when it is off the map)."""
    if isinstance(point, WorldPoint):
        return world_cell(geometry, name, point, location)
    height, width = geometry.height, geometry.width
    row, col = int(point[0]), int(point[1])
    if not (0 <= row < height and 0 <= col < width):
        raise InputError.at(
            name, f"{name} {(row, col)} is outside the map of {height} x {width} cells", location
        )
    return row, col


def planning_problem(
    geometry: MapGeometry,
    start: Endpoint,
    goal: Endpoint,
    params: CostParameters,
    location: Location,
    names: tuple[str, str] = ("start", "goal"),
) -> PlanningProblem:
    """The planning problem of a request; ``names`` are the fields start and goal came in."""
    start_cell = cell_of(geometry, names[0], start, location)
    goal_cell = cell_of(geometry, names[1], goal, location)
    return PlanningProblem(start=start_cell, goal=goal_cell, params=params)


@contextmanager
def planner_inputs(location: Location) -> Iterator[None]:
    """Turn planner_core's :class:`~planner_core.InvalidInputError` into :class:`InputError`.

    The error carries the input's name (``field``) and, for a grid, the first
    offending cell, which becomes the JSON pointer of a body field.
    """
    try:
        yield
    except InvalidInputError as exc:
        pointer = None
        if location == "body":
            pointer = f"/{exc.field}"
            if exc.cell is not None:
                pointer += f"/{exc.cell[0]}/{exc.cell[1]}"
        raise InputError.at(exc.field, exc.reason, location, pointer) from exc


def cost_parameters(
    epsilon: float, lambda1: float, lambda2: float, location: Location
) -> CostParameters:
    """Problem 1's parameters, checked by planner_core (422 naming the one at fault)."""
    with planner_inputs(location):
        return CostParameters(epsilon=epsilon, lambda1=lambda1, lambda2=lambda2)


def path_shape(geometry: MapGeometry, path_format: PathFormat, waypoints: bool) -> PathShape:
    """How the request wants its paths; 422 naming ``format`` for nav_path on a map without
    a world frame."""
    if path_format == "nav_path":
        problem = frame_problem(geometry)
        if problem is not None:
            raise InputError.at(
                "format",
                f"nav_path needs positions in metres, but {problem}; ask for format=plan",
                "query",
            )
    return PathShape(format=path_format, waypoints=waypoints)
