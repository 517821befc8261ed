"""The map endpoints, limits, errors, settings and logs, through the ASGI app in process."""

from __future__ import annotations

import json
import logging
import tempfile
import time
from collections.abc import Iterator
from contextlib import contextmanager
from functools import partial
from pathlib import Path
from typing import Any

import anyio
import httpx
import numpy as np
import pytest
from anyio.from_thread import start_blocking_portal
from live import paused
from pydantic import ValidationError

from app.demo import demo_occupancy
from app.protocol import PlanJob
from app.settings import Settings
from app.web.app import create_app
from app.web.deps import get_planning
from planner_core import PlanningProblem

PROBLEM = "application/problem+json"


class Client:
    """A synchronous face for an httpx client on the app, whose loop runs in a portal."""

    def __init__(self, portal: Any, client: httpx.AsyncClient, app: Any) -> None:
        self.portal = portal
        self.client = client
        self.app = app

    def request(self, method: str, url: str, **kwargs: Any) -> httpx.Response:
        return self.portal.call(partial(self.client.request, method, url, **kwargs))

    def get(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("GET", url, **kwargs)

    def post(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("POST", url, **kwargs)

    def delete(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("DELETE", url, **kwargs)

    def patch(self, url: str, **kwargs: Any) -> httpx.Response:
        return self.request("PATCH", url, **kwargs)


READY_TIMEOUT_S = 300


@contextmanager
def serve(settings: Settings | None = None, raise_app_exceptions: bool = True) -> Iterator[Client]:
    """A fresh app with its lifespan running, once ready (the demo map is loaded).

    Its data directory (the directory store and the prepared maps) is a fresh
    temporary one, removed afterwards.
    """
    scratch = tempfile.TemporaryDirectory(prefix="qtree-test-")
    settings = settings or Settings()
    update: dict[str, object] = {"data_dir": Path(scratch.name)}
    if "workers" not in settings.model_fields_set:
        update["workers"] = 1  # each planner process costs a start and a warm-up
    settings = settings.model_copy(update=update)
    app = create_app(settings)
    transport = httpx.ASGITransport(app=app, raise_app_exceptions=raise_app_exceptions)
    client = httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1")
    with (
        scratch,
        start_blocking_portal() as portal,
        portal.wrap_async_context_manager(app.router.lifespan_context(app)),
        portal.wrap_async_context_manager(client),
    ):
        deadline = time.monotonic() + READY_TIMEOUT_S
        while not app.state.readiness.ready:
            assert time.monotonic() < deadline, f"not ready: {app.state.readiness.waiting_for}"
            time.sleep(0.05)
        yield Client(portal, client, app)


@contextmanager
def paused_planners(client: Client) -> Iterator[None]:
    """The app's planner processes stopped (SIGSTOP) for a while: their jobs wait."""
    with paused(client.app.state.planning.pool.pids()):
        yield


@contextmanager
def every_slot_taken(client: Client) -> Iterator[None]:
    """Every running and queued planning slot held by a job the paused planners keep."""
    pool = client.app.state.planning.pool
    entry = client.app.state.planning.store.get("demo")
    job = PlanJob(entry.at, PlanningProblem((0, 0), (1, 1)), None, None)
    with paused_planners(client):
        handles = [
            client.portal.call(pool.submit, job) for _ in range(pool.max_running + pool.max_queued)
        ]
        try:
            yield
        finally:
            for handle in handles:
                client.portal.call(pool.cancel, handle)


@pytest.fixture(scope="module")
def client() -> Iterator[Client]:
    with serve() as c:
        yield c


def assert_problem(response: httpx.Response, status: int) -> dict[str, Any]:
    assert response.status_code == status, response.text
    assert response.headers["content-type"].startswith(PROBLEM)
    body = response.json()
    assert body["status"] == status
    assert body["type"] == "about:blank"
    assert isinstance(body["title"], str) and body["title"]
    assert isinstance(body["detail"], str) and body["detail"]
    return body


def assert_invalid(response: httpx.Response, field: str) -> dict[str, Any]:
    body = assert_problem(response, 422)
    assert body["field"] == field, body
    assert body["reason"], body
    assert body["errors"][0]["field"] == field
    return body


# ---------------------------------------------------------------------------- demo

# The recipe of app/data/README.md.
DEMO_BLOBS = [
    (28, 40, 6, 22, 1.0),
    (64, 20, 10, 8, 1.0),
    (60, 70, 14, 14, 1.0),
    (98, 44, 8, 18, 0.9),
    (30, 100, 12, 7, 1.0),
    (96, 104, 7, 7, 1.0),
    (78, 112, 20, 6, 0.45),
    (112, 80, 5, 24, 0.35),
    (10, 72, 6, 6, 0.6),
]


def regenerate_demo() -> np.ndarray:
    rows, cols = np.mgrid[0:128, 0:128].astype(np.float64)
    free = np.ones((128, 128))
    for r, c, sigma_row, sigma_col, peak in DEMO_BLOBS:
        d2 = ((rows - r) / sigma_row) ** 2 + ((cols - c) / sigma_col) ** 2
        free *= 1.0 - peak * np.exp(-0.5 * d2)
    return np.round(1.0 - free, 2)


def test_shipped_demo_map_follows_its_documented_recipe() -> None:
    shipped = demo_occupancy()
    assert shipped.shape == (128, 128)
    assert shipped.dtype == np.float64
    regenerated = regenerate_demo()
    # Rounding to 0.01 could flip on a last-ulp difference of exp between platforms.
    assert np.abs(shipped - regenerated).max() <= 0.0100001
    assert np.count_nonzero(shipped != regenerated) <= 3
    assert shipped[4, 4] <= 0.5 and shipped[123, 123] <= 0.5


def test_demo_map_is_stored_on_start(client: Client) -> None:
    listing = client.get("/maps")
    assert listing.status_code == 200
    ids = [m["id"] for m in listing.json()["maps"]]
    assert "demo" in ids
    info = client.get("/maps/demo").json()
    assert info["height"] == 128 and info["width"] == 128 and info["levels"] == 7
    assert info["name"] == "demo"


# ------------------------------------------------------------------------- uploads


def test_upload_get_list_and_delete(client: Client) -> None:
    grid = [[0.0, 0.2, 1.0], [0.5, 0.0, 0.1]]
    created = client.post("/maps", json={"name": "tiny", "occupancy": grid})
    assert created.status_code == 201, created.text
    info = created.json()
    assert set(info) == {
        "id",
        "version",
        "name",
        "height",
        "width",
        "depth",
        "levels",
        "tiles",
        "resolution",
        "origin",
        "source_format",
        "created_at",
        "prepared",
    }
    assert created.headers["location"] == f"/maps/{info['id']}"
    assert info["name"] == "tiny"
    assert (info["height"], info["width"], info["depth"], info["levels"]) == (2, 3, None, 1)
    assert info["tiles"] == [1, 2] and info["prepared"] is True
    assert info["version"] == 1
    assert (info["resolution"], info["origin"], info["source_format"]) == (None, None, "json")

    assert client.get(f"/maps/{info['id']}").json() == info
    assert info in client.get("/maps").json()["maps"]

    deleted = client.delete(f"/maps/{info['id']}")
    assert deleted.status_code == 204
    assert deleted.content == b""
    assert_problem(client.get(f"/maps/{info['id']}"), 404)
    assert info not in client.get("/maps").json()["maps"]
    assert_problem(client.delete(f"/maps/{info['id']}"), 404)


def test_upload_without_name_and_with_integer_cells(client: Client) -> None:
    created = client.post("/maps", json={"occupancy": [[0, 1], [1, 0]]})
    assert created.status_code == 201, created.text
    assert created.json()["name"] is None


def test_delete_forgets_the_map_and_its_prepared_files(client: Client) -> None:
    planning = client.app.state.planning
    created = client.post("/maps", json={"occupancy": np.full((64, 64), 0.3).tolist()})
    map_id = created.json()["id"]
    key = planning.store.get(map_id).key
    assert planning.files.is_prepared(key) and planning.files.nbytes(key) > 0
    maps = len(planning.store)
    assert client.delete(f"/maps/{map_id}").status_code == 204
    assert len(planning.store) == maps - 1
    assert not planning.files.folder(key).exists()
    assert_problem(client.post(f"/maps/{map_id}/plan", json={"start": [0, 0], "goal": [1, 1]}), 404)


def test_a_map_uploaded_twice_keeps_its_files_until_both_are_deleted(client: Client) -> None:
    planning = client.app.state.planning
    grid = {"occupancy": np.full((32, 32), 0.2).tolist()}
    first, second = (client.post("/maps", json=grid).json()["id"] for _ in range(2))
    key = planning.store.get(first).key
    assert planning.store.get(second).key == key  # the same content, one set of files
    assert client.delete(f"/maps/{first}").status_code == 204
    assert planning.files.is_prepared(key)
    body = {"start": [0, 0], "goal": [31, 31]}
    assert client.post(f"/maps/{second}/plan", json=body).json()["optimal"]
    assert client.delete(f"/maps/{second}").status_code == 204
    assert not planning.files.folder(key).exists()


@pytest.mark.parametrize(
    ("body", "field", "pointer"),
    [
        ({"occupancy": [[0.0, 0.5], [0.1]]}, "occupancy", "/occupancy/1"),  # ragged
        ({"occupancy": []}, "occupancy", "/occupancy"),  # empty
        ({"occupancy": [[]]}, "occupancy", "/occupancy/0"),  # empty row
        ({"occupancy": [0.5, 0.5]}, "occupancy", "/occupancy/0"),  # not rows
        ({"occupancy": [[0.0, 1.5]]}, "occupancy", "/occupancy/0/1"),  # > 1
        ({"occupancy": [[0.0], [-0.1]]}, "occupancy", "/occupancy/1/0"),  # < 0
        ({"occupancy": [[0.0, "0.5"]]}, "occupancy", "/occupancy/0/1"),  # a string
        ({"occupancy": [[True, 0.5]]}, "occupancy", "/occupancy/0/0"),  # a boolean
        ({"occupancy": [[0.0, None]]}, "occupancy", "/occupancy/0/1"),  # null
        ({"occupancy": [[0.0, [0.5]]]}, "occupancy", "/occupancy/0/1"),  # nested
        ({"occupancy": [[10**400]]}, "occupancy", "/occupancy/0/0"),  # beyond float
        ({"name": "no grid"}, "occupancy", "/occupancy"),  # missing
        ({"occupancy": [[0.0]], "prior": [[1.0]]}, "prior", "/prior"),  # unknown field
        ({"occupancy": [[0.0]], "name": 5}, "name", "/name"),
        ([[0.0]], "body", ""),  # not an object
    ],
)
def test_malformed_uploads_are_422_naming_the_field(
    client: Client, body: Any, field: str, pointer: str
) -> None:
    before = client.get("/maps").json()
    content = json.dumps(body).encode()  # 10**400 is written as an integer literal
    response = client.post("/maps", content=content, headers={"content-type": "application/json"})
    problem = assert_invalid(response, field)
    assert problem["errors"][0]["location"] == "body"
    assert problem["errors"][0]["pointer"] == pointer
    assert client.get("/maps").json() == before, "a failed upload changed the store"


def test_nan_and_infinity_are_refused(client: Client) -> None:
    for literal in (b"NaN", b"Infinity", b"-Infinity"):
        body = b'{"occupancy": [[0.0, ' + literal + b"]]}"
        response = client.post("/maps", content=body, headers={"content-type": "application/json"})
        problem = assert_invalid(response, "occupancy")
        assert problem["errors"][0]["pointer"] == "/occupancy/0/1"


def test_invalid_json_is_422(client: Client) -> None:
    response = client.post(
        "/maps", content=b'{"occupancy": [[0.1,', headers={"content-type": "application/json"}
    )
    assert_invalid(response, "body")


def test_non_json_upload_is_415(client: Client) -> None:
    response = client.post("/maps", content=b"occupancy=1", headers={"content-type": "text/plain"})
    assert_problem(response, 415)


def test_every_error_of_many_is_listed_up_to_a_bound(client: Client) -> None:
    response = client.post("/maps", json={"occupancy": [[0.0]], "a": 1, "b": 2, "c": 3})
    problem = assert_invalid(response, "a")
    assert [e["field"] for e in problem["errors"]] == ["a", "b", "c"]
    assert "and 2 more" in problem["detail"]


# --------------------------------------------------------------------------- limits


def small_limits() -> Settings:
    return Settings(max_body_bytes=2000, max_cells_per_map=100)


@pytest.fixture(scope="module")
def limited() -> Iterator[Client]:
    """A service with :func:`small_limits`, shared by the tests of them."""
    with serve(small_limits()) as c:
        yield c


def test_grid_over_the_cell_limit_is_413(limited: Client) -> None:
    response = limited.post("/maps", json={"occupancy": [[0.0] * 11] * 10})
    body = assert_problem(response, 413)
    assert "100" in body["detail"]
    assert limited.post("/maps", json={"occupancy": [[0.0] * 10] * 10}).status_code == 201


def test_body_over_the_byte_limit_is_413_by_content_length(limited: Client) -> None:
    response = limited.post("/maps", content=b"[" + b"0," * 1500 + b"0]")
    body = assert_problem(response, 413)
    assert "2000" in body["detail"]
    # Also for a route that reads no body at all.
    assert_problem(limited.request("GET", "/maps", content=b"x" * 3000), 413)


def test_chunked_body_over_the_byte_limit_is_413(limited: Client) -> None:
    async def chunks():
        for _ in range(10):
            yield b" " * 500

    headers = {"content-type": "application/json"}
    response = limited.post("/maps", content=chunks(), headers=headers)
    assert "content-length" not in response.request.headers
    assert_problem(response, 413)


def test_oversized_body_is_refused_before_it_is_read() -> None:
    """The app answers 413 from the Content-Length alone: it never receives the body."""
    app = create_app(small_limits())
    received: list[dict] = []
    sent: list[dict] = []

    async def receive() -> dict:
        received.append({})
        return {"type": "http.request", "body": b"{}", "more_body": True}

    async def send(message: dict) -> None:
        sent.append(message)

    scope = {
        "type": "http",
        "asgi": {"version": "3.0", "spec_version": "2.3"},
        "http_version": "1.1",
        "method": "POST",
        "scheme": "http",
        "path": "/maps",
        "raw_path": b"/maps",
        "root_path": "",
        "query_string": b"",
        "headers": [(b"content-type", b"application/json"), (b"content-length", b"10000000")],
        "client": ("127.0.0.1", 1),
        "server": ("127.0.0.1", 80),
        "state": {},
    }
    anyio.run(app, scope, receive, send)
    assert received == []
    assert sent[0]["type"] == "http.response.start"
    assert sent[0]["status"] == 413
    headers = dict(sent[0]["headers"])
    assert headers[b"content-type"].startswith(PROBLEM.encode())
    assert headers[b"connection"] == b"close"


# --------------------------------------------------------------------------- errors


def test_unknown_map_and_unknown_route_are_404_problems(client: Client) -> None:
    assert "no-such-map" in assert_problem(client.get("/maps/no-such-map"), 404)["detail"]
    assert_problem(client.get("/no/such/route"), 404)
    assert_problem(client.request("PUT", "/maps/demo"), 405)


def test_unexpected_failure_is_a_500_problem() -> None:
    def broken_planning() -> None:
        raise RuntimeError("the store is on fire")

    with serve(raise_app_exceptions=False) as c:
        c.app.dependency_overrides[get_planning] = broken_planning
        body = assert_problem(c.get("/maps"), 500)
        assert "fire" not in body["detail"]


# ------------------------------------------------------------------------ settings


def test_settings_come_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("QTREE_HOST", "0.0.0.0")
    monkeypatch.setenv("QTREE_PORT", "9001")
    monkeypatch.setenv("QTREE_MAX_CELLS_PER_MAP", "1000")
    monkeypatch.setenv("QTREE_MAX_BODY_BYTES", "5000")
    monkeypatch.setenv("QTREE_MAX_CONCURRENT_PLANS", "7")
    monkeypatch.setenv("QTREE_WORKERS", "3")
    monkeypatch.setenv("QTREE_LOG_LEVEL", "debug")
    settings = Settings()
    assert (settings.host, settings.port) == ("0.0.0.0", 9001)
    assert settings.max_cells_per_map == 1000
    assert settings.max_body_bytes == 5000
    assert settings.max_concurrent_plans == 7
    assert settings.workers == 3
    assert settings.log_level == "debug"
    monkeypatch.setenv("QTREE_MAX_CONCURRENT_PLANS", "none")
    with pytest.raises(ValidationError):
        Settings()


def test_cost_tables_are_made_once_per_parameter_set_and_shared(client: Client) -> None:
    planning = client.app.state.planning
    key = planning.store.get("demo").key
    before = {p.name for p in planning.files.folder(key).glob("costs-*")}
    for epsilon in (0.2, 0.4, 0.2):  # the warm-up made 0.3's
        body = {"start": [4, 4], "goal": [123, 123], "epsilon": epsilon}
        assert client.post("/maps/demo/plan", json=body).status_code == 200
    made = {p.name for p in planning.files.folder(key).glob("costs-*")} - before
    assert made == {"costs-2-0.2-0.001-1.0", "costs-2-0.4-0.001-1.0"}


# ----------------------------------------------------------------------------- logs


class _Records(logging.Handler):
    def __init__(self) -> None:
        super().__init__()
        self.lines: list[dict] = []

    def emit(self, record: logging.LogRecord) -> None:
        self.lines.append(json.loads(self.format(record)))


def test_access_log_is_one_json_object_per_request(client: Client) -> None:
    from app.logs import JsonFormatter

    handler = _Records()
    handler.setFormatter(JsonFormatter())
    logger = logging.getLogger("qtree.access")
    logger.addHandler(handler)
    try:
        client.get("/healthz")
        client.get("/maps/nope")
    finally:
        logger.removeHandler(handler)
    assert [(e["method"], e["path"], e["status"]) for e in handler.lines] == [
        ("GET", "/healthz", 200),
        ("GET", "/maps/nope", 404),
    ]
    for entry in handler.lines:
        assert entry["msg"] == "request"
        assert entry["duration_ms"] >= 0
        assert entry["level"] == "info"


# -------------------------------------------------------------------------- openapi


def test_openapi_documents_every_model_with_an_example(client: Client) -> None:
    schema = client.get("/openapi.json").json()
    components = schema["components"]["schemas"]
    expected = {
        "Health",
        "MapUpload",
        "MapInfo",
        "MapList",
        "PlanRequest",
        "StreamRequest",
        "Plan",
        "Block",
        "StreamRefinement",
        "StreamDone",
        "StreamSettled",
        "MapChanged",
        "Abstraction",
        "Leaf",
        "Problem",
        "FieldError",
        "MapFileUpload",
        "WorldPoint",
    }
    assert expected <= set(components)
    for name in expected - {"Health"}:
        assert components[name].get("examples"), f"{name} has no example"
    assert "HTTPValidationError" not in components
    paths = schema["paths"]
    assert {"/healthz", "/maps", "/maps/{map_id}", "/maps/{map_id}/plan"} <= set(paths)
    assert {"/maps/{map_id}/plan/stream", "/maps/{map_id}/abstraction"} <= set(paths)
    upload = paths["/maps"]["post"]["requestBody"]["content"]["application/json"]["schema"]
    assert upload == {"$ref": "#/components/schemas/MapUpload"}
    for method in ("get", "post"):
        operation = paths["/maps/{map_id}/plan/stream"][method]
        events = operation["responses"]["200"]["content"]["text/event-stream"]["itemSchema"]
        names = [e["properties"]["event"]["const"] for e in events["oneOf"]]
        assert names == ["refinement", "map", "settled", "done", "error"]
        assert "application/problem+json" in operation["responses"]["503"]["content"]
    for path_item in paths.values():
        for operation in path_item.values():
            for code, response in operation["responses"].items():
                if code.startswith(("4", "5")):
                    assert set(response["content"]) == {"application/problem+json"}
