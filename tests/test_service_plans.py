"""Plans, abstractions and the stream's refusals and failure events, through the ASGI app."""

from __future__ import annotations

import asyncio
import itertools
import json
import os
import signal
import time
from collections.abc import Iterator
from functools import partial
from typing import Any

import numpy as np
import pytest
from reference import reference_cell_costs, reference_finest_cost
from test_service_maps import (
    Client,
    assert_invalid,
    assert_problem,
    every_slot_taken,
    paused_planners,
    serve,
)

import app.web.streaming
from app.demo import demo_occupancy
from app.protocol import Answer, PlanJob, WriteVersionJob
from app.settings import Settings
from app.web.pool import PlannersBusyError
from planner_core import PlanningProblem

START, GOAL = [4, 4], [123, 123]


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


def parse_sse(text: str) -> list[dict[str, Any]]:
    """Events of an SSE body, as dicts of their fields; comment lines as {"comment": ...}."""
    events = []
    for block in text.replace("\r\n", "\n").split("\n\n"):
        event: dict[str, Any] = {}
        for line in block.split("\n"):
            if not line:
                continue
            name, _, value = line.partition(":")
            value = value[1:] if value.startswith(" ") else value
            if name == "":
                event["comment"] = value
            else:
                event[name] = event[name] + "\n" + value if name in event else value
        if event:
            events.append(event)
    return events


def demo_reference_cost(epsilon: float = 0.5, lambda1: float = 0.001, lambda2: float = 1.0):
    c, _ = reference_cell_costs(demo_occupancy(), epsilon, lambda1, lambda2)
    return c, reference_finest_cost(c, tuple(START), tuple(GOAL))


def contains(block: dict[str, int], cell: list[int]) -> bool:
    return (
        block["row"] <= cell[0] < block["row"] + block["size"]
        and block["col"] <= cell[1] < block["col"] + block["size"]
    )


# ---------------------------------------------------------------------------- plans


def test_plan_on_the_finest_tree_is_the_optimum(client: Client) -> None:
    response = client.post("/maps/demo/plan", json={"start": START, "goal": GOAL})
    assert response.status_code == 200, response.text
    plan = response.json()
    assert set(plan) == {
        "map_version",
        "beta",
        "vertices",
        "compression",
        "cost",
        "feasible",
        "optimal",
        "epsilon_obstacles",
        "infeasible",
        "path",
        "tree",
    }
    assert plan["infeasible"] is None
    assert plan["map_version"] == 1
    assert plan["beta"] is None
    assert plan["tree"] == {"kind": "T_W", "beta": None, "rule": None}
    assert plan["optimal"] is True and plan["feasible"] is True
    assert plan["vertices"] == 128 * 128 and plan["compression"] == 1.0
    c, optimum = demo_reference_cost()
    assert plan["cost"] == pytest.approx(optimum, rel=1e-9)
    path = plan["path"]
    assert all(block["size"] == 1 for block in path)
    assert [path[0]["row"], path[0]["col"]] == START
    assert [path[-1]["row"], path[-1]["col"]] == GOAL
    for a, b in itertools.pairwise(path):
        assert abs(a["row"] - b["row"]) + abs(a["col"] - b["col"]) == 1
    assert sum(c[b["row"], b["col"]] for b in path) == pytest.approx(plan["cost"], rel=1e-9)
    assert plan["epsilon_obstacles"] == int(np.count_nonzero(demo_occupancy() > 0.5))


def test_plan_with_other_parameters_matches_the_reference(client: Client) -> None:
    body = {"start": START, "goal": GOAL, "epsilon": 0.3, "lambda1": 0.5, "lambda2": 0.2}
    plan = client.post("/maps/demo/plan", json=body).json()
    _, optimum = demo_reference_cost(0.3, 0.5, 0.2)
    assert plan["optimal"] is True
    assert plan["cost"] == pytest.approx(optimum, rel=1e-9)


def test_plan_on_a_coarser_tree(client: Client) -> None:
    finest = client.post("/maps/demo/plan", json={"start": START, "goal": GOAL}).json()
    plan = client.post("/maps/demo/plan", json={"start": START, "goal": GOAL, "beta": 100.0})
    assert plan.status_code == 200, plan.text
    coarse = plan.json()
    assert coarse["beta"] == 100.0
    assert coarse["optimal"] is False
    assert 1 <= coarse["vertices"] < 128 * 128
    assert coarse["compression"] == pytest.approx(coarse["vertices"] / 128**2)
    assert coarse["cost"] >= finest["cost"]
    assert contains(coarse["path"][0], START) and contains(coarse["path"][-1], GOAL)


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"start": [128, 0]}, "start"),
        ({"goal": [0, 500]}, "goal"),
        ({"start": [-1, 0]}, "start"),
        ({"start": [1]}, "start"),
        ({"start": [1, 2, 3]}, "start"),
        ({"goal": ["1", 2]}, "goal"),
        ({"goal": [1.5, 2]}, "goal"),
        ({"goal": None}, "goal"),
        ({"epsilon": 1.5}, "epsilon"),
        ({"epsilon": -0.1}, "epsilon"),
        ({"lambda1": 0.0}, "lambda1"),
        ({"lambda1": 2.0}, "lambda1"),
        ({"lambda2": -1.0}, "lambda2"),
        ({"lambda2": 1.01}, "lambda2"),
        ({"beta": 0.0}, "beta"),
        ({"beta": -3.0}, "beta"),
        ({"beta": "big"}, "beta"),
        ({"gamma": 1.0}, "gamma"),
    ],
)
def test_invalid_plan_requests_are_422_naming_the_field(
    client: Client, change: dict[str, Any], field: str
) -> None:
    body = {"start": START, "goal": GOAL, **change}
    problem = assert_invalid(client.post("/maps/demo/plan", json=body), field)
    assert problem["errors"][0]["location"] == "body"
    assert problem["errors"][0]["pointer"].startswith(f"/{field}")


def test_missing_start_is_422(client: Client) -> None:
    assert_invalid(client.post("/maps/demo/plan", json={"goal": GOAL}), "start")


def test_start_or_goal_in_the_padding_is_422(client: Client) -> None:
    created = client.post("/maps", json={"occupancy": np.zeros((5, 3)).tolist()}).json()
    assert created["levels"] == 1  # 2 x 2 tiles, padded to 6 x 4
    url = f"/maps/{created['id']}/plan"
    assert client.post(url, json={"start": [0, 0], "goal": [4, 2]}).status_code == 200
    problem = assert_invalid(client.post(url, json={"start": [0, 0], "goal": [4, 3]}), "goal")
    assert "outside the map of 5 x 3" in problem["reason"]
    assert_invalid(client.post(url, json={"start": [5, 0], "goal": [0, 0]}), "start")
    assert_invalid(client.post(url, json={"start": [7, 7], "goal": [0, 0]}), "start")


def test_plan_on_an_unknown_map_is_404(client: Client) -> None:
    assert_problem(client.post("/maps/nope/plan", json={"start": START, "goal": GOAL}), 404)


def test_failing_requests_leave_the_stored_map_unchanged(client: Client) -> None:
    info = client.get("/maps/demo").json()
    store = client.app.state.planning.store
    entry = store.get("demo")
    occupancy = store.occupancy("demo").copy()
    before = client.post("/maps/demo/plan", json={"start": START, "goal": GOAL}).json()
    for body in (
        {"start": START, "goal": [999, 0]},
        {"start": START, "goal": GOAL, "epsilon": 7},
        {"start": START, "goal": GOAL, "beta": -1},
        {"start": START},
    ):
        assert client.post("/maps/demo/plan", json=body).status_code == 422
    assert client.get("/maps/demo/abstraction", params={"beta": 0}).status_code == 422
    assert client.get("/maps/demo").json() == info
    assert store.get("demo") is entry
    np.testing.assert_array_equal(store.occupancy("demo"), occupancy)
    after = client.post("/maps/demo/plan", json={"start": START, "goal": GOAL}).json()
    assert after == before


# ---------------------------------------------------------------------- abstraction


def test_abstraction_leaves_partition_the_map_with_their_costs(client: Client) -> None:
    response = client.get("/maps/demo/abstraction", params={"beta": 200.0, "epsilon": 0.4})
    assert response.status_code == 200, response.text
    tree = response.json()
    assert set(tree) == {"beta", "vertices", "compression", "leaves"}
    assert tree["beta"] == 200.0
    leaves = tree["leaves"]
    assert tree["vertices"] == len(leaves)
    assert tree["compression"] == pytest.approx(len(leaves) / 128**2)
    occ = demo_occupancy()
    c, _ = reference_cell_costs(occ, 0.4, 0.001, 1.0)
    covered = np.zeros(occ.shape, dtype=int)
    for leaf in leaves:
        assert set(leaf) == {"row", "col", "size", "cost", "obstacle"}
        rows = slice(leaf["row"], leaf["row"] + leaf["size"])
        cols = slice(leaf["col"], leaf["col"] + leaf["size"])
        covered[rows, cols] += 1
        assert leaf["cost"] == pytest.approx(c[rows, cols].sum(), rel=1e-9)
        assert leaf["obstacle"] == bool((occ[rows, cols] > 0.4).any())
    assert (covered == 1).all()


def test_abstraction_without_beta_is_the_finest_tree(client: Client) -> None:
    tree = client.get("/maps/demo/abstraction").json()
    assert tree["beta"] is None
    assert tree["vertices"] == 128 * 128 and tree["compression"] == 1.0
    assert {leaf["size"] for leaf in tree["leaves"]} == {1}


def test_abstraction_of_a_tiny_beta_is_the_root(client: Client) -> None:
    tree = client.get("/maps/demo/abstraction", params={"beta": 0.5}).json()
    (root,) = tree["leaves"]
    assert (root["row"], root["col"], root["size"], root["obstacle"]) == (0, 0, 128, True)
    c, _ = demo_reference_cost()
    assert root["cost"] == pytest.approx(c.sum(), rel=1e-9)


@pytest.mark.parametrize(
    ("params", "field"),
    [
        ({"beta": 0}, "beta"),
        ({"beta": -1}, "beta"),
        ({"beta": "x"}, "beta"),
        ({"epsilon": 2}, "epsilon"),
        ({"lambda1": 0}, "lambda1"),
        ({"lambda2": 9}, "lambda2"),
    ],
)
def test_invalid_abstraction_requests_are_422(
    client: Client, params: dict[str, Any], field: str
) -> None:
    problem = assert_invalid(client.get("/maps/demo/abstraction", params=params), field)
    assert problem["errors"][0]["location"] == "query"


def test_abstraction_of_an_unknown_map_is_404(client: Client) -> None:
    assert_problem(client.get("/maps/nope/abstraction"), 404)


def test_a_region_sends_only_the_leaves_that_overlap_it(client: Client) -> None:
    whole = client.get("/maps/demo/abstraction", params={"beta": 200.0}).json()
    region = {"beta": 200.0, "region": "10,20,40,30"}
    part = client.get("/maps/demo/abstraction", params=region).json()
    expected = [
        leaf
        for leaf in whole["leaves"]
        if leaf["row"] <= 40
        and leaf["row"] + leaf["size"] > 10
        and leaf["col"] <= 30
        and leaf["col"] + leaf["size"] > 20
    ]
    assert part["leaves"] == expected and 0 < len(expected) < len(whole["leaves"])
    assert part["vertices"] == whole["vertices"]  # the whole tree's, still


def test_a_tree_over_the_leaf_limit_is_refused_with_how_to_ask_for_less() -> None:
    with serve(Settings(max_abstraction_leaves=1000)) as c:
        problem = assert_invalid(c.get("/maps/demo/abstraction"), "beta")  # T_W: 16384 leaves
        assert problem["reason"].startswith("the tree has 16384 leaves and this service sends")
        assert "smaller beta" in problem["reason"] and "region=" in problem["reason"]
        small = c.get("/maps/demo/abstraction", params={"region": "0,0,15,15"})
        assert small.status_code == 200 and len(small.json()["leaves"]) == 256
        columns = c.get("/maps/demo/abstraction", params={"beta": 100.0, "format": "columns"})
        assert columns.status_code == 200 and len(columns.json()["columns"]["row"]) <= 1000


@pytest.mark.parametrize("region", ["5,5,4,9", "0,0,1", "a,b,c,d", "0,0,1,99999999999999999999"])
def test_a_region_that_is_not_one_is_422(client: Client, region: str) -> None:
    response = client.get("/maps/demo/abstraction", params={"beta": 100.0, "region": region})
    assert_invalid(response, "region")


# --------------------------------------------------------------- stream refusals


@pytest.mark.parametrize(
    ("params", "headers", "field", "location"),
    [
        ({"start": "4;4", "goal": "123,123"}, {}, "start", "query"),
        ({"start": "4,4,4", "goal": "123,123"}, {}, "start", "query"),
        ({"goal": "123,123"}, {}, "start", "query"),
        ({"start": "4,4", "goal": "200,5"}, {}, "goal", "query"),
        ({"start": "4,4", "goal": "123,123", "epsilon": 2}, {}, "epsilon", "query"),
        ({"start": "4,4", "goal": "123,123", "lambda1": 0}, {}, "lambda1", "query"),
        ({"start": "4,4", "goal": "123,123", "lambda2": -1}, {}, "lambda2", "query"),
        ({"start": "4,4", "goal": "123,123", "deadline": 0}, {}, "deadline", "query"),
        ({"start": "4,4", "goal": "123,123"}, {"Last-Event-ID": "x"}, "Last-Event-ID", "header"),
        ({"start": "4,4", "goal": "123,123"}, {"Last-Event-ID": "-2"}, "Last-Event-ID", "header"),
        ({"start": "4,4", "goal": "123,123"}, {"Last-Event-ID": "3"}, "Last-Event-ID", "header"),
        ({"start": "4,4", "goal": "123,123"}, {"Last-Event-ID": "0-3"}, "Last-Event-ID", "header"),
        ({"start": "4,4", "goal": "123,123"}, {"Last-Event-ID": "1-x"}, "Last-Event-ID", "header"),
        (
            {"start": "4,4", "goal": "123,123"},
            {"Last-Event-ID": "2-1-0"},
            "Last-Event-ID",
            "header",
        ),
        (
            {"start": "4,4", "goal": "123,123"},
            {"Last-Event-ID": "2-1-1-1"},
            "Last-Event-ID",
            "header",
        ),
    ],
)
def test_invalid_stream_queries_are_422_before_the_stream_starts(
    client: Client, params: dict, headers: dict, field: str, location: str
) -> None:
    response = client.get("/maps/demo/plan/stream", params=params, headers=headers)
    problem = assert_invalid(response, field)
    assert problem["errors"][0]["location"] == location


@pytest.mark.parametrize(
    ("change", "field"),
    [
        ({"beta": 10.0}, "beta"),
        ({"deadline": -1}, "deadline"),
        ({"start": [1]}, "start"),
        ({"goal": [128, 128]}, "goal"),
        ({"epsilon": 3}, "epsilon"),
    ],
)
def test_invalid_stream_bodies_are_422(client: Client, change: dict, field: str) -> None:
    body = {"start": START, "goal": GOAL, **change}
    assert_invalid(client.post("/maps/demo/plan/stream", json=body), field)


def test_stream_on_an_unknown_map_is_404(client: Client) -> None:
    params = {"start": "4,4", "goal": "123,123"}
    assert_problem(client.get("/maps/nope/plan/stream", params=params), 404)
    assert_problem(client.post("/maps/nope/plan/stream", json={"start": START, "goal": GOAL}), 404)


@pytest.fixture(scope="module")
def one_slot() -> Iterator[Client]:
    """A service with one planning slot and one place in the queue."""
    with serve(
        Settings(max_concurrent_plans=1, max_queued_plans=1, busy_retry_after_seconds=3)
    ) as c:
        yield c


def test_streams_past_the_slots_get_503_with_retry_after(one_slot: Client) -> None:
    c = one_slot
    params = {"start": "4,4", "goal": "123,123"}
    with every_slot_taken(c):
        busy = c.get("/maps/demo/plan/stream", params=params)
        assert_problem(busy, 503)
        assert busy.headers["retry-after"] == "3"
        busy = c.post("/maps/demo/plan/stream", json={"start": START, "goal": GOAL})
        assert_problem(busy, 503)
    response = c.get("/maps/demo/plan/stream", params=params)
    assert response.status_code == 200
    assert parse_sse(response.text)[-1]["event"] == "done"
    pool = c.app.state.planning.pool
    assert (pool.running, pool.queued) == (0, 0)


def test_a_versions_write_holds_no_planning_slot(one_slot: Client) -> None:
    """A write waiting behind planning work leaves the slot and the queue to plans."""
    c = one_slot
    pool = c.app.state.planning.pool
    demo = c.app.state.planning.store.get("demo").at
    plan = PlanJob(demo, PlanningProblem((0, 0), (1, 1)), None, None)
    with paused_planners(c):
        write = c.portal.call(pool.submit_background, WriteVersionJob(demo))
        assert write.worker is not None and (pool.running, pool.queued) == (0, 0)
        taken = [c.portal.call(pool.submit, plan) for _ in range(2)]
        assert (pool.running, pool.queued) == (1, 1)
        with pytest.raises(PlannersBusyError):
            c.portal.call(pool.submit, plan)
        c.portal.call(pool.cancel, write)
        assert (pool.running, pool.queued) == (1, 1)  # the plans keep what they hold
        for handle in taken:
            c.portal.call(pool.cancel, handle)
    assert (pool.running, pool.queued) == (0, 0)
    # A write the planners answer: this version is in the prepared files already.
    answer = c.portal.call(partial(pool.run, WriteVersionJob(demo), background=True))
    assert answer == Answer(1) and pool.running == 0


# --------------------------------------------------------------- stream failures


def test_a_map_whose_prepared_files_vanish_is_prepared_again_from_the_store(
    client: Client,
) -> None:
    planning = client.app.state.planning
    info = client.post("/maps", json={"occupancy": np.full((16, 16), 0.1).tolist()}).json()
    key = planning.store.get(info["id"]).key
    planning.files.remove(key)  # a disk wiped under the service: derived data only
    params = {"start": "0,0", "goal": "15,15"}
    response = client.get(f"/maps/{info['id']}/plan/stream", params=params)
    assert response.status_code == 200
    assert parse_sse(response.text)[-1]["event"] == "done"
    assert planning.files.is_prepared(key)


def test_a_planner_that_dies_mid_stream_ends_it_with_an_error_event(client: Client) -> None:
    pool = client.app.state.planning.pool
    deaths = pool.deaths
    params = {"start": "4,4", "goal": "123,123"}

    async def stream_then_kill() -> list[dict[str, Any]]:
        with paused_planners(client):
            request = asyncio.ensure_future(
                client.client.get("/maps/demo/plan/stream", params=params)
            )
            while not pool.running:
                await asyncio.sleep(0.01)
            (worker,) = [w for w in pool._workers if w.jobs]
            os.kill(worker.process.pid, signal.SIGKILL)
        response = await request
        return parse_sse(response.text)

    events = client.portal.call(stream_then_kill)
    assert [e.get("event") for e in events] == ["error"]
    problem = json.loads(events[0]["data"])
    assert problem["status"] == 503 and problem["last_event_id"] == "1-0"
    assert "died" in problem["detail"]
    assert pool.deaths == deaths + 1
    # A replacement takes the next stream.
    deadline = time.monotonic() + 60
    while pool.ready_workers < pool.size:
        assert time.monotonic() < deadline
        time.sleep(0.05)
    response = client.get("/maps/demo/plan/stream", params=params)
    assert parse_sse(response.text)[-1]["event"] == "done"


def test_stream_events_are_framed_for_event_source(client: Client) -> None:
    """The exact framing: `event`, one `data` line of JSON, `id` = version-seq; headers for
    proxies."""
    response = client.get("/maps/demo/plan/stream", params={"start": "4,4", "goal": "123,123"})
    assert response.status_code == 200
    assert response.headers["content-type"] == "text/event-stream; charset=utf-8"
    assert response.headers["cache-control"] == "no-cache"
    assert response.headers["x-accel-buffering"] == "no"
    *blocks, after_last = response.text.split("\n\n")
    assert after_last == ""
    *refinements, done = (block.split("\n") for block in blocks)
    assert refinements
    for seq, (event, data, event_id) in enumerate(refinements, start=1):
        assert (event, event_id) == ("event: refinement", f"id: 1-{seq}")
        assert json.loads(data.removeprefix("data: "))["seq"] == seq
    event, data = done
    assert event == "event: done"
    ended = json.loads(data.removeprefix("data: "))
    assert (ended["reason"], ended["refinements"]) == ("optimal", len(refinements))


def test_idle_streams_get_keep_alive_pings(client: Client, monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(app.web.streaming, "PING_INTERVAL_S", 0.05)

    async def stream_while_paused() -> list[dict[str, Any]]:
        with paused_planners(client):
            request = asyncio.ensure_future(
                client.client.get("/maps/demo/plan/stream", params={"start": "4,4", "goal": "9,9"})
            )
            await asyncio.sleep(0.4)
        return parse_sse((await request).text)

    events = client.portal.call(stream_while_paused)
    assert events[0] == {"comment": "ping"}
    assert [e.get("event") for e in events if "event" in e][-1] == "done"


# ----------------------------------------------------------------- tree changes


def apply_changes(leaves: set, changes: dict) -> set:
    if changes["complete"]:
        leaves = set()
    gone = changes["removed"]
    leaves = leaves - set(zip(gone["row"], gone["col"], gone["size"], strict=True))
    new = changes["new"]
    return leaves | set(zip(new["row"], new["col"], new["size"], strict=True))


def test_tree_changes_rebuild_every_refinements_tree(client: Client) -> None:
    # At epsilon 0.3 the first path, on T_beta, is infeasible: the corridor's tree comes next.
    params = {"start": "4,4", "goal": "123,123", "epsilon": "0.3", "tree_changes": "true"}
    events = parse_sse(client.get("/maps/demo/plan/stream", params=params).text)
    refinements = [json.loads(e["data"]) for e in events if e.get("event") == "refinement"]
    assert [r["tree"]["kind"] for r in refinements] == ["T_beta", "refined", "T_W"]
    assert refinements[-1]["tree_changes"] is None
    leaves: set = set()
    for i, ref in enumerate(refinements[:-1]):
        changes = ref["tree_changes"]
        assert changes["complete"] is (i == 0)
        before = leaves
        leaves = apply_changes(leaves, changes)
        assert len(leaves) == ref["vertices"]
        covered = np.zeros((128, 128), dtype=int)
        for row, col, size in leaves:
            covered[row : row + size, col : col + size] += 1
        assert (covered == 1).all()  # the leaves partition the map
        removed = changes["removed"]
        assert set(zip(removed["row"], removed["col"], removed["size"], strict=True)) <= before
        if ref["tree"]["kind"] == "T_beta":
            tree = client.get("/maps/demo/abstraction", params={"beta": ref["beta"]}).json()
            assert leaves == {(x["row"], x["col"], x["size"]) for x in tree["leaves"]}
    # Resumed, the first refinement sent carries its whole tree.
    resumed = client.get("/maps/demo/plan/stream", params=params, headers={"Last-Event-ID": "1-1"})
    first = json.loads(
        next(e for e in parse_sse(resumed.text) if e.get("event") == "refinement")["data"]
    )
    assert first["seq"] == 2 and first["tree_changes"]["complete"]
    whole = apply_changes(set(), first["tree_changes"])
    assert whole == apply_changes(
        apply_changes(set(), refinements[0]["tree_changes"]), refinements[1]["tree_changes"]
    )


def test_without_tree_changes_refinements_carry_none(client: Client) -> None:
    events = parse_sse(
        client.get("/maps/demo/plan/stream", params={"start": "4,4", "goal": "9,9"}).text
    )
    for event in events:
        if event.get("event") == "refinement":
            assert json.loads(event["data"])["tree_changes"] is None
