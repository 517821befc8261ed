"""Plan streams: a stream job's items, from a planner process, as server-sent events.

The planner runs in a worker process (:mod:`app.worker`), which makes each
refinement's JSON; this generator only forwards it. A stream ends

- with ``event: done`` and reason ``optimal`` when the planner reaches T_W;
- with ``event: done`` and reason ``deadline`` when the deadline passes, even
  while a refinement is being computed (the job is cancelled);
- with ``event: done`` and reason ``shutdown`` when the service is stopping
  (SIGTERM): the client resumes elsewhere with ``Last-Event-ID``;
- with ``event: error``, a problem body with ``last_seq``: status 503 if the
  planner's process died (another takes over: resume with ``Last-Event-ID``),
  500 if planning failed;
- silently when the client goes away.

:func:`open_stream` holds a stream's lifetime: it submits the job, and when
the request ends, however it ends, cancels the job and logs how far it got.
That is the request's teardown, not the generator's ``finally``: a server
may drop a generator without closing it (cancelled while it waits to send),
and such a generator is only closed when the garbage collector finds it.

The events are framed here, as bytes around the worker's JSON, and sent by a
plain streaming response: FastAPI's own SSE response runs two tasks and two
channels per stream and builds a model per event, and on a 2-core machine
the web process's CPU per stream is what a burst of clients waits for. A
stream that has sent nothing for PING_INTERVAL_S sends a ``: ping`` comment.

Resuming (``Last-Event-ID: k``) re-runs the planner, which is deterministic,
and skips refinements 1..k, so the client gets k+1 first, from any replica.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator, Iterator
from contextlib import contextmanager
from dataclasses import dataclass, field
from typing import Literal

from fastapi import Request
from fastapi.responses import StreamingResponse

from app.protocol import Died, Ended, Item, Refined, StreamJob
from app.schemas import StreamDone
from app.web.pool import JobHandle, PlannerPool
from app.web.problems import problem

log = logging.getLogger("qtree.stream")

DISCONNECT_POLL_S = 0.25
"""How often a waiting stream checks whether its client is still there."""

PING_INTERVAL_S = 15.0
"""A stream that has sent nothing for this long sends a comment, so proxies keep it open."""

PING = b": ping\n\n"

DONE_REASONS = frozenset({"optimal", "infeasible", "deadline", "time_limit"})
"""The planner's ends a stream reports with ``event: done`` (others: the client left)."""

Wake = Literal["gone", "deadline", "shutdown", "ping"]
"""Why a stream stopped waiting for its next item, when no item came."""


class EventStream(StreamingResponse):
    """A ``text/event-stream`` response (its media type is also what the API docs show)."""

    media_type = "text/event-stream"


@dataclass
class OpenStream:
    """An admitted stream: its job in the pool, what it plans, and how far it got.

    ``reason`` is why it ended ("cancelled" unless the events say otherwise:
    the client left, or was cut off); ``last_seq`` the last refinement sent.
    """

    handle: JobHandle
    job: StreamJob
    map_id: str
    reason: str = "cancelled"
    last_seq: int = field(init=False)

    def __post_init__(self) -> None:
        self.last_seq = self.job.resume_after


@contextmanager
def open_stream(pool: PlannerPool, job: StreamJob, map_id: str) -> Iterator[OpenStream]:
    """A stream's lifetime: the job submitted, then cancelled and logged when this exits."""
    opened = OpenStream(handle=pool.submit(job), job=job, map_id=map_id)
    fields = {"stream": opened.handle.id, "map": map_id}
    worker = opened.handle.worker
    started = {
        **fields,
        "resume_after": job.resume_after,
        "worker_pid": None if worker is None else worker.process.pid,  # None: queued
    }
    log.info("planner started", extra={"fields": started})
    try:
        yield opened
    finally:
        pool.cancel(opened.handle)
        stopped = {
            **fields,
            "reason": opened.reason,
            "refinements": opened.last_seq,
            "duration_ms": _ms(time.monotonic() - job.began),
        }
        log.info("planner stopped", extra={"fields": stopped})


def _ms(seconds: float) -> float:
    return round(seconds * 1000.0, 3)


def _event(event: bytes, data: bytes, seq: int | None = None) -> bytes:
    """One server-sent event; ``data`` is one line of JSON, which has no raw newline."""
    tail = b"\n" if seq is None else b"\nid: %d\n" % seq
    return b"event: " + event + b"\ndata: " + data + tail + b"\n"


def _done(reason: str, refinements: int, began: float) -> bytes:
    data = StreamDone(
        reason=reason, refinements=refinements, elapsed_ms=_ms(time.monotonic() - began)
    )
    return _event(b"done", data.model_dump_json().encode())


def _error(status: int, detail: str, last_seq: int) -> bytes:
    body = problem(status, detail, last_seq=last_seq)
    return _event(b"error", body.model_dump_json(exclude_none=True).encode())


async def _next_item(
    opened: OpenStream, request: Request, shutdown: asyncio.Event, ping_at: float
) -> Item | Wake:
    """The job's next item, or why there is none: the client left, the deadline, shutdown, ping.

    Waits at most DISCONNECT_POLL_S at a time, then checks the shutdown flag and
    whether the client is gone (for servers that do not cancel a stream whose
    client left). A timer, not a task per item: this runs for every event.
    """
    items = opened.handle.items
    deadline = opened.job.deadline
    while True:
        if shutdown.is_set():
            return "shutdown"
        now = time.monotonic()
        if deadline is not None and now >= deadline:
            return "deadline"
        if now >= ping_at:
            return "ping"
        if not items.empty():
            return items.get_nowait()
        wait = min(DISCONNECT_POLL_S, ping_at - now)
        if deadline is not None:
            wait = min(wait, deadline - now)
        with contextlib.suppress(TimeoutError):
            async with asyncio.timeout(wait):
                return await items.get()
        if await request.is_disconnected():
            return "gone"


async def plan_events(
    opened: OpenStream, request: Request, shutdown: asyncio.Event
) -> AsyncIterator[bytes]:
    """The events of one stream (see the module docstring); they record how it ends."""
    job = opened.job
    while True:
        item = await _next_item(opened, request, shutdown, time.monotonic() + PING_INTERVAL_S)
        if item == "gone":
            return
        if item == "ping":
            yield PING
            continue
        match item:
            case "deadline" | "shutdown":
                opened.reason = item
                yield _done(opened.reason, opened.last_seq, job.began)
                return
            case Refined(seq=seq, data=data):
                opened.last_seq = seq
                yield _event(b"refinement", data, seq)
            case Ended(reason, last_seq):
                opened.reason, opened.last_seq = reason, last_seq
                if reason in DONE_REASONS:
                    yield _done(reason, last_seq, job.began)
                return
            case Died():
                opened.reason = "planner died"
                detail = "the planner process died during the stream; resume with Last-Event-ID"
                yield _error(503, detail, opened.last_seq)
                return
            case _:
                opened.reason = "error"
                yield _error(500, "planning failed; see the service log", opened.last_seq)
                return


def event_stream(opened: OpenStream, request: Request, shutdown: asyncio.Event) -> EventStream:
    """The response of a plan stream: its events as they come, which proxies must not buffer."""
    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return EventStream(plan_events(opened, request, shutdown), headers=headers)
