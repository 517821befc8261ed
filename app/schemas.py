"""The API contract: request and response bodies, each with an OpenAPI example.

Coordinates are ``[row, col]`` of the stored grid, row 0 first (the top row of
the picture for map files). A block ``{"row", "col", "size"}`` is a quadtree
node: the square of side ``size`` whose top-left cell is ``(row, col)``; only
its cells inside the map are real (the grid is padded to a power-of-two square).

Maps read from files with a world frame (ROS map_server, OccupancyGrid JSON)
keep their ``resolution`` and ``origin``; on them start and goal (and a patch's
``bottom_left``) may be given in metres (``{"x": .., "y": ..}``) and path blocks
carry their centre ``x``, ``y`` in the map frame of ROS map_server: the origin
is the lower-left corner of the bottom-left cell, x grows with col, y grows upward.
"""

from __future__ import annotations

from datetime import datetime
from typing import Annotated, Any, Literal

import numpy as np
from annotated_types import Ge, Gt, Le
from pydantic import (
    AfterValidator,
    AllowInfNan,
    BaseModel,
    BeforeValidator,
    ConfigDict,
    Discriminator,
    Field,
    PlainValidator,
    Tag,
    WithJsonSchema,
)
from pydantic_core import PydanticCustomError

from mapio import DEFAULT_UNKNOWN, InvalidValueError, parse_float

EXAMPLE_START = (4, 4)
EXAMPLE_GOAL = (123, 123)

COST_DIGITS = 12
"""Significant digits of a cost in a response. Costs are summed exactly in
binary quanta (:func:`planner_core.costs.cost_quantum`), so the digits past the
12th are the quanta's binary expansion, not information."""

METRE_DECIMALS = 9
"""Decimal places of a coordinate in metres (a nanometre): enough for any
map's resolution, and no ``-1.9749999999999996`` for -1.975."""


def clean_cost(value: float) -> float:
    """A cost rounded to :data:`COST_DIGITS` significant digits."""
    return float(f"{value:.{COST_DIGITS}g}")


def clean_metres(value: float) -> float:
    """A coordinate in metres rounded to :data:`METRE_DECIMALS` decimal places."""
    return round(value, METRE_DECIMALS)


Cost = Annotated[float, AfterValidator(clean_cost)]
Metres = Annotated[float, AfterValidator(clean_metres)]


def _number(value: Any) -> Any:
    """A number as the API reads it: a JSON number, or decimal text (a query, a form field).

    Booleans are not numbers, and text goes through :func:`mapio.parse_float`
    (no ``inf``, ``nan`` or non-ASCII digits), like every number of a map file.
    """
    if isinstance(value, bool):
        raise PydanticCustomError("number_type", "must be a number, not a boolean")
    if isinstance(value, str):
        try:
            return parse_float(value, "value", what="the value")
        except InvalidValueError as exc:
            raise PydanticCustomError("number_parsing", exc.reason) from None
    return value


def _finite_number(*constraints: Any) -> Any:
    """The type of a finite number in a request (JSON body, query or form) with constraints.

    The constraints come before the validator, so the JSON Schema carries them
    as ``minimum`` / ``maximum`` (clients and fuzzers read them).
    """
    return Annotated[(float, AllowInfNan(False), *constraints, BeforeValidator(_number))]


Number = _finite_number()
Probability = _finite_number(Ge(0.0), Le(1.0))
Epsilon = Probability
Lambda1 = _finite_number(Gt(0.0), Le(1.0))
Lambda2 = Probability
Beta = _finite_number(Gt(0.0))
Seconds = _finite_number(Gt(0.0))


class Health(BaseModel):
    """Liveness answer of the service."""

    status: Literal["ok"] = Field(
        description="Always 'ok' while the service runs.", examples=["ok"]
    )


class Ready(BaseModel):
    """Readiness answer of the service."""

    status: Literal["ready"] = Field(
        description="'ready' once the demo map is loaded and the kernels are compiled.",
        examples=["ready"],
    )


# --------------------------------------------------------------------------- maps


MAX_NAME_CHARS = 200
"""The longest name a map may have."""


def _grid_error(kind: str, message: str, row: int | None = None, col: int | None = None):
    """A validation error on the grid; ``row``/``col`` go to its context for the pointer."""
    ctx = {key: value for key, value in (("row", row), ("col", col)) if value is not None}
    return PydanticCustomError(kind, message, ctx)


def _json_kind(value: Any) -> str:
    if value is None:
        return "null"
    if isinstance(value, bool):
        return "a boolean"
    if isinstance(value, str):
        return "a string"
    if isinstance(value, list):
        return "a list"
    if isinstance(value, dict):
        return "an object"
    return type(value).__name__


def parse_patch_rows(value: Any) -> np.ndarray:
    """:func:`parse_grid` for a patch's rows, where ``null`` keeps a cell as it is (NaN in
    the array); at least one cell must be a number."""
    rows = parse_grid(value, keep=True)
    if np.isnan(rows).all():
        raise _grid_error("grid_value", "every value is null: the patch would change nothing")
    return rows


def parse_grid(value: Any, *, keep: bool = False) -> np.ndarray:
    """Validate an occupancy grid given as JSON rows; return it as a float64 array.

    Checks, in order: a non-empty list of non-empty lists, equal row lengths,
    JSON numbers only (no strings, booleans or nulls; with ``keep``, nulls
    become NaN), and values in [0, 1]. Each error names the first offending row
    (and column), and carries them in its context as ``row`` and ``col``. (The
    cell limit is the upload's: it counts the body's commas before parsing,
    then the grid's cells.)
    """
    if not isinstance(value, list) or not value:
        raise _grid_error("grid_empty", "the grid must be a non-empty list of rows")
    for r, row in enumerate(value):
        if not isinstance(row, list) or not row:
            raise _grid_error("grid_row", f"row {r} must be a non-empty list of numbers", r)
    width = len(value[0])
    for r, row in enumerate(value):
        if len(row) != width:
            raise _grid_error(
                "grid_ragged",
                f"row {r} has {len(row)} values but row 0 has {width}: rows must have equal length",
                r,
            )
        allowed = (float, int, type(None)) if keep else (float, int)
        if not set(map(type, row)) <= set(allowed):
            c = next(i for i, v in enumerate(row) if type(v) not in allowed)
            raise _grid_error(
                "grid_value",
                f"cell (row {r}, col {c}) is {_json_kind(row[c])}: probabilities must be numbers",
                r,
                c,
            )
    try:
        grid = np.array(value, dtype=np.float64)
    except OverflowError:  # a JSON integer beyond float range
        r, c = next(
            (r, c)
            for r, row in enumerate(value)
            for c, v in enumerate(row)
            if v is not None and abs(v) > 1
        )
        message = f"cell (row {r}, col {c}) is out of range: probabilities must be in [0, 1]"
        raise _grid_error("grid_range", message, r, c) from None
    if keep and np.isnan(grid).any():
        # A null is kept (numpy reads it as NaN, as it is from here on); a NaN in the JSON
        # is still a bad value.
        nulls = np.array([[v is None for v in row] for row in value], dtype=bool)
        bad = first_bad_probability(np.where(nulls, 0.0, grid))
    else:
        bad = first_bad_probability(grid)
    if bad is not None:
        raise _grid_error("grid_range", *bad)
    return grid


def first_bad_probability(grid: np.ndarray) -> tuple[str, int, int] | None:
    """The first cell of a float grid that is not a probability in [0, 1] (NaN, out of
    range), as ``(reason, row, col)``; None when every cell is one.

    The one check of a grid's values, for JSON rows (:func:`parse_grid`) and for an
    ``.npy`` patch body alike, so both name a bad cell in the same words.
    """
    bad = ~np.isfinite(grid) | (grid < 0.0) | (grid > 1.0)
    if not bad.any():
        return None
    r, c = (int(i) for i in np.unravel_index(int(np.argmax(bad)), bad.shape))
    reason = f"cell (row {r}, col {c}) is {float(grid[r, c])!r}: probabilities must be in [0, 1]"
    return reason, r, c


_PROBABILITY_SCHEMA = {"type": "number", "minimum": 0, "maximum": 1}


def _rows_schema(cell: dict[str, Any], description: str) -> dict[str, Any]:
    """The JSON schema of a grid given as rows of equal length of ``cell``."""
    return {
        "type": "array",
        "minItems": 1,
        "items": {"type": "array", "minItems": 1, "items": cell},
        "description": description,
    }


Occupancy = Annotated[
    Any,
    PlainValidator(parse_grid),
    WithJsonSchema(
        _rows_schema(_PROBABILITY_SCHEMA, "p(occupied) per cell, row by row; rows of equal length.")
    ),
]


PatchRows = Annotated[
    Any,
    PlainValidator(parse_patch_rows),
    WithJsonSchema(
        _rows_schema(
            {"anyOf": [_PROBABILITY_SCHEMA, {"type": "null"}]},
            "p(occupied) per cell, row by row; rows of equal length; null keeps a cell as it is.",
        )
    ),
]


class MapUpload(BaseModel):
    """A probabilistic occupancy grid to store."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "name": "corridor",
                    "occupancy": [
                        [0.0, 0.0, 0.1, 0.0],
                        [0.9, 1.0, 0.2, 0.0],
                        [0.0, 0.0, 0.0, 0.0],
                    ],
                }
            ]
        },
    )

    name: str | None = Field(
        None, max_length=MAX_NAME_CHARS, description="A label for people; optional."
    )
    occupancy: Occupancy = Field(
        description="p(occupied | cell) in [0, 1], a list of rows of equal length (row 0 first)."
    )


BinaryPart = Annotated[
    Any,
    WithJsonSchema(
        {"type": "string", "format": "binary", "contentMediaType": "application/octet-stream"}
    ),
]


class MapFileUpload(BaseModel):
    """A map file to store, sent as ``multipart/form-data``.

    The format is detected from the file's content (magic bytes, header), never
    from its name: a PGM (P2/P5) or PNG image with its ROS map_server YAML
    (nav2's rules: trinary, scale or raw mode, negate, thresholds); an image
    alone (p = 1 - shade, dark is occupied); a ``nav_msgs/OccupancyGrid`` as
    JSON (its rows run from the bottom: they are flipped); a Moving AI ``.map``;
    a NumPy ``.npy`` 2-D array (floats in [0, 1], booleans, or integers 0/1).
    Row 0 of the stored grid is always the top row of the picture. A 3-D voxel map
    (a Moving AI ``.3dmap``, an OctoMap ``.ot`` with its probabilities or ``.bt``) is
    kept as its blocks, voxel ``(x, y, z)`` as the file numbers it; ``unknown`` is
    then the p(occupied) of space an OctoMap never observed.
    """

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [
                {
                    "file": "(the bytes of turtlebot3_map.pgm)",
                    "yaml": "(the bytes of turtlebot3_map.yaml)",
                    "name": "turtlebot3",
                    "unknown": DEFAULT_UNKNOWN,
                }
            ]
        },
    )

    file: BinaryPart = Field(description="The map file, as a file part (curl: `-F file=@map.pgm`).")
    yaml: BinaryPart | None = Field(
        None,
        description=(
            "The ROS map_server YAML of the image in `file` (its `image:` key is not "
            "followed: the image is `file`). A file part or a text field."
        ),
    )
    name: str | None = Field(
        None,
        max_length=MAX_NAME_CHARS,
        description="A label for people; defaults to the file part's file name.",
    )
    unknown: Probability = Field(
        DEFAULT_UNKNOWN,
        description=(
            "p(occupied) given to cells the file marks unknown (ROS -1 or the band between "
            "the thresholds, non-opaque pixels). The default 0.5 is the maximum-entropy "
            "belief about a cell nobody observed: at the default epsilon 0.5 such cells stay "
            "traversable but cost more than known free space, like nav2's planners with "
            "`allow_unknown: true`. Formats without unknown cells ignore it."
        ),
    )


SourceFormat = Literal[
    "json",
    "ros_map_server",
    "occupancy_grid_json",
    "image",
    "movingai",
    "npy",
    "movingai3d",
    "octomap_ot",
    "octomap_bt",
]

_EXAMPLE_MAP_INFO = {
    "id": "demo",
    "version": 1,
    "name": "demo",
    "height": 128,
    "width": 128,
    "levels": 7,
    "tiles": [1, 1],
    "resolution": None,
    "origin": None,
    "source_format": "npy",
    "created_at": "2025-01-01T12:00:00Z",
    "prepared": True,
}
_EXAMPLE_VOXEL_MAP_INFO = {
    "id": "a1",
    "version": 1,
    "name": "A1.3dmap",
    "height": 896,
    "width": 390,
    "depth": 255,
    "levels": 7,
    "tiles": [7, 4, 2],
    "resolution": None,
    "origin": None,
    "source_format": "movingai3d",
    "created_at": "2025-01-01T12:10:00Z",
    "prepared": True,
}
_EXAMPLE_ROS_MAP_INFO = {
    "id": "3f9c2a1b7d4e",
    "version": 3,
    "name": "turtlebot3_map.pgm",
    "height": 384,
    "width": 384,
    "levels": 8,
    "tiles": [2, 2],
    "resolution": 0.05,
    "origin": [-10.0, -10.0, 0.0],
    "source_format": "ros_map_server",
    "created_at": "2025-01-01T12:05:00Z",
    "prepared": True,
}


class MapInfo(BaseModel):
    """A stored map."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [_EXAMPLE_ROS_MAP_INFO, _EXAMPLE_MAP_INFO, _EXAMPLE_VOXEL_MAP_INFO]
        }
    )

    id: str = Field(description="The map's id, as in /maps/{id}.")
    version: int = Field(
        1,
        description="1 as uploaded; each PATCH /maps/{id} makes the next. Also the map's "
        "`ETag` (`If-Match` makes a patch conditional).",
    )
    name: str | None = Field(description="The label given at upload, or null.")
    height: int = Field(description="Rows of the grid; on a voxel map, voxels along x.")
    width: int = Field(description="Columns of the grid; on a voxel map, voxels along y.")
    depth: int | None = Field(
        None,
        description="Voxels along z on a 3-D voxel map (a .3dmap or an OctoMap file), whose "
        "cells are voxels (x, y, z) and whose tiles are octrees; absent on a 2-D grid.",
    )
    levels: int = Field(
        description="Depth l of each quadtree tile: the map is covered by tiles of 2^l x 2^l "
        "cells (the last row and column of tiles padded where the map ends); octree tiles of "
        "2^l x 2^l x 2^l voxels on a voxel map."
    )
    tiles: Annotated[
        tuple[int, ...], _pair_schema({"type": "integer", "minimum": 1}, 2, most=3)
    ] = Field(
        description="[rows, cols] of the grid of tiles; [1, 1] for a square power-of-two map; "
        "tiles along x, y, z on a voxel map."
    )
    resolution: float | None = Field(
        description="Metres per cell; null when the map has no world frame (JSON grids, "
        "bare images, Moving AI maps, .npy arrays).",
    )
    origin: Annotated[tuple[float, float, float], _pair_schema({"type": "number"}, 3)] | None = (
        Field(
            description="[x, y, yaw] of the lower-left corner of the bottom-left cell, as in ROS "
            "map_server (metres, radians), or null. A map whose yaw is not 0 is stored, but "
            "coordinates in metres are refused on it (422) and its path blocks have null x, y. "
            "On a voxel map, [x, y, z] of voxel (0, 0, 0)'s lowest corner.",
        )
    )
    source_format: SourceFormat = Field(
        description="How the map was read: json (the JSON body of POST /maps), "
        "ros_map_server (image + YAML), occupancy_grid_json, image, movingai or npy; a "
        "voxel map movingai3d, octomap_ot or octomap_bt.",
    )
    created_at: datetime = Field(description="When the map was stored (UTC).")
    prepared: bool = Field(
        False,
        description="Whether this service process has the map's tables ready to plan on; a "
        "map that is not is prepared again from the store on first use (after a restart, on "
        "another replica, or once evicted by QTREE_MAX_PREPARED_BYTES).",
    )


class GridUpdate(BaseModel):
    """New values for a rectangle of cells, shaped like ROS ``map_msgs/OccupancyGridUpdate``.

    The conventions are those of a ``nav_msgs/OccupancyGrid`` upload: ``y`` counts rows
    from the map's origin row (the bottom one), ``data`` runs row-major from cell
    ``(x, y)``, the bottom row first, and holds -1 (unknown) or 0..100 (percent
    occupied, stored as value / 100).
    """

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"x": 40, "y": 10, "width": 3, "height": 2, "data": [100] * 6}]
        },
    )

    x: int = Field(ge=0, description="The rectangle's first column.")
    y: int = Field(ge=0, description="Its first row, counted from the bottom row (as in ROS).")
    width: int = Field(ge=1, description="Its columns.")
    height: int = Field(ge=1, description="Its rows.")
    data: list[Annotated[int, Field(ge=-1, le=100)]] = Field(
        description="width x height values, row-major from (x, y), the bottom row first: -1 "
        "unknown, 0..100 percent occupied."
    )
    unknown: Probability = Field(
        DEFAULT_UNKNOWN, description="p(occupied) given to the cells whose value is -1."
    )


class ProbabilityPatch(BaseModel):
    """New values for a rectangle of cells, as probabilities in the service's own rows."""

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={"examples": [{"top": 10, "left": 40, "values": [[1.0, 1.0, 0.5]]}]},
    )

    top: int = Field(ge=0, description="The rectangle's first row (row 0 is the top row).")
    left: int = Field(ge=0, description="Its first column.")
    values: PatchRows = Field(
        description="p(occupied | cell) in [0, 1], a list of rows of equal length (row `top` "
        "first); `null` keeps a cell as it is, so a stroke or a sensor's sparse hits are one "
        "patch (their bounding rectangle)."
    )


class WorldPatch(BaseModel):
    """New values for a rectangle of cells placed by a point in metres (maps with a world
    frame, yaw 0).

    ``bottom_left`` is a point in the map frame of ROS map_server (x grows with the
    column, y upward); the rectangle's bottom-left cell is the cell holding it, as for a
    start or goal in metres (a cell owns its left and bottom edges; costmap_2d's
    ``worldToMap`` floors the same way). ``values`` are rows from the top, like a
    map_server image above its origin: the last row is the rectangle's bottom row, and
    its first value is the cell at ``bottom_left``. Give the cell's centre: a corner
    computed in floating point (origin + k x resolution) can land a hair inside the
    neighbouring cell.
    """

    model_config = ConfigDict(
        extra="forbid",
        json_schema_extra={
            "examples": [{"bottom_left": {"x": -1.975, "y": -0.475}, "values": [[1.0, 1.0]]}]
        },
    )

    bottom_left: WorldPoint = Field(
        description="A point in metres inside the rectangle's bottom-left cell (best its "
        "centre); that cell holds the first value of the last row of `values`."
    )
    values: PatchRows = Field(
        description="p(occupied | cell) in [0, 1], a list of rows of equal length, rows from "
        "the top (the last row is the bottom one, starting at `bottom_left`'s cell); `null` "
        "keeps a cell as it is."
    )


class PatchRegion(BaseModel):
    """A rectangle of cells in the service's rows (row 0 is the top row)."""

    top: int
    left: int
    height: int
    width: int


class MapPatched(BaseModel):
    """A patch's answer: the map's new version, and what was changed."""

    id: str = Field(description="The map's id.")
    version: int = Field(description="The map's new version; also the answer's `ETag`.")
    region: PatchRegion = Field(description="The cells the patch gave new values.")
    elapsed_ms: float = Field(
        description="Time to store the version and hand it to this replica's planner processes."
    )


class MapList(BaseModel):
    """The stored maps, oldest first."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{"maps": [_EXAMPLE_MAP_INFO, _EXAMPLE_ROS_MAP_INFO]}]}
    )

    maps: list[MapInfo]


# ------------------------------------------------------------------------- requests


def _pair_schema(items: dict[str, Any], length: int, most: int | None = None) -> WithJsonSchema:
    """An array of ``length`` items of one type (``length`` to ``most``), as JSON Schema's
    ``items`` (not ``prefixItems``: some OpenAPI tools still read tuple forms wrongly)."""
    return WithJsonSchema(
        {"type": "array", "items": items, "minItems": length, "maxItems": most or length}
    )


Cell = Annotated[
    tuple[Annotated[int, Field(strict=True, ge=0)], ...],
    Field(min_length=2, max_length=3),
    _pair_schema({"type": "integer", "minimum": 0}, 2, most=3),
    Field(description="[row, col] of a cell of the map; [x, y, z] of a voxel of a voxel map."),
]


class WorldPoint(BaseModel):
    """A point in metres in the map's frame (maps with a resolution and yaw 0 only)."""

    model_config = ConfigDict(
        extra="forbid", json_schema_extra={"examples": [{"x": -2.0, "y": -0.5}]}
    )

    x: Number = Field(description="Metres; grows with col.")
    y: Number = Field(description="Metres; grows upward (towards row 0).")
    z: Number | None = Field(None, description="Metres; on voxel maps only, and needed there.")


def _point_kind(value: Any) -> str:
    return "xy" if isinstance(value, dict | WorldPoint) else "cell"


# Tags name the union's members; app.errors.field_errors drops them from error locations.
POINT_TAGS = ("cell", "xy")

Point = Annotated[
    Annotated[Cell, Tag("cell")] | Annotated[WorldPoint, Tag("xy")],
    Discriminator(_point_kind),
    Field(
        description='A cell as [row, col], or a point in metres as {"x": .., "y": ..} '
        "on maps with a world frame (the cell containing it; a cell owns its left and "
        'bottom edges); on a voxel map a voxel [x, y, z], or {"x", "y", "z"} in metres.'
    ),
]

EPSILON_DOC = "Occupancy above which a cell is an obstacle."
LAMBDA1_DOC = "Weight of path length in a cell's cost."
LAMBDA2_DOC = "Weight of occupancy in a cell's cost."
DEADLINE_DOC = "Seconds after which the stream ends with the best path so far."
TREE_CHANGES_DOC = (
    "Whether each refinement carries `tree_changes`: its tree's new and removed leaves, "
    "to draw every tree (a viewer); costs a few bytes per leaf."
)
FOLLOW_DOC = (
    "Follow the map: after the optimum of a version the stream sends `event: settled` and "
    "stays open; each new version of the map (a patch) brings `event: map`, then the "
    "refinements on that version. It ends at the deadline, or when the client leaves."
)


EXAMPLE_START_XY = {"x": -2.0, "y": -0.5}
EXAMPLE_GOAL_XY = {"x": 1.5, "y": -1.5}


class _Problem(BaseModel):
    """Start and goal (cells, or metres) and Problem 1's parameters."""

    model_config = ConfigDict(extra="forbid")

    start: Point
    goal: Point
    epsilon: Epsilon = Field(0.5, description=EPSILON_DOC)
    lambda1: Lambda1 = Field(0.001, description=LAMBDA1_DOC)
    lambda2: Lambda2 = Field(1.0, description=LAMBDA2_DOC)


class PlanRequest(_Problem):
    """One plan: start and goal (cells, or metres), Problem 1's parameters, the tree's beta."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "start": list(EXAMPLE_START),
                    "goal": list(EXAMPLE_GOAL),
                    "epsilon": 0.5,
                    "lambda1": 0.001,
                    "lambda2": 1.0,
                    "beta": None,
                },
                {"start": EXAMPLE_START_XY, "goal": EXAMPLE_GOAL_XY},
            ]
        },
    )

    beta: Beta | None = Field(
        None,
        description="Plan on T_beta (a finite beta > 0); null or absent plans on the finest "
        "tree T_W (optimal).",
    )


class StreamRequest(_Problem):
    """A plan stream: the plan body, without a beta, plus an optional deadline."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "start": list(EXAMPLE_START),
                    "goal": list(EXAMPLE_GOAL),
                    "epsilon": 0.5,
                    "lambda1": 0.001,
                    "lambda2": 1.0,
                    "deadline": 2.5,
                },
                {"start": EXAMPLE_START_XY, "goal": EXAMPLE_GOAL_XY, "deadline": 2.5},
            ]
        },
    )

    beta: None = Field(
        None,
        description="Must be null or absent: a stream follows the planner's beta(t) schedule.",
    )
    deadline: Seconds | None = Field(None, description=DEADLINE_DOC)
    tree_changes: bool = Field(False, strict=True, description=TREE_CHANGES_DOC)
    follow: bool = Field(False, strict=True, description=FOLLOW_DOC)


# ------------------------------------------------------------------------ responses


class Block(BaseModel):
    """A quadtree block on a path: top-left cell and side, and its centre in metres.

    ``x``, ``y`` are the centre of the block's part inside the map (a block
    over the padding is clipped to the map's last row and column), in the map
    frame: ``x = ox + (col + min(col + size, width)) / 2 * res``,
    ``y = oy + (height - (row + min(row + size, height)) / 2) * res``; for a
    cell that is ``ox + (col + 0.5) res``, ``oy + (height - row - 0.5) res``.
    """

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"row": 0, "col": 0, "size": 8, "x": -9.8, "y": 9.0},
                {"row": 4, "col": 4, "size": 1, "x": None, "y": None},
            ]
        }
    )

    row: int
    col: int
    size: int
    x: Metres | None = Field(
        description="Metres: centre of the block's real part; null when the map has no world "
        "frame (no resolution, or a yaw other than 0).",
    )
    y: Metres | None = Field(
        description="Metres: centre of the block's real part (y grows upward); or null."
    )


class VoxelBlock(BaseModel):
    """An octree block on a path on a voxel map: its lowest voxel and side, and its centre in
    metres.

    ``centre`` is that of the block's part inside the map, ``origin + (lo + min(lo + size,
    shape)) / 2 * resolution`` per axis; for a voxel ``origin + (voxel + 0.5) *
    resolution``.
    """

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"voxel": [128, 64, 0], "size": 64, "centre": None},
                {"voxel": [5, 2, 1], "size": 1, "centre": [0.55, 0.25, 0.15]},
            ]
        }
    )

    voxel: Annotated[tuple[int, int, int], _pair_schema({"type": "integer", "minimum": 0}, 3)]
    size: int
    centre: Annotated[tuple[Metres, Metres, Metres], _pair_schema({"type": "number"}, 3)] | None = (
        Field(
            description="Metres: centre of the block's real part; null when the map has no "
            "world frame (a .3dmap)."
        )
    )


_EXAMPLE_PLAN = {
    "map_version": 1,
    "beta": None,
    "tree": {"kind": "T_W", "beta": None, "rule": None},
    "vertices": 16384,
    "compression": 1.0,
    "cost": 5.005,
    "feasible": True,
    "optimal": True,
    "epsilon_obstacles": 3091,
    "infeasible": None,
    "path": [
        {"row": 4, "col": 4, "size": 1, "x": None, "y": None},
        {"row": 4, "col": 5, "size": 1, "x": None, "y": None},
    ],
}


class Tree(BaseModel):
    """What a plan's tree is: a tree of the schedule, a refinement of one, or the finest."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"kind": "T_beta", "beta": 171.94, "rule": None},
                {"kind": "refined", "beta": 633.45, "rule": "path blocks to cells"},
            ]
        }
    )

    kind: Literal["T_beta", "refined", "T_W"] = Field(
        description="T_beta: Q-tree search's tree at `beta`; refined: a refinement of T_beta "
        "(leaves split further) the planner chose by `rule`; T_W: every cell a leaf."
    )
    beta: float | None = Field(description="The beta of T_beta, or of the T_beta refined.")
    rule: str | None = Field(description="For refined trees: how the leaves to split were chosen.")


class LeafBlocks(BaseModel):
    """Blocks of a tree as one list per field: top-left cell and side."""

    row: list[int]
    col: list[int]
    size: list[int]


class NewLeaves(LeafBlocks):
    """New leaves, with their epsilon-obstacle flags."""

    obstacle: list[bool]


class VoxelLeafBlocks(BaseModel):
    """Blocks of an octree as one list per field: lowest voxel and side (a voxel map)."""

    x: list[int]
    y: list[int]
    z: list[int]
    size: list[int]


class NewVoxelLeaves(VoxelLeafBlocks):
    """New octree leaves, with their epsilon-obstacle flags."""

    obstacle: list[bool]


class TreeChanges(BaseModel):
    """How a refinement's tree differs from the last one sent: leaves only split, so the
    new leaves cover exactly the removed ones. T_W sends none (every cell is a leaf).

    A change of more than the service draws in one event (`omitted`) is left out: the
    event then carries only how many leaves the tree has; the next changes sent start
    from nothing again (`complete`)."""

    complete: bool = Field(
        description="True when `new` is every leaf of the tree (the first refinement a "
        "connection sends, resumed or not, or the first after an omitted one): start from "
        "nothing."
    )
    omitted: bool = Field(
        False,
        description="True when the change was too large to send: `new` and `removed` are "
        "empty; draw the path alone (or a coarser picture).",
    )
    new: NewLeaves | NewVoxelLeaves = Field(
        description="The new leaves (**NewVoxelLeaves** on a voxel map: x, y, z, size)."
    )
    removed: LeafBlocks | VoxelLeafBlocks


class Infeasible(BaseModel):
    """Why a problem has no epsilon-feasible path: the end at fault and the reason.

    The plan's path is then the least-obstacle optimum on T_W (J >= M), found by one
    search; Nav2 answers START_OCCUPIED, GOAL_OCCUPIED or NO_VALID_PATH here."""

    end: Literal["start", "goal"] = Field(description="The end at fault.")
    reason: Literal["start_occupied", "goal_occupied", "goal_unreachable"] = Field(
        description="start_occupied, goal_occupied: that end is an epsilon-obstacle cell "
        "(p > epsilon); goal_unreachable: both are free but no feasible path joins them."
    )
    detail: str = Field(description="The same, for people.")


class Plan(BaseModel):
    """An optimal path on one tree of the map."""

    model_config = ConfigDict(json_schema_extra={"examples": [_EXAMPLE_PLAN]})

    map_version: int = Field(
        1,
        description="The version of the map the path was planned on (1 as uploaded; each "
        "PATCH makes the next).",
    )
    beta: float | None = Field(
        description="The beta of the tree T_beta, or of the T_beta a refined tree refines; "
        "null for the finest tree T_W."
    )
    tree: Tree
    vertices: int = Field(description="Vertices of the leaf graph: leaves holding a real cell.")
    compression: float = Field(description="vertices / cells of the map.")
    cost: Cost = Field(description="J: the sum of the path's block costs.")
    feasible: bool = Field(description="J < M: the path avoids every epsilon-obstacle cell.")
    optimal: bool = Field(
        description="True on T_W: the optimal finest-resolution path and its cost."
    )
    epsilon_obstacles: int = Field(description="Vertices that are epsilon-obstacles.")
    infeasible: Infeasible | None = Field(
        None,
        description="When no epsilon-feasible path exists, which end rules it out and why "
        "(the path is then the least-obstacle optimum); null otherwise.",
    )
    path: list[Block] | list[VoxelBlock] = Field(
        description="The path's blocks, start first (**VoxelBlock** on a voxel map)."
    )


class StreamRefinement(Plan):
    """Data of an ``event: refinement``: a Plan, its sequence number and when it came."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    **_EXAMPLE_PLAN,
                    "beta": 34.538,
                    "tree": {"kind": "T_beta", "beta": 34.538, "rule": None},
                    "vertices": 115,
                    "compression": 0.007,
                    "cost": 4475616.623,
                    "feasible": False,
                    "optimal": False,
                    "epsilon_obstacles": 71,
                    "tree_changes": None,
                    "seq": 1,
                    "elapsed_ms": 12.5,
                }
            ]
        }
    )

    tree_changes: TreeChanges | None = Field(
        None,
        description="With `tree_changes=true` on the stream: the tree's leaves new and gone "
        "since the last refinement sent, to draw every tree without fetching it; else null.",
    )
    seq: int = Field(
        description="Sequence number on its `map_version`, counting from 1; the event's id is "
        "`{map_version}-{seq}`, or `{map_version}-{seq}-{version}` on a version whose first "
        "refinement was the optimum of that earlier version (`kept_from`)."
    )
    elapsed_ms: float = Field(description="Milliseconds since the stream began.")
    kept_from: int | None = Field(
        None,
        description="Set on a follow-mode stream's first refinement on a new version when its "
        "path is the optimum the stream settled on at this earlier version, still "
        "epsilon-feasible: sent at once, at its cost on `map_version` (which a patch may have "
        "raised), with `optimal` false; the T_W optimum follows as refinement 2. Null "
        "otherwise.",
    )


class StreamDone(BaseModel):
    """Data of the final ``event: done``."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"reason": "optimal", "map_version": 1, "refinements": 12, "elapsed_ms": 84.2}
            ]
        }
    )

    reason: Literal["optimal", "infeasible", "deadline", "time_limit", "shutdown"] = Field(
        description="optimal: the last refinement is T_W's optimum; infeasible: no "
        "epsilon-feasible path exists, and the one refinement is the least-obstacle optimum "
        "(its `infeasible` says why); deadline: the client's time ran out; time_limit: the "
        "job used the planner time the service allows (QTREE_MAX_JOB_SECONDS); shutdown: the "
        "service is stopping (resume elsewhere with `Last-Event-ID: {map_version}-{refinements}`)."
    )
    map_version: int = Field(description="The map's version the last refinements were on.")
    refinements: int = Field(
        description="Sequence number of the last refinement sent on `map_version` (counting any "
        "skipped on resume)."
    )
    elapsed_ms: float = Field(description="Milliseconds since the stream began.")


class StreamSettled(BaseModel):
    """Data of a follow-mode stream's ``event: settled``: the planner is done with this
    version of the map, and the stream waits for the next one."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {"reason": "optimal", "map_version": 3, "refinements": 12, "elapsed_ms": 84.2}
            ]
        }
    )

    reason: Literal["optimal", "infeasible"] = Field(
        description="optimal: the last refinement is T_W's optimum on `map_version`; "
        "infeasible: no epsilon-feasible path exists on it (see `done`)."
    )
    map_version: int = Field(description="The map's version the planner is done with.")
    refinements: int = Field(description="Sequence number of its last refinement.")
    elapsed_ms: float = Field(description="Milliseconds since the stream began.")
    kept_from: int | None = Field(
        None,
        description="Set when the optimum the stream settled on at this earlier version is "
        "still the optimum on `map_version`, with the same path and cost: the patches since "
        "only raised p(occupied), and none met the path, so no search was made and no "
        "refinement sent (`refinements` is 0). Null when the stream planned on "
        "`map_version`.",
    )


class MapChanged(BaseModel):
    """Data of an ``event: map``: the map has a new version, and the refinements that follow
    are planned on it.

    Theorem 1 holds within a version only: a new wall can make the next
    refinement's cost higher than the last one's.
    """

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "version": 4,
                    "previous_version": 3,
                    "region": {"top": 10, "left": 40, "height": 2, "width": 3},
                }
            ]
        }
    )

    version: int = Field(description="The map's new version; refinements after this carry it.")
    previous_version: int = Field(
        description="The version the stream's refinements were on before (or the one its "
        "`Last-Event-ID` named)."
    )
    region: PatchRegion = Field(
        description="The cells changed since `previous_version`: the smallest rectangle holding "
        "every patch between the two (the whole map when `previous_version` is not one of "
        "this map's)."
    )


class Leaf(BaseModel):
    """A leaf of the tree with its block cost and epsilon-obstacle flag."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{"row": 0, "col": 0, "size": 16, "cost": 0.256, "obstacle": False}]
        }
    )

    row: int
    col: int
    size: int
    cost: Cost = Field(description="The block's cost: the sum of c(x) over its real cells.")
    obstacle: bool = Field(description="Whether the block holds a cell with p > epsilon.")


class Abstraction(BaseModel):
    """The tree T_beta of a map, leaf by leaf, for drawing."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "beta": 34.5,
                    "vertices": 2,
                    "compression": 0.5,
                    "leaves": [
                        {"row": 0, "col": 0, "size": 1, "cost": 0.001, "obstacle": False},
                        {"row": 0, "col": 1, "size": 1, "cost": 2.0, "obstacle": True},
                    ],
                }
            ]
        }
    )

    beta: float | None = Field(description="The tree's beta; null for the finest tree T_W.")
    vertices: int
    compression: float
    leaves: list[Leaf]


class LeafColumns(BaseModel):
    """The leaves of a tree as columns: entry i of every list is leaf i (as in **Leaf**)."""

    row: list[int]
    col: list[int]
    size: list[int]
    cost: list[float] = Field(description="Each block's cost: the sum of c(x) over its cells.")
    obstacle: list[bool] = Field(description="Whether each block holds a cell with p > epsilon.")


class AbstractionColumns(BaseModel):
    """The tree T_beta of a map, its leaves as columns (``format=columns``): half the bytes."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "beta": 34.5,
                    "vertices": 2,
                    "compression": 0.5,
                    "columns": {
                        "row": [0, 0],
                        "col": [0, 1],
                        "size": [1, 1],
                        "cost": [0.001, 2.0],
                        "obstacle": [False, True],
                    },
                }
            ]
        }
    )

    beta: float | None = Field(description="The tree's beta; null for the finest tree T_W.")
    vertices: int
    compression: float
    columns: LeafColumns


# --------------------------------------------------------------------------- errors


class FieldError(BaseModel):
    """One invalid input."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [
                {
                    "field": "occupancy",
                    "location": "body",
                    "pointer": "/occupancy/1/2",
                    "reason": "cell (row 1, col 2) is 1.5: probabilities must be in [0, 1]",
                }
            ]
        }
    )

    field: str = Field(description="The request field at fault (body field, query or header).")
    location: Literal["body", "query", "path", "header"]
    pointer: str | None = Field(
        None, description="JSON pointer into the body, down to the offending element."
    )
    reason: str


class Problem(BaseModel):
    """An RFC 9457 problem detail (``application/problem+json``)."""

    model_config = ConfigDict(
        extra="allow",
        json_schema_extra={
            "examples": [
                {
                    "type": "about:blank",
                    "title": "Unprocessable Content",
                    "status": 422,
                    "detail": "goal (200, 5) is outside the map of 128 x 128 cells",
                    "field": "goal",
                    "reason": "goal (200, 5) is outside the map of 128 x 128 cells",
                    "errors": [
                        {
                            "field": "goal",
                            "location": "body",
                            "pointer": "/goal",
                            "reason": "goal (200, 5) is outside the map of 128 x 128 cells",
                        }
                    ],
                }
            ]
        },
    )

    type: str = Field("about:blank", description="'about:blank': the status says it all.")
    title: str = Field(description="The HTTP status phrase.")
    status: int
    detail: str = Field(description="What went wrong, for people.")
    field: str | None = Field(None, description="Validation errors: the (first) field at fault.")
    reason: str | None = Field(None, description="Validation errors: why it is invalid.")
    errors: list[FieldError] | None = Field(
        None, description="Validation errors: every invalid input found (at most 20)."
    )


# ------------------------------------------------------------------ ROS-shaped paths


PathFormat = Literal["plan", "nav_path"]
"""How a plan's path is sent: ``plan``, a list of **Block**; ``nav_path``, a **NavPath**."""

MAP_FRAME_ID = "map"
"""The ``frame_id`` of the path and of every pose: the map frame of Block ``x``, ``y``."""

_EXAMPLE_HEADER = {"frame_id": MAP_FRAME_ID}
_EXAMPLE_POSITION = {"x": -1.975, "y": -0.475, "z": 0.0}
_IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}
_EXAMPLE_POSE = {"position": _EXAMPLE_POSITION, "orientation": _IDENTITY}
_EXAMPLE_POSE_STAMPED = {"header": _EXAMPLE_HEADER, "pose": _EXAMPLE_POSE}
_EXAMPLE_NAV_PATH = {"header": _EXAMPLE_HEADER, "poses": [_EXAMPLE_POSE_STAMPED]}


class RosHeader(BaseModel):
    """A ``std_msgs/Header`` without a stamp: the frame of the poses."""

    model_config = ConfigDict(json_schema_extra={"examples": [_EXAMPLE_HEADER]})

    frame_id: Literal["map"] = Field(MAP_FRAME_ID, description="Always 'map'.")


class RosPoint(BaseModel):
    """A ``geometry_msgs/Point``: metres in the map frame, z 0 on a 2-D map."""

    model_config = ConfigDict(json_schema_extra={"examples": [_EXAMPLE_POSITION]})

    x: Metres
    y: Metres
    z: float = 0.0


class RosQuaternion(BaseModel):
    """A ``geometry_msgs/Quaternion``, always the identity: a path of blocks has no heading."""

    model_config = ConfigDict(json_schema_extra={"examples": [_IDENTITY]})

    x: float = 0.0
    y: float = 0.0
    z: float = 0.0
    w: float = 1.0


class RosPose(BaseModel):
    """A ``geometry_msgs/Pose``: a block's centre, identity orientation."""

    model_config = ConfigDict(json_schema_extra={"examples": [_EXAMPLE_POSE]})

    position: RosPoint
    orientation: RosQuaternion = Field(default_factory=RosQuaternion)


class RosPoseStamped(BaseModel):
    """A ``geometry_msgs/PoseStamped`` of a path."""

    model_config = ConfigDict(json_schema_extra={"examples": [_EXAMPLE_POSE_STAMPED]})

    header: RosHeader = Field(default_factory=RosHeader)
    pose: RosPose


class NavPath(BaseModel):
    """A ``nav_msgs/Path``: a pose per path block, at the block's ``x``, ``y``.

    That is the centre of the block's real part; for a cell ``x = ox + (col + 0.5) res``,
    ``y = oy + (height - row - 0.5) res`` (see **Block**).
    """

    model_config = ConfigDict(json_schema_extra={"examples": [_EXAMPLE_NAV_PATH]})

    header: RosHeader = Field(default_factory=RosHeader)
    poses: list[RosPoseStamped] = Field(description="A pose per path block, start first.")


_NAV_PATH_DOC = "The path as a nav_msgs/Path in the map frame."


class NavPathPlan(Plan):
    """A **Plan** with its path as a **NavPath** (``format=nav_path``)."""

    model_config = ConfigDict(
        json_schema_extra={"examples": [{**_EXAMPLE_PLAN, "path": _EXAMPLE_NAV_PATH}]}
    )

    path: NavPath = Field(description=_NAV_PATH_DOC)  # type: ignore[assignment]


class NavPathStreamRefinement(StreamRefinement):
    """A **StreamRefinement** with its path as a **NavPath** (``format=nav_path``)."""

    model_config = ConfigDict(
        json_schema_extra={
            "examples": [{**_EXAMPLE_PLAN, "path": _EXAMPLE_NAV_PATH, "seq": 6, "elapsed_ms": 9.0}]
        }
    )

    path: NavPath = Field(description=_NAV_PATH_DOC)  # type: ignore[assignment]


class PathShape(BaseModel):
    """How a plan's path is sent: its format, and whether it is reduced to its waypoints."""

    model_config = ConfigDict(frozen=True)

    format: PathFormat = "plan"
    waypoints: bool = False
