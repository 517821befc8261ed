"""Hostile and malformed requests: each refused with a clear 4xx, cheaply, and nothing stored.

One test per kind of input a probe of the service found ending in a 500 or in
exhausted memory; through the ASGI app in process.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator

import numpy as np
import pytest
from faults import full_disk
from test_mapfiles import pgm_p5, ros_yaml
from test_mapio import BILLION_LAUGHS, truncated_png
from test_service_maps import Client, assert_invalid, assert_problem, every_slot_taken, serve

from app.settings import Settings

PLAN = "/maps/demo/plan"
GOOD_PGM = pgm_p5(np.full((4, 6), 254, dtype=np.uint8))


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


def map_count(client: Client) -> int:
    return len(client.get("/maps").json()["maps"])


def upload(client: Client, data: bytes, yaml_text: bytes | None = None):
    files = {"file": ("m.bin", data, "application/octet-stream")}
    if yaml_text is not None:
        files["yaml"] = ("m.yaml", yaml_text, "application/yaml")
    return client.post("/maps", files=files)


@pytest.mark.parametrize("shape", [(1, 8192), (8192, 1), (64, 4096)])
def test_a_strip_costs_what_its_real_cells_cost(client: Client, shape: tuple[int, int]) -> None:
    # Padded to one square quadtree, a 1 x 8192 strip held 1.6 GB; in tiles it holds its cells.
    buffer = io.BytesIO()
    np.save(buffer, np.full(shape, 0.2))
    info = assert_created(upload(client, buffer.getvalue()))
    planning = client.app.state.planning
    prepared = planning.files.nbytes(planning.store.get(info["id"]).key)
    assert prepared / (shape[0] * shape[1]) < 200  # bytes per real cell, cost tables included
    goal = [shape[0] - 1, shape[1] - 1]
    plan = client.post(f"/maps/{info['id']}/plan", json={"start": [0, 0], "goal": goal}).json()
    assert plan["optimal"] and plan["feasible"]
    assert len(plan["path"]) == shape[0] + shape[1] - 1


def assert_created(response) -> dict:
    assert response.status_code == 201, response.text
    return response.json()


def test_a_billion_laughs_yaml_is_a_small_422_naming_the_key(client: Client) -> None:
    before = map_count(client)
    response = upload(client, GOOD_PGM, BILLION_LAUGHS)
    problem = assert_invalid(response, "yaml")
    assert problem["reason"] == "map YAML: anchors (&a) are not accepted (at 'a')"
    assert len(response.content) < 1000
    assert map_count(client) == before


@pytest.mark.parametrize(
    ("data", "yaml_text", "field"),
    [
        (b"type octile\nheight " + b"9" * 5000 + b"\nwidth 2\nmap\n..\n", None, "file"),
        ("type octile\nheight \u00b2\nwidth 2\nmap\n..\n".encode(), None, "file"),
        (b"P5\n" + b"9" * 5000 + b" 2\n255\n\x00\x00", None, "file"),
        (b'{"info": {"width": ' + b"9" * 5000 + b', "height": 1}, "data": []}', None, "file"),
        (GOOD_PGM, ros_yaml().replace(b"negate: 0", b"negate: " + b"9" * 5000), "yaml"),
    ],
)
def test_numbers_python_cannot_read_are_422_naming_the_part(
    client: Client, data: bytes, yaml_text: bytes | None, field: str
) -> None:
    before = map_count(client)
    problem = assert_invalid(upload(client, data, yaml_text), field)
    assert len(problem["detail"]) < 300
    assert map_count(client) == before


@pytest.mark.parametrize("start", ["9" * 5000 + ",1", "\u0663,1", "\u00b2,1", "1,2,3", " ,1"])
def test_a_stream_start_that_is_not_a_cell_is_422(client: Client, start: str) -> None:
    response = client.get(f"{PLAN}/stream", params={"start": start, "goal": "1,1"})
    problem = assert_invalid(response, "start")
    assert len(problem["detail"]) < 300


def test_a_stream_point_in_metres_beyond_float_is_422(client: Client) -> None:
    response = client.get(f"{PLAN}/stream", params={"start_xy": "1e400,1", "goal": "1,1"})
    problem = assert_invalid(response, "start_xy")
    assert "finite" in problem["reason"]


@pytest.mark.parametrize(
    ("key", "value", "fragment"),
    [
        ("resolution", "5e-324", "resolution (metres per cell) must be in [1e-09, 1e+06]"),
        ("origin", "[1e308, 0.0, 0.0]", "origin x must be in [-1e+09, 1e+09]"),
        ("origin", "[0.0, -1e308, 0.0]", "origin y must be in [-1e+09, 1e+09]"),
    ],
)
def test_a_world_frame_no_map_has_is_refused_at_upload(
    client: Client, key: str, value: str, fragment: str
) -> None:
    yaml_text = b"\n".join(
        f"{key}: {value}".encode() if line.startswith(key.encode()) else line
        for line in ros_yaml().splitlines()
    )
    before = map_count(client)
    problem = assert_invalid(upload(client, GOOD_PGM, yaml_text), "yaml")
    assert fragment in problem["reason"]
    assert map_count(client) == before


def test_abstraction_with_an_infinite_beta_is_422(client: Client) -> None:
    assert_invalid(client.get("/maps/demo/abstraction", params={"beta": "inf"}), "beta")


def test_a_png_whose_data_stops_early_is_422(client: Client) -> None:
    data = truncated_png()
    before = map_count(client)
    problem = assert_invalid(upload(client, data), "file")
    assert problem["reason"].startswith("PNG data: truncated 64x64 image")
    assert map_count(client) == before


def test_a_body_that_is_not_utf8_is_a_documented_400(client: Client) -> None:
    response = client.post(
        PLAN,
        content=b'{"start": [1, 1], "goal": "\xff\xfe"}',
        headers={"content-type": "application/json"},
    )
    assert_problem(response, 400)
    documented = client.get("/openapi.json").json()["paths"]["/maps/{map_id}/plan"]["post"]
    assert "400" in documented["responses"]


@pytest.mark.parametrize("field", ["epsilon", "lambda1", "lambda2"])
@pytest.mark.parametrize("value", [False, True])
def test_booleans_are_not_numbers(client: Client, field: str, value: bool) -> None:
    body = {"start": [4, 4], "goal": [5, 5], field: value}
    problem = assert_invalid(client.post(PLAN, json=body), field)
    assert "boolean" in problem["reason"]


@pytest.mark.parametrize("beta", ["Infinity", "-Infinity", "NaN", "1e999"])
def test_beta_is_a_finite_positive_number_or_null(client: Client, beta: str) -> None:
    response = client.post(
        PLAN,
        content=f'{{"start": [4, 4], "goal": [5, 5], "beta": {beta}}}'.encode(),
        headers={"content-type": "application/json"},
    )
    assert_invalid(response, "beta")
    assert client.post(PLAN, json={"start": [4, 4], "goal": [5, 5], "beta": None}).json()["optimal"]


@pytest.mark.parametrize(
    ("path", "allow"),
    [
        ("/maps", "GET, POST"),
        ("/maps/demo", "GET, PATCH, DELETE"),
        ("/maps/demo/plan/stream", "GET, POST"),
        ("/maps/demo/plan", "POST"),
    ],
)
def test_a_405_allows_every_method_of_the_path(client: Client, path: str, allow: str) -> None:
    response = client.request("OPTIONS", path)
    assert_problem(response, 405)
    assert response.headers["allow"] == allow


def test_error_details_carry_no_numpy_reprs(client: Client) -> None:
    body = json.dumps({"occupancy": [[0.0, 0.5], [2.5, 0.0]]})
    problem = assert_invalid(
        client.post("/maps", content=body, headers={"content-type": "application/json"}),
        "occupancy",
    )
    assert problem["reason"] == "cell (row 1, col 0) is 2.5: probabilities must be in [0, 1]"
    buffer = io.BytesIO()
    np.save(buffer, np.array([[0.0, np.nan]]))
    problem = assert_invalid(upload(client, buffer.getvalue()), "file")
    assert "np." not in problem["detail"] and "nan" in problem["detail"]


# ----------------------------------------------------------------- limits on work


@pytest.fixture
def small() -> Iterator[Client]:
    with serve(Settings(max_cells_per_map=100, max_concurrent_plans=1, max_queued_plans=0)) as c:
        yield c


def test_a_json_grid_over_the_cell_limit_is_413_before_it_is_parsed(small: Client) -> None:
    row = ",".join(["0"] * 1000)
    body = ('{"occupancy": [' + ",".join(f"[{row}]" for _ in range(1000)) + "]}").encode()
    response = small.post("/maps", content=body, headers={"content-type": "application/json"})
    problem = assert_problem(response, 413)
    assert "counted by its commas, before parsing" in problem["detail"]


def test_a_chunked_json_grid_over_the_limit_is_413_as_it_arrives(small: Client) -> None:
    sent = []

    async def chunks():
        yield b'{"occupancy": [['
        for _ in range(10_000):  # far more than the limit, unless refused on the way
            sent.append(1)
            yield b"0," * 100
        yield b"0]]}"

    response = small.post("/maps", content=chunks(), headers={"content-type": "application/json"})
    assert_problem(response, 413)
    assert len(sent) < 10_000


def test_plans_take_the_planning_slots_streams_take(small: Client) -> None:
    with every_slot_taken(small):
        response = small.post(PLAN, json={"start": [4, 4], "goal": [5, 5]})
        problem = assert_problem(response, 503)
        assert response.headers["retry-after"] == "2"
        assert "planning slots" in problem["detail"]
        stream = small.get(f"{PLAN}/stream", params={"start": "4,4", "goal": "5,5"})
        assert_problem(stream, 503)
    assert small.post(PLAN, json={"start": [4, 4], "goal": [5, 5]}).status_code == 200


def test_an_upload_onto_a_full_disk_is_507_and_leaves_nothing_half_written() -> None:
    with serve() as c:
        before = map_count(c)
        data_dir = c.app.state.settings.data_dir
        with full_disk():
            response = c.post("/maps", json={"occupancy": np.full((64, 64), 0.2).tolist()})
        problem = assert_problem(response, 507)
        assert problem["detail"] == "no space left on the service's disk; nothing was stored"
        assert map_count(c) == before
        assert not [p for p in data_dir.rglob(".*")], "a temporary entry was left behind"
        assert c.post("/maps", json={"occupancy": [[0, 1], [1, 0]]}).status_code == 201


def test_a_patch_stored_while_the_planners_disk_is_full_is_answered_and_planned_on_later() -> None:
    """The store (here in memory) takes the version; the prepared files cannot: the PATCH
    still says the version it stored, plans are 507 until the disk has room, then on it."""
    with serve(Settings(store_url="memory://")) as c:
        map_id = c.post("/maps", json={"occupancy": np.zeros((16, 16)).tolist()}).json()["id"]
        wall = {"top": 0, "left": 8, "values": [[1.0]] * 15}
        with full_disk():
            patched = c.patch(f"/maps/{map_id}", json=wall)
            assert (patched.status_code, patched.json()["version"]) == (200, 2), patched.text
            plan = c.post(f"/maps/{map_id}/plan", json={"start": [0, 0], "goal": [0, 15]})
            problem = assert_problem(plan, 507)
            assert problem["detail"] == "no space left on the service's disk; nothing was stored"
        assert c.get(f"/maps/{map_id}").json()["version"] == 2
        plan = c.post(f"/maps/{map_id}/plan", json={"start": [0, 0], "goal": [0, 15]})
        assert plan.status_code == 200 and plan.json()["map_version"] == 2
        crossing = {(b["row"], b["col"]) for b in plan.json()["path"] if b["col"] == 8}
        assert crossing == {(15, 8)}  # through the door


def test_an_upload_past_the_store_limit_is_507_and_stores_nothing() -> None:
    with serve(Settings(max_store_bytes=600_000)) as c:  # the demo map takes 131072
        before = map_count(c)
        grid = np.zeros((256, 256)).tolist()
        response = c.post("/maps", json={"occupancy": grid})
        problem = assert_problem(response, 507)
        assert "delete maps" in problem["detail"]
        assert map_count(c) == before
        assert c.post("/maps", json={"occupancy": [[0, 1], [1, 0]]}).status_code == 201
