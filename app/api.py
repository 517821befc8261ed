"""Routes: maps, plans, plan streams and abstractions.

Every call into planner_core runs off the event loop: sync routes run in
FastAPI's thread pool, uploads hand their parsing to it, and streams run the
planner in a thread of their own (:mod:`app.streaming`).
"""

from __future__ import annotations

import json
import re
from collections.abc import AsyncIterable, AsyncIterator
from contextlib import aclosing
from dataclasses import dataclass
from typing import Annotated, Any

import pydantic_core
from fastapi import APIRouter, Depends, Header, HTTPException, Query, Request, Response
from fastapi.concurrency import run_in_threadpool
from fastapi.sse import EventSourceResponse, ServerSentEvent
from pydantic import ValidationError

from app.deps import EntryDep, SettingsDep, StoreDep, StreamsDep
from app.problems import InputError, Location, field_errors, planner_inputs
from app.schemas import (
    Abstraction,
    Health,
    MapInfo,
    MapList,
    MapUpload,
    Plan,
    PlanRequest,
    StreamRequest,
)
from app.store import MapEntry, MapStore
from app.streaming import StreamLease, StreamRegistry, StreamSpec, plan_events
from planner_core import CostParameters, PlanningProblem, plan, prepare_map
from planner_core.grid import node_blocks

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
        raise InputError(field_errors(exc.errors(), "body")) from None
    with planner_inputs("body"):
        pmap = prepare_map(upload.occupancy)
    return store.add(pmap, upload.name)


@router.post(
    "/maps",
    status_code=201,
    response_model=MapInfo,
    tags=["maps"],
    openapi_extra={
        "requestBody": {
            "required": True,
            "content": {"application/json": {"schema": {"$ref": "#/components/schemas/MapUpload"}}},
        }
    },
    responses={
        201: {
            "description": "Stored; `Location` is the map's URL.",
            "headers": {
                "Location": {"schema": {"type": "string"}, "example": "/maps/3f9c2a1b7d4e"}
            },
        },
        413: _problem("The body or the grid is over the configured limits."),
        415: _problem("The body is not JSON."),
        422: _problem("The grid is malformed; the problem names the row and column."),
    },
)
async def create_map(
    request: Request, response: Response, store: StoreDep, settings: SettingsDep
) -> MapInfo:
    """Store a probabilistic occupancy grid (body: **MapUpload**).

    The grid is validated and its information tables (Delta I_Y, Delta I_X)
    and expansion thresholds are computed here, off the event loop, with the
    cost table of the default parameters; the map is immutable afterwards.
    """
    content_type = request.headers.get("content-type", "application/json")
    media = content_type.split(";", 1)[0].strip().lower()
    if media != "application/json" and not media.endswith("+json"):
        raise HTTPException(
            415, f"the map must be sent as JSON (Content-Type: application/json), not {media!r}"
        )
    body = await request.body()
    entry = await run_in_threadpool(_store_upload, body, store, settings.max_cells_per_map)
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


@router.delete("/maps/{map_id}", status_code=204, tags=["maps"], responses=MAP_ERRORS)
async def delete_map(map_id: str, store: StoreDep) -> Response:
    """Forget a map and free its memory (streams already running on it finish first)."""
    store.delete(map_id)
    return Response(status_code=204)


# ----------------------------------------------------------------------------- plans


def _inside(entry: MapEntry, name: str, cell: tuple[int, int], location: Location) -> None:
    grid = entry.pmap.grid
    if not grid.contains(cell):
        raise InputError.at(
            name,
            f"{name} {tuple(cell)} is outside the map of {grid.height} x {grid.width} cells",
            location,
        )


def _problem_for(
    entry: MapEntry,
    start: tuple[int, int],
    goal: tuple[int, int],
    epsilon: float,
    lambda1: float,
    lambda2: float,
    location: Location,
) -> PlanningProblem:
    _inside(entry, "start", start, location)
    _inside(entry, "goal", goal, location)
    with planner_inputs(location):
        params = CostParameters(epsilon=epsilon, lambda1=lambda1, lambda2=lambda2)
    return PlanningProblem(start=tuple(start), goal=tuple(goal), params=params)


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
    return Plan.from_refinement(refinement)


# ---------------------------------------------------------------------------- streams

CELL_PATTERN = r"^\s*\d+\s*,\s*\d+\s*$"
_CELL_QUERY = re.compile(r"\s*(\d+)\s*,\s*(\d+)\s*")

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


async def open_query_stream(
    entry: EntryDep,
    streams: StreamsDep,
    start: Annotated[
        str, Query(pattern=CELL_PATTERN, description="Start cell as `row,col`.", examples=["4,4"])
    ],
    goal: Annotated[
        str,
        Query(pattern=CELL_PATTERN, description="Goal cell as `row,col`.", examples=["123,123"]),
    ],
    last_event_id: LastEventId = None,
    epsilon: Annotated[float, Query(ge=0.0, le=1.0)] = 0.5,
    lambda1: Annotated[float, Query(gt=0.0, le=1.0)] = 0.001,
    lambda2: Annotated[float, Query(ge=0.0, le=1.0)] = 1.0,
    deadline: Annotated[
        float | None, Query(gt=0.0, description="Seconds; the stream then ends with the best.")
    ] = None,
) -> AsyncIterator[OpenStream]:
    cells = [_CELL_QUERY.fullmatch(value) for value in (start, goal)]
    (r0, c0), (r1, c1) = ((int(m[1]), int(m[2])) for m in cells)
    problem = _problem_for(entry, (r0, c0), (r1, c1), epsilon, lambda1, lambda2, "query")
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

    EventSource-friendly: `new EventSource('/maps/demo/plan/stream?start=4,4&goal=123,123')`.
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
    rows, cols, sizes = node_blocks(leaves, entry.pmap.grid.levels)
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
