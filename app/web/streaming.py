"""Plan streams: a stream job's items, from a planner process, as server-sent events.

The planner runs in a worker process (:mod:`app.worker`), which makes each
refinement's JSON; this generator only forwards it. Each refinement's id is
``{map_version}-{seq}``: its map's version, and its place among the
refinements on that version (``{map_version}-{seq}-{u}`` when they began
from version u's optimum, below). A stream ends

- with ``event: done`` and reason ``optimal`` when the planner reaches T_W
  (a follow-mode stream sends ``event: settled`` instead, and waits for the
  map's next version);
- with ``event: done`` and reason ``deadline`` when the deadline passes, even
  while a refinement is being computed (the job is cancelled);
- with ``event: done`` and reason ``shutdown`` when the service is stopping
  (SIGTERM): the client resumes elsewhere with ``Last-Event-ID``;
- with ``event: error``, a problem body with ``last_event_id``: status 503 if
  the planner's process died (another takes over: resume with
  ``Last-Event-ID``), 404 if the map was deleted (through this replica), 500
  if planning failed;
- silently when the client goes away.

**Versions.** A stream hears of its map's new versions (a patch, through
this replica or another: :meth:`app.web.planning.Planning.watch`). It then
cancels its job, sends ``event: map`` (:class:`app.schemas.MapChanged`, id
``{version}-0``) and plans again on the new version, from refinement 1:
Theorem 1 holds within a version, and a new wall may make the cost rise.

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

Resuming (``Last-Event-ID: v-k``) re-runs the planner, which is
deterministic, and skips refinements 1..k when the map is still at version
v, so the client gets k+1 first, from any replica. A follow-mode stream's
run on a new version that began from its last optimum (refinement 1, with
``kept_from``: the planner's incumbent) names that version in its ids,
``v-k-u``: a resume cannot replay it without that optimum, so it sends the
one refinement left after the incumbent, the optimum (refinement 2). When
the map has moved on, the stream says so first (``event: map`` from v to the
current version) and plans on the current version from refinement 1: no
refinement of one version is ever passed off as one of another.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from dataclasses import dataclass, field, replace
from typing import Any, Literal

from fastapi import Request
from fastapi.responses import StreamingResponse

from app.files import DiskFullError
from app.protocol import Died, Ended, Item, Optimum, Refined, StreamJob
from app.schemas import MapChanged, PatchRegion, StreamDone, StreamSettled
from app.web.planning import MapWatch, Planning, Region
from app.web.pool import JobHandle, PlannersBusyError
from app.web.problems import problem
from app.web.store import MapNotFoundError, MapRecord, StoreUnavailableError

log = logging.getLogger("qtree.stream")

DISCONNECT_POLL_S = 0.25
"""How often a waiting stream checks whether its client is still there."""

PING_INTERVAL_S = 15.0
"""A stream that has sent nothing for this long sends a comment, so proxies keep it open."""

RESUBMIT_S = 0.1
"""How long a stream whose map moved on waits for a free planning slot before trying again."""

PING = b": ping\n\n"

DONE_REASONS = frozenset({"optimal", "infeasible", "deadline", "time_limit"})
"""The planner's ends a stream reports with ``event: done`` (others: the client left)."""

SETTLED_REASONS = frozenset({"optimal", "infeasible"})
"""The planner's ends after which a follow-mode stream waits for the map's next version."""

Wake = Literal["gone", "deadline", "shutdown", "ping"]
"""Why a stream stopped waiting for its next item, when no item came."""


class MapMoved:
    """Put on a stream's queue when its map has a new version (or a slot may be free to
    plan on one)."""


MOVED = MapMoved()


class EventStream(StreamingResponse):
    """A ``text/event-stream`` response (its media type is also what the API docs show)."""

    media_type = "text/event-stream"


@dataclass
class OpenStream:
    """An admitted stream: what it plans, its job on the map's current version, how far it got.

    ``handle`` is None while no job runs: a follow-mode stream waiting for the
    next version, or a stream waiting for a slot to plan on a new one; it then
    reads ``idle``. ``moved_from`` is the version a resumed stream's
    ``Last-Event-ID`` named, when the map is no longer at it (its first event
    says so). ``reason`` is why it ended ("cancelled" unless the events say
    otherwise: the client left, or was cut off); ``last_seq`` the last
    refinement sent on the job's version.
    """

    planning: Planning
    job: StreamJob
    record: MapRecord
    follow: bool
    moved_from: int | None = None
    handle: JobHandle | None = None
    idle: asyncio.Queue[Any] = field(default_factory=asyncio.Queue)
    watch: MapWatch | None = None
    reason: str = "cancelled"
    last_seq: int = field(init=False)
    optimum: Optimum | None = None
    """The feasible optimum the last job ended on: a follow-mode stream's next job keeps it
    when it still holds (:attr:`app.protocol.StreamJob.settled_on`)."""
    kept_from: int | None = None
    """The version whose optimum the last job kept, if it kept one."""
    seed: int | None = field(init=False)
    """The version whose optimum the refinements on this version began from, if they did
    (:attr:`app.protocol.Refined.seed`): event ids name it."""

    def __post_init__(self) -> None:
        self.last_seq = self.job.resume_after
        self.seed = self.job.resumed_seed

    @property
    def version(self) -> int:
        return self.job.map.version

    @property
    def items(self) -> asyncio.Queue[Any]:
        """What the stream reads next: its job's items, or markers while no job runs."""
        return self.idle if self.handle is None else self.handle.items

    def wake(self) -> None:
        self.items.put_nowait(MOVED)

    def moved(self) -> None:
        """The map has a new version, or was deleted: wake the stream, and cancel its job now.

        Every stream open on the map is told in one go (:meth:`Planning._carry`), so its
        planner process hears every cancel before any job on the new version, and patches
        the map in place rather than into a copy for a job still reading the version
        before. The stream still reads the job's queue up to the marker (what the job
        sent before it), and lets the job go there.
        """
        self.wake()
        if self.handle is not None:
            self.planning.pool.cancel(self.handle)

    def submit(self) -> JobHandle:
        """Submit the job (:class:`PlannersBusyError` when no slot is free); markers put
        while no job ran (a version heard while the last one was being made ready) go on
        its queue, so they are read next."""
        handle = self.handle = self.planning.pool.submit(self.job)
        while not self.idle.empty():
            handle.items.put_nowait(self.idle.get_nowait())
        return handle

    def ended(self) -> None:
        """The job sent its last item: read ``idle`` from now on, with any marker put on the
        job's queue after that item."""
        assert self.handle is not None, "only a running job ends"
        left, self.handle = self.handle.items, None
        while not left.empty():
            self.idle.put_nowait(left.get_nowait())

    def stop(self) -> None:
        """Cancel the running job, if any."""
        if self.handle is not None:
            self.planning.pool.cancel(self.handle)
            self.handle = None


@asynccontextmanager
async def open_stream(
    planning: Planning, record: MapRecord, job: StreamJob, follow: bool, moved_from: int | None
) -> AsyncIterator[OpenStream]:
    """A stream's lifetime: it hears of the map's versions, its job is submitted (503 when no
    slot is free), and when this exits the job is cancelled and the stream logged."""
    opened = OpenStream(planning, job, record, follow, moved_from)
    fields = {"map": record.id}
    with planning.watch(record, opened.moved) as opened.watch:
        await planning.ensure_prepared(record)
        handle = opened.submit()
        fields["stream"] = handle.id
        worker = handle.worker
        started = {
            **fields,
            "map_version": record.version,
            "resume_after": job.resume_after,
            "follow": follow,
            "worker_pid": None if worker is None else worker.process.pid,  # None: queued
        }
        log.info("planner started", extra={"fields": started})
        try:
            yield opened
        finally:
            opened.stop()
            stopped = {
                **fields,
                "reason": opened.reason,
                "map_version": opened.version,
                "refinements": opened.last_seq,
                "duration_ms": _ms(time.monotonic() - job.began),
            }
            log.info("planner stopped", extra={"fields": stopped})


def _ms(seconds: float) -> float:
    return round(seconds * 1000.0, 3)


def event_id(version: int, seq: int, seed: int | None = None) -> str:
    """The id of a stream's event: a map version and a refinement on it (0: before the first),
    and the version whose optimum the refinements on it began from, if they did."""
    return f"{version}-{seq}" if seed is None else f"{version}-{seq}-{seed}"


def _event(event: bytes, data: bytes, event_id: str | None = None) -> bytes:
    """One server-sent event; ``data`` is one line of JSON, which has no raw newline."""
    tail = b"\n" if event_id is None else b"\nid: " + event_id.encode() + b"\n"
    return b"event: " + event + b"\ndata: " + data + tail + b"\n"


def _ended(opened: OpenStream, event: Literal["done", "settled"], reason: str) -> bytes:
    """The stream's ``done``, or a follow-mode stream's ``settled`` on its version: the same
    fields, where the refinements stopped (``settled`` also says when it kept the optimum
    of an earlier version)."""
    fields: dict[str, Any] = {
        "reason": reason,
        "map_version": opened.version,
        "refinements": opened.last_seq,
        "elapsed_ms": _ms(time.monotonic() - opened.job.began),
    }
    if event == "done":
        data = StreamDone(**fields)
    else:
        data = StreamSettled(**fields, kept_from=opened.kept_from)
    return _event(event.encode(), data.model_dump_json().encode())


def _map_changed(version: int, previous: int, region: Region) -> bytes:
    top, left, bottom, right = region
    data = MapChanged(
        version=version,
        previous_version=previous,
        region=PatchRegion(top=top, left=left, height=bottom - top, width=right - left),
    )
    return _event(b"map", data.model_dump_json().encode(), event_id(version, 0))


def _error(opened: OpenStream, status: int, detail: str) -> bytes:
    last = event_id(opened.version, opened.last_seq, opened.seed)
    body = problem(status, detail, last_event_id=last)
    return _event(b"error", body.model_dump_json(exclude_none=True).encode())


async def _next_item(
    opened: OpenStream, request: Request, shutdown: asyncio.Event, ping_at: float
) -> Item | MapMoved | Wake:
    """The job's next item (or a marker: the map moved on), or why there is none: the client
    left, the deadline, shutdown, ping.

    Waits at most DISCONNECT_POLL_S at a time, then checks the shutdown flag and
    whether the client is gone (for servers that do not cancel a stream whose
    client left). A timer, not a task per item: this runs for every event.
    """
    deadline = opened.job.deadline
    while True:
        items = opened.items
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


async def _replan(opened: OpenStream) -> bytes | None:
    """Plan on the map's newest version: the ``event: map`` to send, or None when the
    version was taken already and only the job is still to submit.

    Raises
    ------
    MapNotFoundError
        If the map was deleted.
    StoreUnavailableError
        If the new version's patches are not here and the store cannot be reached.
    DiskFullError
        If they cannot be written where the planner processes read them.
    """
    assert opened.watch is not None, "a stream watches its map while it is open"
    if opened.watch.deleted:
        opened.stop()
        raise MapNotFoundError(opened.record.id)
    changed = None
    if opened.watch.region is not None:
        opened.stop()
        record, region = opened.watch.take()
        changed = _map_changed(record.version, opened.version, region)
        opened.record = record
        opened.job = replace(
            opened.job,
            map=record.at,
            resume_after=0,
            settled_on=opened.optimum if opened.follow else None,
            resumed_seed=None,
        )
        opened.last_seq, opened.seed = 0, None
        await opened.planning.ensure_prepared(record)
    if opened.handle is None:
        try:
            opened.submit()
        except PlannersBusyError:
            asyncio.get_running_loop().call_later(RESUBMIT_S, opened.wake)
    return changed


async def plan_events(
    opened: OpenStream, request: Request, shutdown: asyncio.Event
) -> AsyncIterator[bytes]:
    """The events of one stream (see the module docstring); they record how it ends."""
    if opened.moved_from is not None:
        yield _map_changed(
            opened.version,
            opened.moved_from,
            await opened.planning.changes_since(opened.record, opened.moved_from),
        )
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
                yield _ended(opened, "done", item)
                return
            case MapMoved():
                try:
                    changed = await _replan(opened)
                except MapNotFoundError as exc:
                    opened.reason = "map deleted"
                    yield _error(opened, 404, str(exc))
                    return
                except StoreUnavailableError as exc:
                    opened.reason = "store unavailable"
                    yield _error(opened, 503, str(exc))
                    return
                except DiskFullError as exc:
                    opened.reason = "disk full"
                    yield _error(
                        opened,
                        507,
                        f"{exc.strerror}: the map's new version cannot "
                        "be prepared here; resume with Last-Event-ID",
                    )
                    return
                if changed is not None:
                    yield changed
            case Refined(seq=seq, version=version, data=data, seed=seed):
                opened.last_seq, opened.seed = seq, seed
                yield _event(b"refinement", data, event_id(version, seq, seed))
            case Ended(reason, last_seq, optimum, kept):
                opened.reason, opened.last_seq = reason, last_seq
                previous = opened.optimum
                opened.optimum = optimum
                opened.kept_from = previous.version if kept and previous is not None else None
                opened.ended()
                if opened.follow and reason in SETTLED_REASONS:
                    yield _ended(opened, "settled", reason)
                    continue
                if reason in DONE_REASONS:
                    yield _ended(opened, "done", reason)
                return
            case Died():
                opened.reason = "planner died"
                detail = "the planner process died during the stream; resume with Last-Event-ID"
                yield _error(opened, 503, detail)
                return
            case _:
                opened.reason = "error"
                yield _error(opened, 500, "planning failed; see the service log")
                return


def event_stream(opened: OpenStream, request: Request, shutdown: asyncio.Event) -> EventStream:
    """The response of a plan stream: its events as they come, which proxies must not buffer."""
    headers = {"Cache-Control": "no-cache", "X-Accel-Buffering": "no"}
    return EventStream(plan_events(opened, request, shutdown), headers=headers)
