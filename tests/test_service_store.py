"""Maps that outlive a process, and replicas that share one store: real services, real Redis.

Two service processes on one redis-server agree on every map; a service on
the directory store restarted gets every map back bit for bit; one killed
with SIGKILL in the middle of an upload leaves the store intact. The
deployment file is checked for its structure (no container engine runs here).
"""

from __future__ import annotations

import contextlib
import io
import json
import os
import signal
import threading
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
import yaml
from fields import ANYTIME_EPSILON, smooth_field
from httpx_sse import connect_sse
from live import Server, live_server
from redis_server import redis_process, redis_server
from reference import reference_cell_costs, reference_finest_cost
from voxel_maps import gapped, movingai3d, voxel_optimum

pytestmark = pytest.mark.slow  # processes of their own: see pyproject's marker

REPO = Path(__file__).resolve().parents[1]
CLIENT_TIMEOUT = httpx.Timeout(120.0)
QUERY = {"start": "0,0", "goal": "255,255"}


def npy(occupancy: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, occupancy)
    return buffer.getvalue()


def field(side: int, seed: int) -> np.ndarray:
    grid = np.random.default_rng(seed).uniform(0.0, 0.45, size=(side, side))
    return np.round(grid, 3)


def upload(client: httpx.Client, occupancy: np.ndarray, name: str) -> dict:
    response = client.post("/maps", files={"file": (name, npy(occupancy))})
    assert response.status_code == 201, response.text
    return response.json()


def events(client: httpx.Client, path: str, **kwargs) -> list[tuple[str, str, dict]]:
    with connect_sse(client, "GET", path, **kwargs) as source:
        return [(e.event, e.id, json.loads(e.data)) for e in source.iter_sse()]


# ------------------------------------------------------------------------- replicas


@pytest.fixture(scope="module")
def replicas() -> Iterator[tuple[Server, Server]]:
    with (
        redis_server() as url,
        live_server(QTREE_STORE_URL=url, QTREE_WORKERS="1") as a,
        live_server(QTREE_STORE_URL=url, QTREE_WORKERS="1") as b,
    ):
        yield a, b


@contextlib.contextmanager
def clients(replicas: tuple[Server, Server]) -> Iterator[tuple[httpx.Client, httpx.Client]]:
    """A client of each replica."""
    a, b = replicas
    with (
        httpx.Client(base_url=a.url, timeout=CLIENT_TIMEOUT) as via_a,
        httpx.Client(base_url=b.url, timeout=CLIENT_TIMEOUT) as via_b,
    ):
        yield via_a, via_b


def test_a_map_uploaded_through_one_replica_is_planned_through_the_other(
    replicas: tuple[Server, Server],
) -> None:
    occupancy = field(256, 1)
    with clients(replicas) as (via_a, via_b):
        info = upload(via_a, occupancy, "shared.npy")
        map_id = info["id"]
        assert info["prepared"] is True
        assert map_id in [m["id"] for m in via_b.get("/maps").json()["maps"]]
        on_b = via_b.get(f"/maps/{map_id}").json()
        assert on_b == {**info, "prepared": False}  # b has not prepared it yet
        grid = np.load(io.BytesIO(via_b.get(f"/maps/{map_id}/grid.npy").content))
        np.testing.assert_array_equal(grid, occupancy.astype(np.float32))
        body = {"start": [0, 0], "goal": [255, 255]}
        plan_a = via_a.post(f"/maps/{map_id}/plan", json=body).json()
        plan_b = via_b.post(f"/maps/{map_id}/plan", json=body).json()
        assert plan_a == plan_b and plan_b["optimal"]
        assert via_b.get(f"/maps/{map_id}").json()["prepared"] is True
        streamed = events(via_b, f"/maps/{map_id}/plan/stream", params=QUERY)
        assert streamed[-1][2]["reason"] == "optimal"
        assert streamed[-2][2]["cost"] == plan_a["cost"]


def test_a_voxel_map_uploaded_through_one_replica_streams_and_resumes_through_the_other(
    replicas: tuple[Server, Server],
) -> None:
    """The other replica prepares the voxel map from the shared store on first use, and a
    stream begun on one resumes on the other with the refinements after the last event."""
    blocked = gapped()
    blocked[0, 63, 31] = True  # not the warm-up's map, which every replica has prepared
    with clients(replicas) as (via_a, via_b):
        created = via_a.post("/maps", files={"file": ("gapped.3dmap", movingai3d(blocked))})
        assert created.status_code == 201, created.text
        info = created.json()
        assert via_b.get(f"/maps/{info['id']}").json() == {**info, "prepared": False}
        path, query = f"/maps/{info['id']}/plan/stream", {"start": "0,0,0", "goal": "63,0,0"}
        on_a = events(via_a, path, params=query)
        last_id = on_a[2][1]
        resumed = events(via_b, path, params=query, headers={"Last-Event-ID": last_id})

        def refinements(streamed: list) -> list:
            return [
                (event_id, {k: v for k, v in data.items() if k != "elapsed_ms"})
                for event, event_id, data in streamed
                if event == "refinement"
            ]

        assert refinements(resumed) == refinements(on_a)[3:]
        assert resumed[-1][2]["reason"] == on_a[-1][2]["reason"] == "optimal"
        assert on_a[-2][2]["cost"] == pytest.approx(
            voxel_optimum(blocked, (0, 0, 0), (63, 0, 0)), rel=1e-9
        )


WALL = {"top": 0, "left": 128, "values": [[1.0]] * 200}
"""A patch for the 256^2 fields: a wall down column 128 with a gap below it."""


def walled_optimum(occupancy: np.ndarray) -> float:
    """The reference optimum of QUERY's pair once WALL is patched in."""
    grid = occupancy.copy()
    grid[:200, 128] = 1.0
    c, _ = reference_cell_costs(grid, 0.5, 0.001, 1.0)
    return reference_finest_cost(c, (0, 0), (255, 255))


def test_a_patch_through_one_replica_is_planned_on_through_the_other(
    replicas: tuple[Server, Server],
) -> None:
    occupancy = field(256, 2)
    with clients(replicas) as (via_a, via_b):
        map_id = upload(via_a, occupancy, "patched.npy")["id"]
        body = {"start": [0, 0], "goal": [255, 255]}
        assert via_b.post(f"/maps/{map_id}/plan", json=body).json()["map_version"] == 1
        patched = via_a.patch(f"/maps/{map_id}", json=WALL, headers={"If-Match": '"1"'})
        assert patched.status_code == 200, patched.text
        assert via_b.get(f"/maps/{map_id}").headers["etag"] == '"2"'
        # Both replicas patching the version they saw: one wins, the other gets 412.
        racing = via_b.patch(f"/maps/{map_id}", json=WALL, headers={"If-Match": '"1"'})
        assert racing.status_code == 412
        plan_a = via_a.post(f"/maps/{map_id}/plan", json=body).json()
        plan_b = via_b.post(f"/maps/{map_id}/plan", json=body).json()
        assert plan_a == plan_b and plan_b["map_version"] == 2
        assert plan_b["cost"] == pytest.approx(walled_optimum(occupancy))


def test_replicas_patching_one_map_at_once_both_land_in_some_order(
    replicas: tuple[Server, Server],
) -> None:
    """Patches through both replicas at once, overlapping: each gets its own version, and
    the grid is the patches applied in version order (no lost update)."""
    occupancy = field(64, 4)
    with clients(replicas) as (via_a, via_b):
        map_id = upload(via_a, occupancy, "raced.npy")["id"]
        rng = np.random.default_rng(5)
        bodies = {
            via: [
                {"top": 8 * k, "left": 8 * k, "values": rng.uniform(0, 1, (20, 20)).tolist()}
                for k in range(4)
            ]
            for via in (via_a, via_b)
        }
        answers: dict[int, dict] = {}

        def send(via: httpx.Client) -> None:
            for body in bodies[via]:
                response = via.patch(f"/maps/{map_id}", json=body)
                assert response.status_code == 200, response.text
                answers[response.json()["version"]] = body

        threads = [threading.Thread(target=send, args=(via,)) for via in (via_a, via_b)]
        for thread in threads:
            thread.start()
        for thread in threads:
            thread.join()
        assert sorted(answers) == list(range(2, 10))
        want = occupancy.copy()
        for version in sorted(answers):
            body = answers[version]
            want[body["top"] : body["top"] + 20, body["left"] : body["left"] + 20] = body["values"]
        for via in (via_a, via_b):
            stored = np.load(io.BytesIO(via.get(f"/maps/{map_id}/grid.npy").content))
            np.testing.assert_array_equal(stored, want.astype(np.float32))
            assert via.get(f"/maps/{map_id}").json()["version"] == 9


def test_a_follow_stream_on_one_replica_re_plans_on_a_patch_through_the_other(
    replicas: tuple[Server, Server],
) -> None:
    occupancy = field(256, 3)
    with clients(replicas) as (via_a, via_b):
        map_id = upload(via_a, occupancy, "followed.npy")["id"]
        query = {**QUERY, "follow": "true"}
        with connect_sse(via_b, "GET", f"/maps/{map_id}/plan/stream", params=query) as source:
            stream = source.iter_sse()
            kinds = []
            for sse in stream:
                kinds.append(sse.event)
                if sse.event == "settled":
                    break
            assert via_a.patch(f"/maps/{map_id}", json=WALL).status_code == 200
            heard = []
            for sse in stream:  # the version reaches B through Redis
                heard.append((sse.event, json.loads(sse.data)))
                if sse.event == "settled":
                    break
        assert kinds[-1] == "settled" and set(kinds[:-1]) == {"refinement"}
        (kind, changed), *run, (_, settled) = heard
        assert (kind, changed["version"], changed["previous_version"]) == ("map", 2, 1)
        assert changed["region"] == {"top": 0, "left": 128, "height": 200, "width": 1}
        assert {data["map_version"] for _, data in run} == {2} and settled["map_version"] == 2
        assert run[-1][1]["optimal"]
        assert run[-1][1]["cost"] == pytest.approx(walled_optimum(occupancy))


def test_a_follow_stream_on_one_replica_ends_when_the_other_deletes_its_map(
    replicas: tuple[Server, Server],
) -> None:
    with clients(replicas) as (via_a, via_b):
        map_id = upload(via_a, field(64, 6), "deleted.npy")["id"]
        query = {"start": "0,0", "goal": "63,63", "follow": "true"}
        with connect_sse(via_b, "GET", f"/maps/{map_id}/plan/stream", params=query) as source:
            stream = source.iter_sse()
            for sse in stream:
                if sse.event == "settled":
                    break
            assert via_a.delete(f"/maps/{map_id}").status_code == 204
            rest = [(sse.event, json.loads(sse.data)) for sse in stream]
        assert [kind for kind, _ in rest] == ["error"]
        assert rest[0][1]["status"] == 404 and rest[0][1]["detail"] == f"no map with id {map_id!r}"
        assert via_b.get(f"/maps/{map_id}").status_code == 404


def test_a_stream_resumes_on_the_other_replica_without_gaps(
    replicas: tuple[Server, Server],
) -> None:
    with clients(replicas) as (via_a, via_b):
        map_id = upload(via_a, smooth_field(512, 7), "resume.npy")["id"]
        query = {"start": "0,0", "goal": "511,511", "epsilon": ANYTIME_EPSILON}
        whole = events(via_a, f"/maps/{map_id}/plan/stream", params=query)
        refinements = [e for e in whole if e[0] == "refinement"]
        assert len(refinements) >= 3
        first_two = refinements[:2]
        resumed = events(
            via_b,
            f"/maps/{map_id}/plan/stream",
            params=query,
            headers={"Last-Event-ID": first_two[-1][1]},
        )
        rest = [e for e in resumed if e[0] == "refinement"]
        assert [e[1] for e in first_two + rest] == [e[1] for e in refinements]
        costs = [e[2]["cost"] for e in first_two + rest]
        assert costs == [e[2]["cost"] for e in refinements]  # one deterministic planner
        assert resumed[-1][2]["reason"] == "optimal"


def test_after_a_delete_through_one_replica_no_replica_plans_on_the_map(
    replicas: tuple[Server, Server],
) -> None:
    with clients(replicas) as (via_a, via_b):
        map_id = upload(via_b, field(64, 3), "doomed.npy")["id"]
        body = {"start": [0, 0], "goal": [63, 63]}
        assert via_a.post(f"/maps/{map_id}/plan", json=body).status_code == 200  # a prepared it
        assert via_b.delete(f"/maps/{map_id}").status_code == 204
        for client in (via_a, via_b):
            assert client.get(f"/maps/{map_id}").status_code == 404
            assert client.post(f"/maps/{map_id}/plan", json=body).status_code == 404
            params = {"start": "0,0", "goal": "63,63"}
            assert client.get(f"/maps/{map_id}/plan/stream", params=params).status_code == 404
            assert map_id not in [m["id"] for m in client.get("/maps").json()["maps"]]
        assert via_a.delete(f"/maps/{map_id}").status_code == 404


# -------------------------------------------------------------------------- restart


def test_a_restarted_service_has_every_map_back_bit_for_bit(tmp_path: Path) -> None:
    data = str(tmp_path)
    grids = [field(96, seed) for seed in (4, 5)]
    body = {"start": [0, 0], "goal": [95, 95]}
    with (
        live_server(QTREE_DATA_DIR=data, QTREE_WORKERS="1") as first,
        httpx.Client(base_url=first.url, timeout=CLIENT_TIMEOUT) as client,
    ):
        infos = [upload(client, g, f"{i}.npy") for i, g in enumerate(grids)]
        listing = client.get("/maps").json()
        plan = client.post(f"/maps/{infos[0]['id']}/plan", json=body).json()
    with (
        live_server(QTREE_DATA_DIR=data, QTREE_WORKERS="1") as second,
        httpx.Client(base_url=second.url, timeout=CLIENT_TIMEOUT) as client,
    ):
        assert client.get("/maps").json() == listing  # prepared files kept on disk too
        for info, occupancy in zip(infos, grids, strict=True):
            assert client.get(f"/maps/{info['id']}").json() == info
            stored = np.load(io.BytesIO(client.get(f"/maps/{info['id']}/grid.npy").content))
            np.testing.assert_array_equal(stored, occupancy.astype(np.float32))
        assert client.post(f"/maps/{infos[0]['id']}/plan", json=body).json() == plan
    stored = np.load(tmp_path / "maps" / infos[1]["id"] / "grid.npy")
    assert stored.dtype == np.float64
    np.testing.assert_array_equal(stored, grids[1])  # float64, exactly as parsed


def post_quietly(url: str, data: bytes) -> None:
    """Upload a file; the server may be killed meanwhile (that is the point)."""
    with contextlib.suppress(httpx.TransportError):
        httpx.post(url, files={"file": ("big.npy", data)}, timeout=120)


def test_a_kill_during_an_upload_leaves_the_store_intact(tmp_path: Path) -> None:
    data = str(tmp_path)
    maps = tmp_path / "maps"
    big = npy(np.zeros((2048, 2048)))  # free space prepares at once; its write is what is caught
    with live_server(QTREE_DATA_DIR=data, QTREE_WORKERS="1", QTREE_LOG_LEVEL="warning") as server:
        with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as client:
            kept = upload(client, field(64, 7), "kept.npy")
        # Upload big maps until one is caught half written, then kill the service there.
        caught = False
        for _ in range(10):
            before = {p.name for p in maps.iterdir()}
            sent = threading.Thread(target=post_quietly, args=(f"{server.url}/maps", big))
            sent.start()
            while sent.is_alive() and not caught:
                caught = any(p.name.endswith(".tmp") for p in maps.iterdir())
                time.sleep(0.0005)  # a busy loop would hold the GIL the upload's thread needs
            if caught:
                os.kill(server.process.pid, signal.SIGKILL)
                sent.join()
                break
            sent.join()
            for name in {p.name for p in maps.iterdir()} - before:  # it finished: undo it
                with httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as client:
                    assert client.delete(f"/maps/{name}").status_code == 204
        assert caught, "no upload was caught half written in ten tries"
        server.process.wait(timeout=30)
    with (
        live_server(QTREE_DATA_DIR=data, QTREE_WORKERS="1") as restarted,
        httpx.Client(base_url=restarted.url, timeout=CLIENT_TIMEOUT) as client,
    ):
        ids = sorted(m["id"] for m in client.get("/maps").json()["maps"])
        assert ids == sorted(["demo", kept["id"]])
        assert client.get(f"/maps/{kept['id']}").json() == kept  # the patch did not land
    assert not any(p.name.startswith(".") for p in maps.iterdir())  # leftovers cleared


# ------------------------------------------------------------------------ store outage


def test_while_redis_is_down_map_requests_are_503_and_the_service_recovers() -> None:
    """Redis killed under a running service, then started again: 503 with Retry-After and
    the store named meanwhile (never a 500 or a dropped connection), /healthz 200
    throughout, /readyz 503 until Redis answers, then every map back without a restart."""
    with (
        redis_process() as store,
        live_server(QTREE_STORE_URL=store.url) as server,
        httpx.Client(base_url=server.url, timeout=CLIENT_TIMEOUT) as client,
    ):
        kept = upload(client, field(64, 7), "kept.npy")
        plan = {"start": "4,4", "goal": "60,60"}
        body = {"start": [4, 4], "goal": [60, 60]}
        store.kill()
        server.wait_log(lambda e: "is unreachable" in str(e.get("msg")))
        assert client.get("/healthz").json() == {"status": "ok"}
        ready = client.get("/readyz")
        assert ready.status_code == 503
        waiting = f"not ready: waiting for the map store ({store.url}) to answer"
        assert ready.json()["detail"] == waiting
        requests = [
            ("GET", "/maps", {}),
            ("GET", f"/maps/{kept['id']}", {}),
            ("POST", "/maps", {"json": {"occupancy": [[0.0, 0.5], [0.2, 0.1]]}}),
            ("POST", f"/maps/{kept['id']}/plan", {"json": body}),
            ("GET", f"/maps/{kept['id']}/plan/stream", {"params": plan}),
            ("PATCH", f"/maps/{kept['id']}", {"json": {"top": 0, "left": 0, "values": [[1.0]]}}),
            ("DELETE", f"/maps/{kept['id']}", {}),
        ]
        for method, path, kwargs in requests:
            response = client.request(method, path, **kwargs)
            assert response.status_code == 503, (method, path, response.text)
            assert response.headers["retry-after"] == "1"
            assert response.headers["content-type"].startswith("application/problem+json")
            unreachable = f"the map store ({store.url}) is unreachable: "
            assert response.json()["detail"].startswith(unreachable)
        store.start()
        server.wait_status("/readyz", 200)
        assert client.get(f"/maps/{kept['id']}").json() == kept
        assert [m["id"] for m in client.get("/maps").json()["maps"]] == ["demo", kept["id"]]
        assert client.post(f"/maps/{kept['id']}/plan", json=body).status_code == 200


# ----------------------------------------------------------------------- deployment


def test_compose_runs_two_replicas_over_one_redis() -> None:
    compose = yaml.safe_load((REPO / "compose.yaml").read_text())
    services = compose["services"]
    replicas = {name: s for name, s in services.items() if name != "redis"}
    assert len(replicas) == 2
    assert services["redis"]["image"].startswith("redis:")
    assert services["redis"]["healthcheck"]["test"] == ["CMD", "redis-cli", "ping"]
    assert "redis-data" in compose["volumes"]
    published = set()
    for service in replicas.values():
        assert service["build"] == "."
        assert service["environment"]["QTREE_STORE_URL"] == "redis://redis:6379/0"
        assert service["depends_on"]["redis"]["condition"] == "service_healthy"
        host, container = service["ports"][0].split(":")
        assert container == "8000"
        published.add(host)
        probe = " ".join(service["healthcheck"]["test"])
        assert "/readyz" in probe and ":8000/" in probe
    assert len(published) == 2
    dockerfile = (REPO / "Dockerfile").read_text()
    assert "EXPOSE 8000" in dockerfile and "VOLUME /data" in dockerfile
