"""A real service process from its first moment: liveness at once, readiness when warm, JSON logs.

The server is started with a numba cache that lacks the abstract path search's kernel
(the rest copied from the suite's, which spares a minute of compiling them all again:
``test_container_commands`` compiles every kernel from nothing), so a kernel compiles
while it runs: ``/healthz`` must answer meanwhile, ``/readyz`` must say what it waits
for, and once ready the first stream and the first patch must compile nothing (no
kernel is added to the cache: counted, not timed). Every line the process writes to
stderr (the service's, uvicorn's, warnings) must be one JSON object.
"""

from __future__ import annotations

import json
import shutil
import signal
import socket
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
import pytest
from conftest import numba_cache
from live import Server, live_server
from numba.core.caching import _CacheLocator
from test_service_workers import upload_npy

import planner_core.search

pytestmark = pytest.mark.slow

COLD_READY_TIMEOUT_S = 300


def compiled_kernels(cache: Path) -> set[str]:
    """The numba cache's compiled kernels (every kernel is ``cache=True``): one file each."""
    return {path.name for path in cache.rglob("*.nbc")}


def cache_without_the_abstract_path_search(cache: Path) -> None:
    """Fill ``cache`` (a ``NUMBA_CACHE_DIR``) with the suite's kernels but the abstract
    path search's (:mod:`planner_core.search`, which every stream runs)."""
    source = Path(planner_core.search.__file__)
    # Under NUMBA_CACHE_DIR numba keeps a source folder's kernels in a subfolder of its own.
    subfolder = _CacheLocator.get_suitable_cache_subpath(str(source))
    suite = numba_cache()
    origin = suite / subfolder if (suite / subfolder).is_dir() else suite
    kept = cache / subfolder
    kept.mkdir()
    for path in origin.glob("*.nb[ic]"):
        if not path.name.startswith(f"{source.stem}."):
            shutil.copy2(path, kept / path.name)
    assert any(kept.iterdir()), f"the suite's numba cache ({origin}) is empty"


@pytest.fixture(scope="module")
def cold(tmp_path_factory: pytest.TempPathFactory) -> Iterator[dict]:
    """A service started on a cache lacking some kernels, observed from its first moment."""
    cache = tmp_path_factory.mktemp("numba-cache")
    cache_without_the_abstract_path_search(cache)
    with live_server(ready=False, NUMBA_CACHE_DIR=str(cache), QTREE_WORKERS="2") as server:
        alive_s = server.wait_status("/healthz", 200)
        while_compiling = httpx.get(f"{server.url}/readyz", timeout=5)
        health_while_compiling = httpx.get(f"{server.url}/healthz", timeout=5)
        ready_s = server.wait_status("/readyz", 200, timeout=COLD_READY_TIMEOUT_S)
        yield {
            "server": server,
            "cache": Path(cache),
            "alive_s": alive_s,
            "ready_s": ready_s,
            "readyz_while_compiling": while_compiling,
            "healthz_while_compiling": health_while_compiling,
        }


def test_healthz_answers_while_the_kernels_compile(cold: dict) -> None:
    alive, ready = cold["alive_s"], cold["ready_s"]
    print(f"cold start: /healthz 200 after {alive:.2f} s, ready after {ready:.1f} s")
    assert cold["healthz_while_compiling"].status_code == 200
    assert cold["healthz_while_compiling"].json() == {"status": "ok"}
    readyz = cold["readyz_while_compiling"]
    assert readyz.status_code == 503, readyz.text
    assert readyz.headers["content-type"].startswith("application/problem+json")
    problem = readyz.json()
    assert problem["status"] == 503
    assert problem["detail"].startswith("not ready: waiting for ")
    assert "kernels" in problem["detail"]
    assert readyz.headers["retry-after"] == "1"
    assert cold["alive_s"] < cold["ready_s"]


def test_ready_answers_ready_and_the_log_says_so(cold: dict) -> None:
    server: Server = cold["server"]
    response = httpx.get(f"{server.url}/readyz", timeout=5)
    assert response.status_code == 200
    assert response.json() == {"status": "ready"}
    compiling = server.wait_log(lambda e: e.get("msg") == "compiling planner kernels")
    ready = server.wait_log(lambda e: str(e.get("msg", "")).startswith("ready in "))
    assert ready["msg"] == f"ready in {ready['ready_s']:.1f} s"
    assert server.logs.index(compiling) < server.logs.index(ready)


def test_one_planner_process_compiles_and_the_other_loads_what_it_compiled(cold: dict) -> None:
    server: Server = cold["server"]
    ready = [e for e in server.logs if e.get("msg") == "planner worker ready"]
    compiled = sorted(e["compiled"] for e in ready)
    assert len(compiled) == 2 and compiled[0] == 0 < compiled[1], compiled


def test_first_stream_after_ready_is_warm(cold: dict) -> None:
    server: Server = cold["server"]
    warm = compiled_kernels(cold["cache"])
    assert warm, "the warm-up compiled nothing into the cache"
    params = {"start": "4,4", "goal": "123,123"}
    with httpx.stream(
        "GET", f"{server.url}/maps/demo/plan/stream", params=params, timeout=60
    ) as response:
        assert response.status_code == 200
        events = []
        for line in response.iter_lines():
            if line.startswith("data:"):
                events.append(json.loads(line[len("data:") :]))
    print(f"first refinement after ready: elapsed_ms {events[0]['elapsed_ms']}")
    assert events[0]["seq"] == 1
    assert events[-1]["reason"] == "optimal"
    # The whole stream, to the optimum, ran on what the warm-up had compiled.
    assert compiled_kernels(cold["cache"]) == warm


def test_first_patch_after_ready_and_its_stream_are_warm(cold: dict) -> None:
    """A patch made in place, and a stream on the patched version, on the warm-up's kernels."""
    server: Server = cold["server"]
    warm = compiled_kernels(cold["cache"])
    occupancy = np.zeros((96, 80))
    occupancy[30:60, 20] = 1.0
    with httpx.Client(base_url=server.url, timeout=60) as client:
        map_id = upload_npy(client, occupancy)
        for top, value in ((40, 1.0), (30, 0.0)):  # a wall, then a door: both kinds of patch
            patched = client.patch(
                f"/maps/{map_id}", json={"top": top, "left": 10, "values": [[value] * 12]}
            )
            assert patched.status_code == 200, patched.text
        events = []
        query = {"start": "2,2", "goal": "90,70"}
        with client.stream("GET", f"/maps/{map_id}/plan/stream", params=query) as response:
            assert response.status_code == 200
            for line in response.iter_lines():
                if line.startswith("data:"):
                    events.append(json.loads(line[len("data:") :]))
    assert events[0]["map_version"] == 3
    assert events[-1]["reason"] == "optimal"
    assert compiled_kernels(cold["cache"]) == warm


def test_every_stderr_line_is_json_uvicorn_included(cold: dict) -> None:
    server: Server = cold["server"]
    host, port = server.url.removeprefix("http://").split(":")
    # A malformed request: uvicorn itself logs a warning about it.
    with socket.create_connection((host, int(port)), timeout=5) as sock:
        sock.sendall(b"NOT HTTP AT ALL\r\n\r\n")
        sock.recv(1024)
    server.wait_log(lambda e: e.get("logger") == "uvicorn.error" and "Invalid HTTP" in e["msg"])
    server.process.send_signal(signal.SIGTERM)
    server.process.wait(timeout=30)
    server.wait_log(lambda e: e.get("msg") == "Application shutdown complete.")
    assert not server.not_json, f"plain-text lines on stderr: {server.not_json[:5]}"
    loggers = {entry["logger"] for entry in server.logs}
    assert {"uvicorn.error", "qtree.start", "qtree.access"} <= loggers
    messages = [entry["msg"] for entry in server.logs]
    assert any(m.startswith("Started server process") for m in messages)
    for entry in server.logs:
        assert {"ts", "level", "logger", "msg"} <= entry.keys()
