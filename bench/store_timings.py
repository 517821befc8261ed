"""Maps across restarts and replicas: upload, first plan after a restart, re-preparation.

Run from the repository root::

    python bench/store_timings.py [--sides 512 2048 4096] [--backends directory redis memory]

For each backend and map side, with a synthetic ``--side`` x ``--side`` grid
(``maps.synthetic_grid``) sent as ``.npy``:

1. A fresh service (``tests/live.py``, the tests' one way to start one; the
   cell and body limits raised for the map) starts on the backend: the
   directory store in its data directory, ``memory://``, or a real
   redis-server (``tests/redis_server.py``). Printed: the upload (stored and
   prepared: ``POST /maps`` answers once the map is ready to plan on), and
   the first stream's first refinement and optimum.
2. The service is stopped (SIGTERM) and started again on the same data
   directory and store: the time until ``/readyz``, then the first stream's
   first refinement on the map (its prepared files are read back, not
   recomputed). The memory store has nothing to restart with.
3. A second replica with an empty data directory on the same store (the
   directory store: a copy of the first one's ``maps/``; Redis: the same
   server) plans on the map: its first refinement includes preparing the map
   from the stored grid.

Times are wall clock from the request sent, one run each.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import json
import shutil
import sys
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

import httpx
import numpy as np
from httpx_sse import connect_sse
from maps import Report, describe_machine, random_pairs, synthetic_grid

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from live import live_server  # noqa: E402  (the tests' one way to start a service)
from redis_server import redis_server  # noqa: E402

RESULTS = Path(__file__).resolve().parent / "results"
BACKENDS = ("directory", "redis", "memory")


@contextlib.contextmanager
def store_url(backend: str) -> Iterator[str | None]:
    """The QTREE_STORE_URL of a backend (None: the directory store, the default)."""
    if backend == "redis":
        with redis_server() as url:
            yield url
    else:
        yield {"directory": None, "memory": "memory://"}[backend]


def stream_times(url: str, map_id: str, pair: tuple) -> tuple[float, float]:
    """(first refinement, optimum) of one stream, in seconds from the request."""
    (sr, sc), (gr, gc) = pair
    params = {"start": f"{sr},{sc}", "goal": f"{gr},{gc}"}
    first = None
    began = time.perf_counter()
    with (
        httpx.Client(base_url=url, timeout=600) as client,
        connect_sse(client, "GET", f"/maps/{map_id}/plan/stream", params=params) as source,
    ):
        if source.response.status_code != 200:
            raise RuntimeError(f"stream: {source.response.status_code} {source.response.read()}")
        for sse in source.iter_sse():
            if sse.event == "refinement":
                first = first or time.perf_counter() - began
                if json.loads(sse.data)["optimal"]:
                    return first, time.perf_counter() - began
            else:
                raise RuntimeError(f"stream ended with {sse.event}: {sse.data}")
    raise RuntimeError("stream ended without its optimum")


def run(backend: str, side: int, say: Report) -> None:
    cells = side * side
    occ = synthetic_grid(side, seed=0)
    buffer = io.BytesIO()
    np.save(buffer, occ)
    (pair,) = random_pairs(occ, 1, seed=1, min_l1=side)
    limits = {
        "QTREE_MAX_CELLS_PER_MAP": str(cells),
        "QTREE_MAX_BODY_BYTES": str(cells * 8 + 1024 * 1024),
        "QTREE_MAX_STORE_BYTES": str(4 * cells * 8),
        "QTREE_LOG_LEVEL": "warning",
    }
    label = f"{backend:<9} {side:>5}^2"
    with contextlib.ExitStack() as stack:
        url = stack.enter_context(store_url(backend))
        settings = {**limits, **({} if url is None else {"QTREE_STORE_URL": url})}
        data = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="qtree-a-")))
        with live_server(QTREE_DATA_DIR=str(data), **settings) as server:
            began = time.perf_counter()
            response = httpx.post(
                f"{server.url}/maps", files={"file": ("map.npy", buffer.getvalue())}, timeout=600
            )
            upload_s = time.perf_counter() - began
            if response.status_code != 201:
                raise RuntimeError(f"upload: {response.status_code} {response.text}")
            map_id = response.json()["id"]
            first_s, optimal_s = stream_times(server.url, map_id, pair)
        say(
            f"{label}  upload {upload_s:6.2f} s   first {first_s * 1000:7.1f} ms   "
            f"optimum {optimal_s * 1000:7.1f} ms"
        )
        if backend == "memory":
            say(f"{label}  restart: the memory store keeps nothing")
            return
        began = time.monotonic()
        with live_server(QTREE_DATA_DIR=str(data), **settings) as server:
            ready_s = time.monotonic() - began
            first_s, _ = stream_times(server.url, map_id, pair)
        say(f"{label}  restart: ready {ready_s:6.2f} s, first refinement {first_s * 1000:7.1f} ms")
        other = Path(stack.enter_context(tempfile.TemporaryDirectory(prefix="qtree-b-")))
        if url is None:
            shutil.copytree(data / "maps", other / "maps")
        with live_server(QTREE_DATA_DIR=str(other), **settings) as server:
            first_s, _ = stream_times(server.url, map_id, pair)
        say(f"{label}  another replica (prepares the map): first refinement {first_s:6.2f} s")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--sides", type=int, nargs="+", default=[512, 2048, 4096])
    parser.add_argument("--backends", nargs="+", choices=BACKENDS, default=list(BACKENDS))
    args = parser.parse_args()
    say = Report()
    for line in describe_machine():
        say(line)
    for backend in args.backends:
        for side in args.sides:
            run(backend, side, say)
    RESULTS.mkdir(exist_ok=True)
    say.save(RESULTS / "store_timings.txt")
    print(f"wrote {RESULTS / 'store_timings.txt'}")


if __name__ == "__main__":
    main()
