"""Map files through POST /maps (multipart), GET grid.npy, and plans in the map's world frame.

Every request goes through the ASGI app in process, like the other service tests.
The real maps are the small files of ``tests/data`` (see its SOURCES.md); the other
images, grids and broken files are made in memory.
"""

from __future__ import annotations

import io
import json
import math
import re
import tracemalloc
from collections.abc import Iterator
from typing import Any

import httpx
import numpy as np
import pytest
from test_mapfiles import (
    DATA,
    movingai,
    noise_png,
    npy,
    occupancy_json,
    pgm_p2,
    pgm_p5,
    png,
    ros_yaml,
)
from test_service_maps import Client, assert_invalid, assert_problem, serve
from test_service_plans import contains, parse_sse

from app.settings import Settings
from mapio import DEFAULT_UNKNOWN, read_map

ROS = MOVINGAI = DATA

# Free cells of turtlebot3_map, in metres (row 193, col 160 and row 213, col 230).
TB3_START = {"x": -2.0, "y": -0.5}
TB3_GOAL = {"x": 1.5, "y": -1.5}


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


def upload(
    client: Client,
    data: bytes,
    yaml_text: bytes | None = None,
    filename: str = "upload.bin",
    **fields: Any,
) -> httpx.Response:
    """POST /maps as multipart/form-data: ``file``, optional ``yaml``, other text fields."""
    files = {"file": (filename, data, "application/octet-stream")}
    if yaml_text is not None:
        files["yaml"] = ("map.yaml", yaml_text, "application/yaml")
    return client.post("/maps", files=files, data={k: str(v) for k, v in fields.items()})


def upload_ros(client: Client, map_name: str, **fields: Any) -> httpx.Response:
    pgm, yaml_text = ((ROS / f"{map_name}.{ext}").read_bytes() for ext in ("pgm", "yaml"))
    return upload(client, pgm, yaml_text, f"{map_name}.pgm", **fields)


def stored_grid(client: Client, map_id: str) -> np.ndarray:
    response = client.get(f"/maps/{map_id}/grid.npy")
    assert response.status_code == 200, response.text
    assert response.headers["content-type"] == "application/octet-stream"
    assert f'filename="{map_id}.npy"' in response.headers["content-disposition"]
    grid = np.load(io.BytesIO(response.content), allow_pickle=False)
    assert grid.dtype == np.float32
    return grid


def check_stored(
    client: Client,
    response: httpx.Response,
    expected: np.ndarray,
    source_format: str,
    resolution: float | None = None,
    origin: list[float] | None = None,
) -> dict[str, Any]:
    """The upload is stored as described, and grid.npy gives back ``expected`` as float32."""
    assert response.status_code == 201, response.text
    info = response.json()
    assert response.headers["location"] == f"/maps/{info['id']}"
    assert (info["height"], info["width"]) == expected.shape
    assert info["levels"] == min(expected.shape).bit_length() - 1  # tiles of side 2^l
    assert info["source_format"] == source_format
    assert info["resolution"] == resolution
    assert info["origin"] == origin
    assert client.get(f"/maps/{info['id']}").json() == info
    np.testing.assert_array_equal(stored_grid(client, info["id"]), expected.astype(np.float32))
    return info


def map_count(client: Client) -> int:
    return len(client.get("/maps").json()["maps"])


def cell_centre(info: dict[str, Any], row: int, col: int) -> tuple[float, float]:
    """map_server's frame: origin at the lower-left corner, rows counted from the top."""
    (ox, oy, _), res = info["origin"], info["resolution"]
    return ox + (col + 0.5) * res, oy + (info["height"] - row - 0.5) * res


def cell_of(info: dict[str, Any], point: dict[str, float]) -> tuple[int, int]:
    (ox, oy, _), res = info["origin"], info["resolution"]
    col = math.floor((point["x"] - ox) / res)
    row = info["height"] - 1 - math.floor((point["y"] - oy) / res)
    return row, col


# ------------------------------------------------------------------------ formats


@pytest.mark.parametrize(
    ("name", "shape", "origin"),
    [
        ("turtlebot3_map", (384, 384), [-10.0, -10.0, 0.0]),
        ("depot", (307, 604), [0.0, 0.0, 0.0]),
        ("lse_arena", (60, 80), [0.0, 0.0, 0.0]),
    ],
)
def test_ros_maps_with_their_yaml(
    client: Client, name: str, shape: tuple[int, int], origin: list[float]
) -> None:
    parsed = read_map((ROS / f"{name}.pgm").read_bytes(), (ROS / f"{name}.yaml").read_bytes())
    assert parsed.occupancy.shape == shape
    response = upload_ros(client, name)
    info = check_stored(client, response, parsed.occupancy, "ros_map_server", 0.05, origin)
    assert info["name"] == f"{name}.pgm"  # no name given: the file part's name


@pytest.mark.parametrize(
    ("name", "shape"),
    [("random-32-32-10", (32, 32))],
)
def test_moving_ai_maps(client: Client, name: str, shape: tuple[int, int]) -> None:
    data = (MOVINGAI / f"{name}.map").read_bytes()
    parsed = read_map(data)
    assert parsed.occupancy.shape == shape
    assert set(np.unique(parsed.occupancy)) <= {0.0, 1.0}
    check_stored(client, upload(client, data, filename=f"{name}.map"), parsed.occupancy, "movingai")


def test_png_alone_is_one_minus_shade(client: Client) -> None:
    pixels = np.array([[0, 51, 255], [102, 204, 153]], dtype=np.uint8)
    info = check_stored(
        client, upload(client, png(pixels), name="drawn"), 1 - pixels / 255, "image"
    )
    assert info["name"] == "drawn"


@pytest.mark.parametrize("encode", [pgm_p5, pgm_p2], ids=["P5", "P2"])
def test_pgm_alone_is_one_minus_shade(client: Client, encode: Any) -> None:
    pixels = np.array([[0, 255, 128, 64]] * 3, dtype=np.uint8)
    check_stored(client, upload(client, encode(pixels)), 1 - pixels / 255, "image")


def test_png_with_a_yaml_follows_nav2(client: Client) -> None:
    # trinary, free_thresh 0.25, occupied_thresh 0.65: 0 occupied, 254 free, 128 unknown.
    pixels = np.array([[0, 254, 128]], dtype=np.uint8)
    response = upload(client, png(pixels), ros_yaml())
    expected = np.array([[1.0, 0.0, DEFAULT_UNKNOWN]])
    check_stored(client, response, expected, "ros_map_server", 0.1, [1.5, -2.0, 0.0])


def test_unknown_sets_the_probability_of_unknown_cells(client: Client) -> None:
    pixels = np.array([[0, 254, 128, 128]], dtype=np.uint8)
    response = upload(client, pgm_p5(pixels), ros_yaml(), unknown=0.8)
    check_stored(
        client, response, np.array([[1.0, 0.0, 0.8, 0.8]]), "ros_map_server", 0.1, [1.5, -2.0, 0.0]
    )


def test_occupancy_grid_json_as_a_file_flips_its_rows(client: Client) -> None:
    # data runs from the origin cell: row 0 of data is the bottom row of the picture.
    data = occupancy_json(3, 2, [0, 100, -1, 50, 0, 100])
    response = upload(client, data, filename="grid.json")
    expected = np.array([[0.5, 0.0, 1.0], [0.0, 1.0, DEFAULT_UNKNOWN]])
    check_stored(client, response, expected, "occupancy_grid_json", 0.05, [-3.0, 4.0, 0.0])


@pytest.mark.parametrize(
    "array",
    [
        np.array([[0.0, 0.25], [0.125, 1.0], [0.3, 0.7]]),
        np.array([[True, False, False]]),
        np.array([[0, 1], [1, 0]], dtype=np.int8),
    ],
    ids=["float64", "bool", "int8"],
)
def test_npy(client: Client, array: np.ndarray) -> None:
    check_stored(
        client, upload(client, npy(array), filename="grid.npy"), array.astype(float), "npy"
    )


def test_json_body_maps_have_no_world_frame_and_their_grid_round_trips(client: Client) -> None:
    grid = [[0.0, 0.1, 0.2], [0.9, 1.0, 0.3]]
    response = client.post("/maps", json={"occupancy": grid})
    info = check_stored(client, response, np.array(grid), "json")
    assert info["name"] is None


def test_demo_map_is_described_as_loaded_from_npy(client: Client) -> None:
    info = client.get("/maps/demo").json()
    assert (info["source_format"], info["resolution"], info["origin"]) == ("npy", None, None)
    assert stored_grid(client, "demo").shape == (128, 128)


def test_grid_of_an_unknown_map_is_404(client: Client) -> None:
    assert_problem(client.get("/maps/nope/grid.npy"), 404)


def test_occupancy_grid_sent_as_a_json_body_points_to_the_file_upload(client: Client) -> None:
    before = map_count(client)
    response = client.post(
        "/maps", content=occupancy_json(1, 1, [0]), headers={"content-type": "application/json"}
    )
    body = assert_invalid(response, "body")
    assert "multipart/form-data" in body["detail"]
    assert map_count(client) == before


def test_other_media_types_are_415(client: Client) -> None:
    response = client.post("/maps", data={"file": "x"})  # application/x-www-form-urlencoded
    body = assert_problem(response, 415)
    assert "multipart/form-data" in body["detail"]


# -------------------------------------------------------------------- world frame


@pytest.fixture(scope="module")
def tb3(client: Client) -> dict[str, Any]:
    response = upload_ros(client, "turtlebot3_map", name="turtlebot3")
    assert response.status_code == 201, response.text
    return response.json()


def check_path_frame(info: dict[str, Any], path: list[dict[str, Any]]) -> None:
    """Each block's x, y: the centre of its part inside the map (cells: the cell's centre)."""
    (ox, oy, _), res, h, w = info["origin"], info["resolution"], info["height"], info["width"]
    for block in path:
        row, col, size = block["row"], block["col"], block["size"]
        if size == 1:
            assert (block["x"], block["y"]) == pytest.approx(cell_centre(info, row, col))
        col_end, row_end = min(col + size, w), min(row + size, h)
        assert block["x"] == pytest.approx(ox + (col + col_end) / 2 * res)
        assert block["y"] == pytest.approx(oy + (h - (row + row_end) / 2) * res)
        assert ox < block["x"] < ox + w * res and oy < block["y"] < oy + h * res


def test_plan_in_metres_on_turtlebot3(client: Client, tb3: dict[str, Any]) -> None:
    body = {"start": TB3_START, "goal": TB3_GOAL}
    response = client.post(f"/maps/{tb3['id']}/plan", json=body)
    assert response.status_code == 200, response.text
    plan = response.json()
    assert plan["optimal"] and plan["feasible"]
    start, goal = cell_of(tb3, TB3_START), cell_of(tb3, TB3_GOAL)
    assert (start, goal) == ((193, 160), (213, 230))
    path = plan["path"]
    assert contains(path[0], list(start)) and contains(path[-1], list(goal))
    assert all(block["size"] == 1 for block in path)  # T_W: cells
    check_path_frame(tb3, path)
    # The start's centre is within half a cell of the point asked for.
    half = tb3["resolution"] / 2 + 1e-9
    assert abs(path[0]["x"] - TB3_START["x"]) <= half
    assert abs(path[0]["y"] - TB3_START["y"]) <= half

    # The same plan as cells.
    as_cells = client.post(f"/maps/{tb3['id']}/plan", json={"start": start, "goal": goal}).json()
    assert as_cells == plan


def test_numbers_carry_no_float_noise(client: Client, tb3: dict[str, Any]) -> None:
    response = client.post(f"/maps/{tb3['id']}/plan", json={"start": TB3_START, "goal": TB3_GOAL})
    path = response.json()["path"]
    # Cell (193, 160): x = -10 + 160.5 * 0.05, y = -10 + (384 - 193.5) * 0.05, to the nanometre.
    assert (path[0]["x"], path[0]["y"]) == (-1.975, -0.475)
    assert '"x":-1.975,"y":-0.475' in response.text
    numbers = re.findall(r'"(?:x|y|cost)":(-?[0-9.e+-]+)', response.text)
    assert numbers
    for number in numbers:
        mantissa = number.split("e")[0].lstrip("-").replace(".", "").strip("0")
        assert len(mantissa) <= 12, number


def test_cells_and_metres_may_be_mixed(client: Client, tb3: dict[str, Any]) -> None:
    body = {"start": list(cell_of(tb3, TB3_START)), "goal": TB3_GOAL}
    response = client.post(f"/maps/{tb3['id']}/plan", json=body)
    assert response.status_code == 200, response.text
    assert contains(response.json()["path"][-1], list(cell_of(tb3, TB3_GOAL)))


@pytest.mark.parametrize("name", ["turtlebot3_map", "depot"])
def test_a_block_over_the_padding_is_centred_on_its_part_in_the_map(
    client: Client, name: str
) -> None:
    info = upload_ros(client, name).json()
    h, w = info["height"], info["width"]
    start, goal = [h - 1, w - 1], [h - 1, w - 2]  # in the last tile, which ends in padding
    body = {"start": start, "goal": goal, "beta": 1e-9}  # a tiny beta: the tile roots alone
    plan = client.post(f"/maps/{info['id']}/plan", json=body).json()
    [root] = plan["path"]
    assert root["size"] == 1 << info["levels"]
    assert root["row"] + root["size"] > h or root["col"] + root["size"] > w
    check_path_frame(info, plan["path"])  # not the padded block's centre


def test_stream_in_metres(client: Client, tb3: dict[str, Any]) -> None:
    params = {"start_xy": "-2,-0.5", "goal_xy": " 1.5 , -1.5e0 "}
    response = client.get(f"/maps/{tb3['id']}/plan/stream", params=params)
    assert response.status_code == 200, response.text
    events = parse_sse(response.text)
    refinements = [json.loads(e["data"]) for e in events if e.get("event") == "refinement"]
    assert events[-1]["event"] == "done" and refinements[-1]["optimal"]
    start, goal = cell_of(tb3, TB3_START), cell_of(tb3, TB3_GOAL)
    for refinement in refinements:
        assert contains(refinement["path"][0], list(start))
        assert contains(refinement["path"][-1], list(goal))
        check_path_frame(tb3, refinement["path"])
    body = {"start": TB3_START, "goal": TB3_GOAL}
    posted = client.post(f"/maps/{tb3['id']}/plan/stream", json=body)
    assert posted.status_code == 200, posted.text
    last = [json.loads(e["data"]) for e in parse_sse(posted.text) if e.get("event") == "refinement"]
    assert last[-1]["path"] == refinements[-1]["path"]


def test_maps_without_a_resolution_have_null_block_centres(client: Client) -> None:
    plan = client.post("/maps/demo/plan", json={"start": [4, 4], "goal": [123, 123]}).json()
    assert all(block["x"] is None and block["y"] is None for block in plan["path"])


@pytest.mark.parametrize(
    ("body", "field", "fragment"),
    [
        ({"start": {"x": -20.0, "y": 0.0}, "goal": TB3_GOAL}, "start", "outside the map"),
        ({"start": TB3_START, "goal": {"x": 0.0, "y": 9.25}}, "goal", "outside the map"),  # top
        ({"start": TB3_START, "goal": {"x": 9.25, "y": 0.0}}, "goal", "x in [-10, 9.2)"),  # right
        ({"start": {"x": 1.0}, "goal": TB3_GOAL}, "start", "required"),
        (
            {"start": {"x": 1.0, "y": 2.0, "z": 0}, "goal": TB3_GOAL},
            "start",
            "is 2-D; give x and y",
        ),
        ({"start": {"x": 1.0, "y": 2.0, "w": 0}, "goal": TB3_GOAL}, "start", "not permitted"),
        ({"start": "here", "goal": TB3_GOAL}, "start", '{"x": .., "y": ..}'),
    ],
)
def test_bad_points_in_metres_are_422(
    client: Client, tb3: dict[str, Any], body: dict, field: str, fragment: str
) -> None:
    problem = assert_invalid(client.post(f"/maps/{tb3['id']}/plan", json=body), field)
    assert fragment in problem["reason"]
    assert problem["errors"][0]["pointer"].startswith(f"/{field}")
    assert "/xy" not in problem["errors"][0]["pointer"]  # the union's tag is not in the body


def test_a_cell_owns_its_left_and_bottom_edges(client: Client) -> None:
    # 3 rows x 4 cols of 0.5 m from (1, 2): x in [1, 3), y in [2, 3.5), exact in binary.
    pgm = pgm_p5(np.full((3, 4), 254, dtype=np.uint8))
    info = upload(client, pgm, ros_yaml(resolution=0.5, origin="[1.0, 2.0, 0.0]")).json()
    url = f"/maps/{info['id']}/plan"
    corner = {"start": {"x": 1.0, "y": 2.0}, "goal": {"x": 2.999, "y": 3.499}}
    path = client.post(url, json=corner).json()["path"]
    assert (path[0]["row"], path[0]["col"]) == (2, 0)  # the lower-left corner: bottom-left cell
    assert (path[-1]["row"], path[-1]["col"]) == (0, 3)
    assert (path[0]["x"], path[0]["y"]) == (1.25, 2.25)
    for goal, field in (({"x": 3.0, "y": 3.0}, "goal"), ({"x": 2.0, "y": 3.5}, "goal")):
        problem = assert_invalid(client.post(url, json={"start": [0, 0], "goal": goal}), field)
        assert "x in [1, 3) and y in [2, 3.5) m" in problem["reason"]


def test_nan_in_metres_is_422(client: Client, tb3: dict[str, Any]) -> None:
    content = b'{"start": {"x": NaN, "y": 0}, "goal": [1, 1]}'
    response = client.post(
        f"/maps/{tb3['id']}/plan", content=content, headers={"content-type": "application/json"}
    )
    assert assert_invalid(response, "start")["errors"][0]["pointer"] == "/start/x"


@pytest.mark.parametrize(
    ("params", "field", "fragment"),
    [
        ({"start_xy": "-20,0", "goal_xy": "1.5,-1.5"}, "start_xy", "outside the map"),
        ({"start_xy": "-2,-0.5", "goal_xy": "1.5;-1.5"}, "goal_xy", "expected x,y"),
        ({"start_xy": "-2,-0.5", "goal_xy": "1e999,0"}, "goal_xy", "finite"),
        ({"start_xy": "-2,-0.5", "start": "193,160", "goal_xy": "1.5,-1.5"}, "start_xy", "twice"),
        ({"goal_xy": "1.5,-1.5"}, "start", "start_xy=x,y"),
        ({"start": "193,160"}, "goal", "goal=row,col"),
    ],
)
def test_bad_stream_points_are_422(
    client: Client, tb3: dict[str, Any], params: dict, field: str, fragment: str
) -> None:
    response = client.get(f"/maps/{tb3['id']}/plan/stream", params=params)
    problem = assert_invalid(response, field)
    assert problem["errors"][0]["location"] == "query"
    assert fragment in problem["reason"]


@pytest.mark.parametrize("map_kind", ["demo", "movingai"])
def test_metres_on_a_map_without_a_resolution_are_422(client: Client, map_kind: str) -> None:
    if map_kind == "demo":
        map_id = "demo"
    else:
        map_id = upload(client, (MOVINGAI / "random-32-32-10.map").read_bytes()).json()["id"]
    body = {"start": [1, 1], "goal": {"x": 1.0, "y": 1.0}}
    problem = assert_invalid(client.post(f"/maps/{map_id}/plan", json=body), "goal")
    assert "no world frame" in problem["reason"]
    params = {"start_xy": "1,1", "goal": "2,2"}
    problem = assert_invalid(client.get(f"/maps/{map_id}/plan/stream", params=params), "start_xy")
    assert "no world frame" in problem["reason"]


def test_a_map_with_a_yaw_is_stored_but_refuses_metres(client: Client) -> None:
    pixels = np.full((4, 6), 254, dtype=np.uint8)
    response = upload(client, pgm_p5(pixels), ros_yaml(origin="[1.0, 2.0, 0.5]"))
    info = check_stored(client, response, np.zeros((4, 6)), "ros_map_server", 0.1, [1.0, 2.0, 0.5])
    plan = client.post(f"/maps/{info['id']}/plan", json={"start": [0, 0], "goal": [3, 5]})
    assert plan.status_code == 200
    assert all(b["x"] is None and b["y"] is None for b in plan.json()["path"])
    body = {"start": {"x": 1.1, "y": 2.1}, "goal": [3, 5]}
    problem = assert_invalid(client.post(f"/maps/{info['id']}/plan", json=body), "start")
    assert "yaw" in problem["reason"]


# ---------------------------------------------------------------------- bad files


def corrupt_png() -> bytes:
    data = bytearray(noise_png())
    idat = data.index(b"IDAT")
    data[idat + 20 : idat + 60] = bytes(40)
    return bytes(data)


def garbage() -> bytes:
    data = np.random.default_rng(99).integers(0, 256, size=400, dtype=np.uint8).tobytes()
    return b"\x00" + data  # not a magic byte of any format


GOOD_PGM = pgm_p5(np.array([[0, 255]], dtype=np.uint8))

BAD_FILES = [
    # (file, yaml, field, fragment of the detail)
    (noise_png()[:300], None, "file", "PNG data: truncated 64x64 image"),
    (noise_png()[:30], None, "file", "PNG header"),
    (corrupt_png(), None, "file", "PNG"),
    (b"P5\n4 4\n300\n" + bytes(16), None, "file", "maxval 300 but the data holds 8-bit"),
    (b"P5\n4 4\n255\n" + bytes(15), None, "file", "needs 16 bytes of pixels, found 15"),
    (b"P2\n3 2\n255\n0 1 2\n3 4\n", None, "file", "a 3x2 image needs 6 samples, found 5"),
    (b"P5\n2 1\n100\n\x00\xc8", None, "file", "sample 200 at row 0, col 1 exceeds"),
    (GOOD_PGM, ros_yaml(drop=("image",)), "yaml", "missing required key 'image'"),
    (GOOD_PGM, ros_yaml(drop=("resolution",)), "yaml", "missing required key 'resolution'"),
    (GOOD_PGM, ros_yaml(drop=("occupied_thresh",)), "yaml", "'occupied_thresh'"),
    (GOOD_PGM, ros_yaml(drop=("free_thresh",)), "yaml", "missing required key 'free_thresh'"),
    (GOOD_PGM, ros_yaml(free=0.7, occupied=0.3), "yaml", "thresholds out of order"),
    (GOOD_PGM, ros_yaml(mode="fancy"), "yaml", "unsupported mode 'fancy'"),
    (GOOD_PGM, b"image: [unclosed\n", "yaml", "cannot parse at line 2, column 1"),
    (movingai([".."]), ros_yaml(), "file", "must be its PGM or PNG image"),
    (movingai(["...", "..."], height=3), None, "file", "the header says height 3 but only 2"),
    (movingai(["...", ".."]), None, "file", "line 6: expected 3 columns, found 2"),
    (movingai(["..", ".x"]), None, "file", "(row 1, col 1): unknown character 'x'"),
    (garbage(), None, "file", "unrecognised map format"),
    ((DATA / "small.3dmap").read_bytes(), b"image: x.pgm\n", "yaml", "a voxel map has no YAML"),
    (b"voxel 2 2 2\n0 0 3\n", None, "file", "line 2"),
    ((ROS / "depot.yaml").read_bytes(), None, "file", "as the YAML and the image it names"),
    (b"", None, "file", "the file is empty"),
    (npy(np.zeros((4, 4)))[:-5], None, "file", ".npy data: corrupt or truncated"),
    (npy(np.zeros((2, 2, 2))), None, "file", "expected a 2-D array"),
    (npy(np.array([[0.5, 2.0]])), None, "file", "value 2.0 at row 0, col 1 is outside [0, 1]"),
    (occupancy_json(2, 2, [0, 0, 0]), None, "file", "'data' has 3 values"),
    (occupancy_json(1, 1, [101]), None, "file", "outside -1..100"),
]


@pytest.mark.parametrize(
    ("data", "yaml_text", "field", "fragment"), BAD_FILES, ids=[case[3] for case in BAD_FILES]
)
def test_bad_files_are_422_and_store_nothing(
    client: Client, data: bytes, yaml_text: bytes | None, field: str, fragment: str
) -> None:
    before = client.get("/maps").json()
    problem = assert_invalid(upload(client, data, yaml_text), field)
    assert fragment in problem["detail"], problem["detail"]
    assert problem["detail"].startswith(f"{field}: ")
    assert problem["errors"][0]["location"] == "body"
    assert "pointer" not in problem["errors"][0]  # a multipart body has no JSON pointer
    assert client.get("/maps").json() == before, "a failed upload changed the store"


def form(client: Client, files: list[tuple[str, Any]], data: dict[str, str]) -> httpx.Response:
    return client.post("/maps", files=files, data=data)


@pytest.mark.parametrize(
    ("files", "data", "field", "fragment"),
    [
        ([("file", ("m.pgm", GOOD_PGM))], {"unknown": "1.5"}, "unknown", "less than or equal to 1"),
        ([("file", ("m.pgm", GOOD_PGM))], {"unknown": "-0.1"}, "unknown", "greater than"),
        ([("file", ("m.pgm", GOOD_PGM))], {"unknown": "nan"}, "unknown", "finite"),
        ([("file", ("m.pgm", GOOD_PGM))], {"unknown": "often"}, "unknown", "decimal number"),
        ([("file", ("m.pgm", GOOD_PGM))], {"name": "n" * 201}, "name", "200"),
        ([("file", ("m.pgm", GOOD_PGM))], {"prior": "uniform"}, "prior", "not permitted"),
        ([("yaml", ("m.yaml", ros_yaml()))], {}, "file", "required"),
        ([("yaml", ("m.yaml", ros_yaml()))], {"file": "P5 2 1 255"}, "file", "must be a file part"),
        (
            [("file", ("a.pgm", GOOD_PGM)), ("file", ("b.pgm", GOOD_PGM))],
            {},
            "file",
            "more than once",
        ),
        ([("file", ("m.pgm", GOOD_PGM)), ("name", ("n.txt", b"n"))], {}, "name", "text field"),
    ],
)
def test_bad_form_fields_are_422_and_store_nothing(
    client: Client, files: list, data: dict, field: str, fragment: str
) -> None:
    before = map_count(client)
    problem = assert_invalid(form(client, files, data), field)
    assert fragment in problem["reason"], problem["reason"]
    assert map_count(client) == before


def test_yaml_may_be_a_text_field(client: Client) -> None:
    response = form(client, [("file", ("m.pgm", GOOD_PGM))], {"yaml": ros_yaml().decode()})
    check_stored(client, response, np.array([[1.0, 0.0]]), "ros_map_server", 0.1, [1.5, -2.0, 0.0])


def test_an_upload_holds_few_copies_of_the_grid(
    client: Client, monkeypatch: pytest.MonkeyPatch
) -> None:
    """Up to its preparation: the file's bytes and one float64 grid, plus a mask or two."""
    pixels = np.random.default_rng(5).integers(0, 256, size=(1000, 1500), dtype=np.uint8)
    grid_bytes = pixels.size * 8
    data, yaml_text = pgm_p5(pixels), ros_yaml(mode="scale")
    seen: dict[str, int] = {}
    planning = client.app.state.planning
    real_prepare = planning.prepare

    async def spy(key: str, occupancy: np.ndarray, volume: bool) -> None:
        seen["current"], seen["peak"] = tracemalloc.get_traced_memory()
        await real_prepare(key, occupancy, volume)

    monkeypatch.setattr(planning, "prepare", spy)
    tracemalloc.start()
    try:
        response = upload(client, data, yaml_text)
    finally:
        tracemalloc.stop()
    assert response.status_code == 201, response.text
    assert seen["peak"] < 2 * grid_bytes, (seen, grid_bytes)
    assert seen["current"] < 1.2 * grid_bytes, (seen, grid_bytes)  # the file's bytes are gone


@pytest.fixture(scope="module")
def limited() -> Iterator[Client]:
    """One service for the limit tests: bodies up to 4000 bytes, grids up to 100 cells."""
    with serve(Settings(max_body_bytes=4000, max_cells_per_map=100)) as c:
        yield c


@pytest.mark.parametrize(
    ("data", "sizes"),
    [
        (pgm_p5(np.zeros((10, 11), dtype=np.uint8)), "10 x 11 = 110 cells"),
        (png(np.zeros((10, 11), dtype=np.uint8)), "10 x 11 = 110 cells"),
        (movingai(["." * 11] * 10), "10 x 11 = 110 cells"),
        (npy(np.zeros((10, 11))), "10 x 11 = 110 cells"),
        (occupancy_json(11, 10, [0] * 110), "10 x 11 = 110 cells"),
        # Announced by the header, refused before decoding (the pixels are not even there).
        (b"P5\n100000 100000\n255\n" + bytes(10), "100000 x 100000"),
    ],
)
def test_grids_over_the_cell_limit_are_413(limited: Client, data: bytes, sizes: str) -> None:
    c = limited
    before = map_count(c)
    body = assert_problem(upload(c, data), 413)
    assert sizes in body["detail"] and "at most 100" in body["detail"]
    assert map_count(c) == before


def test_files_over_the_byte_limit_are_413(limited: Client) -> None:
    c = limited
    before = map_count(c)
    body = assert_problem(upload(c, bytes(5000)), 413)
    assert "4000 bytes" in body["detail"]
    assert map_count(c) == before
    ok = upload(c, pgm_p5(np.zeros((10, 10), dtype=np.uint8)))
    assert ok.status_code == 201, ok.text


def test_chunked_files_over_the_byte_limit_are_413(limited: Client) -> None:
    boundary = "b0undary"

    async def chunks():
        disposition = 'Content-Disposition: form-data; name="file"; filename="m.pgm"'
        yield f"--{boundary}\r\n{disposition}\r\n\r\n".encode()
        for _ in range(10):
            yield bytes(500)
        yield f"\r\n--{boundary}--\r\n".encode()

    c = limited
    before = map_count(c)
    headers = {"content-type": f"multipart/form-data; boundary={boundary}"}
    response = c.post("/maps", content=chunks(), headers=headers)
    assert "content-length" not in response.request.headers
    assert_problem(response, 413)
    assert map_count(c) == before


# -------------------------------------------------------------------------- openapi


def test_openapi_documents_file_uploads_and_the_world_frame(client: Client) -> None:
    schema = client.get("/openapi.json").json()
    components = schema["components"]["schemas"]
    content = schema["paths"]["/maps"]["post"]["requestBody"]["content"]
    assert content["multipart/form-data"]["schema"] == {
        "$ref": "#/components/schemas/MapFileUpload"
    }
    upload_schema = components["MapFileUpload"]
    assert upload_schema["required"] == ["file"]
    assert upload_schema["properties"]["file"]["format"] == "binary"
    assert upload_schema["properties"]["unknown"]["default"] == DEFAULT_UNKNOWN == 0.5
    assert "maximum-entropy" in upload_schema["properties"]["unknown"]["description"]
    assert upload_schema["examples"] and components["WorldPoint"]["examples"]
    assert {"resolution", "origin", "source_format"} <= set(components["MapInfo"]["required"])
    assert {"x", "y"} <= set(components["Block"]["required"])
    examples = components["PlanRequest"]["examples"]
    assert any(isinstance(e["start"], dict) for e in examples)
    grid = schema["paths"]["/maps/{map_id}/grid.npy"]["get"]["responses"]["200"]
    assert "application/octet-stream" in grid["content"]
    stream = schema["paths"]["/maps/{map_id}/plan/stream"]["get"]
    names = {p["name"] for p in stream["parameters"]}
    assert {"start", "goal", "start_xy", "goal_xy"} <= names
