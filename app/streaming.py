"""Plan streams: the anytime planner's refinements as server-sent events.

The planner runs in its own thread and hands each refinement, already turned
into JSON, to the event loop through an asyncio queue; the SSE generator
only forwards them, so the event loop never does planning work.

A stream ends

- with ``event: done`` and reason ``optimal`` when the planner reaches T_W;
- with ``event: done`` and reason ``deadline`` when the deadline passes, even
  while a refinement is still being computed: refinements finished before the
  deadline are sent, and the planner thread is told to stop after its
  current step;
- with ``event: error`` (a problem body) if the planner fails;
- silently when the client goes away: the planner thread is told to stop, and
  it does so before its next refinement.

Resuming (``Last-Event-ID: k``) re-runs the planner, which is deterministic,
and skips refinements 1..k, so the client gets k+1 first; nothing is kept
between connections.
"""

from __future__ import annotations

import asyncio
import logging
import threading
import time
from collections.abc import AsyncIterator, Callable
from dataclasses import dataclass
from typing import Any

from fastapi import Request
from fastapi.sse import ServerSentEvent

from app.problems import PlannersBusyError, problem
from app.schemas import PathShape, Plan, StreamDone, StreamRefinement
from app.store import MapEntry
from planner_core import AnytimePlanner, PlanningProblem, Termination

log = logging.getLogger("qtree.stream")

DISCONNECT_POLL_S = 0.25
"""How often a waiting stream checks whether its client is still there."""


class StreamLease:
    """A stream slot, held by the request and by its planner thread.

    The slot frees when the last holder releases it, so a stream counts
    against the cap until its planner thread has stopped too.
    """

    def __init__(self, registry: StreamRegistry) -> None:
        self._registry = registry
        self._holders = 1
        self._lock = threading.Lock()

    def hold(self) -> None:
        with self._lock:
            if self._holders == 0:
                raise RuntimeError("the stream slot was already freed")
            self._holders += 1

    def release(self) -> None:
        with self._lock:
            self._holders -= 1
            freed = self._holders == 0
        if freed:
            self._registry._free()


class StreamRegistry:
    """The cap on concurrent plan streams, and a count of running planner threads."""

    def __init__(self, capacity: int, retry_after: int) -> None:
        self.capacity = capacity
        self.retry_after = retry_after
        self._in_use = 0
        self._planners = 0
        self._started = 0
        self._lock = threading.Lock()

    def acquire(self) -> StreamLease:
        """A slot for a new stream; :class:`PlannersBusyError` when all are taken."""
        with self._lock:
            if self._in_use >= self.capacity:
                raise PlannersBusyError(self.capacity, self.retry_after)
            self._in_use += 1
        return StreamLease(self)

    def _free(self) -> None:
        with self._lock:
            self._in_use -= 1

    def _planner_started(self) -> int:
        with self._lock:
            self._planners += 1
            self._started += 1
            return self._started

    def _planner_stopped(self) -> None:
        with self._lock:
            self._planners -= 1

    @property
    def in_use(self) -> int:
        """Slots taken by open streams (or by planner threads still stopping)."""
        with self._lock:
            return self._in_use

    @property
    def planners_running(self) -> int:
        """Planner threads currently running."""
        with self._lock:
            return self._planners

    @property
    def planners_started(self) -> int:
        """Planner threads started since the service began."""
        with self._lock:
            return self._started


@dataclass(frozen=True)
class StreamSpec:
    """What one stream plans: the map, the problem, the deadline, where to resume, and the
    shape of its paths."""

    entry: MapEntry
    problem: PlanningProblem
    deadline: float | None
    resume_after: int
    shape: PathShape


@dataclass(frozen=True)
class _Item:
    kind: str  # "refinement" | "end" | "error"
    at: float  # time.monotonic() when the planner thread produced it
    seq: int = 0
    data: str = ""
    reason: str = ""


def _ms(seconds: float) -> float:
    return round(seconds * 1000.0, 3)


def _run_planner(
    number: int,
    spec: StreamSpec,
    cancel: threading.Event,
    post: Callable[[_Item], None],
    began: float,
    deadline_at: float | None,
    registry: StreamRegistry,
    lease: StreamLease,
) -> None:
    """Body of a planner thread: plan, post each refinement, post how it ended."""
    produced = 0
    reason = "error"
    fields = {"stream": number, "map": spec.entry.info.id}
    log.info("planner started", extra={"fields": {**fields, "resume_after": spec.resume_after}})
    try:
        costs = spec.entry.costs(spec.problem.params)
        planner = AnytimePlanner(spec.entry.pmap, spec.problem, costs=costs)
        termination = Termination(deadline=deadline_at, cancelled=cancel.is_set)
        for ref in planner.refinements(termination):
            produced += 1
            if produced <= spec.resume_after:
                continue
            now = time.monotonic()
            event = StreamRefinement(
                **Plan.fields_from(ref, spec.entry.frame), seq=produced, elapsed_ms=_ms(now - began)
            )
            event = spec.shape.apply(event)
            post(_Item("refinement", now, seq=produced, data=event.model_dump_json()))
        reason = planner.stop_reason or "error"
        post(_Item("end", time.monotonic(), seq=produced, reason=reason))
    except Exception:
        log.exception("planner failed", extra={"fields": fields})
        post(_Item("error", time.monotonic()))
    finally:
        registry._planner_stopped()
        lease.release()
        log.info(
            "planner stopped",
            extra={
                "fields": {
                    **fields,
                    "reason": reason,
                    "refinements": produced,
                    "duration_ms": _ms(time.monotonic() - began),
                }
            },
        )


def _done(reason: str, refinements: int, began: float) -> ServerSentEvent:
    data = StreamDone(
        reason=reason, refinements=refinements, elapsed_ms=_ms(time.monotonic() - began)
    )
    return ServerSentEvent(event="done", raw_data=data.model_dump_json())


def _error_event() -> ServerSentEvent:
    body: dict[str, Any] = problem(500, "planning failed; see the service log").model_dump(
        mode="json", exclude_none=True
    )
    return ServerSentEvent(event="error", data=body)


_CLIENT_GONE = _Item("gone", 0.0)


async def _next_item(
    queue: asyncio.Queue[_Item], deadline_at: float | None, request: Request
) -> _Item | None:
    """The planner's next item; None once the deadline has passed; _CLIENT_GONE on disconnect.

    While waiting, checks every DISCONNECT_POLL_S whether the client is gone,
    for servers that do not cancel a stream whose client disconnected.
    """
    while True:
        try:
            return queue.get_nowait()
        except asyncio.QueueEmpty:
            pass
        now = time.monotonic()
        if deadline_at is not None and now >= deadline_at:
            return None
        wait = DISCONNECT_POLL_S
        if deadline_at is not None:
            wait = min(wait, deadline_at - now)
        try:
            return await asyncio.wait_for(queue.get(), wait)
        except TimeoutError:
            if await request.is_disconnected():
                return _CLIENT_GONE


async def plan_events(
    spec: StreamSpec, lease: StreamLease, registry: StreamRegistry, request: Request
) -> AsyncIterator[ServerSentEvent]:
    """The events of one stream (see the module docstring)."""
    loop = asyncio.get_running_loop()
    queue: asyncio.Queue[_Item] = asyncio.Queue()
    cancel = threading.Event()
    began = time.monotonic()
    deadline_at = None if spec.deadline is None else began + spec.deadline

    def post(item: _Item) -> None:
        try:
            loop.call_soon_threadsafe(queue.put_nowait, item)
        except RuntimeError:  # the loop has closed: nobody is listening any more
            cancel.set()

    lease.hold()
    number = registry._planner_started()
    worker = threading.Thread(
        target=_run_planner,
        args=(number, spec, cancel, post, began, deadline_at, registry, lease),
        name=f"planner-{spec.entry.info.id}-{number}",
        daemon=True,
    )
    try:
        worker.start()
    except BaseException:
        registry._planner_stopped()
        lease.release()
        raise

    last_seq = spec.resume_after
    try:
        while True:
            item = await _next_item(queue, deadline_at, request)
            if item is _CLIENT_GONE:
                return
            if item is None or (deadline_at is not None and item.at > deadline_at):
                cancel.set()
                yield _done("deadline", last_seq, began)
                return
            if item.kind == "refinement":
                yield ServerSentEvent(event="refinement", id=str(item.seq), raw_data=item.data)
                last_seq = item.seq
            elif item.kind == "end":
                if item.reason in ("optimal", "deadline"):
                    yield _done(item.reason, item.seq, began)
                return
            else:
                yield _error_event()
                return
    finally:
        cancel.set()
