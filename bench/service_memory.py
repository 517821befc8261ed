"""Memory of the whole service with 1, 2 and 4 planner processes and one large map.

Run from the repository root::

    python bench/service_memory.py [--workers 1 2 4] [--side 4096]

For each worker count, a fresh service (``python -m app.cli serve`` on a free
loopback port, the cell and body limits raised for the map) gets one
``--side`` x ``--side`` synthetic map (``maps.synthetic_grid``) as ``.npy``, then
one stream per worker at once (long pairs, so every process plans on the map).
Printed, after the upload and at the streams' peak (sampled every 20 ms):
the resident set (RSS) of the web process and of the planner processes, and
the proportional set size (PSS, ``/proc/<pid>/smaps_rollup``), which charges a
page shared by n processes 1/n to each: the prepared map is one set of files
memory-mapped by every worker, so its pages are counted once in the PSS sum
and once per worker in the RSS sum.
"""

from __future__ import annotations

import argparse
import io
import os
import sys
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from maps import Report, describe_machine, random_pairs, synthetic_grid

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from live import live_server  # noqa: E402  (the tests' one way to start a service)

RESULTS = Path(__file__).resolve().parent / "results"
MIB = 1024 * 1024


def memory(pid: int) -> tuple[int, int]:
    """(RSS, PSS) of a process, in bytes."""
    fields = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        name, value, *_ = line.split()
        fields[name.rstrip(":")] = int(value) * 1024
    return fields["Rss"], fields["Pss"]


def service_memory(pids: list[int]) -> tuple[int, int, int, int]:
    """(web RSS, workers' RSS, web PSS, workers' PSS) of a service's processes."""
    web_rss, web_pss = memory(pids[0])
    workers = [memory(pid) for pid in pids[1:]]
    return web_rss, sum(r for r, _ in workers), web_pss, sum(p for _, p in workers)


def run(workers: int, side: int, report: Report) -> None:
    cells = side * side
    settings = {
        "QTREE_WORKERS": str(workers),
        "QTREE_MAX_CELLS_PER_MAP": str(cells),
        "QTREE_MAX_BODY_BYTES": str(cells * 8 + 1024 * 1024),
        "QTREE_MAX_STORE_BYTES": str(4 * cells * 8),
        "QTREE_LOG_LEVEL": "warning",
    }
    occ = synthetic_grid(side, seed=0)
    buffer = io.BytesIO()
    np.save(buffer, occ)
    pairs = random_pairs(occ, workers, seed=1, min_l1=side)
    with (
        live_server(**settings) as server,
        httpx.Client(base_url=server.url, timeout=600) as client,
    ):
        pids = [server.process.pid, *server.worker_pids()]
        idle = service_memory(pids)
        began = time.perf_counter()
        map_id = client.post("/maps", files={"file": ("big.npy", buffer.getvalue())}).json()["id"]
        upload_s = time.perf_counter() - began
        uploaded = service_memory(pids)
        peak = list(uploaded)
        done = threading.Event()

        def sample() -> None:
            while not done.is_set():
                now = service_memory(pids)
                peak[:] = [max(a, b) for a, b in zip(peak, now, strict=True)]
                time.sleep(0.02)

        def stream(pair: tuple[tuple[int, int], ...]) -> None:
            (sr, sc), (gr, gc) = pair
            params = {"start": f"{sr},{sc}", "goal": f"{gr},{gc}"}
            with httpx.Client(base_url=server.url, timeout=600) as c:
                c.get(f"/maps/{map_id}/plan/stream", params=params)

        sampler = threading.Thread(target=sample)
        sampler.start()
        streams = [threading.Thread(target=stream, args=(pair,)) for pair in pairs]
        for thread in streams:
            thread.start()
        for thread in streams:
            thread.join()
        done.set()
        sampler.join()
        for label, (web_rss, workers_rss, web_pss, workers_pss) in (
            ("idle", idle),
            ("after upload", uploaded),
            ("streams' peak", peak),
        ):
            report(
                f"{workers:>7d}  {label:14} {web_rss / MIB:10.0f} {workers_rss / MIB:10.0f} "
                f"{(web_rss + workers_rss) / MIB:10.0f} {(web_pss + workers_pss) / MIB:10.0f}"
            )
        report(f"{'':7}  (upload and preparation: {upload_s:.1f} s)")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n", 1)[0])
    parser.add_argument("--workers", type=int, nargs="+", default=[1, 2, 4])
    parser.add_argument("--side", type=int, default=4096)
    args = parser.parse_args()
    report = Report()
    for line in describe_machine():
        report(line)
    report(f"one {args.side} x {args.side} map, one stream per planner process; MiB")
    report()
    titles = ("web RSS", "workers RSS", "RSS sum", "PSS sum")
    report(f"{'workers':>7}  {'when':14} " + " ".join(f"{t:>10}" for t in titles))
    for workers in args.workers:
        run(workers, args.side, report)
    RESULTS.mkdir(exist_ok=True)
    report.save(RESULTS / "service_memory.txt")
    print(f"load average at the end: {os.getloadavg()}")


if __name__ == "__main__":
    main()
