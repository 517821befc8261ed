"""Routes: maps, plans, plan streams and abstractions.

Every call into planner_core runs off the event loop: sync routes run in
FastAPI's thread pool, uploads hand their parsing to it, and streams run the
planner in a thread of their own (:mod:`app.streaming`). Multipart uploads are
read by Starlette (python-multipart; file parts over 1 MiB spill to a temporary
file, written from the thread pool) and decoded by
:func:`mapio.read_map` in a worker thread.
"""

from __future__ import annotations

import io
import json
import re
from collections.abc import AsyncIterable, AsyncIterator
from contextlib import aclosing
from dataclasses import dataclass
from typing import Annotated, Any

import numpy as np
import pydantic_core
from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import ValidationError
from starlette.datastructures import UploadFile

from app.deps import EntryDep, SettingsDep, StoreDep, StreamsDep
from app.problems import InputError, Location, field_errors, planner_inputs
from app.schemas import (
    Abstraction,
    FieldError,
    GridTooLargeError,
    Health,
    MapFileUpload,
    MapInfo,
    MapList,
    MapUpload,
    Plan,
    PlanRequest,
    StreamRequest,
    WorldPoint,
)
from app.store import MapEntry, MapStore
from app.streaming import StreamLease, StreamRegistry, StreamSpec, plan_events
from mapio import MapFileError, MapTooLargeError, read_map, world_to_cell
from planner_core import CostParameters, PlanningProblem, plan, prepare_map

router = APIRouter()


def _problem(description: str) -> dict[str, Any]:
    return {"description": description}


MAP_ERRORS: dict[int | str, dict[str, Any]] = {404: _problem("No map has this id.")}
INPUT_ERRORS: dict[int | str, dict[str, Any]] = {
    **MAP_ERRORS,
    422: _problem("An input is invalid; the problem names the field and the reason."),
}


# ---------------------------------------------------------------------------- health


@router.get("/healthz", response_model=Health, tags=["health"])
def healthz() -> Health:
    """Liveness probe: answers 200 while the process serves requests."""
    return Health(status="ok")


# ------------------------------------------------------------------------------ maps


def _store_upload(body: bytes, store: MapStore, max_cells: int) -> MapEntry:
    """Parse, validate and prepare an uploaded map, then store it (in a worker thread)."""
    try:
        document = pydantic_core.from_json(body)
    except ValueError as exc:
        raise InputError.at("body", f"the body is not valid JSON: {exc}", pointer="") from None
    try:
        upload = MapUpload.model_validate(document, context={"max_cells": max_cells})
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
    with planner_inputs("body"):
        pmap = prepare_map(upload.occupancy)
    return store.add(pmap, upload.name)


FILE_PARTS = ("file", "yaml")
"""Form fields that carry bytes; ``yaml`` may also be a text field."""


def _form_error(field: str, reason: str) -> InputError:
    """An invalid multipart field (no JSON pointer: the body is not JSON)."""
    return InputError([FieldError(field=field, location="body", reason=reason)])


async def _read_form(request: Request) -> dict[str, Any]:
    """The upload's form fields, file parts read to bytes (on the event loop, I/O only)."""
    fields: dict[str, Any] = {}
    file_name: str | None = None
    # Bounds past the four known fields leave room to name an unexpected one.
    async with request.form(max_files=4, max_fields=8) as form:
        for key, value in form.multi_items():
            if key in fields:
                raise _form_error(key, f"is given more than once; send one {key!r} part")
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
        fields["name"] = file_name[:200]
    return fields


def _store_map_file(fields: dict[str, Any], store: MapStore, max_cells: int) -> MapEntry:
    """Decode, validate and prepare an uploaded map file, then store it (in a worker thread)."""
    try:
        upload = MapFileUpload.model_validate(fields)
    except ValidationError as exc:
        errors = [
            e.model_copy(update={"pointer": None}) for e in field_errors(exc.errors(), "body")
        ]
        raise InputError(errors) from None
    name = upload.name
    try:
        loaded = read_map(upload.file, upload.yaml, unknown=upload.unknown, max_cells=max_cells)
    except MapTooLargeError as exc:
        raise GridTooLargeError(exc.height, exc.width, exc.max_cells) from None
    except MapFileError as exc:
        raise _form_error(exc.field, str(exc)) from None
    # Drop the file's bytes before the tables are computed: the fields are ours.
    del upload
    fields.clear()
    with planner_inputs("body"):
        pmap = prepare_map(loaded.occupancy)
    return store.add(
        pmap,
        name,
        resolution=loaded.resolution,
        origin=loaded.origin,
        source_format=loaded.source_format,  # type: ignore[arg-type]
    )


def _schema(model: str) -> dict[str, str]:
    return {"$ref": f"#/components/schemas/{model}"}


@router.post(
    "/maps",
    status_code=201,
    response_model=MapInfo,
    tags=["maps"],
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
        400: _problem("The multipart body is malformed (no boundary, too many parts)."),
        413: _problem("The body or the grid is over the configured limits."),
        415: _problem("The body is neither JSON nor multipart/form-data."),
        422: _problem(
            "The grid or the map file is malformed; the problem names the field (occupancy, "
            "file, yaml, name, unknown) and says what is wrong and where (row and column, "
            "line, byte, header field)."
        ),
    },
)
async def create_map(
    request: Request, response: Response, store: StoreDep, settings: SettingsDep
) -> MapInfo:
    """Store a probabilistic occupancy grid (JSON body: **MapUpload**) or a map file
    (multipart/form-data: **MapFileUpload**).

    A map file's format is detected from its content; its grid is stored with
    row 0 the top row of the picture, and its `resolution` and `origin` are
    kept (`GET /maps/{id}/grid.npy` returns the grid as parsed). The grid is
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
        entry = await run_in_threadpool(_store_map_file, fields, store, max_cells)
    elif media == "application/json" or media.endswith("+json"):
        body = await request.body()
        entry = await run_in_threadpool(_store_upload, body, store, max_cells)
    else:
        raise HTTPException(
            415,
            "the map must be sent as JSON (Content-Type: application/json) or as a file "
            f"upload (multipart/form-data, field 'file'), not {media!r}",
        )
    response.headers["Location"] = f"/maps/{entry.info.id}"
    return entry.info


@router.get("/maps", response_model=MapList, tags=["maps"])
async def list_maps(store: StoreDep) -> MapList:
    """Every stored map, oldest first."""
    return MapList(maps=[entry.info for entry in store.list()])


@router.get("/maps/{map_id}", response_model=MapInfo, tags=["maps"], responses=MAP_ERRORS)
async def get_map(entry: EntryDep) -> MapInfo:
    """One stored map."""
    return entry.info


def _npy(entry: MapEntry) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, entry.pmap.grid.occupancy.astype(np.float32), allow_pickle=False)
    return buffer.getvalue()


@router.get(
    "/maps/{map_id}/grid.npy",
    response_class=Response,
    tags=["maps"],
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
def map_grid(entry: EntryDep) -> Response:
    """The stored grid of p(occupied), as parsed, for checking an upload (`np.load`)."""
    return Response(
        _npy(entry),
        media_type="application/octet-stream",
        headers={"Content-Disposition": f'attachment; filename="{entry.info.id}.npy"'},
    )


@router.delete("/maps/{map_id}", status_code=204, tags=["maps"], responses=MAP_ERRORS)
async def delete_map(map_id: str, store: StoreDep) -> Response:
    """Forget a map and free its memory (streams already running on it finish first)."""
    store.delete(map_id)
    return Response(status_code=204)


# ----------------------------------------------------------------------------- plans


Endpoint = tuple[int, int] | WorldPoint
"""A start or goal as the request gave it: a cell, or a point in metres."""


def _world_cell(info: MapInfo, name: str, point: WorldPoint, location: Location) -> tuple[int, int]:
    """The cell holding a point in metres; 422 naming ``name`` if it has none."""
    problem = info.frame_problem()
    if problem is not None:
        raise InputError.at(name, f"{name} is given in metres, but {problem}", location)
    assert info.resolution is not None and info.origin is not None
    try:
        return world_to_cell(
            point.x, point.y, info.height, info.resolution, info.origin, width=info.width
        )
    except ValueError:
        (ox, oy, _), res = info.origin, info.resolution
        raise InputError.at(
            name,
            f"{name} ({point.x:g}, {point.y:g}) m is outside the map, which covers "
            f"x in [{ox:g}, {ox + info.width * res:g}) and y in [{oy:g}, "
            f"{oy + info.height * res:g}) m",
            location,
        ) from None


def _cell(entry: MapEntry, name: str, point: Endpoint, location: Location) -> tuple[int, int]:
    """A start or goal as a cell of the map (422 naming ``name`` when it is off the map)."""
    if isinstance(point, WorldPoint):
        return _world_cell(entry.info, name, point, location)
    grid = entry.pmap.grid
    cell = (int(point[0]), int(point[1]))
    if not grid.contains(cell):
        raise InputError.at(
            name,
            f"{name} {cell} is outside the map of {grid.height} x {grid.width} cells",
            location,
        )
    return cell


def _problem_for(
    entry: MapEntry,
    start: Endpoint,
    goal: Endpoint,
    epsilon: float,
    lambda1: float,
    lambda2: float,
    location: Location,
    names: tuple[str, str] = ("start", "goal"),
) -> PlanningProblem:
    """The planning problem of a request; ``names`` are the fields start and goal came in."""
    start_cell = _cell(entry, names[0], start, location)
    goal_cell = _cell(entry, names[1], goal, location)
    with planner_inputs(location):
        params = CostParameters(epsilon=epsilon, lambda1=lambda1, lambda2=lambda2)
    return PlanningProblem(start=start_cell, goal=goal_cell, params=params)


@router.post("/maps/{map_id}/plan", response_model=Plan, tags=["plans"], responses=INPUT_ERRORS)
def plan_once(body: PlanRequest, entry: EntryDep) -> Plan:
    """The optimal path on T_beta, or on the finest tree T_W when beta is null or absent.

    On T_W the path is the optimal finest-resolution path (`optimal: true`).
    """
    problem = _problem_for(
        entry, body.start, body.goal, body.epsilon, body.lambda1, body.lambda2, "body"
    )
    costs = entry.costs(problem.params)
    with planner_inputs("body"):
        refinement = plan(entry.pmap, problem, beta=body.beta, costs=costs)
    return Plan.from_refinement(refinement, entry.info)


# ---------------------------------------------------------------------------- streams

CELL_PATTERN = r"^\s*\d+\s*,\s*\d+\s*$"
_CELL_QUERY = re.compile(r"\s*(\d+)\s*,\s*(\d+)\s*")
_NUMBER = r"[-+]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][-+]?\d+)?"
POINT_PATTERN = rf"^\s*{_NUMBER}\s*,\s*{_NUMBER}\s*$"

STREAM_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": (
            "`text/event-stream`: one `event: refinement` per refinement (`id:` its sequence "
            "number from 1, data: **StreamRefinement**), then one `event: done` (data: "
            "**StreamDone**); a failure sends `event: error` (data: **Problem**) and ends "
            "the stream. Comment lines (`: ping`) keep idle connections open."
        ),
    },
    **INPUT_ERRORS,
    503: _problem("Every stream slot is busy; retry after `Retry-After` seconds."),
}

LastEventId = Annotated[
    int | None,
    Header(
        alias="Last-Event-ID",
        ge=0,
        description="Resume: the id of the last refinement received; the stream sends k+1 first.",
    ),
]


@dataclass(frozen=True)
class OpenStream:
    spec: StreamSpec
    lease: StreamLease


def _open(
    entry: MapEntry,
    problem: PlanningProblem,
    deadline: float | None,
    last_event_id: int | None,
    streams: StreamRegistry,
) -> OpenStream:
    spec = StreamSpec(
        entry=entry, problem=problem, deadline=deadline, resume_after=last_event_id or 0
    )
    return OpenStream(spec=spec, lease=streams.acquire())


def _query_endpoint(name: str, cell: str | None, xy: str | None) -> tuple[str, Endpoint]:
    """The start or goal of a stream's query: ``name=row,col`` or ``name_xy=x,y``."""
    if cell is not None and xy is not None:
        raise InputError.at(
            f"{name}_xy",
            f"{name} is given twice: as a cell ({name}={cell}) and in metres ({name}_xy={xy}); "
            "give one of them",
            "query",
        )
    if xy is not None:
        x, y = (float(v) for v in xy.split(","))
        try:
            return f"{name}_xy", WorldPoint(x=x, y=y)
        except ValidationError:
            raise InputError.at(
                f"{name}_xy", f"{name}_xy ({xy}) must be finite numbers (metres)", "query"
            ) from None
    if cell is None:
        raise InputError.at(
            name,
            f"{name} is required: give {name}=row,col (a cell) or {name}_xy=x,y (metres)",
            "query",
        )
    match = _CELL_QUERY.fullmatch(cell)
    assert match is not None  # the Query pattern checked it
    return name, (int(match[1]), int(match[2]))


_XY_HELP = " Maps with a resolution only; not together with `{name}`."


async def open_query_stream(
    entry: EntryDep,
    streams: StreamsDep,
    start: Annotated[
        str | None,
        Query(pattern=CELL_PATTERN, description="Start cell as `row,col`.", examples=["4,4"]),
    ] = None,
    goal: Annotated[
        str | None,
        Query(pattern=CELL_PATTERN, description="Goal cell as `row,col`.", examples=["123,123"]),
    ] = None,
    start_xy: Annotated[
        str | None,
        Query(
            pattern=POINT_PATTERN,
            description="Start in metres as `x,y`." + _XY_HELP.format(name="start"),
            examples=["-2,-0.5"],
        ),
    ] = None,
    goal_xy: Annotated[
        str | None,
        Query(
            pattern=POINT_PATTERN,
            description="Goal in metres as `x,y`." + _XY_HELP.format(name="goal"),
            examples=["1.5,-1.5"],
        ),
    ] = None,
    last_event_id: LastEventId = None,
    epsilon: Annotated[float, Query(ge=0.0, le=1.0)] = 0.5,
    lambda1: Annotated[float, Query(gt=0.0, le=1.0)] = 0.001,
    lambda2: Annotated[float, Query(ge=0.0, le=1.0)] = 1.0,
    deadline: Annotated[
        float | None, Query(gt=0.0, description="Seconds; the stream then ends with the best.")
    ] = None,
) -> AsyncIterator[OpenStream]:
    start_name, start_point = _query_endpoint("start", start, start_xy)
    goal_name, goal_point = _query_endpoint("goal", goal, goal_xy)
    problem = _problem_for(
        entry,
        start_point,
        goal_point,
        epsilon,
        lambda1,
        lambda2,
        "query",
        names=(start_name, goal_name),
    )
    opened = _open(entry, problem, deadline, last_event_id, streams)
    try:
        yield opened
    finally:
        opened.lease.release()


async def open_body_stream(
    body: StreamRequest, entry: EntryDep, streams: StreamsDep, last_event_id: LastEventId = None
) -> AsyncIterator[OpenStream]:
    problem = _problem_for(
        entry, body.start, body.goal, body.epsilon, body.lambda1, body.lambda2, "body"
    )
    opened = _open(entry, problem, body.deadline, last_event_id, streams)
    try:
        yield opened
    finally:
        opened.lease.release()


async def _events(
    opened: OpenStream, streams: StreamRegistry, request: Request
) -> AsyncIterator[ServerSentEvent]:
    async with aclosing(plan_events(opened.spec, opened.lease, streams, request)) as events:
        async for event in events:
            yield event


@router.get(
    "/maps/{map_id}/plan/stream",
    response_class=EventSourceResponse,
    tags=["plans"],
    responses=STREAM_RESPONSES,
)
async def stream_plan(
    request: Request,
    opened: Annotated[OpenStream, Depends(open_query_stream)],
    streams: StreamsDep,
) -> AsyncIterable[ServerSentEvent]:
    """Stream progressively refined paths while the planner's beta(t) schedule advances.

    EventSource-friendly: `new EventSource('/maps/demo/plan/stream?start=4,4&goal=123,123')`;
    on a map with a resolution, `?start_xy=-2,-0.5&goal_xy=1.5,-1.5` gives them in metres.
    Costs never rise from one refinement to the next; without a deadline the
    last refinement is the optimum on T_W (`optimal: true`). Close the
    EventSource on `done`, or it reconnects (and gets only `done` again).
    """
    async for event in _events(opened, streams, request):
        yield event


@router.post(
    "/maps/{map_id}/plan/stream",
    response_class=EventSourceResponse,
    tags=["plans"],
    responses=STREAM_RESPONSES,
)
async def stream_plan_post(
    request: Request,
    opened: Annotated[OpenStream, Depends(open_body_stream)],
    streams: StreamsDep,
) -> AsyncIterable[ServerSentEvent]:
    """The plan stream, with the plan body plus an optional `deadline` (see the GET)."""
    async for event in _events(opened, streams, request):
        yield event


# ----------------------------------------------------------------------- abstraction


def _abstraction_json(entry: MapEntry, beta: float | None, params: CostParameters) -> bytes:
    with planner_inputs("query"):
        leaves = entry.pmap.leaves(beta)
    costs = entry.costs(params)
    rows, cols, sizes = entry.pmap.blocks(leaves)
    document = {
        "beta": beta,
        "vertices": int(leaves.size),
        "compression": leaves.size / entry.pmap.grid.real_cells,
        "leaves": [
            {"row": r, "col": c, "size": s, "cost": cost, "obstacle": obstacle}
            for r, c, s, cost, obstacle in zip(
                rows.tolist(),
                cols.tolist(),
                sizes.tolist(),
                costs.cost(leaves).tolist(),
                costs.obstacle(leaves).tolist(),
                strict=True,
            )
        ],
    }
    return json.dumps(document, allow_nan=False, separators=(",", ":")).encode()


@router.get(
    "/maps/{map_id}/abstraction",
    response_model=Abstraction,
    tags=["plans"],
    responses=INPUT_ERRORS,
)
def abstraction(
    entry: EntryDep,
    beta: Annotated[
        float | None, Query(gt=0.0, description="The tree's beta; absent: the finest tree T_W.")
    ] = None,
    epsilon: Annotated[float, Query(ge=0.0, le=1.0)] = 0.5,
    lambda1: Annotated[float, Query(gt=0.0, le=1.0)] = 0.001,
    lambda2: Annotated[float, Query(ge=0.0, le=1.0)] = 1.0,
) -> Response:
    """The leaves of T_beta with their block costs and epsilon-obstacle flags, for drawing."""
    with planner_inputs("query"):
        params = CostParameters(epsilon=epsilon, lambda1=lambda1, lambda2=lambda2)
    return Response(_abstraction_json(entry, beta, params), media_type="application/json")
