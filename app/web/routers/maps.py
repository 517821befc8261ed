"""Maps: upload (a JSON grid or a map file), list, describe, download the grid, delete.

Uploads are read on the event loop (I/O only: Starlette's multipart parser,
file parts over 1 MiB spill to a temporary file) and decoded, validated and
prepared in FastAPI's thread pool (:func:`mapio.read_map`, then
:func:`planner_core.prepare_map`).
"""

from __future__ import annotations

import io
import time
from dataclasses import dataclass
from functools import partial
from typing import Annotated, Any

import numpy as np
import pydantic_core
from fastapi import APIRouter, Header, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from pydantic import ValidationError
from starlette.datastructures import UploadFile

from app.errors import GridTooLargeError, InputError, Location, field_errors
from app.inputs import MapGeometry, require_grid, world_cell
from app.prepared import content_key
from app.schemas import (
    MAX_NAME_CHARS,
    FieldError,
    GridUpdate,
    MapFileUpload,
    MapInfo,
    MapList,
    MapPatched,
    MapUpload,
    PatchRegion,
    ProbabilityPatch,
    SourceFormat,
    WorldPatch,
    first_bad_probability,
)
from app.settings import Settings
from app.web.deps import MapRecordDep, PlanningDep, SettingsDep
from app.web.planning import Planning
from app.web.problems import MAP_ERRORS, problem_doc
from app.web.store import MapRecord, grid_bytes
from mapio import (
    NATURAL_PATTERN,
    NPY_MAGIC,
    InvalidValueError,
    MapFileError,
    MapTooLargeError,
    VoxelFrame,
    VoxelMapTooLargeError,
    WorldFrame,
    excerpt,
    is_voxel_map,
    load_npy,
    parse_int,
    read_map,
    read_voxel_map,
)
from mapio.occupancy_grid import occupancy_grid_values

router = APIRouter(tags=["maps"])


async def _read_json_grid(request: Request, max_cells: int) -> bytes:
    """The JSON body, refused (413) as soon as it holds more numbers than the cell limit.

    A grid of H x W cells has H W - 1 commas inside ``occupancy``; the rest of
    a valid body adds at most one per other key and name character. Counting
    commas as the chunks arrive bounds the cells from below without parsing,
    so a body far over the limit never becomes millions of Python objects.
    """
    slack = MAX_NAME_CHARS + len(MapUpload.model_fields)
    chunks = []
    commas = 0
    async for chunk in request.stream():
        commas += chunk.count(b",")
        if commas + 1 - slack > max_cells:
            raise GridTooLargeError.counted(commas + 1 - slack, max_cells)
        chunks.append(chunk)
    return b"".join(chunks)


@dataclass(frozen=True)
class Parsed:
    """An upload, parsed and validated: what the store keeps of it (for a voxel map,
    ``volume``, its table: :meth:`mapio.VoxelMap.to_table`)."""

    occupancy: np.ndarray
    name: str | None
    frame: WorldFrame | VoxelFrame | None = None
    source_format: SourceFormat = "json"
    volume: bool = False


def _parse_json_grid(body: bytes, max_cells: int) -> Parsed:
    """Parse and validate a JSON grid upload (in a thread of the pool)."""
    try:
        document = pydantic_core.from_json(body)
    except ValueError as exc:
        raise InputError.at("body", f"the body is not valid JSON: {exc}", pointer="") from None
    try:
        upload = MapUpload.model_validate(document)
    except ValidationError as exc:
        if isinstance(document, dict) and {"info", "data"} <= document.keys():
            raise InputError.at(
                "body",
                "this looks like a nav_msgs/OccupancyGrid: upload it as a file "
                "(multipart/form-data, field 'file'; curl -F file=@grid.json), or send "
                '{"occupancy": [[...], ...]} as JSON',
                pointer="",
            ) from None
        raise InputError(field_errors(exc.errors(), "body")) from None
    height, width = upload.occupancy.shape
    if height * width > max_cells:
        raise GridTooLargeError.sized(height, width, max_cells)
    return Parsed(occupancy=upload.occupancy, name=upload.name)


FILE_PARTS = ("file", "yaml")
"""Form fields that carry bytes; ``yaml`` may also be a text field."""


def _form_error(field: str, reason: str) -> InputError:
    """An invalid field of a body that is not JSON (a multipart part, an ``.npy`` patch):
    no JSON pointer."""
    return InputError([FieldError(field=field, location="body", reason=reason)])


async def _read_form(request: Request) -> dict[str, Any]:
    """The upload's form fields, file parts read to bytes (on the event loop, I/O only)."""
    fields: dict[str, Any] = {}
    file_name: str | None = None
    # Bounds past the four known fields leave room to name an unexpected one.
    async with request.form(max_files=4, max_fields=8) as form:
        for key, value in form.multi_items():
            if key in fields:
                raise _form_error(key, f"is given more than once; send one {excerpt(key)} part")
            if isinstance(value, UploadFile):
                if key not in FILE_PARTS:
                    raise _form_error(key, "must be a text field, not a file part")
                fields[key] = await value.read()
                if key == "file":
                    file_name = value.filename
            elif key == "file":
                raise _form_error(
                    "file", "must be a file part (curl: -F file=@map.pgm), not a text field"
                )
            else:
                fields[key] = value.encode() if key == "yaml" else value
    if "name" not in fields and file_name:
        fields["name"] = file_name[:MAX_NAME_CHARS]
    return fields


def _parse_map_file(fields: dict[str, Any], settings: Settings) -> Parsed:
    """Decode and validate an uploaded map file (in a thread of the pool)."""
    try:
        upload = MapFileUpload.model_validate(fields)
    except ValidationError as exc:
        errors = [
            e.model_copy(update={"pointer": None}) for e in field_errors(exc.errors(), "body")
        ]
        raise InputError(errors) from None
    name = upload.name
    if is_voxel_map(upload.file):
        return _parse_voxel_file(upload, fields, settings)
    max_cells = settings.max_cells_per_map
    try:
        loaded = read_map(upload.file, upload.yaml, unknown=upload.unknown, max_cells=max_cells)
    except MapTooLargeError as exc:
        raise GridTooLargeError.sized(exc.height, exc.width, exc.max_cells) from None
    except MapFileError as exc:
        raise _form_error(exc.field, exc.reason) from None
    # Drop the file's bytes before the map is prepared: the fields are ours.
    del upload
    fields.clear()
    return Parsed(
        occupancy=loaded.occupancy,
        name=name,
        frame=loaded.frame,
        source_format=loaded.source_format,  # type: ignore[arg-type]
    )


def _parse_voxel_file(upload: MapFileUpload, fields: dict[str, Any], settings: Settings) -> Parsed:
    """Read an uploaded voxel map (a ``.3dmap``, an OctoMap ``.ot`` or ``.bt``) into its
    table; its box and its blocks are bounded by their own limits, not the grid's cells."""
    if upload.yaml is not None:
        raise _form_error("yaml", "a voxel map has no YAML (an OctoMap file has its frame)")
    try:
        voxels = read_voxel_map(
            upload.file,
            max_voxels=settings.max_voxels_per_map,
            max_blocks=settings.max_blocks_per_map,
            unknown=upload.unknown,
        )
    except VoxelMapTooLargeError as exc:
        raise GridTooLargeError(f"{exc.reason}: see QTREE_{exc.limit.upper()}_PER_MAP") from None
    except MapFileError as exc:
        raise _form_error(exc.field, exc.reason) from None
    name = upload.name
    del upload
    fields.clear()
    return Parsed(
        occupancy=voxels.to_table(),
        name=name,
        frame=voxels.frame,
        source_format=voxels.source_format,  # type: ignore[arg-type]
        volume=True,
    )


async def _store(parsed: Parsed, planning: Planning) -> MapRecord:
    """Prepare a parsed map in a planner process, then store it (nothing is stored on failure)."""
    occupancy = parsed.occupancy
    planning.store.check_room(grid_bytes(occupancy))
    key = await run_in_threadpool(content_key, occupancy, parsed.volume)
    await planning.prepare(key, occupancy, parsed.volume)
    return await run_in_threadpool(
        partial(
            planning.store.add,
            occupancy,
            key,
            parsed.name,
            frame=parsed.frame,
            source_format=parsed.source_format,
            volume=parsed.volume,
        )
    )


def _schema(model: str) -> dict[str, str]:
    return {"$ref": f"#/components/schemas/{model}"}


@router.post(
    "/maps",
    status_code=201,
    response_model=MapInfo,
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {
                "application/json": {"schema": _schema("MapUpload")},
                "multipart/form-data": {
                    "schema": _schema("MapFileUpload"),
                    "encoding": {
                        "file": {"contentType": "application/octet-stream"},
                        "yaml": {"contentType": "application/yaml, text/plain"},
                    },
                },
            },
        }
    },
    responses={
        201: {
            "description": "Stored; `Location` is the map's URL.",
            "headers": {
                "Location": {"schema": {"type": "string"}, "example": "/maps/3f9c2a1b7d4e"}
            },
        },
        400: problem_doc("The multipart body is malformed (no boundary, too many parts)."),
        413: problem_doc("The body or the grid is over the configured limits."),
        415: problem_doc("The body is neither JSON nor multipart/form-data."),
        507: problem_doc("The store has no room for the map (`QTREE_MAX_STORE_BYTES`)."),
        422: problem_doc(
            "The grid or the map file is malformed; the problem names the field (occupancy, "
            "file, yaml, name, unknown) and says what is wrong and where (row and column, "
            "line, byte, header field)."
        ),
    },
)
async def create_map(
    request: Request, response: Response, planning: PlanningDep, settings: SettingsDep
) -> MapInfo:
    """Store a probabilistic occupancy grid (JSON body: **MapUpload**) or a map file
    (multipart/form-data: **MapFileUpload**).

    A map file's format is detected from its content; its grid is stored with
    row 0 the top row of the picture, and its `resolution` and `origin` are
    kept (`GET /maps/{id}/grid.npy` returns the grid as parsed). A 3-D voxel map
    (a Moving AI `.3dmap`, an OctoMap `.ot` or `.bt`) is kept as its blocks, within
    `QTREE_MAX_VOXELS_PER_MAP` (its box) and `QTREE_MAX_BLOCKS_PER_MAP` (its content);
    its description has a `depth`, and its grid.npy is that table (row 0 `[X, Y, Z,
    -1, p elsewhere]`, then `[x, y, z, log2 side, p]` per block). The grid is
    validated and its information tables (Delta I_Y, Delta I_X) and expansion
    thresholds are computed here, off the event loop, with the cost table of
    the default parameters; the map is immutable afterwards. Nothing is
    stored when anything fails.
    """
    content_type = request.headers.get("content-type", "application/json")
    media = content_type.split(";", 1)[0].strip().lower()
    max_cells = settings.max_cells_per_map
    if media == "multipart/form-data":
        fields = await _read_form(request)
        parsed = await run_in_threadpool(_parse_map_file, fields, settings)
    elif media == "application/json" or media.endswith("+json"):
        body = await _read_json_grid(request, max_cells)
        parsed = await run_in_threadpool(_parse_json_grid, body, max_cells)
    else:
        raise HTTPException(
            415,
            "the map must be sent as JSON (Content-Type: application/json) or as a file "
            f"upload (multipart/form-data, field 'file'), not {excerpt(media)}",
        )
    record = await _store(parsed, planning)
    response.headers["Location"] = f"/maps/{record.id}"
    return planning.describe(record)


@router.get("/maps", response_model=MapList)
async def list_maps(planning: PlanningDep) -> MapList:
    """Every stored map, oldest first."""
    records = await run_in_threadpool(planning.store.list)
    return MapList(maps=[planning.describe(record) for record in records])


@router.get("/maps/{map_id}", response_model=MapInfo, responses=MAP_ERRORS)
async def get_map(record: MapRecordDep, planning: PlanningDep, response: Response) -> MapInfo:
    """One stored map, and whether this service process has it prepared to plan on; its
    `ETag` is its version."""
    response.headers["ETag"] = _etag(record.version)
    return planning.describe(record)


def _etag(version: int) -> str:
    return f'"{version}"'


def _expected_version(if_match: str | None) -> int | None:
    """The version an ``If-Match`` header asks for (None: any, for no header or ``*``)."""
    if if_match is None or if_match.strip() == "*":
        return None
    tag = if_match.strip().removeprefix("W/").strip('"')
    if not tag.isascii() or not tag.isdigit():
        raise InputError.at(
            "If-Match",
            f'must be a map version as GET /maps/{{id}} gives it in ETag ("3"), got '
            f"{excerpt(if_match)}",
            "header",
        )
    return int(tag)


PATCH_NPY_MEDIA = ("application/octet-stream", "application/x-npy")
"""Content types of an ``.npy`` patch body (one that starts with the NPY magic is one too)."""
CORNER_PATTERN = f"^{NATURAL_PATTERN}$"


def _patch_values(
    body: bytes, media: str, query: tuple[str | None, str | None], geometry: MapGeometry
) -> tuple[int, int, np.ndarray]:
    """A patch body as ``(top, left, values)`` in the service's rows, checked against the
    map (in a thread of the pool): the one place that tells the four forms apart.

    An ``.npy`` body (by its content type or its magic) with ``query``'s ``top`` and
    ``left``; else JSON: a :class:`WorldPatch` (it has ``bottom_left``), a
    :class:`ProbabilityPatch` (it has ``values``) or a :class:`GridUpdate`.
    """
    if media in PATCH_NPY_MEDIA or body.startswith(NPY_MAGIC):
        top, left = _query_corner(query)
        values = _npy_values(body, geometry)
        return _placed(top, left, values, geometry, "query")
    for name, text in zip(("top", "left"), query, strict=True):
        if text is not None:
            raise InputError.at(
                name,
                f"{name} in the query is for an .npy body; a JSON patch gives its rectangle "
                "in the body",
                "query",
            )
    try:
        document = pydantic_core.from_json(body)
    except ValueError as exc:
        raise InputError.at("body", f"the body is not valid JSON: {exc}", pointer="") from None
    model: type[GridUpdate | ProbabilityPatch | WorldPatch] = GridUpdate
    if isinstance(document, dict) and "bottom_left" in document:
        model = WorldPatch
    elif isinstance(document, dict) and "values" in document:
        model = ProbabilityPatch
    try:
        patch = model.model_validate(document)
    except ValidationError as exc:
        raise InputError(field_errors(exc.errors(), "body")) from None
    if isinstance(patch, GridUpdate):
        return _grid_update(patch, geometry.height, geometry.width)
    if isinstance(patch, WorldPatch):
        return _world_patch(patch, geometry)
    return _placed(patch.top, patch.left, patch.values, geometry, "body")


def _grid_update(patch: GridUpdate, height: int, width: int) -> tuple[int, int, np.ndarray]:
    """A ``map_msgs/OccupancyGridUpdate``'s rectangle in the service's rows."""
    if len(patch.data) != patch.width * patch.height:
        raise InputError.at(
            "data",
            f"has {len(patch.data)} values but width x height = {patch.width} x "
            f"{patch.height} = {patch.width * patch.height}",
        )
    for name, first, size, limit in (
        ("width", patch.x, patch.width, width),
        ("height", patch.y, patch.height, height),
    ):
        if first + size > limit:
            start = "x" if name == "width" else "y"
            raise InputError.at(
                name,
                f"{start} + {name} = {first + size} is past the map's {name} of {limit}",
            )
    values = occupancy_grid_values(np.array(patch.data), patch.height, patch.width, patch.unknown)
    return height - patch.y - patch.height, patch.x, values


def _placed(
    top: int, left: int, values: np.ndarray, geometry: MapGeometry, location: Location
) -> tuple[int, int, np.ndarray]:
    """Rows of values from ``(top, left)``, which must fit in the map (422 naming ``top`` or
    ``left`` in ``location`` when they run past it)."""
    for name, first, size, limit in (
        ("top", top, values.shape[0], geometry.height),
        ("left", left, values.shape[1], geometry.width),
    ):
        if first + size > limit:
            what = "rows" if name == "top" else "columns"
            raise InputError.at(
                name,
                f"{name} + the {size} {what} of values = {first + size} is past the map's "
                f"{limit} {what}",
                location,
            )
    return top, left, values


def _query_corner(query: tuple[str | None, str | None]) -> tuple[int, int]:
    """The ``top`` and ``left`` of an ``.npy`` patch's query, through mapio's integer parser."""
    corner = []
    for name, text in zip(("top", "left"), query, strict=True):
        if text is None:
            raise InputError.at(
                name,
                f"{name} is required with an .npy body: the query gives the cell of the "
                "array's first value as top (its row) and left (its column), ?top=10&left=40",
                "query",
            )
        try:
            corner.append(parse_int(text, name, minimum=0))
        except InvalidValueError as exc:
            raise InputError.at(exc.field, exc.reason, "query") from None
    return corner[0], corner[1]


def _npy_values(body: bytes, geometry: MapGeometry) -> np.ndarray:
    """An ``.npy`` body's values: read by mapio's reader as an upload's ``.npy`` is (no
    pickle, its header checked before its data, at most the map's cells), then checked
    as JSON rows are. Errors name ``body`` (it is not JSON: no pointer)."""
    cells = geometry.height * geometry.width
    try:
        array = load_npy(body, max_cells=cells)
    except MapTooLargeError as exc:
        raise _form_error(
            "body",
            f"the .npy array is {exc.height} x {exc.width} = {exc.height * exc.width} cells, "
            f"more than the map's {geometry.height} x {geometry.width} = {cells}",
        ) from None
    except MapFileError as exc:
        raise _form_error("body", exc.reason) from None
    values = np.ascontiguousarray(array, dtype=np.float64)
    del array
    bad = first_bad_probability(values)
    if bad is not None:
        raise _form_error("body", bad[0])
    return values


def _world_patch(patch: WorldPatch, geometry: MapGeometry) -> tuple[int, int, np.ndarray]:
    """A :class:`WorldPatch`'s rectangle in cells: its bottom-left cell is the one holding
    ``bottom_left`` (:func:`app.inputs.world_cell`, as for a start in metres)."""
    bottom, left = world_cell(
        geometry, "bottom_left", patch.bottom_left, "body", "give top and left (cells) instead"
    )
    rows, cols = patch.values.shape
    if rows > bottom + 1:
        raise InputError.at(
            "values",
            f"values has {rows} rows, but bottom_left is in row {bottom} of the map, so only "
            f"{bottom + 1} fit up to the top row (the last row of values is bottom_left's)",
        )
    if left + cols > geometry.width:
        raise InputError.at(
            "values",
            f"values has {cols} columns, but bottom_left is in column {left} of the map's "
            f"{geometry.width}, so only {geometry.width - left} fit",
        )
    return bottom - rows + 1, left, patch.values


_PATCH_NPY_DOC = (
    "A NumPy `.npy` 2-D array of p(occupied) in [0, 1] (float; bool and integer arrays are "
    "read as numbers), row 0 the top row, placed with its first value at the query's `top` "
    "and `left`; also sent as `application/x-npy`, or under any content type when it starts "
    "with the NPY magic. Read as an uploaded `.npy` is: never unpickled, its header checked "
    "first."
)


@router.patch(
    "/maps/{map_id}",
    response_model=MapPatched,
    responses={
        **MAP_ERRORS,
        412: problem_doc("`If-Match` names another version than the map's: get it again."),
        422: problem_doc(
            "The patch is not a rectangle of valid values inside the map, or it is in metres "
            "on a map without a world frame; the problem names the field."
        ),
        503: problem_doc("The map store is unreachable; try again after Retry-After."),
        507: problem_doc("The store has no room for the patch."),
    },
    openapi_extra={
        "requestBody": {
            "required": True,
            "description": "JSON (**GridUpdate**, **ProbabilityPatch** or **WorldPatch**), or "
            + _PATCH_NPY_DOC,
            "content": {
                "application/json": {
                    "schema": {
                        "oneOf": [
                            _schema("GridUpdate"),
                            _schema("ProbabilityPatch"),
                            _schema("WorldPatch"),
                        ]
                    }
                },
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}},
            },
        }
    },
)
async def patch_map(
    record: MapRecordDep,
    request: Request,
    planning: PlanningDep,
    response: Response,
    if_match: Annotated[
        str | None,
        Header(description="Patch only if the map is at this version (its ETag); else 412."),
    ] = None,
    top: Annotated[
        str | None,
        Query(
            pattern=CORNER_PATTERN,
            description="With an `.npy` body (required then, refused otherwise): the row of "
            "the array's first row (row 0 is the top row).",
            examples=["10"],
        ),
    ] = None,
    left: Annotated[
        str | None,
        Query(
            pattern=CORNER_PATTERN,
            description="With an `.npy` body (required then, refused otherwise): the column "
            "of the array's first column.",
            examples=["40"],
        ),
    ] = None,
) -> MapPatched:
    """Give a rectangle of the map new values: the map's next version.

    The body is one of four forms:

    - a ROS `map_msgs/OccupancyGridUpdate` as JSON (**GridUpdate**: `x`, `y`, `width`,
      `height`, `data` with -1 or 0..100, rows from the bottom, as in an OccupancyGrid
      upload);
    - probabilities in cells (**ProbabilityPatch**: `top`, `left`, `values`: rows from
      the top);
    - probabilities in metres (**WorldPatch**, maps with a world frame and yaw 0:
      `bottom_left` `{"x", "y"}`, the point whose cell is the rectangle's bottom-left one,
      and `values`, rows from the top as in a map_server image above its origin);
    - an `.npy` array of probabilities (`application/octet-stream`), row 0 the top row,
      its first cell at the query's `top` and `left`.

    Plans and streams started after the answer plan on the new version (their
    `map_version` says so); the planner processes update the map's tables for the
    rectangle only. A bad patch is refused with 422 naming the field, and the version
    stays.
    """
    began = time.monotonic()
    require_grid(record.geometry, "PATCH")
    expected = _expected_version(if_match)
    media = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    body = await request.body()
    top_row, left_col, values = await run_in_threadpool(
        _patch_values, body, media, (top, left), record.geometry
    )
    stored = await planning.patch(record, top_row, left_col, values, expected)
    response.headers["ETag"] = _etag(stored.version)
    rows, cols = values.shape
    return MapPatched(
        id=stored.id,
        version=stored.version,
        region=PatchRegion(top=top_row, left=left_col, height=rows, width=cols),
        elapsed_ms=round((time.monotonic() - began) * 1000.0, 3),
    )


def _npy(occupancy: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, occupancy.astype(np.float32), allow_pickle=False)
    return buffer.getvalue()


@router.get(
    "/maps/{map_id}/grid.npy",
    response_class=Response,
    responses={
        200: {
            "description": "A NumPy `.npy` file: float32, shape (height, width), row 0 first.",
            "content": {
                "application/octet-stream": {"schema": {"type": "string", "format": "binary"}}
            },
        },
        **MAP_ERRORS,
    },
)
async def map_grid(record: MapRecordDep, planning: PlanningDep) -> Response:
    """The stored grid of p(occupied), as parsed, for checking an upload (`np.load`)."""
    occupancy = await run_in_threadpool(planning.store.occupancy, record.id)
    return Response(
        await run_in_threadpool(_npy, occupancy),
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="{record.id}.npy"'},
    )


@router.delete("/maps/{map_id}", status_code=204, responses=MAP_ERRORS)
async def delete_map(map_id: str, planning: PlanningDep) -> Response:
    """Forget a map and free its memory (streams already running on it finish first)."""
    await planning.delete(map_id)
    return Response(status_code=204)
