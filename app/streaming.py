"""Plan streams: a stream job's items, from a planner process, as server-sent events.

The planner runs in a worker process (:mod:`app.workers`), which makes each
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
from typing import Any, Literal

from fastapi import Request
from fastapi.sse import ServerSentEvent

from app.pool import DIED, JobHandle, PlannerPool
from app.problems import problem
from app.schemas import StreamDone
from app.workers import END, REFINEMENT, StreamJob

log = logging.getLogger("qtree.stream")

DISCONNECT_POLL_S = 0.25
"""How often a waiting stream checks whether its client is still there."""

Wake = Literal["gone", "deadline", "shutdown"]
"""Why a stream stopped waiting for its next item, when no item came."""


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


def _done(reason: str, refinements: int, began: float) -> ServerSentEvent:
    data = StreamDone(
        reason=reason, refinements=refinements, elapsed_ms=_ms(time.monotonic() - began)
    )
    return ServerSentEvent(event="done", raw_data=data.model_dump_json())


def _error(status: int, detail: str, last_seq: int) -> ServerSentEvent:
    body: dict[str, Any] = problem(status, detail, last_seq=last_seq).model_dump(
        mode="json", exclude_none=True
    )
    return ServerSentEvent(event="error", data=body)


async def _next_item(
    opened: OpenStream, request: Request, shutdown: asyncio.Event
) -> tuple[Any, ...] | Wake:
    """The job's next item, or why there is none: the client left, the deadline, shutdown.

    While waiting, checks every DISCONNECT_POLL_S whether the client is gone,
    for servers that do not cancel a stream whose client disconnected.
    """
    items = opened.handle.items
    deadline = opened.job.deadline
    while True:
        if shutdown.is_set():
            return "shutdown"
        now = time.monotonic()
        if deadline is not None and now >= deadline:
            return "deadline"
        if not items.empty():
            return items.get_nowait()
        wait = DISCONNECT_POLL_S if deadline is None else min(DISCONNECT_POLL_S, deadline - now)
        getting = asyncio.ensure_future(items.get())
        stopping = asyncio.ensure_future(shutdown.wait())
        try:
            await asyncio.wait({getting, stopping}, timeout=wait, return_when="FIRST_COMPLETED")
        finally:  # also when this stream is cancelled: leave no task waiting behind
            stopping.cancel()
            getting.cancel()
        with contextlib.suppress(asyncio.CancelledError):
            await getting
        if not getting.cancelled():  # it had its item before the cancel: keep it
            return getting.result()
        if not shutdown.is_set() and await request.is_disconnected():
            return "gone"


async def plan_events(
    opened: OpenStream, request: Request, shutdown: asyncio.Event
) -> AsyncIterator[ServerSentEvent]:
    """The events of one stream (see the module docstring); they record how it ends."""
    job = opened.job
    while True:
        item = await _next_item(opened, request, shutdown)
        if item == "gone":
            return
        if item in ("deadline", "shutdown"):
            opened.reason = str(item)
            yield _done(opened.reason, opened.last_seq, job.began)
            return
        kind = item[0]
        if kind == REFINEMENT:
            _, opened.last_seq, data = item
            seq = str(opened.last_seq)
            yield ServerSentEvent(event="refinement", id=seq, raw_data=data.decode())
        elif kind == END:
            _, opened.reason, opened.last_seq = item
            if opened.reason in ("optimal", "deadline"):
                yield _done(opened.reason, opened.last_seq, job.began)
            return
        elif kind == DIED:
            opened.reason = "planner died"
            detail = "the planner process died during the stream; resume with Last-Event-ID"
            yield _error(503, detail, opened.last_seq)
            return
        else:
            opened.reason = "error"
            yield _error(500, "planning failed; see the service log", opened.last_seq)
            return
