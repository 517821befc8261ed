"""Problems with no feasible path, and jobs past their planner time, through every front end.

An occupied start, an occupied goal, and a goal in another free component end
after one search with reason ``infeasible`` and say which end and why: in the
service's plan and stream, in the Python client (which marks the plan), and in
the command line (one line on stderr, exit status 1). A job past
``QTREE_MAX_JOB_SECONDS`` ends with its reason.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from fields import ANYTIME_EPSILON, smooth_field
from httpx_sse import connect_sse
from live import Server, live_server
from reference import reference_cell_costs, reference_finest_cost
from test_cli import error_line, qtree_planner

import planner_client

CASES = [
    # start, goal, end, reason: on the walled map below
    ((5, 5), (30, 30), "start", "start_occupied"),
    ((0, 0), (10, 20), "goal", "goal_occupied"),
    ((0, 0), (30, 30), "goal", "goal_unreachable"),
]


def walled() -> np.ndarray:
    occupancy = np.zeros((40, 40))
    occupancy[:, 20] = 1.0  # a wall from top to bottom: two free components
    occupancy[5, 5] = 0.9
    return occupancy


def npy(occupancy: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, occupancy)
    return buffer.getvalue()


@pytest.fixture(scope="module")
def served() -> Iterator[tuple[Server, str]]:
    with live_server() as server, httpx.Client(base_url=server.url, timeout=60) as client:
        answer = client.post("/maps", files={"file": ("walled.npy", npy(walled()))})
        assert answer.status_code == 201, answer.text
        yield server, answer.json()["id"]


@pytest.mark.parametrize(("start", "goal", "end", "reason"), CASES)
def test_the_service_says_which_end_and_why_after_one_search(
    served: tuple[Server, str], start, goal, end, reason
) -> None:
    server, map_id = served
    body = {"start": list(start), "goal": list(goal)}
    c, big_m = reference_cell_costs(walled(), 0.5, 0.001, 1.0)
    with httpx.Client(base_url=server.url, timeout=60) as client:
        plan = client.post(f"/maps/{map_id}/plan", json=body).json()
        with connect_sse(client, "POST", f"/maps/{map_id}/plan/stream", json=body) as source:
            events = [(e.event, json.loads(e.data)) for e in source.iter_sse()]
    assert plan["infeasible"]["end"] == end and plan["infeasible"]["reason"] == reason
    assert plan["feasible"] is False and plan["optimal"] is True and plan["cost"] >= big_m
    assert plan["cost"] == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    (kind, first), (last_kind, done) = events
    assert kind == "refinement" and first["infeasible"] == plan["infeasible"]
    assert first["cost"] == plan["cost"] and first["tree"]["kind"] == "T_W"
    assert last_kind == "done" and done["reason"] == "infeasible" and done["refinements"] == 1


@pytest.mark.parametrize("client_kind", ["blocking", "asyncio"])
def test_the_client_marks_the_plan_and_ends_the_stream_with_infeasible(
    served: tuple[Server, str], client_kind: str
) -> None:
    server, map_id = served
    start, goal, end, reason = CASES[2]
    if client_kind == "blocking":
        with planner_client.Client(server.url) as client:
            plan = client.plan(map_id, start, goal)
            events = list(client.stream(map_id, start, goal))
    else:
        import asyncio

        async def run():
            async with planner_client.AsyncClient(server.url) as client:
                plan = await client.plan(map_id, start, goal)
                events = [event async for event in client.stream(map_id, start, goal)]
                return plan, events

        plan, events = asyncio.run(run())
    assert plan.infeasible == planner_client.Infeasible(end, reason, plan.infeasible.detail)
    assert not plan.feasible
    (refinement, done) = events
    assert refinement.infeasible == plan.infeasible
    assert done.reason == "infeasible"


@pytest.mark.slow
@pytest.mark.parametrize(("start", "goal", "end", "reason"), CASES)
def test_the_command_line_says_it_in_one_line_and_exits_1(tmp_path: Path, start, goal, end, reason):
    path = tmp_path / "walled.npy"
    path.write_bytes(npy(walled()))
    result = qtree_planner(
        "plan", path, f"--start={start[0]},{start[1]}", f"--goal={goal[0]},{goal[1]}"
    )
    assert result.returncode == 1, result.stderr
    line = error_line(result)
    assert line.startswith("qtree-planner plan: error: no feasible path: ")
    assert f"the {end} {goal if end == 'goal' else start}" in line
    plan = json.loads(result.stdout)  # the least-obstacle path, printed all the same
    assert plan["infeasible"]["reason"] == reason and plan["feasible"] is False
    assert "done: infeasible after 1 refinements" in result.stderr


# ------------------------------------------------------------- the job time bound


@pytest.mark.slow
def test_a_job_past_its_planner_time_ends_with_its_reason() -> None:
    """A stream ends with `done` reason `time_limit` (its best path sent), a plan with 503."""
    side = 1024
    query = {"start": "0,0", "goal": f"{side - 1},{side - 1}", "epsilon": ANYTIME_EPSILON}
    with (
        live_server(QTREE_MAX_JOB_SECONDS="0.02", QTREE_WORKERS="1") as server,
        httpx.Client(base_url=server.url, timeout=120) as client,
    ):
        upload = client.post("/maps", files={"file": ("field.npy", npy(smooth_field(side, 7)))})
        assert upload.status_code == 201, upload.text
        map_id = upload.json()["id"]
        url = f"/maps/{map_id}/plan/stream"
        with connect_sse(client, "GET", url, params=query) as source:
            events = [(e.event, json.loads(e.data)) for e in source.iter_sse()]
        *refinements, (kind, done) = events
        assert kind == "done" and done["reason"] == "time_limit"
        assert not any(data["optimal"] for _, data in refinements)
        assert done["refinements"] == len(refinements)
        body = {"start": [0, 0], "goal": [side - 1, side - 1], "epsilon": ANYTIME_EPSILON}
        plan = client.post(f"/maps/{map_id}/plan", json=body)
        assert plan.status_code == 503
        assert "QTREE_MAX_JOB_SECONDS" in plan.json()["detail"]
        # The demo's plans are cheap: well within the bound.
        demo = client.post("/maps/demo/plan", json={"start": [4, 4], "goal": [123, 123]})
        assert demo.status_code == 200
