"""The planner processes behind a real service: fairness, deadlines, crashes, shutdown, memory.

Each test starts its own service (``tests/live.py``) with the number of
planner processes it needs, and watches it through HTTP, its JSON log and
``/proc``.
"""

from __future__ import annotations

import contextlib
import functools
import io
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from fields import ANYTIME_EPSILON, smooth_field
from httpx_sse import connect_sse
from live import Server, live_server

pytestmark = pytest.mark.slow  # processes of their own: see pyproject's marker

CLIENT_TIMEOUT = httpx.Timeout(120.0)
SIDE = 2048
LONG_QUERY = {"start": "0,0", "goal": f"{SIDE - 1},{SIDE - 1}", "epsilon": ANYTIME_EPSILON}
DEMO_QUERY = {"start": "4,4", "goal": "123,123"}


@functools.cache
def long_occupancy() -> np.ndarray:
    """A deterministic smooth field whose stream (``LONG_QUERY``) takes refinements and time.

    At epsilon 0.49, with no landmarks for that cost table, its T_W search between the
    corners settles about 2.4 M vertices (1 to 2 s); the first refinement comes within
    a few tens of milliseconds, six more on the way. Made once (a second's smoothing) and
    read-only, as both services of this file upload it.
    """
    occupancy = smooth_field(SIDE, 7)
    occupancy.setflags(write=False)
    return occupancy


def upload_npy(client: httpx.Client, occupancy: np.ndarray) -> str:
    buffer = io.BytesIO()
    np.save(buffer, occupancy)
    response = client.post("/maps", files={"file": ("long.npy", buffer.getvalue())})
    assert response.status_code == 201, response.text
    return response.json()["id"]


class Collected:
    """A stream read in a thread of its own: its events, and when each came."""

    def __init__(self, server: Server, path: str, params: dict[str, str]) -> None:
        self.events: list[tuple[float, str, dict[str, Any]]] = []
        self.first = threading.Event()
        self.thread = threading.Thread(target=self._read, args=(server, path, params))
        self.thread.start()

    def _read(self, server: Server, path: str, params: dict[str, str]) -> None:
        with (
            httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as client,
            connect_sse(client, "GET", path, params=params) as source,
        ):
            for sse in source.iter_sse():
                self.events.append((time.monotonic(), sse.event, json.loads(sse.data)))
                self.first.set()
                if sse.event in ("done", "error"):
                    return

    def result(self) -> list[tuple[float, str, dict[str, Any]]]:
        self.thread.join(timeout=120)
        assert not self.thread.is_alive(), "the stream did not end"
        return self.events

    @property
    def last(self) -> tuple[float, str, dict[str, Any]]:
        return self.result()[-1]


@contextlib.contextmanager
def serving_the_long_map(workers: int) -> Iterator[tuple[Server, str]]:
    """A service with ``workers`` planner processes and the long map uploaded (its id)."""
    with live_server(QTREE_WORKERS=str(workers)) as server:
        with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as client:
            map_id = upload_npy(client, long_occupancy())
        yield server, map_id


@pytest.fixture(scope="module")
def one_worker() -> Iterator[tuple[Server, str]]:
    with serving_the_long_map(1) as served:
        yield served


def test_a_new_streams_first_refinement_is_not_queued_behind_a_long_stream(
    one_worker: tuple[Server, str],
) -> None:
    server, map_id = one_worker
    long = Collected(server, f"/maps/{map_id}/plan/stream", LONG_QUERY)
    assert long.first.wait(60)
    short = Collected(server, "/maps/demo/plan/stream", DEMO_QUERY)
    short_done, long_done = short.last, long.last
    assert short_done[1] == "done" and short_done[2]["reason"] == "optimal"
    assert long_done[1] == "done" and long_done[2]["reason"] == "optimal"
    # One planner process: the short stream was interleaved, cheapest first, not queued.
    assert short_done[0] < long_done[0]
    long_refinements = [e for e in long.result() if e[1] == "refinement"]
    assert any(at > short_done[0] for at, _, _ in long_refinements)


def test_a_deadline_is_honoured_while_the_planner_is_busy(one_worker: tuple[Server, str]) -> None:
    server, map_id = one_worker
    busy = [Collected(server, f"/maps/{map_id}/plan/stream", LONG_QUERY) for _ in range(2)]
    for stream in busy:
        assert stream.first.wait(60)
    timed = Collected(server, f"/maps/{map_id}/plan/stream", {**LONG_QUERY, "deadline": "0.5"})
    at, kind, data = timed.last
    assert kind == "done" and data["reason"] == "deadline"
    assert data["elapsed_ms"] >= 500
    # Where a client resumes: the last refinement sent, or none (a machine so loaded that
    # even the first one missed the half second; the order below is what must hold).
    refinements = [e for e in timed.result() if e[1] == "refinement"]
    assert data["refinements"] == (refinements[-1][2]["seq"] if refinements else 0)
    # Honoured, not queued: the same plan, started later, ended before either busy one.
    for stream in busy:
        ended, kind, data = stream.last
        assert kind == "done" and data["reason"] == "optimal"
        assert at < ended


def test_no_tree_changes_event_passes_a_megabyte_on_the_largest_map(
    one_worker: tuple[Server, str],
) -> None:
    """The long map is the largest the default settings accept (2048^2); its larger trees'
    changes are left out (`omitted`), and every event stays under 1 MB (counted bytes)."""
    server, map_id = one_worker
    sizes, omitted, complete = [], 0, 0
    params = {**LONG_QUERY, "tree_changes": "true"}
    with (
        httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as client,
        connect_sse(client, "GET", f"/maps/{map_id}/plan/stream", params=params) as source,
    ):
        for sse in source.iter_sse():
            sizes.append(len(sse.data.encode()))
            changes = (
                json.loads(sse.data).get("tree_changes") if sse.event == "refinement" else None
            )
            if changes is not None:
                omitted += changes["omitted"]
                complete += changes["complete"]
                if changes["omitted"]:
                    assert changes["new"]["row"] == [] and changes["removed"]["row"] == []
    assert sse.event == "done" and json.loads(sse.data)["reason"] == "optimal"
    assert max(sizes) < 1 << 20, max(sizes)
    assert omitted >= 1 and complete >= 1


@pytest.fixture(scope="module")
def two_workers() -> Iterator[tuple[Server, str]]:
    """One service for the crash test and then the SIGTERM test, which ends it: the crash
    leaves the service whole (its process replaced), as the test checks."""
    with serving_the_long_map(2) as served:
        yield served


def test_a_planner_process_that_dies_ends_only_its_own_streams(
    two_workers: tuple[Server, str],
) -> None:
    server, map_id = two_workers
    mark = len(server.logs)
    streams = [Collected(server, f"/maps/{map_id}/plan/stream", LONG_QUERY) for _ in range(2)]
    for stream in streams:
        assert stream.first.wait(60)
    started = [
        server.wait_log(lambda e, n=n: e.get("msg") == "planner started" and e["stream"] == n)
        for n in {e["stream"] for e in server.logs[mark:] if e.get("msg") == "planner started"}
    ]
    pids = {entry["worker_pid"] for entry in started}
    assert len(pids) == 2, started  # one stream per planner process
    victim = started[0]["worker_pid"]
    os.kill(victim, signal.SIGKILL)
    outcomes = {}
    for stream in streams:
        _, kind, data = stream.last
        outcomes[kind] = data
    assert set(outcomes) == {"error", "done"}
    problem = outcomes["error"]
    assert problem["status"] == 503 and "died" in problem["detail"]
    assert problem["last_event_id"].startswith("1-") and problem["last_event_id"] != "1-0"
    assert outcomes["done"]["reason"] == "optimal"
    server.wait_log(lambda e: e.get("msg") == "planner worker died", after=mark)
    server.wait_status("/readyz", 200)
    assert victim not in server.worker_pids() and len(server.worker_pids()) == 2
    after = Collected(server, "/maps/demo/plan/stream", DEMO_QUERY)
    assert after.last[2]["reason"] == "optimal"


def test_sigterm_ends_every_stream_with_done_shutdown_and_exits_in_the_grace(
    two_workers: tuple[Server, str],
) -> None:
    server, map_id = two_workers
    workers = server.worker_pids()
    streams = [Collected(server, f"/maps/{map_id}/plan/stream", LONG_QUERY) for _ in range(3)]
    for stream in streams:
        assert stream.first.wait(60)
    mark = len(server.logs)
    server.process.send_signal(signal.SIGTERM)
    for stream in streams:
        events = stream.result()
        _, kind, data = events[-1]
        assert kind == "done" and data["reason"] == "shutdown"
        sent = [e[2]["seq"] for e in events if e[1] == "refinement"]
        assert data["refinements"] == sent[-1]  # where a client resumes (Last-Event-ID)
    # uvicorn re-raises the signal it caught once it has shut down in order.
    assert server.process.wait(timeout=30) == -signal.SIGTERM
    server.wait_log(lambda e: e.get("msg", "").startswith("Finished server process"), after=mark)
    # Within the grace (3 s in the tests): uvicorn cancelled no request for want of time.
    assert not [e for e in server.logs[mark:] if "graceful shutdown exceeded" in e.get("msg", "")]
    assert not any(os.path.exists(f"/proc/{pid}") for pid in workers)


MEMORY_SIDE = 1024
"""The memory test's map: a quarter of the long map, the same field, its corners again."""


@pytest.mark.slow
def test_memory_comes_back_after_maps_are_streamed_on_and_deleted() -> None:
    occupancy = smooth_field(MEMORY_SIDE, 7)
    corners = {**LONG_QUERY, "goal": f"{MEMORY_SIDE - 1},{MEMORY_SIDE - 1}"}
    with (
        live_server(QTREE_WORKERS="2") as server,
        httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as client,
    ):
        Collected(server, "/maps/demo/plan/stream", DEMO_QUERY).result()
        before = server.resident_bytes()
        peaks = []
        # A round on a map of 1024^2 takes about 80 MiB above the baseline, tables and
        # searches; two leave 7-9 MiB behind (the processes' heaps: 7 on 2048^2 too). A
        # map kept after its delete (70 MiB) shows at once, and so does a ninth of a
        # round kept per round.
        for _ in range(2):
            map_id = upload_npy(client, occupancy)
            streams = [Collected(server, f"/maps/{map_id}/plan/stream", corners) for _ in range(2)]
            for stream in streams:
                assert stream.last[2]["reason"] == "optimal"
            peaks.append(server.resident_bytes())
            assert client.delete(f"/maps/{map_id}").status_code == 204
        time.sleep(1.0)  # the planner processes read their "forget" between jobs
        after = server.resident_bytes()
        print(
            f"resident: before {before >> 20} MiB, peaks {[p >> 20 for p in peaks]}, "
            f"after {after >> 20} MiB"
        )
        assert after - before < (min(peaks) - before) / 3
        assert not [e for e in server.logs if e.get("msg") == "planner worker died"]
