"""Plan streams over real HTTP against a uvicorn process (httpx with httpx-sse).

The server's JSON log lines (stderr) tell when a stream's planner thread
starts and stops, and why; that is how these tests see that a disconnect or a
deadline really stops the work.
"""

from __future__ import annotations

import asyncio
import itertools
import json
import threading
import time
from collections.abc import Awaitable, Callable, Iterator
from dataclasses import dataclass
from datetime import UTC, datetime
from typing import Any

import httpx
import numpy as np
import pytest
from fields import ANYTIME_EPSILON, smooth_field
from httpx_sse import connect_sse
from live import Server, live_server
from reference import reference_cell_costs, reference_finest_cost
from starlette.requests import Request
from starlette.types import Message, Receive, Scope, Send

import app.web.middleware
from app.demo import demo_occupancy
from app.protocol import MapVersion, StreamJob
from app.web.middleware import STARTS_AT_ONCE, StreamStarts
from app.web.pool import JobHandle
from app.web.store import MapRecord
from app.web.streaming import OpenStream, plan_events
from planner_core import PlanningProblem

CLIENT_TIMEOUT = httpx.Timeout(120.0)
BIG = 1024


@pytest.fixture(scope="module")
def server() -> Iterator[Server]:
    with live_server(QTREE_MAX_CONCURRENT_PLANS="4") as srv:
        yield srv


@pytest.fixture
def client(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c:
        yield c


def big_occupancy() -> np.ndarray:
    """A deterministic 1024 x 1024 smooth field, free corners: its stream at epsilon 0.49
    has five refinements over a few hundred milliseconds."""
    return smooth_field(BIG, 7)


@pytest.fixture(scope="module")
def big_map(server: Server) -> str:
    body = json.dumps({"name": "big", "occupancy": big_occupancy().tolist()})
    with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c:
        response = c.post("/maps", content=body, headers={"content-type": "application/json"})
    assert response.status_code == 201, response.text
    return response.json()["id"]


BIG_QUERY = {"start": "0,0", "goal": f"{BIG - 1},{BIG - 1}", "epsilon": ANYTIME_EPSILON}
DEMO_EPSILON = 0.4
"""At epsilon 0.4 the demo plan has three refinements (see ``tests/fields.py``)."""
DEMO_QUERY = {"start": "4,4", "goal": "123,123", "epsilon": DEMO_EPSILON}
DEMO_BODY = {"start": [4, 4], "goal": [123, 123], "epsilon": DEMO_EPSILON}


@dataclass
class Event:
    event: str
    id: str
    data: dict[str, Any]


def stream(
    client: httpx.Client, method: str, url: str, **kwargs: Any
) -> tuple[list[Event], httpx.Response]:
    """Every event of a stream, read to its end."""
    events = []
    with connect_sse(client, method, url, **kwargs) as source:
        response = source.response
        assert response.status_code == 200, response.read()
        assert response.headers["content-type"].startswith("text/event-stream")
        for sse in source.iter_sse():
            events.append(Event(sse.event, sse.id, json.loads(sse.data)))
    return events, response


def split(events: list[Event]) -> tuple[list[Event], Event]:
    """The refinements and the final event; nothing may follow ``done``."""
    assert events, "the stream sent no event"
    *refinements, last = events
    assert all(e.event == "refinement" for e in refinements), [e.event for e in events]
    assert last.event == "done", last
    return refinements, last


def comparable(event: Event) -> dict[str, Any]:
    return {k: v for k, v in event.data.items() if k != "elapsed_ms"}


def check_refinements(refinements: list[Event], first_seq: int = 1) -> None:
    """Ids are ``1-k`` (the map's first version), k counting up from ``first_seq``; data
    carries the same version and seq; costs never rise."""
    assert [e.id for e in refinements] == [
        f"1-{k}" for k in range(first_seq, first_seq + len(refinements))
    ]
    assert [f"{e.data['map_version']}-{e.data['seq']}" for e in refinements] == [
        e.id for e in refinements
    ]
    costs = [e.data["cost"] for e in refinements]
    assert all(b <= a for a, b in itertools.pairwise(costs)), costs
    times = [e.data["elapsed_ms"] for e in refinements]
    assert times == sorted(times)
    for e in refinements:
        plan_keys = {"beta", "vertices", "compression", "cost", "feasible", "optimal", "tree"}
        plan_keys |= {"infeasible", "map_version"}
        stream_keys = {"epsilon_obstacles", "path", "seq", "elapsed_ms", "tree_changes"}
        stream_keys.add("kept_from")
        assert plan_keys | stream_keys == set(e.data)
        assert e.data["tree_changes"] is None
        assert (e.data["tree"]["kind"] == "T_W") == e.data["optimal"]


# ------------------------------------------------------------------------ the stream


@pytest.fixture(scope="module")
def demo_run(server: Server) -> list[Event]:
    with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c:
        events, _ = stream(c, "GET", "/maps/demo/plan/stream", params=DEMO_QUERY)
    return events


def test_stream_sends_refinements_in_order_with_falling_costs_to_the_optimum(
    demo_run: list[Event], client: httpx.Client
) -> None:
    refinements, done = split(demo_run)
    assert len(refinements) >= 2
    check_refinements(refinements)
    assert all(not e.data["optimal"] for e in refinements[:-1])
    last = refinements[-1].data
    assert last["optimal"] is True
    assert done.data["reason"] == "optimal"
    assert done.data["refinements"] == len(refinements)
    assert done.data["elapsed_ms"] >= refinements[-1].data["elapsed_ms"]

    c, _ = reference_cell_costs(demo_occupancy(), DEMO_EPSILON, 0.001, 1.0)
    optimum = reference_finest_cost(c, (4, 4), (123, 123))
    assert last["cost"] == pytest.approx(optimum, rel=1e-9)
    once = client.post("/maps/demo/plan", json=DEMO_BODY).json()
    assert last["cost"] == once["cost"]
    # Ties: an equally cheap path may be found; both run from start to goal.
    for path in (last["path"], once["path"]):
        assert (path[0]["row"], path[0]["col"], path[-1]["row"], path[-1]["col"]) == (
            4,
            4,
            123,
            123,
        )


def test_post_stream_sends_the_same_refinements(
    demo_run: list[Event], client: httpx.Client
) -> None:
    events, _ = stream(client, "POST", "/maps/demo/plan/stream", json=DEMO_BODY)
    assert [comparable(e) for e in events[:-1]] == [comparable(e) for e in demo_run[:-1]]
    assert events[-1].data["reason"] == "optimal"


def test_stream_with_other_parameters(client: httpx.Client) -> None:
    query = {**DEMO_QUERY, "epsilon": 0.3, "lambda1": 0.5, "lambda2": 0.2}
    refinements, done = split(stream(client, "GET", "/maps/demo/plan/stream", params=query)[0])
    check_refinements(refinements)
    c, _ = reference_cell_costs(demo_occupancy(), 0.3, 0.5, 0.2)
    optimum = reference_finest_cost(c, (4, 4), (123, 123))
    assert refinements[-1].data["cost"] == pytest.approx(optimum, rel=1e-9)
    assert done.data["reason"] == "optimal"


def test_resume_with_last_event_id_sends_the_refinements_after_it(
    demo_run: list[Event], client: httpx.Client
) -> None:
    full, _ = split(demo_run)
    n = len(full)
    for k in sorted({1, n // 2, n - 1}):
        events, _ = stream(
            client,
            "GET",
            "/maps/demo/plan/stream",
            params=DEMO_QUERY,
            headers={"Last-Event-ID": f"1-{k}"},
        )
        refinements, done = split(events)
        check_refinements(refinements, first_seq=k + 1)
        assert [comparable(e) for e in refinements] == [comparable(e) for e in full[k:]]
        assert done.data == {**done.data, "reason": "optimal", "map_version": 1, "refinements": n}
    # After the last one there is nothing left but done.
    events, _ = stream(
        client,
        "POST",
        "/maps/demo/plan/stream",
        json=DEMO_BODY,
        headers={"Last-Event-ID": f"1-{n}"},
    )
    assert [e.event for e in events] == ["done"]
    assert events[0].data["refinements"] == n


# ------------------------------------------------------------------- a large map


@pytest.fixture(scope="module")
def big_run(server: Server, big_map: str) -> list[Event]:
    with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c:
        events, _ = stream(c, "GET", f"/maps/{big_map}/plan/stream", params=BIG_QUERY)
    return events


def test_large_map_stream_reaches_the_optimum(big_run: list[Event]) -> None:
    refinements, done = split(big_run)
    check_refinements(refinements)
    assert refinements[-1].data["optimal"] is True
    assert refinements[-1].data["vertices"] == BIG * BIG
    assert done.data["reason"] == "optimal"


def test_deadline_ends_the_stream_with_the_best_so_far(
    server: Server, client: httpx.Client, big_map: str, big_run: list[Event]
) -> None:
    server.wait_idle()
    mark = len(server.logs)
    full, full_done = split(big_run)
    # A quarter of what the whole plan took, so the deadline falls mid-plan; at most a
    # quarter of the second it takes warm, as a reference run slowed by a busy machine
    # (or a compile) would put the deadline past a warm run's end.
    deadline = min(0.25, max(0.02, full_done.data["elapsed_ms"] / 4000))
    events, _ = stream(
        client,
        "GET",
        f"/maps/{big_map}/plan/stream",
        params={**BIG_QUERY, "deadline": deadline},
    )
    refinements, done = split(events)
    check_refinements(refinements)
    assert done.data["reason"] == "deadline"
    assert done.data["refinements"] == len(refinements) < len(full)
    assert done.data["elapsed_ms"] >= deadline * 1000
    assert not any(e.data["optimal"] for e in refinements)
    # The best so far: the same refinements the full run started with.
    assert [comparable(e) for e in refinements] == [comparable(e) for e in full[: len(refinements)]]
    stopped = server.planner_stopped(after=mark)
    assert stopped["reason"] in ("deadline", "cancelled")
    assert stopped["refinements"] < len(full)


def test_disconnect_stops_the_planner(server: Server, big_map: str, big_run: list[Event]) -> None:
    """After the client goes away, the planner thread stops without finishing the plan.

    The whole plan takes about a second here; a machine stalled for longer than
    that between the client's close and the server noticing it could let the
    planner finish first, so a run that finished is retried, twice at most. A
    service that never stops its planner fails all three.
    """
    full, _ = split(big_run)
    outcomes = []
    for _ in range(3):
        server.wait_idle()
        mark = len(server.logs)
        with (
            httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c,
            connect_sse(c, "GET", f"/maps/{big_map}/plan/stream", params=BIG_QUERY) as source,
        ):
            first = next(source.iter_sse())
            assert first.event == "refinement" and first.id == "1-1"
        stopped = server.planner_stopped(after=mark)
        assert server.stream_ended_with_its_request(stopped, after=mark)
        outcomes.append((stopped["reason"], stopped["refinements"]))
        if stopped["reason"] == "cancelled":
            assert stopped["refinements"] < len(full)
            return
    pytest.fail(f"the planner kept running after the client left: {outcomes}")


def test_a_stream_cancelled_while_it_waits_leaves_no_task_behind() -> None:
    """A stream waiting for its next item is cancelled when its client leaves; its waiters too."""

    async def receive() -> dict[str, Any]:  # the client stays: only the cancel ends the wait
        await asyncio.Event().wait()
        return {"type": "http.disconnect"}

    async def tasks_left() -> set[asyncio.Task[Any]]:
        version = MapVersion("key", "map")
        job = StreamJob(version, PlanningProblem((0, 0), (1, 1)), None, time.monotonic(), None, 0)
        record = MapRecord("map", None, 2, 2, None, None, "json", datetime.now(UTC), "key")
        # No planning: nothing in this stream's life reaches it (no map change comes).
        opened = OpenStream(None, job, record, False, handle=JobHandle(id=1, job=job))  # type: ignore[arg-type]
        events = plan_events(opened, Request({"type": "http"}, receive), asyncio.Event())
        waiting = asyncio.ensure_future(anext(events))
        await asyncio.sleep(0.05)
        waiting.cancel()
        with pytest.raises(asyncio.CancelledError):
            await waiting
        await asyncio.sleep(0)  # a cancelled task ends on its next step
        return asyncio.all_tasks() - {asyncio.current_task()}

    assert asyncio.run(tasks_left()) == set()


def test_healthz_and_uploads_answer_while_a_stream_runs_on_a_large_map(
    server: Server, client: httpx.Client, big_map: str
) -> None:
    server.wait_idle()
    mark = len(server.logs)
    done = threading.Event()
    events: list[Event] = []

    def run_stream() -> None:
        try:
            with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c:
                events.extend(stream(c, "GET", f"/maps/{big_map}/plan/stream", params=BIG_QUERY)[0])
        finally:
            done.set()

    worker = threading.Thread(target=run_stream)
    worker.start()
    try:
        server.wait_log(lambda e: e.get("msg") == "planner started", after=mark)
        answered_during_stream = 0
        uploaded = None
        during_upload = False
        while not done.is_set():
            response = client.get("/healthz", timeout=10)
            assert response.status_code == 200
            assert response.json() == {"status": "ok"}
            if not done.is_set():
                answered_during_stream += 1
            if uploaded is None:
                uploaded = client.post("/maps", json={"occupancy": [[0.0, 0.5], [0.2, 0.1]]})
                assert uploaded.status_code == 201
                during_upload = not done.is_set()
    finally:
        worker.join(timeout=120)
    assert answered_during_stream >= 1
    assert uploaded is not None and during_upload
    assert split(events)[1].data["reason"] == "optimal"


# ----------------------------------------------------------------- stream set-up in turn


def run_through_starts(
    setups: list[Callable[[], Awaitable[None]]], path: str = "/maps/m/plan/stream"
) -> list[tuple[str, int]]:
    """Send request i through StreamStarts, with ``setups[i]`` as its set-up; all at once.

    Returns what the inner app saw, in order: ("in", i) when request i got
    past the middleware, ("out", i) when it sent its response's start (after
    its set-up) or its set-up failed. Fails if the requests do not all end
    within 5 s.
    """
    seen: list[tuple[str, int]] = []

    async def inner(scope: Scope, receive: Receive, send: Send) -> None:
        number = scope["number"]
        seen.append(("in", number))
        try:
            await setups[number]()
        finally:
            seen.append(("out", number))
        await send({"type": "http.response.start", "status": 200, "headers": []})
        await asyncio.sleep(0.01)  # streaming: no longer holding a set-up slot
        await send({"type": "http.response.body", "body": b"", "more_body": False})

    async def main() -> None:
        starts = StreamStarts(inner)

        async def receive() -> Message:
            return {"type": "http.disconnect"}

        async def send(message: Message) -> None:
            pass

        requests = (
            starts({"type": "http", "path": path, "number": i}, receive, send)
            for i in range(len(setups))
        )
        await asyncio.wait_for(asyncio.gather(*requests, return_exceptions=True), 5)

    asyncio.run(main())
    return seen


def most_at_once(seen: list[tuple[str, int]]) -> int:
    inside = most = 0
    for what, _ in seen:
        inside += 1 if what == "in" else -1
        most = max(most, inside)
    return most


def test_stream_requests_are_set_up_a_few_at_a_time_in_arrival_order(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    # A stalled machine: no early release by the hold timer.
    monkeypatch.setattr(app.web.middleware, "START_HOLD_S", 60.0)

    async def setup() -> None:
        await asyncio.sleep(0.002)

    seen = run_through_starts([setup] * 10)
    assert most_at_once(seen) == STARTS_AT_ONCE
    assert [n for what, n in seen if what == "in"] == list(range(10))


def waiting_setups(count: int) -> list[Callable[[], Awaitable[None]]]:
    """``count`` set-ups that wait until a last one, which frees them, gets in."""
    gate: list[asyncio.Event] = []

    async def waits() -> None:
        gate.append(asyncio.Event())
        await gate[-1].wait()

    async def frees() -> None:
        for event in gate:
            event.set()

    return [waits] * count + [frees]


def test_a_set_up_that_waits_long_lets_the_next_ones_in() -> None:
    """A stream whose map is being prepared holds its slot for START_HOLD_S at most."""
    seen = run_through_starts(waiting_setups(STARTS_AT_ONCE))
    assert ("out", STARTS_AT_ONCE) in seen


def test_other_requests_and_failed_set_ups_hold_no_slot(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(app.web.middleware, "START_HOLD_S", 60.0)  # longer than run_through_starts

    seen = run_through_starts(waiting_setups(2 * STARTS_AT_ONCE), path="/healthz")
    assert most_at_once(seen) == 2 * STARTS_AT_ONCE + 1

    async def fails() -> None:
        raise RuntimeError("refused")

    seen = run_through_starts([fails] * (2 * STARTS_AT_ONCE + 1))
    assert len(seen) == 2 * (2 * STARTS_AT_ONCE + 1)
