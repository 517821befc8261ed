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
from mapio import VoxelFrame, WorldFrame
from planner_core import CostParameters, InvalidInputError, PlanningProblem

Endpoint = tuple[int, ...] | WorldPoint
"""A start or goal as the request gave it: a cell (``(row, col)``, a voxel ``(x, y, z)``), or
a point in metres."""


@dataclass(frozen=True)
class MapGeometry:
    """What a request's points are checked against: a map's size and world frame, and the id
    and format that messages name it by. A voxel map has a ``depth`` (its cells are voxels
    ``(x, y, z)`` of a box ``height x width x depth``) and a :class:`~mapio.VoxelFrame`."""

    map_id: str
    source_format: str
    height: int
    width: int
    frame: WorldFrame | VoxelFrame | None
    depth: int | None = None

    @property
    def shape(self) -> tuple[int, ...]:
        """Cells along each axis."""
        if self.depth is None:
            return self.height, self.width
        return self.height, self.width, self.depth


def require_grid(geometry: MapGeometry, what: str) -> None:
    """Refuse (422 naming ``map_id``) what takes 2-D grids only, on a voxel map."""
    if geometry.depth is not None:
        raise InputError.at(
            "map_id",
            f"map {geometry.map_id!r} is a 3-D voxel map ({geometry.source_format}); "
            f"{what} takes 2-D grids only so far",
            "path",
        )


def frame_problem(geometry: MapGeometry) -> str | None:
    """Why a map has no positions in metres; None when it has them."""
    frame = geometry.frame
    if frame is None:
        return (
            f"map {geometry.map_id!r} ({geometry.source_format}) has no world frame (no resolution)"
        )
    if isinstance(frame, VoxelFrame):
        return None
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
) -> tuple[int, ...]:
    """The ``(row, col)`` of the cell holding a point in metres (:meth:`WorldFrame.to_cell`),
    or the voxel ``(x, y, z)`` on a voxel map (:meth:`VoxelFrame.to_voxel`); 422 naming
    ``name`` if the map has no such cell, saying to ``instead`` on a map without positions
    in metres."""
    problem = frame_problem(geometry)
    frame = geometry.frame
    if problem is not None or frame is None:
        if geometry.depth is not None:
            instead = "give voxels as x, y, z"
        raise InputError.at(name, f"{name} is given in metres, but {problem}; {instead}", location)
    if isinstance(frame, VoxelFrame):
        return _world_voxel(frame, name, point, location)
    if point.z is not None:
        raise InputError.at(
            name, f"{name} has a z, but map {geometry.map_id!r} is 2-D; give x and y", location
        )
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


def _world_voxel(
    frame: VoxelFrame, name: str, point: WorldPoint, location: Location
) -> tuple[int, int, int]:
    """The voxel holding a point in metres on a voxel map (422 naming ``name``)."""
    if point.z is None:
        raise InputError.at(name, f"{name} needs a z on a voxel map: give x, y and z", location)
    voxel = frame.to_voxel(point.x, point.y, point.z)
    if voxel is None:
        x0, x1, y0, y1, z0, z1 = frame.extent
        raise InputError.at(
            name,
            f"{name} ({point.x:g}, {point.y:g}, {point.z:g}) m is outside the map, which covers "
            f"x in [{x0:g}, {x1:g}), y in [{y0:g}, {y1:g}) and z in [{z0:g}, {z1:g}) m",
            location,
        )
    return voxel


def cell_of(
    geometry: MapGeometry, name: str, point: Endpoint, location: Location
) -> tuple[int, ...]:
    """A start or goal as a cell of the map (422 naming ``name`` when it is off the map)."""
    if isinstance(point, WorldPoint):
        return world_cell(geometry, name, point, location)
    shape = geometry.shape
    if len(point) != len(shape):
        axes = "row, col" if geometry.depth is None else "x, y, z"
        raise InputError.at(
            name,
            f"{name} has {len(point)} numbers, but map {geometry.map_id!r} is "
            f"{len(shape)}-D: give {axes}",
            location,
        )
    cell = tuple(int(n) for n in point)
    if not all(0 <= n < size for n, size in zip(cell, shape, strict=True)):
        unit = "cells" if geometry.depth is None else "voxels"
        raise InputError.at(
            name,
            f"{name} {cell} is outside the map of {' x '.join(map(str, shape))} {unit}",
            location,
        )
    return cell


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
