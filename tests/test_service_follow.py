"""Streams that follow their map through patches (issue 22, item 3).

A real service (its streams are read as they come): a follow-mode stream
settles on each version's optimum, hears each patch (`event: map`), and plans
again on the new version to its optimum, which is the reference Dijkstra's on
the patched grid. A stream still refining moves to the new version; a resume
names the version it resumes on, and is told when the map has moved on.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from httpx_sse import EventSource, connect_sse
from live import Server, live_server, paused
from reference import reference_cell_costs, reference_finest_cost
from test_service_stream import Event

from planner_client import Client, MapChanged, Refinement, Settled

pytestmark = pytest.mark.slow  # a service process of its own: see pyproject's marker

HEIGHT, WIDTH = 24, 40
START, GOAL = (12, 2), (12, 37)
BODY = {"start": list(START), "goal": list(GOAL)}
TIMEOUT = httpx.Timeout(60.0)

WALL = {"top": 0, "left": 20, "values": [[1.0]] * (HEIGHT - 1)}
"""Version 2: a wall across the map with a door in its last row."""
GAP = {"top": 10, "left": 20, "values": [[0.0]] * 4}
"""Version 3: a gap in the wall (costs fall)."""


@pytest.fixture(scope="module")
def server() -> Iterator[Server]:
    with live_server() as srv:
        yield srv


@pytest.fixture
def http(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=TIMEOUT) as c:
        yield c


def _upload(http: httpx.Client) -> str:
    response = http.post("/maps", json={"occupancy": np.zeros((HEIGHT, WIDTH)).tolist()})
    assert response.status_code == 201, response.text
    return response.json()["id"]


def _patch(http: httpx.Client, map_id: str, body: dict[str, Any]) -> dict[str, Any]:
    response = http.patch(f"/maps/{map_id}", json=body)
    assert response.status_code == 200, response.text
    return response.json()


def _patched(*patches: dict[str, Any]) -> np.ndarray:
    grid = np.zeros((HEIGHT, WIDTH))
    for patch in patches:
        values = np.array(patch["values"])
        top, left = patch["top"], patch["left"]
        grid[top : top + values.shape[0], left : left + values.shape[1]] = values
    return grid


def _optimum(grid: np.ndarray) -> float:
    """The independent solver's optimum (Dijkstra on the cells, eq. 1)."""
    costs, _ = reference_cell_costs(grid, 0.5, 0.001, 1.0)
    return reference_finest_cost(costs, START, GOAL)


def _events(source: EventSource) -> Iterator[Event]:
    for sse in source.iter_sse():
        yield Event(sse.event, sse.id, json.loads(sse.data))


def _until(events: Iterator[Event], kind: str) -> list[Event]:
    """The events up to and with the first of ``kind``."""
    taken = []
    for event in events:
        taken.append(event)
        if event.event == kind:
            return taken
    raise AssertionError(f"the stream ended before an event: {kind}: {taken}")


def _path_cost(grid: np.ndarray, refinement: Event) -> float:
    """What a refinement's path (cells) costs on ``grid``, by the independent solver's c(x)."""
    costs, _ = reference_cell_costs(grid, 0.5, 0.001, 1.0)
    return sum(costs[block["row"], block["col"]] for block in refinement.data["path"])


def _check_version(
    run: list[Event], version: int, grid: np.ndarray, seed: Event | None = None
) -> None:
    """A version's refinements: ids ``version-1, version-2, ...``, costs that never rise, the
    last the patched grid's optimum. With ``seed`` (the optimum of the version before) they
    began from it: it is refinement 1, at its cost on ``grid``, and the ids name its
    version."""
    assert run and all(e.event == "refinement" for e in run), [e.event for e in run]
    suffix = "" if seed is None else f"-{seed.data['map_version']}"
    assert [e.id for e in run] == [f"{version}-{k}{suffix}" for k in range(1, len(run) + 1)]
    assert {e.data["map_version"] for e in run} == {version}
    if seed is None:
        assert all(e.data["kept_from"] is None for e in run)
    else:
        incumbent, _ = run
        assert incumbent.data["kept_from"] == seed.data["map_version"]
        assert incumbent.data["path"] == seed.data["path"]
        assert not incumbent.data["optimal"] and incumbent.data["tree"]["kind"] == "T_W"
        assert incumbent.data["cost"] == pytest.approx(_path_cost(grid, seed), rel=1e-9)
    costs = [e.data["cost"] for e in run]
    assert all(b <= a for a, b in itertools.pairwise(costs)), costs
    assert run[-1].data["optimal"] and run[-1].data["cost"] == pytest.approx(
        _optimum(grid), rel=1e-9
    )


def test_a_follow_stream_plans_every_version_to_its_optimum(http: httpx.Client) -> None:
    map_id = _upload(http)
    url = f"/maps/{map_id}/plan/stream"
    with connect_sse(http, "POST", url, json={**BODY, "follow": True}) as source:
        events = _events(source)
        *first, settled = _until(events, "settled")
        _check_version(first, 1, _patched())
        assert settled.data == {**settled.data, "reason": "optimal", "map_version": 1}
        # It has no id of its own: a resume names the last refinement.
        assert settled.data["refinements"] == len(first) and settled.id == first[-1].id

        last = first[-1]
        # The wall crosses the optimum, which is then no path to start from; the gap opens
        # a way past the detour, which is still feasible: the new version starts from it.
        for version, patches, seeded in ((2, [WALL], False), (3, [WALL, GAP], True)):
            assert _patch(http, map_id, patches[-1])["version"] == version
            changed, *run, settled = _until(events, "settled")
            patch = patches[-1]
            assert (changed.event, changed.id) == ("map", f"{version}-0")
            assert changed.data == {
                "version": version,
                "previous_version": version - 1,
                "region": {
                    "top": patch["top"],
                    "left": patch["left"],
                    "height": len(patch["values"]),
                    "width": 1,
                },
            }
            _check_version(run, version, _patched(*patches), last if seeded else None)
            assert settled.data["map_version"] == version
            last = run[-1]
    # The wall made the optimum costlier, the gap (on the straight line) as cheap as before:
    # costs move both ways across versions, which is why Theorem 1 holds within one only.
    assert _optimum(_patched()) == _optimum(_patched(WALL, GAP)) < _optimum(_patched(WALL))


OFF_PATH = {"top": 2, "left": 8, "values": [[1.0] * 4] * 3}
"""Obstacles away from the straight optimum along row 12 (costs only rise)."""
CLEARED = {"top": 2, "left": 8, "values": [[0.0] * 4] * 3}
"""The same cells cleared again (costs fall)."""


def test_a_follow_stream_keeps_its_optimum_while_patches_only_raise_costs_off_its_path(
    http: httpx.Client,
) -> None:
    map_id = _upload(http)
    url = f"/maps/{map_id}/plan/stream"
    with connect_sse(http, "POST", url, json={**BODY, "follow": True}) as source:
        events = _events(source)
        *first, settled = _until(events, "settled")
        _check_version(first, 1, _patched())
        assert settled.data["kept_from"] is None
        # Obstacles off the path: the optimum holds, so no search and no refinement.
        assert _patch(http, map_id, OFF_PATH)["version"] == 2
        changed, settled = _until(events, "settled")
        assert (changed.event, changed.id) == ("map", "2-0")
        assert settled.data == {
            **settled.data,
            "reason": "optimal",
            "map_version": 2,
            "refinements": 0,
            "kept_from": 1,
        }
        assert first[-1].data["cost"] == pytest.approx(_optimum(_patched(OFF_PATH)), rel=1e-9)
        # A resume names version 2 with no refinement on it: the stream plans it afresh.
        headers = {"Last-Event-ID": "2-0"}
        with connect_sse(http, "POST", url, json=BODY, headers=headers) as resumed:
            *run, _ = _until(_events(resumed), "done")
        _check_version(run, 2, _patched(OFF_PATH))
        assert run[-1].data["path"] == first[-1].data["path"]
        # Cleared again, costs fall: the stream plans, from the optimum it kept (whose ids
        # name version 2, where it settled), to the same optimum.
        assert _patch(http, map_id, CLEARED)["version"] == 3
        changed, *run, settled = _until(events, "settled")
        kept = Event("refinement", "1-1", {**first[-1].data, "map_version": 2})
        _check_version(run, 3, _patched(OFF_PATH, CLEARED), kept)
        assert settled.data["kept_from"] is None
        # Resumed after the incumbent, a stream cannot replay it: it sends the optimum, as
        # refinement 2; resumed after that, nothing more on the version.
        for last_id, expected in (("3-1-2", ["3-2-2"]), ("3-2-2", [])):
            headers = {"Last-Event-ID": last_id}
            with connect_sse(http, "POST", url, json=BODY, headers=headers) as resumed:
                *again, done = _until(_events(resumed), "done")
            assert [e.id for e in again] == expected
            assert done.data == {**done.data, "reason": "optimal", "refinements": 2}
            for refinement in again:
                assert refinement.data["optimal"] and refinement.data["kept_from"] is None
                assert refinement.data["cost"] == run[-1].data["cost"]
        # A wall across its path: it plans again, to a costlier optimum.
        assert _patch(http, map_id, WALL)["version"] == 4
        changed, *run, settled = _until(events, "settled")
        _check_version(run, 4, _patched(OFF_PATH, CLEARED, WALL))
        assert settled.data["kept_from"] is None


def test_a_stream_still_refining_moves_to_the_new_version(
    server: Server, http: httpx.Client
) -> None:
    map_id = _upload(http)
    # The planners are stopped: the job on version 1 waits in their pipe, unplanned, while
    # the patch comes.
    with (
        paused(server.worker_pids()) as resume,
        connect_sse(http, "POST", f"/maps/{map_id}/plan/stream", json=BODY) as source,
    ):
        _patch(http, map_id, WALL)
        resume()
        events = list(_events(source))
    changed, *run, done = events
    assert (changed.event, changed.data["version"], changed.data["previous_version"]) == (
        "map",
        2,
        1,
    )
    _check_version(run, 2, _patched(WALL))
    assert done.event == "done"
    assert done.data == {
        **done.data,
        "reason": "optimal",
        "map_version": 2,
        "refinements": len(run),
    }


def test_a_resume_names_its_version_and_is_told_when_the_map_moved_on(
    http: httpx.Client,
) -> None:
    map_id = _upload(http)
    url = f"/maps/{map_id}/plan/stream"

    def resumed(last_event_id: str) -> list[Event]:
        headers = {"Last-Event-ID": last_event_id}
        with connect_sse(http, "POST", url, json=BODY, headers=headers) as source:
            return list(_events(source))

    with connect_sse(http, "POST", url, json=BODY) as source:
        first = list(_events(source))[:-1]
    _patch(http, map_id, WALL)
    _patch(http, map_id, GAP)
    # From version 1: the map moved on twice; the region holds both patches.
    changed, *run, done = resumed("1-1")
    assert (changed.event, changed.id) == ("map", "3-0")
    assert changed.data == {
        "version": 3,
        "previous_version": 1,
        "region": {"top": 0, "left": 20, "height": HEIGHT - 1, "width": 1},
    }
    _check_version(run, 3, _patched(WALL, GAP))
    assert done.data["map_version"] == 3
    # On the current version: the refinements after the one named, nothing else.
    again = resumed("3-1")
    assert [e.id for e in again[:-1]] == [e.id for e in run[1:]]
    assert [e.data["cost"] for e in again[:-1]] == [e.data["cost"] for e in run[1:]]
    # A version this map never had (say, before it was deleted and uploaded again): the
    # whole map may have changed.
    changed = resumed("7-2")[0]
    assert changed.data["previous_version"] == 7 and changed.data["region"] == {
        "top": 0,
        "left": 0,
        "height": HEIGHT,
        "width": WIDTH,
    }
    assert first  # the first run had refinements on version 1 to resume from


def test_a_follow_stream_ends_at_its_deadline(http: httpx.Client) -> None:
    map_id = _upload(http)
    body = {**BODY, "follow": True, "deadline": 1.0}
    with connect_sse(http, "POST", f"/maps/{map_id}/plan/stream", json=body) as source:
        kinds = [e.event for e in _events(source)]
    assert kinds[-2:] == ["settled", "done"] and set(kinds[:-2]) == {"refinement"}


def test_the_client_yields_map_changes_and_settles_in_follow_mode(server: Server) -> None:
    with Client(server.url) as client, Client(server.url) as robot:
        map_id = client.upload_map(np.zeros((HEIGHT, WIDTH))).id
        seen: list[type] = []
        for event in robot.stream(map_id, START, GOAL, follow=True):
            seen.append(type(event))
            if isinstance(event, Settled):
                if event.map_version == 2:
                    break
                client.patch_map(map_id, WALL["top"], WALL["left"], WALL["values"])
            if isinstance(event, MapChanged):
                assert (event.version, event.previous_version) == (2, 1)
                assert event.region == (0, 20, HEIGHT - 1, 1)
            if isinstance(event, Refinement) and event.optimal:
                grid = _patched(WALL) if event.map_version == 2 else _patched()
                assert event.cost == pytest.approx(_optimum(grid), rel=1e-9)
    assert seen.count(MapChanged) == 1 and seen.count(Settled) == 2
    assert seen[0] is Refinement and seen.index(MapChanged) == seen.index(Settled) + 1


def test_a_follow_stream_ends_with_404_when_its_map_is_deleted(http: httpx.Client) -> None:
    map_id = _upload(http)
    with connect_sse(
        http, "POST", f"/maps/{map_id}/plan/stream", json={**BODY, "follow": True}
    ) as source:
        events = _events(source)
        _until(events, "settled")
        assert http.delete(f"/maps/{map_id}").status_code == 204
        (error,) = list(events)
    assert error.event == "error"
    assert error.data == {
        "type": "about:blank",
        "title": "Not Found",
        "status": 404,
        "detail": f"no map with id {map_id!r}",
        "last_event_id": "1-1",
    }


def test_a_follow_stream_waits_for_a_free_slot_to_plan_on_the_new_version() -> None:
    """One planning slot, taken by another stream when the patch comes: the follow stream
    says the map moved at once, then plans on the new version as soon as the slot frees."""
    with (
        live_server(QTREE_MAX_CONCURRENT_PLANS="1", QTREE_MAX_QUEUED_PLANS="0") as server,
        httpx.Client(base_url=server.url, timeout=TIMEOUT) as http,
        httpx.Client(base_url=server.url, timeout=TIMEOUT) as other,
    ):
        map_id = _upload(http)
        url = f"/maps/{map_id}/plan/stream"
        with connect_sse(http, "POST", url, json={**BODY, "follow": True}) as source:
            events = _events(source)
            _until(events, "settled")  # its job is done: it holds no slot now
            with (
                paused(server.worker_pids()) as resume,
                connect_sse(other, "POST", url, json=BODY) as taking_the_slot,
            ):
                busy = other.post(f"/maps/{map_id}/plan", json=BODY)
                assert busy.status_code == 503  # the one slot is taken
                _patch(http, map_id, WALL)
                changed = next(events)  # said at once, while the slot is still taken
                resume()
                assert [e.event for e in _events(taking_the_slot)][-1] == "done"
            *run, settled = _until(events, "settled")
    assert (changed.event, changed.data["version"]) == ("map", 2)
    _check_version(run, 2, _patched(WALL))
    assert settled.data["map_version"] == 2


def test_a_patch_cancels_the_jobs_on_the_version_before_ahead_of_any_on_the_new_one() -> None:
    """Two streams planning when the patch comes: their planner process hears both cancels
    before either job on version 2 (in the order of its pipe, logged), so no job still
    reads version 1 when version 2 is made, and the patch is applied in place, not into
    a copy of the map's tables for the job still reading."""
    with (
        live_server(QTREE_WORKERS="1", QTREE_LOG_LEVEL="debug") as server,
        httpx.Client(base_url=server.url, timeout=TIMEOUT) as http,
        httpx.Client(base_url=server.url, timeout=TIMEOUT) as other,
    ):
        map_id = _upload(http)
        url = f"/maps/{map_id}/plan/stream"
        (worker,) = server.worker_pids()
        with (
            paused([worker]) as resume,  # every message waits in its pipe, in order
            connect_sse(http, "POST", url, json=BODY) as first,
            connect_sse(other, "POST", url, json=BODY) as second,
        ):
            streams = [_events(first), _events(second)]
            _patch(http, map_id, WALL)
            assert [next(events).event for events in streams] == ["map", "map"]
            resume()
            for events in streams:
                assert [e.event for e in events][-1] == "done"
        heard = [e for e in server.logs if e.get("msg") in ("job started", "job cancelled")]
    streams_on = {
        version: [
            e["job"] for e in heard if e.get("kind") == "StreamJob" and e["map_version"] == version
        ]
        for version in (1, 2)
    }
    assert len(streams_on[1]) == len(streams_on[2]) == 2, heard
    first_on_2 = next(i for i, e in enumerate(heard) if e["job"] in streams_on[2])
    cancelled = {e["job"] for e in heard[:first_on_2] if e["msg"] == "job cancelled"}
    assert cancelled == set(streams_on[1]), heard
    applied = [e for e in server.logs if e.get("msg") == "patch applied" and e["map"] == map_id]
    assert [(e["version"], e["in_place"]) for e in applied] == [(2, True)]


def test_follow_streams_keep_their_connections_through_a_burst_of_patches(
    server: Server, http: httpx.Client
) -> None:
    """Patches back to back while three follow-mode streams plan and settle between them: a
    stream's last item of one version (its `settled`) may still wait to be read when the
    next version comes. No stream drops its connection or errs, and each settles on the
    last version at the patched grid's optimum."""
    map_id = _upload(http)
    url = f"/maps/{map_id}/plan/stream"
    streams: list[list[Event]] = [[] for _ in range(3)]
    failures: list[BaseException] = []

    def follow(events: list[Event]) -> None:
        try:
            with (
                httpx.Client(base_url=server.url, timeout=TIMEOUT) as client,
                connect_sse(client, "POST", url, json={**BODY, "follow": True}) as source,
            ):
                for event in _events(source):
                    events.append(event)
        except httpx.TransportError as exc:  # the service closed the stream mid-body
            failures.append(exc)

    readers = [threading.Thread(target=follow, args=(events,), daemon=True) for events in streams]
    for reader in readers:
        reader.start()
    rng = np.random.default_rng(7)
    grid = _patched()
    for _ in range(40):
        top, left = int(rng.integers(0, HEIGHT - 4)), int(rng.integers(0, WIDTH - 4))
        values = rng.choice([0.0, 1.0], size=(4, 4), p=[0.7, 0.3])
        version = _patch(http, map_id, {"top": top, "left": left, "values": values.tolist()})
        grid[top : top + 4, left : left + 4] = values
    last = version["version"]
    deadline = time.monotonic() + 60
    while not failures and not all(
        any(e.event == "settled" and e.data["map_version"] == last for e in events)
        for events in streams
    ):
        assert time.monotonic() < deadline, [[e.event for e in events[-5:]] for events in streams]
        time.sleep(0.01)
    assert not failures, failures
    optimum = _optimum(grid)
    for events in streams:
        assert not [e for e in events if e.event in ("error", "done")], events
        settled = events[-1]
        assert (settled.event, settled.data["map_version"]) == ("settled", last)
        # Its path is the last refinement: on the last version, or, when the last version
        # kept an optimum (patches that only raised costs off the path), on one before.
        final = [e for e in events if e.event == "refinement"][-1]
        kept_from = settled.data["kept_from"]
        if kept_from is None:
            assert final.data["map_version"] == last
        else:
            assert final.data["map_version"] <= kept_from < last
        assert final.data["optimal"] and final.data["cost"] == pytest.approx(optimum, rel=1e-9)
