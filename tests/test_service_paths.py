"""Paths in other shapes from the service: ``?format=nav_path`` (a nav_msgs/Path at the
world frame's cell centres) and ``?waypoints=true`` (the path's ends and turns), on the
plan route and both stream routes; and the 422 on maps without a world frame.

Requests go through the ASGI app in process, like the other service tests.
"""

from __future__ import annotations

import itertools
import json
from collections.abc import Iterator
from typing import Any

import pytest
from reference import reference_block_cost, reference_cell_costs
from test_mapfiles import DATA
from test_service_maps import Client, serve
from test_service_plans import parse_sse
from test_waypoints import rebuilt

from app.demo import demo_occupancy
from mapio import WorldFrame

TB3_FRAME = WorldFrame(0.05, (-10.0, -10.0, 0.0), 384, 384)
TB3_BODY = {"start": {"x": -2.0, "y": -0.5}, "goal": {"x": 1.5, "y": -1.5}}
DEMO_BODY = {"start": [4, 4], "goal": [123, 123]}
IDENTITY = {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0}


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


def upload_turtlebot(client: Client, yaml_text: bytes | None = None) -> str:
    files = {
        "file": ("turtlebot3_map.pgm", (DATA / "turtlebot3_map.pgm").read_bytes()),
        "yaml": ("map.yaml", yaml_text or (DATA / "turtlebot3_map.yaml").read_bytes()),
    }
    response = client.post("/maps", files=files)
    assert response.status_code == 201, response.text
    return response.json()["id"]


@pytest.fixture(scope="module")
def turtlebot(client: Client) -> str:
    return upload_turtlebot(client)


def blocks_of(path: list[dict[str, Any]]) -> list[tuple[int, int, int]]:
    return [(b["row"], b["col"], b["size"]) for b in path]


def poses_of(nav_path: dict[str, Any]) -> list[tuple[float, float]]:
    assert nav_path["header"] == {"frame_id": "map"}
    for pose in nav_path["poses"]:
        assert pose["header"] == {"frame_id": "map"}
        assert pose["pose"]["orientation"] == IDENTITY
        assert pose["pose"]["position"]["z"] == 0.0
    return [(p["pose"]["position"]["x"], p["pose"]["position"]["y"]) for p in nav_path["poses"]]


def without_path(plan: dict[str, Any]) -> dict[str, Any]:
    return {k: v for k, v in plan.items() if k != "path"}


def stream_data(client: Client, method: str, url: str, **kwargs: Any) -> list[dict[str, Any]]:
    response = client.request(method, url, **kwargs)
    assert response.status_code == 200, response.text
    events = parse_sse(response.text)
    assert [e["event"] for e in events[:-1]] == ["refinement"] * (len(events) - 1)
    assert events[-1]["event"] == "done"
    return [json.loads(e["data"]) for e in events[:-1]]


# ----------------------------------------------------------------------------- plans


def test_nav_path_poses_are_the_world_frames_cell_centres(client: Client, turtlebot: str) -> None:
    url = f"/maps/{turtlebot}/plan"
    plain = client.post(url, json=TB3_BODY).json()
    response = client.post(url, json=TB3_BODY, params={"format": "nav_path"})
    assert response.status_code == 200, response.text
    nav = response.json()
    assert without_path(nav) == without_path(plain)
    assert plain["optimal"] and {b["size"] for b in plain["path"]} == {1}
    centres = [TB3_FRAME.cell_centre(r, c) for r, c, _ in blocks_of(plain["path"])]
    assert poses_of(nav["path"]) == [(round(x, 9), round(y, 9)) for x, y in centres]
    assert set(nav["path"]) == {"header", "poses"}
    assert set(nav["path"]["poses"][0]) == {"header", "pose"}


def test_waypoints_are_the_ends_and_turns_of_the_same_path(client: Client, turtlebot: str) -> None:
    url = f"/maps/{turtlebot}/plan"
    plain = client.post(url, json=TB3_BODY).json()
    waypoints = client.post(url, json=TB3_BODY, params={"waypoints": "true"}).json()
    assert without_path(waypoints) == without_path(plain)
    full = blocks_of(plain["path"])
    kept = blocks_of(waypoints["path"])
    assert rebuilt(kept) == full
    steps = [(b[0] - a[0], b[1] - a[1]) for a, b in itertools.pairwise(full)]
    turns = sum(a != b for a, b in itertools.pairwise(steps))
    assert len(kept) == turns + 2 < len(full)
    assert waypoints["path"] == [
        b for b in plain["path"] if (b["row"], b["col"], b["size"]) in kept
    ]
    nav = client.post(url, json=TB3_BODY, params={"waypoints": "true", "format": "nav_path"})
    assert poses_of(nav.json()["path"]) == [(b["x"], b["y"]) for b in waypoints["path"]]


def test_waypoints_of_an_abstract_path_rebuild_it_with_its_cost(client: Client) -> None:
    body = {**DEMO_BODY, "beta": 60.0}
    plain = client.post("/maps/demo/plan", json=body).json()
    waypoints = client.post("/maps/demo/plan", json=body, params={"waypoints": "1"}).json()
    assert len({b["size"] for b in plain["path"]}) > 1, "an abstract path of several sizes"
    assert without_path(waypoints) == without_path(plain)
    assert rebuilt(blocks_of(waypoints["path"])) == blocks_of(plain["path"])
    c, _ = reference_cell_costs(demo_occupancy(), 0.5, 0.001, 1.0)
    rebuilt_cost = sum(reference_block_cost(c, *b) for b in rebuilt(blocks_of(waypoints["path"])))
    assert rebuilt_cost == pytest.approx(plain["cost"], rel=1e-11)


# ---------------------------------------------------------------------------- streams


@pytest.mark.parametrize("method", ["GET", "POST"])
def test_streams_send_each_refinement_in_the_shape_asked_for(
    client: Client, turtlebot: str, method: str
) -> None:
    url = f"/maps/{turtlebot}/plan/stream"
    if method == "GET":
        request = {"params": {"start_xy": "-2,-0.5", "goal_xy": "1.5,-1.5"}}
    else:
        request = {"json": TB3_BODY, "params": {}}
    plain = stream_data(client, method, url, **request)
    shape = {"format": "nav_path", "waypoints": "true"}
    shaped = stream_data(
        client, method, url, **{**request, "params": {**request["params"], **shape}}
    )
    assert [without_path(r) | {"elapsed_ms": 0} for r in shaped] == [
        without_path(r) | {"elapsed_ms": 0} for r in plain
    ]
    for nav, blocks in zip(shaped, plain, strict=True):
        kept = [b for b in blocks["path"] if b in waypoint_blocks(blocks["path"])]
        assert poses_of(nav["path"]) == [(b["x"], b["y"]) for b in kept]


def waypoint_blocks(path: list[dict[str, Any]]) -> list[dict[str, Any]]:
    """The blocks of a path where it does not go straight on (and its ends)."""
    kept = [path[0]]
    for before, block, after in zip(path, path[1:], path[2:], strict=False):
        sizes = {before["size"], block["size"], after["size"]}
        step_in = (block["row"] - before["row"], block["col"] - before["col"])
        step_out = (after["row"] - block["row"], after["col"] - block["col"])
        if len(sizes) > 1 or step_in != step_out:
            kept.append(block)
    return [*kept, path[-1]] if len(path) > 1 else kept


# ------------------------------------------------------------------------- problems


def nav_path_problem(reason: str) -> dict[str, Any]:
    return {
        "type": "about:blank",
        "title": "Unprocessable Content",
        "status": 422,
        "detail": f"format: {reason}",
        "field": "format",
        "reason": reason,
        "errors": [{"field": "format", "location": "query", "reason": reason}],
    }


NO_FRAME = (
    "nav_path needs positions in metres, but map 'demo' (npy) has no world frame (no "
    "resolution); ask for format=plan"
)


@pytest.mark.parametrize(
    ("method", "path", "request_kwargs"),
    [
        ("POST", "/maps/demo/plan", {"json": DEMO_BODY}),
        ("GET", "/maps/demo/plan/stream", {"params": {"start": "4,4", "goal": "123,123"}}),
        ("POST", "/maps/demo/plan/stream", {"json": DEMO_BODY}),
    ],
)
def test_nav_path_on_a_map_without_a_world_frame_is_a_422_naming_format(
    client: Client, method: str, path: str, request_kwargs: dict[str, Any]
) -> None:
    params = {**request_kwargs.pop("params", {}), "format": "nav_path"}
    response = client.request(method, path, params=params, **request_kwargs)
    assert response.status_code == 422
    assert response.headers["content-type"] == "application/problem+json"
    assert response.json() == nav_path_problem(NO_FRAME)


def test_nav_path_on_a_map_with_a_yaw_is_a_422_naming_format(client: Client) -> None:
    yaml_text = (DATA / "turtlebot3_map.yaml").read_bytes()
    turned = yaml_text.replace(b"0.000000]", b"0.5]")
    assert turned != yaml_text
    map_id = upload_turtlebot(client, turned)
    response = client.post(
        f"/maps/{map_id}/plan",
        json={"start": [200, 170], "goal": [210, 200]},
        params={"format": "nav_path"},
    )
    assert response.json() == nav_path_problem(
        f"nav_path needs positions in metres, but map {map_id!r} has an origin yaw of 0.5 rad "
        "and only yaw 0 is supported for coordinates in metres; ask for format=plan"
    )


def test_an_unknown_format_is_a_422_naming_format(client: Client) -> None:
    response = client.post("/maps/demo/plan", json=DEMO_BODY, params={"format": "gpx"})
    assert response.status_code == 422
    assert response.json()["field"] == "format"
    assert response.json()["errors"][0]["location"] == "query"


def test_openapi_documents_the_shapes(client: Client) -> None:
    schema = client.get("/openapi.json").json()
    for path, method in (
        ("/maps/{map_id}/plan", "post"),
        ("/maps/{map_id}/plan/stream", "get"),
        ("/maps/{map_id}/plan/stream", "post"),
    ):
        params = {p["name"]: p for p in schema["paths"][path][method]["parameters"]}
        assert params["format"]["in"] == params["waypoints"]["in"] == "query"
        assert params["format"]["schema"]["enum"] == ["plan", "nav_path"]
        assert params["format"]["schema"]["default"] == "plan"
        waypoints = params["waypoints"]["schema"]
        assert (waypoints["type"], waypoints["default"]) == ("boolean", False)
    answer = schema["paths"]["/maps/{map_id}/plan"]["post"]["responses"]["200"]
    refs = [s["$ref"] for s in answer["content"]["application/json"]["schema"]["anyOf"]]
    assert refs == ["#/components/schemas/Plan", "#/components/schemas/NavPathPlan"]
    components = schema["components"]["schemas"]
    names = ("NavPathPlan", "NavPathStreamRefinement", "NavPath", "RosPoseStamped", "RosPose")
    for name in names:
        assert components[name].get("examples"), name
