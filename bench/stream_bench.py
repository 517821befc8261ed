"""The anytime planner through the service, timed from the client, against plain A*.

Run from the repository root::

    python bench/stream_bench.py [--pairs 11] [--maps NAME ...] [--save FILE]

Issue 20's item 5: a stream's first feasible refinement and its end, measured
where a user measures them, show the ratios of ``bench/anytime_bench.py``; and
``tree_changes=true`` (the viewer's streams) costs at most 1.2 x the same
stream without it, no event over 1 MB.

It starts the service (``python -m app.cli serve``, one planner process, a
memory store) on a free loopback port, uploads each map as ``.npy`` and runs
one stream on it untimed (the map is prepared then, as at upload). Then per
long pair (L1 >= half the longer side, ``maps.random_pairs``), one after the
other:

* A*: ``pyastar2d`` in this process, best of 3 (as ``anytime_bench``);
* first / whole: ``GET /maps/{id}/plan/stream`` with ``httpx`` and
  ``httpx-sse``, from just before the request is sent to the first feasible
  refinement received / to ``event: done``, best of 3 streams;
* with tree changes: the same stream with ``tree_changes=true``, best of 3, and
  the largest event's bytes (the ``data:`` line) over the three.

Printed per map: A*'s median, the median and worst of first/A* and whole/A*,
the median of whole (tree changes) / whole, and the largest event.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import sys
import tempfile
import time
from pathlib import Path

import httpx
import numpy as np
from anytime_bench import astar_time, cluttered, movingai
from httpx_sse import connect_sse
from maps import Report, describe_machine, random_pairs
from service_load import HOST, free_port, start_server, stop_server

from planner_core import CostParameters, cell_costs, make_grid

MAPS = {
    "brc202d x1": lambda: movingai("brc202d", 1),
    "brc202d x4": lambda: movingai("brc202d", 4),
    "maze512-1-0 x1": lambda: movingai("maze512-1-0", 1),
    "maze512-1-0 x4": lambda: movingai("maze512-1-0", 4),
    "random512-10-0 x1": lambda: movingai("random512-10-0", 1),
    "random512-10-0 x4": lambda: movingai("random512-10-0", 4),
    "smooth 2048": lambda: cluttered("smooth", 2048),
    "obstacles 2048": lambda: cluttered("obstacles", 2048),
}
RUNS = 3
EVENT_LIMIT = 1 << 20


def wait_ready(client: httpx.Client, proc) -> None:
    began = time.monotonic()
    while time.monotonic() - began < 120:
        if proc.poll() is not None:
            raise RuntimeError(f"the server exited with code {proc.returncode}")
        with contextlib.suppress(httpx.TransportError):
            if client.get("/readyz").status_code == 200:
                return
        time.sleep(0.1)
    raise RuntimeError("the server was not ready within 120 s")


def stream_once(client: httpx.Client, map_id: str, pair, tree_changes: bool):
    """One stream: seconds to the first feasible refinement and to done, the largest event."""
    (sr, sc), (gr, gc) = pair
    params = {"start": f"{sr},{sc}", "goal": f"{gr},{gc}"}
    if tree_changes:
        params["tree_changes"] = "true"
    first = None
    largest = 0
    began = time.perf_counter()
    with connect_sse(client, "GET", f"/maps/{map_id}/plan/stream", params=params) as source:
        for event in source.iter_sse():
            largest = max(largest, len(event.data.encode()))
            if event.event == "refinement":
                if first is None and '"feasible":true' in event.data:
                    first = time.perf_counter() - began
            elif event.event == "done":
                if '"reason":"optimal"' not in event.data:
                    raise RuntimeError(f"stream ended with {event.data}")
                return first, time.perf_counter() - began, largest
            else:
                raise RuntimeError(f"stream sent {event.event}: {event.data}")
    raise RuntimeError("stream ended without done")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=11)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--maps", nargs="*", help="only maps whose name contains one of these")
    parser.add_argument("--save", help="also write the report to this file")
    args = parser.parse_args(argv)
    report = Report()
    for line in describe_machine():
        report(line)
    params = CostParameters()
    port = free_port()
    with tempfile.TemporaryDirectory() as data_dir, tempfile.TemporaryFile("w+") as log:
        proc = start_server(port, 4, 1, "memory://", Path(data_dir), log)
        try:
            with httpx.Client(base_url=f"http://{HOST}:{port}", timeout=600) as client:
                wait_ready(client, proc)
                report("service: 1 planner process, memory store; times from the client")
                report()
                header = (
                    f"{'map':<20} {'A* ms':>8} {'first/A* med':>12} {'worst':>7} "
                    f"{'whole/A* med':>12} {'worst':>7} {'tree changes x':>14} "
                    f"{'largest event':>13}"
                )
                report(header)
                report("-" * len(header))
                for name, load in MAPS.items():
                    if args.maps and not any(m in name for m in args.maps):
                        continue
                    occ = load()
                    buffer = io.BytesIO()
                    np.save(buffer, occ)
                    upload = {"file": (f"{name}.npy", buffer.getvalue())}
                    answer = client.post("/maps", files=upload, data={"name": name})
                    answer.raise_for_status()
                    map_id = answer.json()["id"]
                    c = cell_costs(make_grid(occ), params)
                    weights = (c / c.min()).astype(np.float32)
                    pairs = random_pairs(occ, args.pairs, args.seed)
                    stream_once(client, map_id, pairs[0], False)  # prepared, compiled
                    rows = []
                    for pair in pairs:
                        astar, _ = astar_time(weights, c, *pair)
                        plain = [stream_once(client, map_id, pair, False) for _ in range(RUNS)]
                        drawn = [stream_once(client, map_id, pair, True) for _ in range(RUNS)]
                        rows.append(
                            (
                                astar,
                                min(r[0] for r in plain),
                                min(r[1] for r in plain),
                                min(r[1] for r in drawn),
                                max(r[2] for r in drawn),
                            )
                        )
                    a = np.array(rows)
                    first, whole = a[:, 1] / a[:, 0], a[:, 2] / a[:, 0]
                    report(
                        f"{name:<20} {np.median(a[:, 0]) * 1e3:8.2f} {np.median(first):12.3f} "
                        f"{first.max():7.2f} {np.median(whole):12.3f} {whole.max():7.2f} "
                        f"{np.median(a[:, 3] / a[:, 2]):14.2f} {int(a[:, 4].max()):13d}"
                        + ("  OVER 1 MB" if a[:, 4].max() > EVENT_LIMIT else "")
                    )
                    client.delete(f"/maps/{map_id}")
        except BaseException:
            log.seek(0)
            sys.stderr.write(log.read()[-4000:])
            raise
        finally:
            stop_server(proc)
    report()
    report(
        "columns: A* ms the median A* time (pyastar2d, best of 3); first/A* and whole/A* the\n"
        "  median and worst per-pair ratios, each stream's best of 3, timed from the client;\n"
        "  tree changes x the median of whole(tree_changes=true) / whole; largest event in bytes."
    )
    if args.save:
        report.save(Path(args.save))


if __name__ == "__main__":
    main()
