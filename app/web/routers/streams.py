"""Plan streams: progressively refined paths as server-sent events (GET or POST)."""

from __future__ import annotations

import time
from collections.abc import AsyncIterator
from dataclasses import dataclass
from typing import Annotated, Any

from fastapi import APIRouter, Depends, Header, Query, Request
from pydantic import BeforeValidator

from app.errors import InputError
from app.inputs import Endpoint, cost_parameters, planning_problem
from app.protocol import StreamJob
from app.schemas import (
    DEADLINE_DOC,
    FOLLOW_DOC,
    TREE_CHANGES_DOC,
    PathShape,
    Seconds,
    StreamRequest,
    WorldPoint,
)
from app.web.deps import CostQueryDep, MapRecordDep, PathShapeDep, PlanningDep
from app.web.problems import BODY_ERRORS, BUSY, INPUT_ERRORS
from app.web.store import MapRecord
from app.web.streaming import EventStream, OpenStream, event_stream, open_stream
from mapio import (
    NATURAL_PATTERN,
    NUMBER_PATTERN,
    InvalidValueError,
    excerpt,
    list_pattern,
    parse_float,
    parse_int,
)
from planner_core import PlanningProblem

CELL_PATTERN = f"{list_pattern(NATURAL_PATTERN, 2)}|{list_pattern(NATURAL_PATTERN, 3)}"
POINT_PATTERN = f"{list_pattern(NUMBER_PATTERN, 2)}|{list_pattern(NUMBER_PATTERN, 3)}"
QUERY_POINT_CHARS = 100

STREAM_RESPONSES: dict[int | str, dict[str, Any]] = {
    200: {
        "description": (
            "`text/event-stream`: one `event: refinement` per refinement (`id:` "
            "`{map_version}-{seq}`, seq from 1; data: **StreamRefinement**), then one "
            "`event: done` (data: **StreamDone**). When the map gets a new version, "
            "`event: map` (id `{version}-0`, data: **MapChanged**), then the refinements on "
            "it. With `follow`, each version's end is `event: settled` (data: "
            "**StreamSettled**) and the stream stays open; a new version may begin from the "
            "last optimum's path (`kept_from`, ids `{version}-{seq}-{earlier version}`). A "
            "failure sends `event: error` (data: **Problem**) and ends the stream. Comment "
            "lines (`: ping`) keep idle connections open."
        ),
    },
    **INPUT_ERRORS,
    **BUSY,
}

router = APIRouter(tags=["plans"], responses=STREAM_RESPONSES)


@dataclass(frozen=True)
class EventId:
    """A stream event's id as ``Last-Event-ID`` gives it back: ``{map_version}-{seq}``, or
    ``{map_version}-{seq}-{seed}`` when the refinements on the version began from the
    optimum of version ``seed`` (:func:`app.web.streaming.event_id`)."""

    version: int
    seq: int
    seed: int | None = None


def _event_id(value: object) -> object:
    """A Last-Event-ID header, ``v-k`` or ``v-k-u``, through mapio's integer parser (ASCII
    digits, int64)."""
    if value is None:
        return None
    text = str(value)
    parts = text.split("-")
    if len(parts) not in (2, 3):
        raise InvalidValueError(
            "Last-Event-ID",
            f"must be the id of the last event received, map version and refinement as "
            f"'3-7' (or '3-1-2'), got {excerpt(text)}",
        )
    minimums = (1, 0, 1)[: len(parts)]  # a version, a refinement (0: the map event), a version
    return EventId(
        *(
            parse_int(part, "Last-Event-ID", minimum=m)
            for part, m in zip(parts, minimums, strict=True)
        )
    )


LastEventId = Annotated[
    EventId | None,
    BeforeValidator(_event_id),
    Header(
        alias="Last-Event-ID",
        description="Resume: the id of the last event received (`{map_version}-{seq}`, or "
        "`{map_version}-{seq}-{version}`). On the same version the stream sends refinement "
        "seq + 1 first; if the map has moved on, it sends `event: map`, then the "
        "refinements on the current version.",
    ),
]


def _stream_job(
    record: MapRecord,
    problem: PlanningProblem,
    deadline: float | None,
    last_event_id: EventId | None,
    tree_changes: bool,
    shape: PathShape,
) -> tuple[StreamJob, int | None]:
    """A stream's job on the map's version, and the version a resume named if the map is
    no longer at it; the clock starts here, before the map is made ready."""
    began = time.monotonic()
    resume_after, moved_from, resumed_seed = 0, None, None
    if last_event_id is not None:
        if last_event_id.version == record.version:
            resume_after, resumed_seed = last_event_id.seq, last_event_id.seed
        else:
            moved_from = last_event_id.version
    job = StreamJob(
        map=record.at,
        problem=problem,
        frame=record.frame,
        began=began,
        deadline=None if deadline is None else began + deadline,
        resume_after=resume_after,
        resumed_seed=resumed_seed,
        tree_changes=tree_changes,
        shape=shape,
    )
    return job, moved_from


def _query_endpoint(name: str, cell: str | None, xy: str | None) -> tuple[str, Endpoint]:
    """The start or goal of a stream's query: ``name=row,col`` or ``name_xy=x,y``; on a voxel
    map ``name=x,y,z`` (a voxel) or ``name_xy=x,y,z`` (metres).

    The patterns of the query parameters admit only ASCII digits; the numbers
    are read by mapio's parsers, like every number of a map file.
    """
    if cell is not None and xy is not None:
        raise InputError.at(
            f"{name}_xy",
            f"{name} is given twice: as a cell ({name}={excerpt(cell)}) and in metres "
            f"({name}_xy={excerpt(xy)}); give one of them",
            "query",
        )
    if cell is None and xy is None:
        raise InputError.at(
            name,
            f"{name} is required: give {name}=row,col (a cell) or {name}_xy=x,y (metres)",
            "query",
        )
    field = name if xy is None else f"{name}_xy"
    parse = parse_int if xy is None else parse_float
    try:
        numbers = [parse(part, field) for part in (cell or xy or "").split(",")]
    except InvalidValueError as exc:
        raise InputError.at(exc.field, exc.reason, "query") from None
    if xy is None:
        return field, tuple(int(n) for n in numbers)
    return field, WorldPoint(x=numbers[0], y=numbers[1], z=numbers[2] if numbers[2:] else None)


_XY_HELP = " Maps with a resolution only; not together with `{name}`."


async def open_query_stream(
    record: MapRecordDep,
    params: CostQueryDep,
    planning: PlanningDep,
    shape: PathShapeDep,
    start: Annotated[
        str | None,
        Query(
            pattern=CELL_PATTERN,
            max_length=QUERY_POINT_CHARS,
            description="Start cell as `row,col` (a voxel as `x,y,z` on a voxel map).",
            examples=["4,4"],
        ),
    ] = None,
    goal: Annotated[
        str | None,
        Query(
            pattern=CELL_PATTERN,
            max_length=QUERY_POINT_CHARS,
            description="Goal cell as `row,col` (a voxel as `x,y,z` on a voxel map).",
            examples=["123,123"],
        ),
    ] = None,
    start_xy: Annotated[
        str | None,
        Query(
            pattern=POINT_PATTERN,
            max_length=QUERY_POINT_CHARS,
            description="Start in metres as `x,y` (`x,y,z` on a voxel map)."
            + _XY_HELP.format(name="start"),
            examples=["-2,-0.5"],
        ),
    ] = None,
    goal_xy: Annotated[
        str | None,
        Query(
            pattern=POINT_PATTERN,
            max_length=QUERY_POINT_CHARS,
            description="Goal in metres as `x,y` (`x,y,z` on a voxel map)."
            + _XY_HELP.format(name="goal"),
            examples=["1.5,-1.5"],
        ),
    ] = None,
    last_event_id: LastEventId = None,
    deadline: Annotated[Seconds | None, Query(description=DEADLINE_DOC)] = None,
    tree_changes: Annotated[bool, Query(description=TREE_CHANGES_DOC)] = False,
    follow: Annotated[bool, Query(description=FOLLOW_DOC)] = False,
) -> AsyncIterator[OpenStream]:
    start_name, start_point = _query_endpoint("start", start, start_xy)
    goal_name, goal_point = _query_endpoint("goal", goal, goal_xy)
    problem = planning_problem(
        record.geometry, start_point, goal_point, params, "query", names=(start_name, goal_name)
    )
    job, moved_from = _stream_job(record, problem, deadline, last_event_id, tree_changes, shape)
    async with open_stream(planning, record, job, follow, moved_from) as opened:
        yield opened  # 503 before this when no slot is free


async def open_body_stream(
    body: StreamRequest,
    record: MapRecordDep,
    planning: PlanningDep,
    shape: PathShapeDep,
    last_event_id: LastEventId = None,
) -> AsyncIterator[OpenStream]:
    params = cost_parameters(body.epsilon, body.lambda1, body.lambda2, "body")
    problem = planning_problem(record.geometry, body.start, body.goal, params, "body")
    job, moved_from = _stream_job(
        record, problem, body.deadline, last_event_id, body.tree_changes, shape
    )
    async with open_stream(planning, record, job, body.follow, moved_from) as opened:
        yield opened


@router.get(
    "/maps/{map_id}/plan/stream",
    response_class=EventStream,
)
async def stream_plan(
    request: Request,
    opened: Annotated[OpenStream, Depends(open_query_stream)],
) -> EventStream:
    """Stream progressively refined paths while the planner's beta(t) schedule advances.

    EventSource-friendly: `new EventSource('/maps/demo/plan/stream?start=4,4&goal=123,123')`;
    on a map with a resolution, `?start_xy=-2,-0.5&goal_xy=1.5,-1.5` gives them in metres.
    Costs never rise from one refinement to the next; without a deadline the
    last refinement is the optimum on T_W (`optimal: true`). Close the
    EventSource on `done`, or it reconnects (and gets only `done` again).
    """
    return event_stream(opened, request, request.app.state.shutdown)


@router.post("/maps/{map_id}/plan/stream", response_class=EventStream, responses=BODY_ERRORS)
async def stream_plan_post(
    request: Request,
    opened: Annotated[OpenStream, Depends(open_body_stream)],
) -> EventStream:
    """The plan stream, with the plan body plus an optional `deadline` (see the GET)."""
    return event_stream(opened, request, request.app.state.shutdown)
