"""PATCH /maps/{id}: versions, ETag and If-Match, both body forms, bad patches (issue 22).

A patched map is planned on at its new version: plans and streams say which
(``map_version``), and their optimum is the reference Dijkstra's on the patched grid.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator

import numpy as np
import pytest
from reference import reference_cell_costs, reference_finest_cost
from test_service_maps import Client, assert_invalid, assert_problem, serve

from mapio import DEFAULT_UNKNOWN

HEIGHT, WIDTH = 24, 40
START, GOAL = (12, 2), (12, 37)


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


def _upload(client: Client) -> str:
    response = client.post("/maps", json={"occupancy": np.zeros((HEIGHT, WIDTH)).tolist()})
    assert response.status_code == 201, response.text
    return response.json()["id"]


def _grid(client: Client, map_id: str) -> np.ndarray:
    response = client.get(f"/maps/{map_id}/grid.npy")
    assert response.status_code == 200
    return np.load(io.BytesIO(response.content)).astype(np.float64)


def _reference_cost(grid: np.ndarray) -> float:
    c, _ = reference_cell_costs(grid, 0.5, 0.001, 1.0)
    return reference_finest_cost(c, START, GOAL)


def _plan(client: Client, map_id: str) -> dict:
    response = client.post(f"/maps/{map_id}/plan", json={"start": START, "goal": GOAL})
    assert response.status_code == 200, response.text
    return response.json()


def test_a_patch_makes_the_next_version_and_plans_follow_it(client: Client) -> None:
    map_id = _upload(client)
    described = client.get(f"/maps/{map_id}")
    assert described.headers["etag"] == '"1"' and described.json()["version"] == 1
    assert _plan(client, map_id)["map_version"] == 1

    wall = {"top": 0, "left": 20, "values": [[1.0]] * (HEIGHT - 1)}  # a door in the last row
    patched = client.patch(f"/maps/{map_id}", json=wall, headers={"If-Match": '"1"'})
    assert patched.status_code == 200, patched.text
    answer = patched.json()
    assert answer["id"] == map_id and answer["version"] == 2
    assert answer["region"] == {"top": 0, "left": 20, "height": HEIGHT - 1, "width": 1}
    assert answer["elapsed_ms"] >= 0
    assert patched.headers["etag"] == '"2"'
    assert client.get(f"/maps/{map_id}").json()["version"] == 2
    assert [m["version"] for m in client.get("/maps").json()["maps"] if m["id"] == map_id] == [2]

    grid = _grid(client, map_id)
    want = np.zeros((HEIGHT, WIDTH))
    want[: HEIGHT - 1, 20] = 1.0
    np.testing.assert_array_equal(grid, want)
    plan = _plan(client, map_id)
    assert plan["map_version"] == 2 and plan["feasible"]
    assert plan["cost"] == pytest.approx(_reference_cost(want), rel=1e-9)

    # The stream plans on the new version too, to the patched grid's optimum.
    stream = client.get(f"/maps/{map_id}/plan/stream", params={"start": "12,2", "goal": "12,37"})
    assert stream.status_code == 200, stream.text
    events = [json.loads(line[5:]) for line in stream.text.splitlines() if line.startswith("data:")]
    refinements = [e for e in events if "seq" in e]
    assert {e["map_version"] for e in refinements} == {2}
    assert refinements[-1]["optimal"]
    assert refinements[-1]["cost"] == pytest.approx(_reference_cost(want), rel=1e-9)


def test_an_occupancy_grid_update_reads_as_an_occupancy_grid_upload_does(client: Client) -> None:
    map_id = _upload(client)
    # Two rows from the bottom (y = 0 is the bottom row), values in percent, -1 unknown.
    update = {"x": 3, "y": 0, "width": 2, "height": 2, "data": [100, -1, 50, 0]}
    response = client.patch(f"/maps/{map_id}", json=update)
    assert response.status_code == 200, response.text
    assert response.json()["region"] == {"top": HEIGHT - 2, "left": 3, "height": 2, "width": 2}
    grid = _grid(client, map_id)
    np.testing.assert_array_equal(grid[HEIGHT - 1, 3:5], [1.0, np.float32(DEFAULT_UNKNOWN)])
    np.testing.assert_array_equal(grid[HEIGHT - 2, 3:5], [0.5, 0.0])
    assert np.count_nonzero(grid) == 3


def test_a_conditional_patch_of_a_moved_map_is_412_and_changes_nothing(client: Client) -> None:
    map_id = _upload(client)
    assert (
        client.patch(f"/maps/{map_id}", json={"top": 0, "left": 0, "values": [[1]]}).json()[
            "version"
        ]
        == 2
    )
    stale = client.patch(
        f"/maps/{map_id}", json={"top": 1, "left": 1, "values": [[1]]}, headers={"If-Match": '"1"'}
    )
    body = assert_problem(stale, 412)
    assert stale.headers["etag"] == '"2"' and body["version"] == 2
    assert client.get(f"/maps/{map_id}").json()["version"] == 2
    assert _grid(client, map_id)[1, 1] == 0.0
    anything = client.patch(
        f"/maps/{map_id}", json={"top": 1, "left": 1, "values": [[1]]}, headers={"If-Match": "*"}
    )
    assert anything.json()["version"] == 3
    malformed = client.patch(
        f"/maps/{map_id}", json={"top": 1, "left": 1, "values": [[1]]}, headers={"If-Match": "x"}
    )
    assert assert_invalid(malformed, "If-Match")["errors"][0]["location"] == "header"


@pytest.mark.parametrize(
    ("body", "field"),
    [
        ({"x": 0, "y": 0, "width": 2, "height": 2, "data": [0, 0, 0]}, "data"),
        ({"x": 0, "y": 0, "width": 1, "height": 1, "data": [101]}, "data/0"),
        ({"x": 39, "y": 0, "width": 2, "height": 1, "data": [0, 0]}, "width"),
        ({"x": 0, "y": 23, "width": 1, "height": 2, "data": [0, 0]}, "height"),
        ({"x": -1, "y": 0, "width": 1, "height": 1, "data": [0]}, "x"),
        ({"x": 0, "y": 0, "width": 1, "height": 1}, "data"),
        ({"top": 0, "left": 0, "values": [[0.5, 1.5]]}, "values/0/1"),
        ({"top": 0, "left": 0, "values": [[0.5], [0.5, 0.5]]}, "values"),
        ({"top": 0, "left": 0, "values": []}, "values"),
        ({"top": 23, "left": 0, "values": [[0], [0]]}, "top"),
        ({"top": 0, "left": 39, "values": [[0, 0]]}, "left"),
        ({"top": 0, "left": 0, "values": [[0]], "extra": 1}, "extra"),
    ],
)
def test_a_bad_patch_is_422_naming_the_field_and_the_version_stays(
    client: Client, body: dict, field: str
) -> None:
    map_id = _upload(client)
    # A field, or a field and the JSON pointer to the bad value in it.
    name, _, where = field.partition("/")
    refused = assert_invalid(client.patch(f"/maps/{map_id}", json=body), name)
    if where:
        assert refused["errors"][0]["pointer"] == f"/{field}"
    assert client.get(f"/maps/{map_id}").json()["version"] == 1
    assert not _grid(client, map_id).any()


def test_nan_and_text_that_is_not_json_are_422(client: Client) -> None:
    map_id = _upload(client)
    nan = b'{"top": 0, "left": 0, "values": [[NaN]]}'
    headers = {"content-type": "application/json"}
    refused = assert_invalid(
        client.patch(f"/maps/{map_id}", content=nan, headers=headers), "values"
    )
    assert refused["errors"][0]["pointer"] == "/values/0/0"
    assert_invalid(client.patch(f"/maps/{map_id}", content=b"{", headers=headers), "body")
    assert client.get(f"/maps/{map_id}").json()["version"] == 1


def test_a_patch_of_an_unknown_map_is_404(client: Client) -> None:
    assert_problem(client.patch("/maps/nope", json={"top": 0, "left": 0, "values": [[1]]}), 404)
