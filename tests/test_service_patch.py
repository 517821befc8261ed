"""PATCH /maps/{id}: versions, ETag and If-Match, the four body forms, bad patches (issue 22).

A patched map is planned on at its new version: plans and streams say which
(``map_version``), and their optimum is the reference Dijkstra's on the patched grid.
"""

from __future__ import annotations

import io
import json
from collections.abc import Iterator

import httpx
import numpy as np
import pytest
from reference import reference_cell_costs, reference_finest_cost
from test_mapfiles import npy, occupancy_json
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
        ({"top": 0, "left": 0, "values": [[None, None]]}, "values"),
        ({"top": 0, "left": 0, "values": [[None, "x"]]}, "values/0/1"),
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


def test_null_keeps_a_cell_so_a_sparse_change_is_one_patch(client: Client) -> None:
    """A stroke's cells in their bounding rectangle, null elsewhere: the nulls keep what the
    version before had (here a patch's values), in the store and in the planner."""
    map_id = _upload(client)
    first = {"top": 10, "left": 18, "values": np.full((4, 4), 0.3).tolist()}
    assert client.patch(f"/maps/{map_id}", json=first).json()["version"] == 2
    stroke = [[1.0 if r == c else None for c in range(6)] for r in range(6)]
    answer = client.patch(f"/maps/{map_id}", json={"top": 9, "left": 17, "values": stroke})
    assert answer.status_code == 200, answer.text
    assert answer.json()["region"] == {"top": 9, "left": 17, "height": 6, "width": 6}
    want = np.zeros((HEIGHT, WIDTH))
    want[10:14, 18:22] = 0.3
    for k in range(6):
        want[9 + k, 17 + k] = 1.0
    np.testing.assert_array_equal(_grid(client, map_id), want.astype(np.float32))
    plan = _plan(client, map_id)
    assert plan["map_version"] == 3
    assert plan["cost"] == pytest.approx(_reference_cost(want), rel=1e-9)


def test_a_patch_of_an_unknown_map_is_404(client: Client) -> None:
    assert_problem(client.patch("/maps/nope", json={"top": 0, "left": 0, "values": [[1]]}), 404)


# ------------------------------------------------------------------------- .npy bodies

VALUES = np.array([[0.0, 0.25, 1.0, 0.5], [1.0, 0.125, 0.0, 0.75], [0.5, 1.0, 1.0, 0.0]])


def _patch_npy(
    client: Client,
    map_id: str,
    data: bytes,
    content_type: str | None = "application/x-npy",
    **query,
) -> httpx.Response:
    headers = {} if content_type is None else {"content-type": content_type}
    return client.patch(f"/maps/{map_id}", content=data, headers=headers, params=query)


@pytest.mark.parametrize("content_type", ["application/octet-stream", "application/x-npy", None])
def test_an_npy_patch_is_the_patch_of_the_same_json_rows(
    client: Client, content_type: str | None
) -> None:
    by_rows, by_npy = _upload(client), _upload(client)
    rows = client.patch(f"/maps/{by_rows}", json={"top": 5, "left": 7, "values": VALUES.tolist()})
    array = _patch_npy(client, by_npy, npy(VALUES), content_type, top=5, left=7)
    assert rows.status_code == array.status_code == 200, array.text
    answer = array.json()
    assert answer["version"] == rows.json()["version"] == 2 and array.headers["etag"] == '"2"'
    assert (
        answer["region"]
        == rows.json()["region"]
        == {
            "top": 5,
            "left": 7,
            "height": 3,
            "width": 4,
        }
    )
    want = np.zeros((HEIGHT, WIDTH))
    want[5:8, 7:11] = VALUES
    np.testing.assert_array_equal(_grid(client, by_npy), want)
    np.testing.assert_array_equal(_grid(client, by_npy), _grid(client, by_rows))


def test_an_npy_patch_of_booleans_or_integers_reads_them_as_probabilities(client: Client) -> None:
    map_id = _upload(client)
    assert _patch_npy(client, map_id, npy(np.array([[True, False]])), top=0, left=0).is_success
    assert _patch_npy(client, map_id, npy(np.array([[0, 1]], np.uint8)), top=1, left=0).is_success
    assert _grid(client, map_id)[:2, :2].tolist() == [[1.0, 0.0], [0.0, 1.0]]


@pytest.mark.parametrize(
    ("query", "field"),
    [({}, "top"), ({"top": 0}, "left"), ({"left": 0}, "top"), ({"top": -1, "left": 0}, "top")],
)
def test_an_npy_patch_needs_top_and_left_in_the_query(
    client: Client, query: dict, field: str
) -> None:
    map_id = _upload(client)
    refused = assert_invalid(_patch_npy(client, map_id, npy(VALUES), **query), field)
    assert refused["errors"][0]["location"] == "query"
    assert client.get(f"/maps/{map_id}").json()["version"] == 1


def test_top_and_left_in_the_query_of_a_json_patch_are_422(client: Client) -> None:
    map_id = _upload(client)
    body = {"top": 0, "left": 0, "values": [[1.0]]}
    refused = assert_invalid(client.patch(f"/maps/{map_id}", json=body, params={"left": 1}), "left")
    assert refused["errors"][0]["location"] == "query"
    assert "for an .npy body" in refused["reason"]
    assert client.get(f"/maps/{map_id}").json()["version"] == 1


def _pickled() -> bytes:
    return npy(np.array([[None, 1.0]], dtype=object), allow_pickle=True)


@pytest.mark.parametrize(
    ("data", "query", "field", "reason"),
    [
        (
            _pickled(),
            {},
            "body",
            ".npy: object arrays are not accepted (they need pickle); save a float, bool or "
            "integer array",
        ),
        (
            npy(np.zeros((2, 2, 2))),
            {},
            "body",
            ".npy: expected a 2-D array (rows, cols), got shape (2, 2, 2)",
        ),
        (npy(np.zeros((2, 3)))[:-8], {}, "body", ".npy data: corrupt or truncated ("),
        (b"\x93NUMPY\x01", {}, "body", ".npy header: cannot be read ("),
        (
            npy(np.array([[0.0, np.nan]])),
            {},
            "body",
            "cell (row 0, col 1) is nan: probabilities must be in [0, 1]",
        ),
        (
            npy(np.array([[0.0], [1.5]], np.float32)),
            {},
            "body",
            "cell (row 1, col 0) is 1.5: probabilities must be in [0, 1]",
        ),
        (
            npy(np.array([[0, 2]], np.int64)),
            {},
            "body",
            "cell (row 0, col 1) is 2.0: probabilities must be in [0, 1]",
        ),
        (
            npy(np.zeros((HEIGHT + 1, WIDTH))),
            {},
            "body",
            f"the .npy array is {HEIGHT + 1} x {WIDTH} = {(HEIGHT + 1) * WIDTH} cells, more "
            f"than the map's {HEIGHT} x {WIDTH} = {HEIGHT * WIDTH}",
        ),
        (
            npy(np.zeros((2, 1))),
            {"top": HEIGHT - 1},
            "top",
            f"top + the 2 rows of values = {HEIGHT + 1} is past the map's {HEIGHT} rows",
        ),
        (
            npy(np.zeros((1, 3))),
            {"left": WIDTH - 2},
            "left",
            f"left + the 3 columns of values = {WIDTH + 1} is past the map's {WIDTH} columns",
        ),
    ],
    ids=[
        "pickled",
        "3-d",
        "truncated",
        "no-header",
        "nan",
        "over-one",
        "integer-2",
        "too-many-cells",
        "past-the-bottom",
        "past-the-right",
    ],
)
def test_a_bad_npy_patch_is_422_naming_the_field_and_the_version_stays(
    client: Client, data: bytes, query: dict, field: str, reason: str
) -> None:
    map_id = _upload(client)
    corner = {"top": 0, "left": 0, **query}
    refused = assert_invalid(_patch_npy(client, map_id, data, **corner), field)
    error = refused["errors"][0]
    assert error["location"] == ("body" if field == "body" else "query")
    assert "pointer" not in error  # an .npy body is not JSON
    if reason.endswith("("):  # numpy's own words follow
        assert refused["reason"].startswith(reason)
    else:
        assert refused["reason"] == reason
    assert client.get(f"/maps/{map_id}").json()["version"] == 1
    assert not _grid(client, map_id).any()


def test_a_bad_cell_is_named_alike_in_an_npy_body_and_in_json_rows(client: Client) -> None:
    map_id = _upload(client)
    for value, text in ((np.nan, "NaN"), (-0.5, "-0.5")):
        grid = np.array([[0.0, 0.0], [0.0, value]])
        json_body = f'{{"top": 0, "left": 0, "values": [[0, 0], [0, {text}]]}}'.encode()
        by_rows = client.patch(
            f"/maps/{map_id}", content=json_body, headers={"content-type": "application/json"}
        )
        by_npy = _patch_npy(client, map_id, npy(grid), top=0, left=0)
        rows_error = assert_invalid(by_rows, "values")["errors"][0]
        npy_error = assert_invalid(by_npy, "body")["errors"][0]
        assert rows_error["reason"] == npy_error["reason"]
        assert rows_error["pointer"] == "/values/1/1" and "pointer" not in npy_error
    assert client.get(f"/maps/{map_id}").json()["version"] == 1


# ------------------------------------------------------------------- world coordinates

# The frame of the framed map: ROS map_server's, the origin at the lower-left corner of the
# bottom-left cell (row HEIGHT - 1, col 0), 0.5 m cells; it covers x in [-2, 18), y in [-1, 11).
ORIGIN_X, ORIGIN_Y, RESOLUTION = -2.0, -1.0, 0.5


def _upload_framed(client: Client, yaw_quaternion: dict | None = None) -> str:
    grid = occupancy_json(
        WIDTH,
        HEIGHT,
        [0] * (WIDTH * HEIGHT),
        resolution=RESOLUTION,
        origin={
            "position": {"x": ORIGIN_X, "y": ORIGIN_Y, "z": 0.0},
            "orientation": yaw_quaternion or {"x": 0.0, "y": 0.0, "z": 0.0, "w": 1.0},
        },
    )
    response = client.post("/maps", files={"file": ("grid.json", grid, "application/json")})
    assert response.status_code == 201, response.text
    info = response.json()
    assert (info["resolution"], info["origin"][:2]) == (RESOLUTION, [ORIGIN_X, ORIGIN_Y])
    return info["id"]


@pytest.mark.parametrize(
    ("point", "values", "top", "left"),
    [
        # The map's origin is the lower-left corner of its bottom-left cell.
        ((-2.0, -1.0), [[1.0]], HEIGHT - 1, 0),
        # x = -1.0 m is 1.0 m = 2 cells right of the origin: the left edge of column 2,
        # which owns it; y = -1.0 m is the bottom edge of the bottom row.
        ((-1.0, -1.0), [[1.0, 0.5]], HEIGHT - 1, 2),
        # x = -0.75 m is 2.5 cells right (column 2), y = 0.25 m is 2.5 cells up (the third
        # row from the bottom, row 21); two rows of values end there, so they start at 20.
        ((-0.75, 0.25), [[1.0, 0.5, 0.25], [0.75, 1.0, 0.0]], 20, 2),
        # The centre of the top-right cell: x = -2 + 39.5 x 0.5, y = -1 + 23.5 x 0.5.
        ((17.75, 10.75), [[1.0]], 0, WIDTH - 1),
        # The whole map from its bottom-left cell's centre.
        ((-1.75, -0.75), np.ones((HEIGHT, WIDTH)).tolist(), 0, 0),
    ],
)
def test_a_patch_in_metres_is_the_patch_of_the_cells_its_frame_gives(
    client: Client, point: tuple[float, float], values: list, top: int, left: int
) -> None:
    in_metres, in_cells = _upload_framed(client), _upload_framed(client)
    body = {"bottom_left": {"x": point[0], "y": point[1]}, "values": values}
    patched = client.patch(f"/maps/{in_metres}", json=body)
    assert patched.status_code == 200, patched.text
    rows, cols = np.shape(values)
    region = {"top": top, "left": left, "height": rows, "width": cols}
    assert patched.json()["region"] == region and patched.json()["version"] == 2
    by_cells = client.patch(f"/maps/{in_cells}", json={"top": top, "left": left, "values": values})
    assert by_cells.json()["region"] == region
    want = np.zeros((HEIGHT, WIDTH))
    want[top : top + rows, left : left + cols] = values
    np.testing.assert_array_equal(_grid(client, in_metres), want)
    np.testing.assert_array_equal(_grid(client, in_metres), _grid(client, in_cells))


def test_a_patch_in_metres_on_a_map_without_a_world_frame_is_422(client: Client) -> None:
    frameless = _upload(client)
    body = {"bottom_left": {"x": 0.0, "y": 0.0}, "values": [[1.0]]}
    refused = assert_invalid(client.patch(f"/maps/{frameless}", json=body), "bottom_left")
    assert refused["reason"] == (
        f"bottom_left is given in metres, but map {frameless!r} (json) has no world frame "
        "(no resolution); give top and left (cells) instead"
    )
    assert refused["errors"][0]["pointer"] == "/bottom_left"
    assert client.get(f"/maps/{frameless}").json()["version"] == 1
    # A quarter turn: the frame is kept, but no point in metres converts on it.
    turned = _upload_framed(client, {"x": 0.0, "y": 0.0, "z": 2**-0.5, "w": 2**-0.5})
    refused = assert_invalid(client.patch(f"/maps/{turned}", json=body), "bottom_left")
    assert "only yaw 0 is supported" in refused["reason"]
    assert client.get(f"/maps/{turned}").json()["version"] == 1


@pytest.mark.parametrize(
    ("body", "field", "reason"),
    [
        (
            {"bottom_left": {"x": -2.01, "y": 0.0}, "values": [[1.0]]},
            "bottom_left",
            "bottom_left (-2.01, 0) m is outside the map, which covers x in [-2, 18) and y in "
            "[-1, 11) m",
        ),
        (
            {"bottom_left": {"x": 0.0, "y": 11.0}, "values": [[1.0]]},
            "bottom_left",
            "bottom_left (0, 11) m is outside the map, which covers x in [-2, 18) and y in "
            "[-1, 11) m",
        ),
        (
            {"bottom_left": {"x": 0.0, "y": 10.25}, "values": [[1.0], [1.0], [1.0]]},
            "values",
            "values has 3 rows, but bottom_left is in row 1 of the map, so only 2 fit up to "
            "the top row (the last row of values is bottom_left's)",
        ),
        (
            {"bottom_left": {"x": 17.5, "y": 0.0}, "values": [[1.0, 1.0]]},
            "values",
            f"values has 2 columns, but bottom_left is in column {WIDTH - 1} of the map's "
            f"{WIDTH}, so only 1 fit",
        ),
        ({"bottom_left": {"x": 0.0}, "values": [[1.0]]}, "bottom_left", None),
        ({"bottom_left": [0.0, 0.0], "values": [[1.0]]}, "bottom_left", None),
        ({"bottom_left": {"x": 0.0, "y": 0.0}, "values": [[2.0]]}, "values", None),
        ({"bottom_left": {"x": 0.0, "y": 0.0}, "values": [[1.0]], "top": 0}, "top", None),
    ],
    ids=[
        "left-of-the-map",
        "on-the-top-edge",
        "past-the-top",
        "past-the-right",
        "no-y",
        "a-list",
        "out-of-range",
        "and-top",
    ],
)
def test_a_bad_patch_in_metres_is_422_naming_the_field_and_the_version_stays(
    client: Client, body: dict, field: str, reason: str | None
) -> None:
    map_id = _upload_framed(client)
    refused = assert_invalid(client.patch(f"/maps/{map_id}", json=body), field)
    if reason is not None:
        assert refused["reason"] == reason
    assert refused["errors"][0]["location"] == "body"
    assert client.get(f"/maps/{map_id}").json()["version"] == 1
    assert not _grid(client, map_id).any()


def test_openapi_documents_the_four_patch_forms(client: Client) -> None:
    schema = client.get("/openapi.json").json()
    route = schema["paths"]["/maps/{map_id}"]["patch"]
    content = route["requestBody"]["content"]
    assert content["application/json"]["schema"] == {
        "oneOf": [
            {"$ref": f"#/components/schemas/{name}"}
            for name in ("GridUpdate", "ProbabilityPatch", "WorldPatch")
        ]
    }
    assert content["application/octet-stream"]["schema"] == {"type": "string", "format": "binary"}
    assert {"top", "left"} <= {p["name"] for p in route["parameters"] if p["in"] == "query"}
    world = schema["components"]["schemas"]["WorldPatch"]
    assert world["required"] == ["bottom_left", "values"]
    assert "rows from the top" in world["description"]
