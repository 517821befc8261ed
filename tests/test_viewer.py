"""The viewer in a real browser: headless Chromium (Playwright) against a real service.

The page's state is read from its root element (data-state, data-refinements,
data-cost, data-drawn-seq, data-version, data-paint-pending) and its canvas
(data-scale, data-offset-x/-y: CSS pixels per cell and where cell (0, 0)
starts), and checked against the service's own answers for the same requests.
The page's streams follow the map: after the optimum they settle
(data-state "settled") and stay open.

On voxel maps the canvas also says what its last frame drew (data-z: the
slice's height; data-leaves: the tree's leaves crossing it; data-path-cells:
the x-y cells of the path's projection; data-slice-blocks: the path's blocks
crossing the slice), checked against the stream's own refinements and tree
changes, and pixels of the screenshot against the page's colours by height.
"""

from __future__ import annotations

import io
import json
from collections import Counter
from collections.abc import Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from browser import chromium
from fields import ANYTIME_EPSILON
from httpx_sse import connect_sse
from live import Server, live_server
from PIL import Image
from playwright.sync_api import Browser, ConsoleMessage, Page, Request
from reference import reference_cell_costs, reference_finest_cost
from scipy import ndimage
from test_service_stream import big_occupancy
from voxel_maps import gapped, movingai3d

from mapio import read_voxel_map
from mapio.render import occupancy_png

pytestmark = pytest.mark.slow  # processes of their own: see pyproject's marker

DATA = Path(__file__).resolve().parent / "data"
PATH_RGB = (230, 0, 126)  # --path in viewer.css
MARKER_CLEARANCE_PX = 12  # start and goal markers (radius 6 + ring) cover the path there
STREAM_TIMEOUT_MS = 90_000
CLIENT_TIMEOUT = httpx.Timeout(120.0)
VIEWPORT = {"width": 1400, "height": 900}
ROOT = "document.getElementById('viewer').dataset"  # the page's state, in JS


@pytest.fixture(scope="module")
def server() -> Iterator[Server]:
    with live_server() as srv:
        yield srv


@pytest.fixture(scope="module")
def browser() -> Iterator[Browser]:
    with chromium() as b:
        yield b


@pytest.fixture
def client(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c:
        yield c


@dataclass
class Watched:
    """A page with everything it requested and every error it logged."""

    page: Page
    requests: list[str] = field(default_factory=list)
    console_errors: list[str] = field(default_factory=list)
    page_errors: list[str] = field(default_factory=list)

    def attr(self, name: str) -> str:
        value = self.page.locator("#viewer").get_attribute(f"data-{name}")
        assert value is not None, name
        return value

    def canvas(self, name: str) -> float:
        value = self.page.locator("#map-canvas").get_attribute(f"data-{name}")
        assert value is not None, name
        return float(value)


@pytest.fixture
def watched(browser: Browser) -> Iterator[Watched]:
    context = browser.new_context(viewport=VIEWPORT, device_scale_factor=1)
    page = context.new_page()
    w = Watched(page)

    def on_console(message: ConsoleMessage) -> None:
        if message.type == "error":
            w.console_errors.append(f"{message.text} at {message.location}")

    def on_request(request: Request) -> None:
        w.requests.append(request.url)

    page.on("request", on_request)
    page.on("console", on_console)
    page.on("pageerror", lambda error: w.page_errors.append(str(error)))
    try:
        yield w
    finally:
        context.close()


# ------------------------------------------------------------------- helpers


def upload_files(client: httpx.Client, files: dict[str, tuple[str, bytes]]) -> dict[str, Any]:
    response = client.post("/maps", files=files)
    assert response.status_code == 201, response.text
    return response.json()


def turtlebot_files() -> dict[str, tuple[str, bytes]]:
    return {
        "file": ("turtlebot3_map.pgm", (DATA / "turtlebot3_map.pgm").read_bytes()),
        "yaml": ("turtlebot3_map.yaml", (DATA / "turtlebot3_map.yaml").read_bytes()),
    }


def grid_of(client: httpx.Client, map_id: str) -> np.ndarray:
    response = client.get(f"/maps/{map_id}/grid.npy")
    assert response.status_code == 200
    return np.load(io.BytesIO(response.content))


def far_free_cells(grid: np.ndarray) -> tuple[tuple[int, int], tuple[int, int]]:
    """Two known-free cells (p = 0) of the largest 4-connected free area, far apart."""
    labels, count = ndimage.label(grid == 0.0)
    assert count > 0
    largest = 1 + int(np.argmax(np.bincount(labels.ravel())[1:]))
    rows, cols = np.nonzero(labels == largest)
    diagonal = rows + cols
    first, last = int(np.argmin(diagonal)), int(np.argmax(diagonal))
    return (int(rows[first]), int(cols[first])), (int(rows[last]), int(cols[last]))


def last_refinement(
    client: httpx.Client, map_id: str, params: dict[str, str]
) -> tuple[dict[str, Any], str, int]:
    """The stream's last refinement, its cost as the event wrote it, and how many came."""
    last, count = None, 0
    with connect_sse(client, "GET", f"/maps/{map_id}/plan/stream", params=params) as source:
        assert source.response.status_code == 200
        for sse in source.iter_sse():
            if sse.event == "refinement":
                last, count = sse.data, count + 1
    assert last is not None
    as_text = json.loads(last, parse_float=str)
    return json.loads(last), as_text["cost"], count


def optimal_cost(client: httpx.Client, map_id: str, body: dict[str, Any]) -> float:
    response = client.post(f"/maps/{map_id}/plan", json=body)
    assert response.status_code == 200, response.text
    plan = response.json()
    assert plan["optimal"] is True
    return plan["cost"]


def wait_drawn(w: Watched) -> None:
    """Until the stream has settled (its optimum, the stream open for the map's next
    version) and the canvas shows its last refinement."""
    w.page.wait_for_selector('#viewer[data-state="settled"]', timeout=STREAM_TIMEOUT_MS)
    w.page.wait_for_function(
        f"() => {ROOT}.drawnSeq === {ROOT}.refinements",
        timeout=STREAM_TIMEOUT_MS,
    )


def cell_in_canvas(w: Watched, cell: tuple[int, int]) -> tuple[float, float]:
    """The centre of a cell, in CSS pixels from the canvas's top-left corner."""
    scale = w.canvas("scale")
    return (
        w.canvas("offset-x") + (cell[1] + 0.5) * scale,
        w.canvas("offset-y") + (cell[0] + 0.5) * scale,
    )


def cell_on_page(w: Watched, cell: tuple[int, int]) -> tuple[float, float]:
    box = w.page.locator("#map-canvas").bounding_box()
    assert box is not None
    x, y = cell_in_canvas(w, cell)
    return box["x"] + x, box["y"] + y


def click_cell(w: Watched, cell: tuple[int, int]) -> None:
    """Hover the cell (the readout must name it, so the page maps pixels to cells), click it."""
    x, y = cell_on_page(w, cell)
    w.page.mouse.move(x, y)
    assert w.page.inner_text("#hover").startswith(f"row {cell[0]}, col {cell[1]} ")
    w.page.mouse.click(x, y)


def path_cells(blocks: list[dict[str, Any]]) -> list[tuple[int, int]]:
    assert {b["size"] for b in blocks} == {1}
    return [(b["row"], b["col"]) for b in blocks]


def assert_only_the_service_was_asked(w: Watched, server: Server) -> None:
    assert w.requests
    elsewhere = [url for url in w.requests if not url.startswith(server.url + "/")]
    assert elsewhere == []


def assert_no_errors(w: Watched) -> None:
    assert w.console_errors == []
    assert w.page_errors == []


# --------------------------------------------------------------------- tests


def test_upload_click_and_stream_to_the_optimum(
    watched: Watched, server: Server, client: httpx.Client, tmp_path: Path
) -> None:
    w, page = watched, watched.page
    page.goto(server.url + "/")
    page.wait_for_selector('#viewer[data-map="demo"]')
    page.set_input_files("#upload-file", str(DATA / "turtlebot3_map.pgm"))
    page.set_input_files("#upload-yaml", str(DATA / "turtlebot3_map.yaml"))
    page.click("#upload-button")
    page.wait_for_function(f"() => !['', 'demo'].includes({ROOT}.map)")
    map_id = w.attr("map")
    info = client.get(f"/maps/{map_id}").json()
    assert (info["name"], info["source_format"]) == ("turtlebot3_map.pgm", "ros_map_server")
    assert page.input_value("#map-select") == map_id
    # The map is drawn at its true aspect ratio: one scale for rows and columns.
    page.wait_for_function("() => document.getElementById('map-canvas').dataset.scale > 0")

    grid = grid_of(client, map_id)
    start, goal = far_free_cells(grid)
    click_cell(w, start)
    click_cell(w, goal)
    assert page.input_value("#start") == f"{start[0]},{start[1]}"
    assert page.input_value("#goal") == f"{goal[0]},{goal[1]}"
    page.click("#plan")
    wait_drawn(w)

    params = {"start": f"{start[0]},{start[1]}", "goal": f"{goal[0]},{goal[1]}"}
    final, cost_text, count = last_refinement(client, map_id, params)
    assert final["optimal"] is True
    assert int(w.attr("refinements")) == count
    assert w.attr("cost") == cost_text
    assert float(w.attr("cost")) == optimal_cost(
        client, map_id, {"start": list(start), "goal": list(goal)}
    )
    assert page.inner_text("#panel-optimal") == "true"
    assert page.inner_text("#panel-seq") == str(count)

    # The canvas shows the path's colour along the path, and not far from it.
    shot = np.asarray(
        Image.open(io.BytesIO(page.locator("#map-canvas").screenshot())).convert("RGB")
    )
    ends = [np.array(cell_in_canvas(w, cell)) for cell in (start, goal)]

    def pixel(cell: tuple[int, int]) -> tuple[int, ...] | None:
        at = np.array(cell_in_canvas(w, cell))
        if min(np.hypot(*(at - end)) for end in ends) < MARKER_CLEARANCE_PX:
            return None
        return tuple(int(v) for v in shot[int(at[1]), int(at[0])])

    on_path = [p for p in map(pixel, path_cells(final["path"])) if p is not None]
    assert len(on_path) > 50
    assert all(np.abs(np.subtract(p, PATH_RGB)).max() <= 3 for p in on_path), on_path[:10]
    near = np.zeros(grid.shape, dtype=bool)
    near[tuple(np.array(path_cells(final["path"])).T)] = True
    near = ndimage.binary_dilation(near, np.ones((3, 3), bool), iterations=4)
    rows, cols = np.nonzero((grid == 0.0) & ~near)
    away = [pixel((int(r), int(c))) for r, c in zip(rows[::40], cols[::40], strict=True)]
    away = [p for p in away if p is not None]
    assert len(away) > 50
    assert not any(np.abs(np.subtract(p, PATH_RGB)).max() <= 3 for p in away)

    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)


def test_the_replay_draws_each_refinements_tree(
    watched: Watched, server: Server, client: httpx.Client, tmp_path: Path
) -> None:
    """On a map a stream refines several times (the demo at epsilon 0.4: three refinements;
    the turtlebot3 map's optimum is its first refinement), zoom in and replay the tree
    before the optimum."""
    w, page = watched, watched.page
    start, goal = (4, 4), (123, 123)
    query = {"map": "demo", "start": "4,4", "goal": "123,123", "epsilon": "0.4"}
    page.goto(f"{server.url}/?{httpx.QueryParams(query)}")
    wait_drawn(w)
    params = {k: v for k, v in query.items() if k != "map"}
    final, _, count = last_refinement(client, "demo", params)
    assert final["optimal"] is True and int(w.attr("refinements")) == count
    # Zoom into the map and replay the refinement before the optimum: its tree's leaves.
    scale = w.canvas("scale")
    centre = cell_on_page(w, ((start[0] + goal[0]) // 2, (start[1] + goal[1]) // 2))
    page.mouse.move(*centre)
    for _ in range(2):
        page.mouse.wheel(0, -300)
    page.wait_for_function(f"() => document.getElementById('map-canvas').dataset.scale > {scale}")
    assert count >= 2
    page.locator("#replay").fill(str(count - 1))
    page.wait_for_function(f"() => {ROOT}.drawnSeq === '{count - 1}'")
    assert page.inner_text("#panel-seq") == str(count - 1)
    assert page.inner_text("#panel-optimal") == "false"
    assert page.inner_text("#replay-label") == f"refinement {count - 1} of {count}"
    # Every tree came with the stream (tree_changes), refined ones too: none was fetched.
    assert any("/plan/stream?" in url and "tree_changes=true" in url for url in w.requests)
    assert not any("/abstraction" in url for url in w.requests)
    assert page.inner_text("#panel-tree") != "T_W" and "drawing" not in page.inner_text(
        "#panel-tree"
    )
    # A screenshot of what was drawn (the README's docs/viewer.png came from this test).
    screenshot = tmp_path / "viewer.png"
    page.screenshot(path=str(screenshot))
    with Image.open(screenshot) as saved:
        assert saved.size == (VIEWPORT["width"], VIEWPORT["height"])
    print(f"screenshot: {screenshot}")

    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)


@pytest.fixture(scope="module")
def turtlebot(server: Server) -> dict[str, Any]:
    with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c:
        return upload_files(c, turtlebot_files())


def metres(info: dict[str, Any], cell: tuple[int, int]) -> tuple[float, float]:
    """A cell's centre in the map frame (as the service computes it)."""
    res, (ox, oy, _) = info["resolution"], info["origin"]
    return ox + (cell[1] + 0.5) * res, oy + (info["height"] - cell[0] - 0.5) * res


def test_a_link_with_both_cells_starts_the_stream(
    watched: Watched, server: Server, client: httpx.Client
) -> None:
    w, page = watched, watched.page
    page.goto(server.url + "/?map=demo&start=4,4&goal=123,123")
    wait_drawn(w)
    final, cost_text, count = last_refinement(client, "demo", {"start": "4,4", "goal": "123,123"})
    assert final["optimal"] is True
    assert int(w.attr("refinements")) == count
    assert w.attr("cost") == cost_text
    assert float(cost_text) == optimal_cost(client, "demo", {"start": [4, 4], "goal": [123, 123]})
    assert (page.input_value("#start"), page.input_value("#goal")) == ("4,4", "123,123")
    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)


def test_a_link_in_metres_with_parameters_starts_the_stream(
    watched: Watched, server: Server, client: httpx.Client, turtlebot: dict[str, Any]
) -> None:
    w, page = watched, watched.page
    start, goal = far_free_cells(grid_of(client, turtlebot["id"]))
    start_xy, goal_xy = metres(turtlebot, start), metres(turtlebot, goal)
    query = {
        "map": turtlebot["id"],
        "start_xy": f"{start_xy[0]:.3f},{start_xy[1]:.3f}",
        "goal_xy": f"{goal_xy[0]:.3f},{goal_xy[1]:.3f}",
        "epsilon": "0.4",
        "deadline": "60",
    }
    page.goto(f"{server.url}/?{httpx.QueryParams(query)}")
    wait_drawn(w)
    assert page.input_value("#units") == "xy"
    assert page.input_value("#epsilon") == "0.4"
    assert page.input_value("#start") == query["start_xy"]
    stream_params = {k: v for k, v in query.items() if k != "map"}
    final, cost_text, count = last_refinement(client, turtlebot["id"], stream_params)
    assert final["optimal"] is True
    assert int(w.attr("refinements")) == count
    assert w.attr("cost") == cost_text
    body = {
        "start": dict(zip("xy", start_xy, strict=True)),
        "goal": dict(zip("xy", goal_xy, strict=True)),
        "epsilon": 0.4,
    }
    assert float(cost_text) == optimal_cost(client, turtlebot["id"], body)
    # The address bar keeps the plan, so the link can be shared.
    shared = httpx.URL(page.url).params
    assert {k: shared[k] for k in query} == query
    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)


@pytest.fixture(scope="module")
def big_map(server: Server) -> str:
    """A 2048 x 2048 map (the 1024 stream test map, each cell 2 x 2), sent as a grey image."""
    grid = np.kron(big_occupancy(), np.ones((2, 2)))
    with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as c:
        return upload_files(c, {"file": ("big.png", occupancy_png(grid))})["id"]


def test_the_stop_button_ends_the_stream_and_the_planner(
    watched: Watched, server: Server, client: httpx.Client, big_map: str
) -> None:
    """Stop closes the EventSource; the service then stops its planner before the optimum.

    The planner stops after its current step; a machine that stalls longer than the
    rest of the plan could let it finish first, so a finished run is retried, twice
    at most, as in the stream tests. A page whose stop leaves the planner running
    fails all three.
    """
    w, page = watched, watched.page
    # At this epsilon the stream refines several times, over hundreds of milliseconds.
    query = {"start": "0,0", "goal": "2047,2047", "epsilon": str(ANYTIME_EPSILON)}
    _, _, total = last_refinement(client, big_map, query)
    outcomes = []
    for _ in range(3):
        server.wait_idle()
        mark = len(server.logs)
        page.goto(f"{server.url}/?{httpx.QueryParams({'map': big_map, **query})}")
        page.wait_for_function(f"() => Number({ROOT}.refinements) >= 1")
        page.click("#stop")
        assert w.attr("state") == "idle"
        assert page.locator("#stop").is_disabled()
        stopped = server.planner_stopped(after=mark)
        assert server.stream_ended_with_its_request(stopped, after=mark)
        outcomes.append((stopped["reason"], stopped["refinements"], w.attr("refinements")))
        if stopped["reason"] == "cancelled":
            assert stopped["refinements"] < total
            assert page.inner_text("#message").startswith("stopped after ")
            assert_only_the_service_was_asked(w, server)
            assert_no_errors(w)
            return
    pytest.fail(f"the planner kept running after the page stopped: {outcomes}")


def test_a_broken_upload_shows_the_problems_detail(
    watched: Watched, server: Server, client: httpx.Client
) -> None:
    w, page = watched, watched.page
    truncated = b"P5\n10 10\n255\n" + bytes(50)
    refused = client.post("/maps", files={"file": ("broken.pgm", truncated)})
    assert refused.status_code == 422
    detail = refused.json()["detail"]
    page.goto(server.url + "/")
    page.wait_for_selector('#viewer[data-map="demo"]')
    page.set_input_files(
        "#upload-file",
        {"name": "broken.pgm", "mimeType": "application/octet-stream", "buffer": truncated},
    )
    page.click("#upload-button")
    page.wait_for_function("() => document.getElementById('upload-error').textContent !== ''")
    assert page.inner_text("#upload-error") == detail
    assert w.attr("map") == "demo"
    # The browser logs the refused request itself; the page's own code raised nothing.
    assert w.page_errors == []


def test_a_refused_stream_shows_the_problems_detail(
    watched: Watched, server: Server, client: httpx.Client
) -> None:
    w, page = watched, watched.page
    refused = client.get("/maps/demo/plan/stream", params={"start": "4,4", "goal": "500,5"})
    assert refused.status_code == 422
    page.goto(server.url + "/?map=demo&start=4,4&goal=500,5")
    page.wait_for_selector('#viewer[data-state="error"]', timeout=STREAM_TIMEOUT_MS)
    assert page.inner_text("#message") == refused.json()["detail"]
    assert w.attr("refinements") == "0"
    assert page.locator("#plan").is_enabled()
    assert_only_the_service_was_asked(w, server)
    assert w.page_errors == []


# ------------------------------------------------------------------ painting

SIDE = 64
PAINT_START, PAINT_GOAL = (32, 4), (32, 59)
# A wall two cells thick across the straight path, from row 8 to the bottom edge: the
# path goes round its top end. A brush of 2 paints rows r..r+1 and cols c..c+1 at (r, c).
WALL_FROM, WALL_TO = (8, 32), (62, 32)
WALL = (slice(8, 64), slice(32, 34))
DRAG_STEPS = 40


@pytest.fixture
def free_map(client: httpx.Client) -> str:
    """A fresh 64 x 64 free map: each painting test changes its own."""
    created = client.post("/maps", json={"occupancy": np.zeros((SIDE, SIDE)).tolist()})
    assert created.status_code == 201, created.text
    return created.json()["id"]


def reference_optimum(grid: np.ndarray) -> float:
    """The independent solver's optimum at the page's default parameters."""
    costs, _ = reference_cell_costs(grid, 0.5, 0.001, 1.0)
    return reference_finest_cost(costs, PAINT_START, PAINT_GOAL)


def open_settled(w: Watched, server: Server, map_id: str) -> None:
    """The page on the map, its follow stream settled on version 1."""
    cells = {"start": "{},{}".format(*PAINT_START), "goal": "{},{}".format(*PAINT_GOAL)}
    w.page.goto(f"{server.url}/?{httpx.QueryParams({'map': map_id, **cells})}")
    wait_drawn(w)
    assert w.attr("version") == "1"


def wait_settled_on(w: Watched, version: int) -> None:
    """Until the stream has settled on the map's `version` and the canvas shows its last
    refinement there."""
    w.page.wait_for_function(
        f"() => {ROOT}.version === '{version}' && {ROOT}.state === 'settled'"
        f" && {ROOT}.refinements !== '0' && {ROOT}.drawnSeq === {ROOT}.refinements",
        timeout=STREAM_TIMEOUT_MS,
    )


def drag(w: Watched, tool: str, brush: int, first: tuple[int, int], last: tuple[int, int]) -> None:
    """Choose the tool and brush, drag from one cell to another, wait until it is stored."""
    w.page.check(f'input[name="drag-does"][value="{tool}"]')
    w.page.select_option("#brush", str(brush))
    w.page.mouse.move(*cell_on_page(w, first))
    w.page.mouse.down()
    w.page.mouse.move(*cell_on_page(w, last), steps=DRAG_STEPS)
    w.page.mouse.up()
    w.page.wait_for_function(f"() => {ROOT}.paintPending === '0'", timeout=STREAM_TIMEOUT_MS)


def patch_bodies(page: Page) -> list[dict[str, Any]]:
    """The bodies of the page's PATCH requests, from now on (the list fills as they go)."""
    bodies: list[dict[str, Any]] = []

    def on_request(request: Request) -> None:
        if request.method == "PATCH":
            bodies.append(request.post_data_json)

    page.on("request", on_request)
    return bodies


def test_painting_a_wall_reroutes_the_live_path(
    watched: Watched, server: Server, client: httpx.Client, free_map: str
) -> None:
    w, page = watched, watched.page
    open_settled(w, server, free_map)
    free_optimum = float(w.attr("cost"))
    assert free_optimum == pytest.approx(reference_optimum(np.zeros((SIDE, SIDE))), rel=1e-9)
    bodies = patch_bodies(page)

    drag(w, "paint", 2, WALL_FROM, WALL_TO)
    version = client.get(f"/maps/{free_map}").json()["version"]
    # Every PATCH made a version; a drag of 40 moves went out in fewer requests, each a
    # rectangle of the straight stroke: cols 32-33, all occupied.
    assert version == 1 + len(bodies)
    assert 1 <= len(bodies) < DRAG_STEPS
    assert all(b["left"] == WALL_FROM[1] for b in bodies)
    assert all(row == [1, 1] for b in bodies for row in b["values"])
    grid = grid_of(client, free_map)
    expected = np.zeros((SIDE, SIDE))
    expected[WALL] = 1.0
    np.testing.assert_array_equal(grid, expected)

    # The stream heard of the new versions (event: map), planned again, settled on the last.
    wait_settled_on(w, version)
    assert int(w.attr("version")) > 1
    # The picture of that version is fetched on its own, maybe after the stream settled.
    picture = f"/maps/{free_map}/image.png?v={version}"
    w.page.wait_for_function(
        "(url) => performance.getEntriesByType('resource').some((e) => e.name.endsWith(url))",
        arg=picture,
        timeout=STREAM_TIMEOUT_MS,
    )
    assert any(url.endswith(picture) for url in w.requests)
    rerouted = float(w.attr("cost"))
    assert rerouted == pytest.approx(reference_optimum(grid), rel=1e-9)
    assert rerouted > free_optimum
    assert page.inner_text("#panel-optimal") == "true"
    # Painting picked neither end.
    assert (page.input_value("#start"), page.input_value("#goal")) == ("32,4", "32,59")
    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)


def test_erasing_the_wall_gives_back_the_first_optimum(
    watched: Watched, server: Server, client: httpx.Client, free_map: str
) -> None:
    """A wall patched through the API while the page's stream runs, erased on the page."""
    w, page = watched, watched.page
    open_settled(w, server, free_map)
    free_optimum = w.attr("cost")
    wall = np.ones((WALL[0].stop - WALL[0].start, WALL[1].stop - WALL[1].start))
    body = {"top": WALL[0].start, "left": WALL[1].start, "values": wall.tolist()}
    patched = client.patch(f"/maps/{free_map}", json=body)
    assert patched.status_code == 200, patched.text
    assert patched.json()["version"] == 2
    wait_settled_on(w, 2)
    assert float(w.attr("cost")) == pytest.approx(reference_optimum(grid_of(client, free_map)))
    assert float(w.attr("cost")) > float(free_optimum)

    bodies = patch_bodies(page)
    drag(w, "erase", 2, WALL_FROM, WALL_TO)
    version = client.get(f"/maps/{free_map}").json()["version"]
    assert version == 2 + len(bodies) and len(bodies) >= 1
    assert all(row == [0, 0] for b in bodies for row in b["values"])
    np.testing.assert_array_equal(grid_of(client, free_map), np.zeros((SIDE, SIDE)))
    wait_settled_on(w, version)
    assert w.attr("cost") == free_optimum
    assert page.inner_text("#panel-optimal") == "true"
    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)


def test_obstacles_off_the_path_keep_the_drawn_optimum(
    watched: Watched, server: Server, client: httpx.Client, free_map: str
) -> None:
    """A patch that only raises costs away from the path: the stream keeps its optimum
    (`settled` with `kept_from`), and the page shows it as the new version's path."""
    w, page = watched, watched.page
    open_settled(w, server, free_map)
    free_optimum = w.attr("cost")
    body = {"top": 2, "left": 10, "values": np.ones((3, 3)).tolist()}
    patched = client.patch(f"/maps/{free_map}", json=body)
    assert patched.status_code == 200, patched.text
    wait_settled_on(w, 2)
    assert w.attr("cost") == free_optimum
    assert float(free_optimum) == pytest.approx(reference_optimum(grid_of(client, free_map)))
    assert page.inner_text("#panel-optimal") == "true"
    assert "the optimum of version 1 still holds" in page.inner_text("#message")
    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)


def test_painted_cells_go_out_as_one_patch_with_null_elsewhere(
    watched: Watched, server: Server
) -> None:
    """paint.js's patch of a batch of cells: their bounding rectangle, a flag per cell that
    is set exactly for the batch's cells (the others go as null: kept)."""
    page = watched.page
    page.goto(server.url + "/")
    page.wait_for_selector('#viewer[data-map="demo"]')
    width = 23
    rng = np.random.default_rng(7)
    band = {r * width + c for r in range(3, 17) for c in (5, 6)}
    diagonal = {(i + d) * width + i for i in range(10) for d in (0, 1)}
    sets = [band, diagonal] + [
        {int(k) for k in np.flatnonzero(rng.random(width * 19) < p)} for p in (0.1, 0.5, 0.9)
    ]
    patches = page.evaluate(
        """async ([sets, width]) => {
          const { patchOf } = await import("/static/paint.js");
          return sets.map((cells) => patchOf(new Set(cells), width));
        }""",
        [[sorted(cells) for cells in sets], width],
    )
    for cells, patch in zip(sets, patches, strict=True):
        rows, cols = zip(*(divmod(key, width) for key in cells), strict=True)
        assert (patch["top"], patch["left"]) == (min(rows), min(cols))
        assert (patch["height"], patch["width"]) == (
            max(rows) - min(rows) + 1,
            max(cols) - min(cols) + 1,
        )
        flags = np.array(patch["rows"])
        assert flags.shape == (patch["height"], patch["width"])
        marked = {
            (patch["top"] + i) * width + patch["left"] + j
            for i, j in zip(*np.nonzero(flags), strict=True)
        }
        assert marked == cells
    assert np.array(patches[0]["rows"]).all()  # a straight band: no null at all
    assert_no_errors(watched)


# ---------------------------------------------------------------- voxel maps

# voxel_maps.gapped(): 64 x 64 x 32 voxels walled at x = 32 but for a gap at y >= 56,
# z >= 24. From (0, 0, 0) to (63, 0, 0) the stream refines octrees before T_W's optimum,
# whose path climbs from z = 0 to the gap at z = 24 and back down.
GAPPED_SHAPE = (64, 64, 32)
GAP_Z = 24
CANVAS = "document.getElementById('map-canvas').dataset"  # what its last frame drew, in JS
OBSTACLE_RGBA = (255, 140, 0, 0.45)  # --obstacle in viewer.css


def voxel_refinements(
    client: httpx.Client, map_id: str, params: dict[str, str]
) -> list[dict[str, Any]]:
    """Every refinement of the stream, with its tree's changes."""
    query = {**params, "tree_changes": "true"}
    with connect_sse(client, "GET", f"/maps/{map_id}/plan/stream", params=query) as source:
        assert source.response.status_code == 200
        return [json.loads(sse.data) for sse in source.iter_sse() if sse.event == "refinement"]


def octree(refinements: list[dict[str, Any]], seq: int) -> dict[tuple[int, ...], bool]:
    """Refinement `seq`'s leaves (x, y, z, size) -> epsilon-obstacle, from the changes."""
    leaves: dict[tuple[int, ...], bool] = {}
    for refinement in refinements[:seq]:
        changes = refinement.get("tree_changes")
        assert changes is not None and not changes["omitted"]
        if changes["complete"]:
            leaves = {}
        gone, new = changes["removed"], changes["new"]
        for leaf in zip(gone["x"], gone["y"], gone["z"], gone["size"], strict=True):
            del leaves[leaf]
        columns = (new["x"], new["y"], new["z"], new["size"], new["obstacle"])
        for x, y, z, size, obstacle in zip(*columns, strict=True):
            leaves[(x, y, z, size)] = obstacle
    return leaves


def crosses(low: int, size: int, z: int) -> bool:
    """Whether a cube from height `low`, `size` voxels high, crosses the slice at z."""
    return low <= z < low + size


def blocks_at(path: list[dict[str, Any]], z: int) -> int:
    return sum(crosses(b["voxel"][2], b["size"], z) for b in path)


def projection(path: list[dict[str, Any]], shape: tuple[int, ...]) -> set[tuple[int, int]]:
    """The x-y cells the path's blocks cover, at any height."""
    cells = set()
    for block in path:
        (x, y, _), size = block["voxel"], block["size"]
        rows, cols = range(x, min(x + size, shape[0])), range(y, min(y + size, shape[1]))
        cells |= {(r, c) for r in rows for c in cols}
    return cells


def wait_slice(w: Watched, z: int, leaves: bool) -> None:
    """Until the canvas shows the slice at height z (with a tree's leaves, when `leaves`)."""
    condition = f"{CANVAS}.z === '{z}'" + (f" && {CANVAS}.leaves !== '0'" if leaves else "")
    w.page.wait_for_function(f"() => {condition}", timeout=STREAM_TIMEOUT_MS)


def click_voxel(w: Watched, xy: tuple[int, int], z: int) -> None:
    """Hover the voxel's column (the readout names it at the slice's z), click it."""
    x, y = cell_on_page(w, xy)
    w.page.mouse.move(x, y)
    assert w.page.inner_text("#hover").startswith(f"x {xy[0]}, y {xy[1]}, z {z}")
    w.page.mouse.click(x, y)


def height_colour(page: Page, z: float, depth: int) -> tuple[int, ...]:
    """The page's colour of height z, as RGB."""
    text = page.evaluate(
        "async ([z, depth]) => (await import('/static/voxels.js')).heightColour(z, depth)",
        [z, depth],
    )
    return tuple(int(v) for v in text.removeprefix("rgb(").removesuffix(")").split(","))


def canvas_shot(page: Page) -> np.ndarray:
    return np.asarray(
        Image.open(io.BytesIO(page.locator("#map-canvas").screenshot())).convert("RGB")
    )


def slice_grey(client: httpx.Client, map_id: str, z: int) -> np.ndarray:
    response = client.get(f"/maps/{map_id}/image.png", params={"z": z})
    assert response.status_code == 200, response.text
    return np.asarray(Image.open(io.BytesIO(response.content)))


def test_a_voxel_map_shows_a_slice_its_leaves_and_the_paths_projection(
    watched: Watched, server: Server, client: httpx.Client
) -> None:
    w, page = watched, watched.page
    page.goto(server.url + "/")
    page.wait_for_selector('#viewer[data-map="demo"]')
    page.set_input_files(
        "#upload-file",
        {
            "name": "gapped.3dmap",
            "mimeType": "application/octet-stream",
            "buffer": movingai3d(gapped()),
        },
    )
    page.click("#upload-button")
    page.wait_for_function(f"() => !['', 'demo'].includes({ROOT}.map)")
    map_id = w.attr("map")
    info = client.get(f"/maps/{map_id}").json()
    assert (info["height"], info["width"], info["depth"]) == GAPPED_SHAPE
    depth = info["depth"]
    wait_slice(w, 0, leaves=False)
    slider = page.locator("#slice-z")
    assert (slider.get_attribute("min"), slider.get_attribute("max")) == ("0", str(depth - 1))
    assert (slider.input_value(), page.inner_text("#slice-value")) == ("0", "0")
    assert page.is_visible("#legend-height") and page.is_hidden("#legend-path")
    assert page.is_hidden("#edit")  # voxel maps take no patches
    assert any(url.endswith(f"/maps/{map_id}/image.png?z=0") for url in w.requests)

    # A click sets x, y at the slider's height.
    start, goal = (0, 0, 0), (63, 0, 0)
    click_voxel(w, start[:2], 0)
    click_voxel(w, goal[:2], 0)
    assert (page.input_value("#start"), page.input_value("#goal")) == ("0,0,0", "63,0,0")
    page.click("#plan")
    wait_drawn(w)
    refinements = voxel_refinements(client, map_id, {"start": "0,0,0", "goal": "63,0,0"})
    final = refinements[-1]
    assert final["optimal"] and final["tree"]["kind"] == "T_W"
    assert int(w.attr("refinements")) == len(refinements)

    # T_W: no leaves, the path's projection across all heights, its blocks at z = 0 counted.
    path = final["path"]
    assert w.canvas("leaves") == 0
    assert w.canvas("path-cells") == len(projection(path, GAPPED_SHAPE))
    assert w.canvas("slice-blocks") == blocks_at(path, 0)
    # Coloured by height: a voxel low on the path and one at the gap, each alone on its
    # x-y cell and away from the markers, show the page's colours of their heights.
    shot = canvas_shot(page)
    ends = [np.array(cell_in_canvas(w, end[:2])) for end in (start, goal)]
    columns = Counter(tuple(b["voxel"][:2]) for b in path)

    def alone(voxel: list[int]) -> bool:
        at = np.array(cell_in_canvas(w, tuple(voxel[:2])))
        clear = min(np.hypot(*(at - end)) for end in ends) >= MARKER_CLEARANCE_PX
        return clear and columns[tuple(voxel[:2])] == 1

    def pixel(voxel: list[int]) -> tuple[int, ...]:
        x, y = cell_in_canvas(w, tuple(voxel[:2]))
        return tuple(int(v) for v in shot[int(y), int(x)])

    colours = {}
    for z in (0, GAP_Z):
        lone = [b["voxel"] for b in path if b["voxel"][2] == z and alone(b["voxel"])]
        assert len(lone) > 10
        expected = height_colour(page, z, depth)
        for voxel in lone[:: max(len(lone) // 10, 1)]:
            assert np.abs(np.subtract(pixel(voxel), expected)).max() <= 3, (voxel, expected)
        colours[z] = expected
    assert np.abs(np.subtract(colours[0], colours[GAP_Z])).max() > 60

    # The slider draws the slice at the gap's height from what came: no stream again.
    streams = [url for url in w.requests if "/plan/stream?" in url]
    slider.fill(str(GAP_Z))
    wait_slice(w, GAP_Z, leaves=False)
    assert page.inner_text("#slice-value") == str(GAP_Z)
    assert any(url.endswith(f"/maps/{map_id}/image.png?z={GAP_Z}") for url in w.requests)
    assert w.canvas("slice-blocks") == blocks_at(path, GAP_Z) != blocks_at(path, 0)
    assert w.canvas("path-cells") == len(projection(path, GAPPED_SHAPE))

    # The last tree before T_W, replayed: its leaves crossing each slice the slider picks.
    seq = max(r["seq"] for r in refinements if r.get("tree_changes"))
    leaves = octree(refinements, seq)
    page.locator("#replay").fill(str(seq))
    page.wait_for_function(f"() => {ROOT}.drawnSeq === '{seq}'")
    wait_slice(w, GAP_Z, leaves=True)
    tree_path = refinements[seq - 1]["path"]
    counts = {}
    for z in (GAP_Z, 0):
        slider.fill(str(z))
        wait_slice(w, z, leaves=True)
        counts[z] = sum(crosses(low, size, z) for (_, _, low, size) in leaves)
        assert w.canvas("leaves") == counts[z]
        assert w.canvas("slice-blocks") == blocks_at(tree_path, z)
        assert w.canvas("path-cells") == len(projection(tree_path, GAPPED_SHAPE))
    assert counts[0] != counts[GAP_Z]
    # Its epsilon-obstacle voxels at z = 0 off the path are shaded as on a grid.
    shot = canvas_shot(page)
    grey = slice_grey(client, map_id, 0)
    on_path = projection(tree_path, GAPPED_SHAPE)
    shaded = [
        (x + i, y + j)
        for (x, y, low, size), obstacle in leaves.items()
        if obstacle and crosses(low, size, 0)
        # a unit leaf's voxel, or a larger one's off its outline; inside the box
        for i in (range(size) if size == 1 else range(1, size - 1))
        for j in (range(size) if size == 1 else range(1, size - 1))
        if x + i < GAPPED_SHAPE[0] and y + j < GAPPED_SHAPE[1] and (x + i, y + j) not in on_path
    ]
    assert len(shaded) > 10
    *rgb, alpha = OBSTACLE_RGBA
    for x, y in shaded:
        expected = np.array(rgb) * alpha + grey[x, y] * (1 - alpha)
        cx, cy = cell_in_canvas(w, (x, y))
        assert np.abs(shot[int(cy), int(cx)] - expected).max() <= 4, (x, y)

    assert [url for url in w.requests if "/plan/stream?" in url] == streams
    assert int(w.attr("refinements")) == len(refinements)
    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)


def test_a_link_in_metres_on_an_octomap_draws_its_optimum_alone(
    watched: Watched, server: Server, client: httpx.Client
) -> None:
    """The room OctoMap (11 x 8 x 5 voxels of 0.1 m): its first refinement is T_W's optimum,
    so there is no tree to draw, only the path; then the demo map, 2-D, as before."""
    w, page = watched, watched.page
    data = (DATA / "room.ot").read_bytes()
    info = upload_files(client, {"file": ("room.ot", data)})
    shape = (info["height"], info["width"], info["depth"])
    res, origin = info["resolution"], info["origin"]
    occupancy = read_voxel_map(data, max_voxels=None, max_blocks=None).dense(10**6)
    free = np.argwhere(occupancy <= 0.5)
    start, goal = (tuple(int(v) for v in free[i]) for i in (0, -1))

    def metres(voxel: tuple[int, ...]) -> list[float]:
        return [o + (v + 0.5) * res for o, v in zip(origin, voxel, strict=True)]

    def text(voxel: tuple[int, ...]) -> str:
        return ",".join(f"{v:.3f}" for v in metres(voxel))

    query = {"map": info["id"], "start_xy": text(start), "goal_xy": text(goal)}
    page.goto(f"{server.url}/?{httpx.QueryParams(query)}")
    wait_drawn(w)
    assert page.input_value("#units") == "xy"
    assert page.inner_text("#units").count("metres: x,y,z") == 1
    assert (page.input_value("#start"), page.input_value("#goal")) == (
        query["start_xy"],
        query["goal_xy"],
    )
    params = {k: v for k, v in query.items() if k != "map"}
    final, cost_text, count = last_refinement(client, info["id"], params)
    assert count == 1 and final["tree"]["kind"] == "T_W"
    assert (w.attr("refinements"), w.attr("cost")) == ("1", cost_text)
    assert page.inner_text("#panel-tree") == "T_W"
    path = final["path"]
    assert [tuple(b["voxel"]) for b in (path[0], path[-1])] == [start, goal]
    for z in (0, goal[2]):
        page.locator("#slice-z").fill(str(z))
        wait_slice(w, z, leaves=False)
        assert w.canvas("leaves") == 0
        assert w.canvas("slice-blocks") == blocks_at(path, z) > 0
        assert w.canvas("path-cells") == len(projection(path, shape))
        assert any(url.endswith(f"/image.png?z={z}") for url in w.requests)
    # The readout names the voxel under the pointer at the slice, and its centre in metres.
    page.mouse.move(*cell_on_page(w, goal[:2]))
    readout = page.inner_text("#hover")
    assert readout.startswith(f"x {goal[0]}, y {goal[1]}, z {goal[2]} · (")
    shown = [float(v) for v in readout.split("(")[1].removesuffix(") m").split(",")]
    assert shown == pytest.approx(metres(goal))

    # A grid again (the demo has no world frame): no slider, the map editable, cells row,col.
    page.select_option("#map-select", "demo")
    page.wait_for_function(f"() => {ROOT}.map === 'demo'")
    assert page.is_hidden("#slice") and page.is_visible("#edit")
    assert page.is_visible("#legend-path") and page.is_hidden("#legend-height")
    assert page.inner_text("#units").count("cells: row,col") == 1
    assert (page.input_value("#units"), page.get_attribute("#start", "placeholder")) == (
        "cell",
        "row,col",
    )
    assert_only_the_service_was_asked(w, server)
    assert_no_errors(w)
