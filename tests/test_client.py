"""planner_client against real services: every method of both clients, the reconnections
of a stream (a cut connection, a restarted service) and the 503 with Retry-After.

Each answer the client gives is compared with the raw answer the service sends
to the same request (plain httpx), so the dataclasses are the API's schemas.
The asyncio client runs through :class:`Blocking`, which drives it from these
synchronous tests on an event loop of its own, so one test covers both clients.
"""

from __future__ import annotations

import ast
import asyncio
import dataclasses
import doctest
import io
import json
import os
import signal
import subprocess
import sys
import threading
from collections.abc import Callable, Iterator
from pathlib import Path
from typing import Any

import httpx
import numpy as np
import pytest
from cutting_proxy import CuttingProxy
from httpx_sse import connect_sse
from live import SOURCE_ROOT, Server, free_port, live_server, paused
from voxel_maps import movingai3d, voxel_optimum

import planner_client
import planner_client.aio
import planner_client.client
from planner_client import (
    XY,
    ApiError,
    AsyncClient,
    Block,
    Cell,
    Client,
    Done,
    MapInfo,
    MapPatched,
    NavPath,
    Plan,
    Refinement,
    Voxel,
    VoxelBlock,
)
from planner_client._protocol import BUSY_RETRIES

DATA = Path(__file__).parent / "data"
TURTLEBOT = DATA / "turtlebot3_map.pgm"
TURTLEBOT_YAML = DATA / "turtlebot3_map.yaml"
MOVINGAI = DATA / "random-32-32-10.map"
DEMO_START, DEMO_GOAL = (4, 4), (123, 123)
DEMO_EPSILON = 0.4
"""The demo plan the stream tests resume: at epsilon 0.4 it has three refinements (a cost
table for other parameters than the defaults has no cost model, so the trees start at once;
at the defaults the first refinement is the optimum)."""
DEMO_QUERY = {"start": "4,4", "goal": "123,123"}
TURTLEBOT_START, TURTLEBOT_GOAL = {"x": -2.0, "y": -0.5}, {"x": 1.5, "y": -1.5}
ROOM = DATA / "room.ot"
ROOM_START, ROOM_GOAL = XY(-0.15, -0.15, -0.05), {"x": 0.35, "y": 0.25, "z": 0.05}
"""Two free voxels of the OctoMap room (p = 0.4), (2, 2, 1) and (7, 6, 2), in metres."""
VOXEL_SHAPE = (40, 24, 20)
VOXEL_START, VOXEL_GOAL = (2, 3, 4), (37, 20, 15)


def walled_voxels() -> np.ndarray:
    """The blocked voxels of a 40 x 24 x 20 box: a wall at x = 20 with a gap in one corner,
    and a pillar before it; its stream has several refinements, then the optimum."""
    blocked = np.zeros(VOXEL_SHAPE, dtype=bool)
    blocked[20] = True
    blocked[20, -3:, -3:] = False
    blocked[4:8, 2:22, :19] = True
    return blocked


def assert_voxel_path(voxels: np.ndarray, start: tuple[int, ...], goal: tuple[int, ...]) -> None:
    """Voxels ``(n, 3)`` from start to goal, each a face neighbour of the one before."""
    assert tuple(voxels[0]) == start and tuple(voxels[-1]) == goal
    assert (np.abs(np.diff(voxels, axis=0)).sum(axis=1) == 1).all()


class Blocking:
    """An :class:`AsyncClient` called like a :class:`Client`: every coroutine runs on an
    event loop in a thread of its own, and the stream is iterated from there."""

    def __init__(self, base_url: str) -> None:
        self._loop = asyncio.new_event_loop()
        self._thread = threading.Thread(target=self._loop.run_forever, daemon=True)
        self._thread.start()
        self._client = self._run(self._open(base_url))

    @staticmethod
    async def _open(base_url: str) -> AsyncClient:
        return AsyncClient(base_url)

    def _run(self, coroutine: Any) -> Any:
        return asyncio.run_coroutine_threadsafe(coroutine, self._loop).result()

    def __getattr__(self, name: str) -> Callable[..., Any]:
        method = getattr(self._client, name)
        return lambda *args, **kwargs: self._run(method(*args, **kwargs))

    def stream(self, *args: Any, **kwargs: Any) -> Iterator[Refinement | Done]:
        events = self._client.stream(*args, **kwargs)

        async def following() -> Refinement | Done | None:
            return await anext(events, None)

        try:
            while (event := self._run(following())) is not None:
                yield event
        finally:
            self._run(events.aclose())

    def close(self) -> None:
        self._run(self._client.close())
        self._loop.call_soon_threadsafe(self._loop.stop)
        self._thread.join()
        self._loop.close()


CLIENTS = {"Client": Client, "AsyncClient": Blocking}


@pytest.fixture(params=list(CLIENTS))
def make_client(request: pytest.FixtureRequest) -> Iterator[Callable[[str], Any]]:
    """Makes clients of the kind the test is run for; closes them afterwards."""
    made = []

    def make(base_url: str) -> Any:
        made.append(CLIENTS[request.param](base_url))
        return made[-1]

    yield make
    for client in made:
        client.close()


@pytest.fixture(scope="module")
def server() -> Iterator[Server]:
    with live_server() as srv:
        yield srv


@pytest.fixture
def client(server: Server, make_client: Callable[[str], Any]) -> Any:
    return make_client(server.url)


@pytest.fixture
def raw(server: Server) -> Iterator[httpx.Client]:
    with httpx.Client(base_url=server.url, timeout=60) as c:
        yield c


@pytest.fixture(scope="module")
def turtlebot(server: Server) -> dict[str, Any]:
    """The turtlebot3 map stored by a plain multipart upload: its MapInfo JSON."""
    files = {"file": TURTLEBOT.read_bytes(), "yaml": TURTLEBOT_YAML.read_bytes()}
    response = httpx.post(f"{server.url}/maps", files=files, timeout=60)
    assert response.status_code == 201, response.text
    return response.json()


def raw_events(raw: httpx.Client, url: str, **kwargs: Any) -> list[tuple[str, dict[str, Any]]]:
    """Every event of a stream as (event, data)."""
    with connect_sse(raw, "POST", url, **kwargs) as source:
        assert source.response.status_code == 200
        return [(sse.event, sse.json()) for sse in source.iter_sse()]


def without_times(event: Refinement | Done) -> dict[str, Any]:
    return {k: v for k, v in dataclasses.asdict(event).items() if k != "elapsed_ms"}


def assert_whole_stream(events: list[Refinement | Done], expected: list[Refinement | Done]):
    """The events of a stream are those of an uninterrupted run: refinements 1..n, then done."""
    *refinements, done = events
    assert all(isinstance(r, Refinement) for r in refinements)
    assert isinstance(done, Done)
    assert [r.seq for r in refinements] == list(range(1, len(refinements) + 1))
    assert [without_times(e) for e in events] == [without_times(e) for e in expected]


# ---------------------------------------------------------------------- the package


class BackgroundStream:
    """A client's stream of the demo plan, read in a thread while the test acts on the service."""

    def __init__(self, client: Any) -> None:
        self.events: list[Refinement | Done] = []
        self._failures: list[BaseException] = []
        self._thread = threading.Thread(target=self._consume, args=(client,))

    def _consume(self, client: Any) -> None:
        try:
            self.events.extend(client.stream("demo", DEMO_START, DEMO_GOAL, epsilon=DEMO_EPSILON))
        except BaseException as error:
            self._failures.append(error)

    def start(self) -> None:
        self._thread.start()

    def finish(self) -> list[Refinement | Done]:
        """The stream's events, once it has ended without an exception."""
        self._thread.join(120)
        assert not self._thread.is_alive() and not self._failures
        return self.events


def test_the_package_imports_only_httpx_httpx_sse_numpy_and_the_standard_library() -> None:
    allowed = {"httpx", "httpx_sse", "numpy", "planner_client", "__future__"}
    for source in (SOURCE_ROOT / "planner_client").glob("*.py"):
        for node in ast.walk(ast.parse(source.read_text())):
            if isinstance(node, ast.Import):
                names = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom):
                names = [node.module or ""]
            else:
                continue
            for name in names:
                top = name.split(".")[0]
                assert top in allowed or top in sys.stdlib_module_names, (source.name, name)
    service = ["app", "mapio", "planner_core", "fastapi", "pydantic", "numba", "PIL", "yaml"]
    probe = (
        "import sys, planner_client, planner_client.aio; "
        f"print([m for m in sys.modules if m.split('.')[0] in {service!r}])"
    )
    loaded = subprocess.run(
        [sys.executable, "-c", probe], capture_output=True, text=True, check=True, cwd=SOURCE_ROOT
    )
    assert loaded.stdout.strip() == "[]"


def test_the_docstring_examples_run_against_the_service(server: Server) -> None:
    attempted = 0
    for module in (planner_client, planner_client.client, planner_client.aio):
        result = doctest.testmod(
            module,
            extraglobs={"base_url": server.url, "np": np, "asyncio": asyncio},
            optionflags=doctest.ELLIPSIS,
        )
        assert result.failed == 0, module.__name__
        attempted += result.attempted
    assert attempted == 14


# -------------------------------------------------------------------------- maps


def test_upload_a_map_file_and_its_yaml_by_path(client: Any, raw: httpx.Client) -> None:
    info = client.upload_map(TURTLEBOT, yaml=TURTLEBOT_YAML)
    assert isinstance(info, MapInfo)
    assert (info.name, info.height, info.width, info.levels) == ("turtlebot3_map.pgm", 384, 384, 8)
    assert (info.resolution, info.origin, info.source_format) == (
        0.05,
        (-10.0, -10.0, 0.0),
        "ros_map_server",
    )
    assert info == MapInfo.from_json(raw.get(f"/maps/{info.id}").json())


def test_upload_bytes_with_a_name_and_unknown(client: Any, raw: httpx.Client) -> None:
    info = client.upload_map(
        TURTLEBOT.read_bytes(), yaml=TURTLEBOT_YAML.read_bytes(), name="tb3", unknown=0.25
    )
    assert (info.name, info.source_format) == ("tb3", "ros_map_server")
    grid = np.load(io.BytesIO(raw.get(f"/maps/{info.id}/grid.npy").content))
    values, counts = np.unique(grid, return_counts=True)
    assert values.tolist() == [0.0, 0.25, 1.0]
    assert counts.tolist() == [7939, 138722, 795]
    moving_ai = client.upload_map(MOVINGAI.read_bytes())
    assert (moving_ai.name, moving_ai.source_format, moving_ai.height) == ("map", "movingai", 32)


def test_upload_a_numpy_grid(client: Any, raw: httpx.Client) -> None:
    grid = np.random.default_rng(16).random((20, 30)).round(2)
    info = client.upload_map(grid)
    assert (info.name, info.source_format, info.height, info.width) == ("map.npy", "npy", 20, 30)
    assert (info.resolution, info.origin) == (None, None)
    stored = np.load(io.BytesIO(raw.get(f"/maps/{info.id}/grid.npy").content))
    np.testing.assert_array_equal(stored, grid.astype(np.float32))


def test_a_broken_upload_is_an_api_error_with_the_problem(client: Any, raw: httpx.Client) -> None:
    broken = TURTLEBOT.read_bytes()[:1000]
    expected = raw.post("/maps", files={"file": ("map", broken)})
    assert expected.status_code == 422
    with pytest.raises(ApiError) as caught:
        client.upload_map(broken)
    error = caught.value
    assert (error.status, error.field, error.problem) == (422, "file", expected.json())
    assert error.detail == str(error) == expected.json()["detail"]
    assert error.detail.startswith("file: PGM data: a 384x384 image")


def test_maps_lists_every_map_oldest_first(client: Any, raw: httpx.Client) -> None:
    info = client.upload_map(np.zeros((4, 4)), name="listed")
    listed = client.maps()
    assert listed == [MapInfo.from_json(m) for m in raw.get("/maps").json()["maps"]]
    assert listed[0].id == "demo"
    assert listed[-1] == info


def test_get_map(client: Any, raw: httpx.Client) -> None:
    demo = client.get_map("demo")
    assert demo == MapInfo.from_json(raw.get("/maps/demo").json())
    assert (demo.id, demo.name, demo.height, demo.width, demo.levels) == (
        "demo",
        "demo",
        128,
        128,
        7,
    )
    assert (demo.resolution, demo.origin, demo.source_format) == (None, None, "npy")
    assert (demo.depth, demo.tiles) == (None, (1, 1))
    with pytest.raises(ApiError) as caught:
        client.get_map("no such map")
    assert (caught.value.status, caught.value.field) == (404, None)
    assert caught.value.detail == "no map with id 'no such map'"


def test_delete_map(client: Any, raw: httpx.Client) -> None:
    info = client.upload_map(np.zeros((4, 4)))
    assert client.delete_map(info.id) is None
    assert raw.get(f"/maps/{info.id}").status_code == 404
    with pytest.raises(ApiError) as caught:
        client.delete_map(info.id)
    assert caught.value.status == 404
    assert caught.value.detail == f"no map with id {info.id!r}"


def test_patch_map_makes_the_next_version_and_plans_say_it(client: Any, raw: httpx.Client) -> None:
    info = client.upload_map(np.zeros((8, 8)))
    assert info.version == 1
    patched = client.patch_map(info.id, 2, 3, np.ones((1, 2)), if_version=1)
    assert patched == MapPatched(id=info.id, version=2, region=(2, 3, 1, 2))
    assert client.get_map(info.id).version == 2
    stored = np.load(io.BytesIO(raw.get(f"/maps/{info.id}/grid.npy").content))
    assert stored[2, 3:5].tolist() == [1.0, 1.0] and stored.sum() == 2
    assert client.plan(info.id, (0, 0), (7, 7)).map_version == 2
    with pytest.raises(ApiError) as caught:
        client.patch_map(info.id, 0, 0, np.ones((1, 1)), if_version=1)
    assert caught.value.status == 412
    with pytest.raises(ApiError) as caught:
        client.patch_map(info.id, 7, 7, np.ones((2, 1)))
    assert (caught.value.status, caught.value.field) == (422, "top")
    # NaN keeps a cell: a diagonal stroke is one patch of its bounding rectangle.
    stroke = np.full((3, 3), np.nan)
    np.fill_diagonal(stroke, 0.5)
    assert client.patch_map(info.id, 1, 3, stroke).region == (1, 3, 3, 3)
    stored = np.load(io.BytesIO(raw.get(f"/maps/{info.id}/grid.npy").content))
    assert stored[2, 3:5].tolist() == [1.0, 0.5] and stored[1, 3] == stored[3, 5] == 0.5
    assert stored.sum() == 1.0 + 3 * 0.5


@pytest.fixture(scope="module")
def walled(server: Server) -> dict[str, Any]:
    """The walled voxel map stored by a plain multipart upload: its MapInfo JSON."""
    files = {"file": ("walled.3dmap", movingai3d(walled_voxels()))}
    response = httpx.post(f"{server.url}/maps", files=files, timeout=60)
    assert response.status_code == 201, response.text
    return response.json()


def test_upload_voxel_maps_described_with_their_depth(client: Any, raw: httpx.Client) -> None:
    info = client.upload_map(movingai3d(walled_voxels()), name="walled.3dmap")
    assert info == MapInfo.from_json(raw.get(f"/maps/{info.id}").json())
    assert (info.height, info.width, info.depth, info.tiles) == (40, 24, 20, (3, 2, 2))
    assert (info.source_format, info.resolution, info.origin) == ("movingai3d", None, None)
    room = client.upload_map(ROOM)
    assert room == MapInfo.from_json(raw.get(f"/maps/{room.id}").json())
    assert (room.name, room.source_format, room.height, room.width, room.depth) == (
        "room.ot",
        "octomap_ot",
        11,
        8,
        5,
    )
    assert (room.resolution, room.origin, len(room.tiles)) == (0.1, (-0.4, -0.4, -0.2), 3)


# ------------------------------------------------------------------------- plans


def test_plan_is_the_answer_of_the_plan_route(client: Any, raw: httpx.Client) -> None:
    plan = client.plan("demo", DEMO_START, DEMO_GOAL)
    body = {"start": list(DEMO_START), "goal": list(DEMO_GOAL)}
    assert plan == Plan.from_json(raw.post("/maps/demo/plan", json=body).json())
    assert plan.optimal and plan.beta is None and plan.vertices == 128 * 128
    assert all(isinstance(block, Block) for block in plan.path)
    assert (plan.path[0].row, plan.path[0].col) == DEMO_START
    assert (plan.path[-1].row, plan.path[-1].col) == DEMO_GOAL


def test_plan_takes_beta_the_cost_parameters_and_every_form_of_point(
    client: Any, raw: httpx.Client
) -> None:
    body = {"start": [4, 4], "goal": [100, 20], "beta": 50.0, "epsilon": 0.3, "lambda1": 0.01}
    expected = Plan.from_json(raw.post("/maps/demo/plan", json=body).json())
    for start in ((4, 4), [4, 4], Cell(4, 4), (np.int64(4), np.int32(4))):
        plan = client.plan("demo", start, Cell(100, 20), beta=50.0, epsilon=0.3, lambda1=0.01)
        assert plan == expected
    assert expected.beta == 50.0 and not expected.optimal
    with pytest.raises(TypeError, match=r"start must be \(row, col\) with integers"):
        client.plan("demo", (4.0, 4), DEMO_GOAL)


def test_plan_in_metres_as_nav_path_and_waypoints(
    client: Any, raw: httpx.Client, turtlebot: dict[str, Any]
) -> None:
    url = f"/maps/{turtlebot['id']}/plan"
    body = {"start": TURTLEBOT_START, "goal": TURTLEBOT_GOAL}
    blocks = client.plan(turtlebot["id"], XY(-2.0, -0.5), TURTLEBOT_GOAL)
    assert blocks == Plan.from_json(raw.post(url, json=body).json())
    for shape in (
        {"format": "nav_path"},
        {"waypoints": True},
        {"format": "nav_path", "waypoints": True},
    ):
        expected = raw.post(url, json=body, params=shape).json()
        assert client.plan(turtlebot["id"], TURTLEBOT_START, TURTLEBOT_GOAL, **shape) == (
            Plan.from_json(expected)
        )
    nav = client.plan(turtlebot["id"], TURTLEBOT_START, TURTLEBOT_GOAL, format="nav_path")
    assert isinstance(nav.path, NavPath)
    assert nav.path.header.frame_id == "map"
    assert [(p.pose.position.x, p.pose.position.y) for p in nav.path.poses] == [
        (b.x, b.y) for b in blocks.path
    ]
    assert dataclasses.replace(nav, path=blocks.path) == blocks


def test_a_plan_problem_is_an_api_error_naming_the_field(client: Any, raw: httpx.Client) -> None:
    body = {"start": [4, 4], "goal": [500, 5]}
    expected = raw.post("/maps/demo/plan", json=body).json()
    with pytest.raises(ApiError) as caught:
        client.plan("demo", (4, 4), (500, 5))
    assert (caught.value.status, caught.value.field, caught.value.problem) == (
        422,
        "goal",
        expected,
    )
    assert caught.value.detail == "goal: goal (500, 5) is outside the map of 128 x 128 cells"
    with pytest.raises(ApiError) as caught:
        client.plan("demo", (4, 4), (5, 5), format="nav_path")
    assert (caught.value.status, caught.value.field) == (422, "format")


# ------------------------------------------------------------------------ streams


@pytest.fixture(scope="module")
def demo_events(server: Server) -> list[Refinement | Done]:
    """The demo stream as the service sends it, read with plain httpx-sse."""
    with httpx.Client(base_url=server.url, timeout=60) as raw:
        events = raw_events(
            raw,
            "/maps/demo/plan/stream",
            json={"start": [4, 4], "goal": [123, 123], "epsilon": DEMO_EPSILON},
        )
    return [Refinement.from_json(d) if e == "refinement" else Done.from_json(d) for e, d in events]


def test_stream_yields_the_refinements_then_done(
    client: Any, demo_events: list[Refinement | Done]
) -> None:
    events = list(client.stream("demo", DEMO_START, DEMO_GOAL, epsilon=DEMO_EPSILON))
    assert_whole_stream(events, demo_events)
    assert len(events) == 4  # three refinements, then done
    *refinements, done = events
    assert done.reason == "optimal" and done.refinements == refinements[-1].seq
    assert refinements[-1].optimal
    costs = [r.cost for r in refinements]
    assert costs == sorted(costs, reverse=True)


def test_stream_takes_the_parameters_a_deadline_and_the_path_shape(
    client: Any, raw: httpx.Client, turtlebot: dict[str, Any]
) -> None:
    url = f"/maps/{turtlebot['id']}/plan/stream"
    body = {**{"start": TURTLEBOT_START, "goal": TURTLEBOT_GOAL}, "epsilon": 0.6, "deadline": 3600}
    shape = {"format": "nav_path", "waypoints": "true"}
    expected = [
        Refinement.from_json(d) if e == "refinement" else Done.from_json(d)
        for e, d in raw_events(raw, url, json=body, params=shape)
    ]
    events = list(
        client.stream(
            turtlebot["id"],
            XY(-2.0, -0.5),
            TURTLEBOT_GOAL,
            deadline=3600,
            epsilon=0.6,
            format="nav_path",
            waypoints=True,
        )
    )
    assert_whole_stream(events, expected)
    assert all(isinstance(r.path, NavPath) for r in events[:-1])


def test_a_stream_problem_is_an_api_error(client: Any) -> None:
    with pytest.raises(ApiError) as caught:
        next(iter(client.stream("nope", DEMO_START, DEMO_GOAL)))
    assert (caught.value.status, caught.value.detail) == (404, "no map with id 'nope'")
    with pytest.raises(ApiError) as caught:
        next(iter(client.stream("demo", DEMO_START, DEMO_GOAL, epsilon=2.0)))
    assert (caught.value.status, caught.value.field) == (422, "epsilon")
    with pytest.raises(ApiError) as caught:
        next(iter(client.stream("demo", DEMO_START, DEMO_GOAL, deadline=0)))
    assert (caught.value.status, caught.value.detail) == (
        422,
        "deadline: Input should be greater than 0",
    )


def test_a_voxel_stream_refines_to_the_optimal_6_connected_path(
    client: Any, raw: httpx.Client, walled: dict[str, Any]
) -> None:
    """Costs never rise and the last refinement is T_W's optimum at scipy's cost: unit voxels
    from the start to the goal, face to face; the events are those the service sent."""
    url = f"/maps/{walled['id']}/plan/stream"
    body = {"start": list(VOXEL_START), "goal": list(VOXEL_GOAL)}
    expected = [
        Refinement.from_json(d) if e == "refinement" else Done.from_json(d)
        for e, d in raw_events(raw, url, json=body)
    ]
    events = list(client.stream(walled["id"], Voxel(*VOXEL_START), list(VOXEL_GOAL)))
    assert_whole_stream(events, expected)
    *refinements, done = events
    assert done.reason == "optimal" and len(refinements) > 1
    costs = [r.cost for r in refinements]
    assert costs == sorted(costs, reverse=True)
    assert all(isinstance(block, VoxelBlock) for r in refinements for block in r.path)
    last = refinements[-1]
    assert last.optimal and last.feasible and last.tree.kind == "T_W"
    assert last.cost == pytest.approx(voxel_optimum(walled_voxels(), VOXEL_START, VOXEL_GOAL))
    assert {block.size for block in last.path} == {1}
    assert {block.centre for block in last.path} == {None}  # a .3dmap has no frame
    assert_voxel_path(np.array([block.voxel for block in last.path]), VOXEL_START, VOXEL_GOAL)


def test_a_voxel_plan_in_metres_as_blocks_and_as_nav_path(client: Any, raw: httpx.Client) -> None:
    room = client.upload_map(ROOM)
    url = f"/maps/{room.id}/plan"
    body = {"start": dataclasses.asdict(ROOM_START), "goal": ROOM_GOAL}
    answer = raw.post(url, json=body).json()
    blocks = client.plan(room.id, ROOM_START, ROOM_GOAL)
    assert blocks == Plan.from_json(answer)
    # The models are the schema's, field for field: VoxelBlock's voxel, size and centre too.
    assert json.loads(json.dumps(dataclasses.asdict(blocks))) == answer
    assert blocks.optimal and blocks.feasible
    voxels = np.array([block.voxel for block in blocks.path])
    assert_voxel_path(voxels, (2, 2, 1), (7, 6, 2))
    np.testing.assert_allclose(
        [block.centre for block in blocks.path], (voxels + 0.5) * 0.1 + (-0.4, -0.4, -0.2)
    )
    nav = client.plan(room.id, ROOM_START, ROOM_GOAL, format="nav_path")
    assert nav == Plan.from_json(raw.post(url, json=body, params={"format": "nav_path"}).json())
    assert isinstance(nav.path, NavPath)
    positions = [p.pose.position for p in nav.path.poses]
    assert [(p.x, p.y, p.z) for p in positions] == [block.centre for block in blocks.path]
    assert dataclasses.replace(nav, path=blocks.path) == blocks


def test_points_of_the_wrong_dimension_are_api_errors_naming_the_field(
    client: Any, walled: dict[str, Any]
) -> None:
    map_id = walled["id"]
    cases = [
        (map_id, (2, 3), VOXEL_GOAL, "start", f"map {map_id!r} is 3-D: give x, y, z"),
        (map_id, VOXEL_START, Cell(1, 1), "goal", f"map {map_id!r} is 3-D: give x, y, z"),
        ("demo", DEMO_START, Voxel(1, 2, 3), "goal", "map 'demo' is 2-D: give row, col"),
        (map_id, XY(1.0, 2.0, 3.0), VOXEL_GOAL, "start", "(no resolution); give voxels as"),
    ]
    for map_id, start, goal, field, detail in cases:
        with pytest.raises(ApiError) as caught:
            client.plan(map_id, start, goal)
        assert (caught.value.status, caught.value.field) == (422, field)
        assert caught.value.detail.startswith(f"{field}: ") and detail in caught.value.detail
        with pytest.raises(ApiError) as caught:
            next(iter(client.stream(map_id, start, goal)))
        assert (caught.value.status, caught.value.field) == (422, field)


# ----------------------------------------------------------------- reconnections


@pytest.mark.parametrize(("cut_after", "extra_bytes"), [(1, 0), (1, 40)])
def test_a_cut_stream_resumes_after_the_last_refinement_received(
    server: Server,
    make_client: Callable[[str], Any],
    demo_events: list[Refinement | Done],
    cut_after: int,
    extra_bytes: int,
) -> None:
    """Cut between two events, and inside one (its first 40 bytes sent): the client resumes
    with Last-Event-ID and gets every refinement once; the resumed request asks for the
    time left of the deadline."""
    port = int(server.url.rsplit(":", 1)[1])
    with CuttingProxy(port, cut_after, extra_bytes=extra_bytes) as proxy:
        client = make_client(proxy.url)
        events = list(
            client.stream("demo", DEMO_START, DEMO_GOAL, deadline=3600, epsilon=DEMO_EPSILON)
        )
    assert proxy.cut.is_set()
    assert_whole_stream(events, demo_events)
    first, second = proxy.stream_requests()
    assert "last-event-id" not in first.headers
    assert second.headers["last-event-id"] == f"1-{cut_after}"
    assert json.loads(first.body)["deadline"] == 3600
    assert 0 < json.loads(second.body)["deadline"] < 3600


@pytest.mark.slow
def test_a_stream_resumes_on_a_restarted_service(
    make_client: Callable[[str], Any], demo_events: list[Refinement | Done]
) -> None:
    """The service stops after refinement 2 reached the client; its first reconnection is
    refused, the next waits until a new service is ready on the same port, and the
    stream goes on there (the demo map is loaded by every start)."""
    port = free_port()
    with CuttingProxy(port, cut_after=2, refuse=1, hold=True) as proxy:
        stream = BackgroundStream(make_client(proxy.url))
        with live_server(port=port):
            stream.start()
            assert proxy.cut.wait(60)
        with live_server(port=port):
            proxy.release()
            events = stream.finish()
    assert_whole_stream(events, demo_events)
    assert proxy.refused == 1
    resumed = proxy.stream_requests()[1]
    assert resumed.headers["last-event-id"] == "1-2"


# -------------------------------------------------------------------- 503, busy


@pytest.fixture(scope="module")
def busy_server() -> Iterator[Server]:
    with live_server(
        QTREE_WORKERS="1",
        QTREE_MAX_CONCURRENT_PLANS="1",
        QTREE_MAX_QUEUED_PLANS="0",
        QTREE_BUSY_RETRY_AFTER_SECONDS="1",
    ) as srv:
        yield srv


@pytest.fixture
def held_slot(busy_server: Server) -> Iterator[Callable[[], None]]:
    """The one planning slot, held by a stream whose planner process is stopped (SIGSTOP);
    the function yielded lets the process go on (SIGCONT), and the stream ends."""
    busy_server.wait_idle()
    mark = len(busy_server.logs)
    (worker,) = busy_server.worker_pids()
    url = f"{busy_server.url}/maps/demo/plan/stream"
    holder = threading.Thread(
        target=httpx.get, args=(url,), kwargs={"params": DEMO_QUERY, "timeout": 120}
    )
    with paused([worker]) as release:
        try:
            holder.start()
            busy_server.wait_log(lambda e: e.get("msg") == "planner started", after=mark)
            answer = httpx.post(
                f"{busy_server.url}/maps/demo/plan", json={"start": [4, 4], "goal": [5, 5]}
            )
            assert (answer.status_code, answer.headers.get("retry-after")) == (503, "1")
            yield release
        finally:
            release()
            holder.join(60)
            busy_server.wait_idle()


def answers_logged(server: Server, path: str, after: int, count: int) -> list[int]:
    """The statuses of the first ``count`` requests to ``path`` logged from index ``after``."""
    statuses: list[int] = []

    def counted(entry: dict[str, Any]) -> bool:
        if entry.get("msg") == "request" and entry.get("path") == path:
            statuses.append(entry["status"])
        return len(statuses) == count

    server.wait_log(counted, after=after)
    return statuses


@pytest.mark.slow
def test_a_busy_service_is_asked_again_after_retry_after_then_the_503_stands(
    busy_server: Server, held_slot: Callable[[], None], make_client: Callable[[str], Any]
) -> None:
    client = make_client(busy_server.url)
    mark = len(busy_server.logs)
    with pytest.raises(ApiError) as caught:
        client.plan("demo", DEMO_START, DEMO_GOAL)
    assert caught.value.status == 503
    assert caught.value.detail == (
        "all 1 planning slots (running and queued streams and plans) are busy; retry in 1 s"
    )
    statuses = answers_logged(busy_server, "/maps/demo/plan", mark, BUSY_RETRIES + 1)
    assert statuses == [503] * (BUSY_RETRIES + 1)


@pytest.mark.slow
def test_a_stream_waits_out_a_busy_service(
    busy_server: Server, held_slot: Callable[[], None], make_client: Callable[[str], Any]
) -> None:
    """The stream's first answer is a 503; the slot is freed meanwhile; the retry streams."""
    client = make_client(busy_server.url)
    mark = len(busy_server.logs)

    # The client POSTs its streams; the stream holding the slot is a GET.
    def sent(entry: dict[str, Any]) -> bool:
        return entry.get("path") == "/maps/demo/plan/stream" and entry.get("method") == "POST"

    stream = BackgroundStream(client)
    stream.start()
    busy_server.wait_log(lambda e: sent(e) and e.get("status") == 503, after=mark)
    held_slot()
    events = stream.finish()
    assert isinstance(events[-1], Done) and events[-1].reason == "optimal"
    busy_server.wait_log(lambda e: sent(e) and e.get("status") == 200, after=mark)
    with busy_server.changed:
        statuses = [e["status"] for e in busy_server.logs[mark:] if sent(e)]
    assert len(statuses) >= 2 and statuses == [503] * (len(statuses) - 1) + [200]


@pytest.mark.slow
def test_a_stream_whose_planner_process_dies_resumes_on_its_replacement(
    busy_server: Server, make_client: Callable[[str], Any], demo_events: list[Refinement | Done]
) -> None:
    """The planner process is killed while the stream's job is in it: the service ends the
    stream with a 503 error event, and the client resumes once a new process is ready."""
    busy_server.wait_idle()
    mark = len(busy_server.logs)
    (worker,) = busy_server.worker_pids()
    os.kill(worker, signal.SIGSTOP)  # the job stays in the process until it is killed
    stream = BackgroundStream(make_client(busy_server.url))
    stream.start()
    busy_server.wait_log(lambda e: e.get("msg") == "planner started", after=mark)
    os.kill(worker, signal.SIGKILL)
    assert_whole_stream(stream.finish(), demo_events)
    stopped = busy_server.wait_log(lambda e: e.get("msg") == "planner stopped", after=mark)
    assert stopped["reason"] == "planner died"
    assert worker not in busy_server.worker_pids()
