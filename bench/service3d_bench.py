"""3-D through the service: Moving AI's A1 uploaded, streamed and resumed over HTTP.

Run from the repository root::

    python bench/service3d_bench.py [--pairs 5] [--workers 2] [--map FILE.3dmap]
                                    [--save FILE]

A fresh service (``python -m app.cli serve`` on a free loopback port, ``--workers``
planner processes, default settings otherwise) gets the map as a file upload
(``POST /maps``; default ``../shared/maps/movingai3d/A1.3dmap``, 896 x 390 x 255 voxels,
123 k blocked), which stores its blocks and prepares it in a planner process. Printed: the
upload's time, and the resident (RSS) and proportional (PSS) memory of the web and planner
processes after it.

Then, for the ``--pairs`` longest ``.3dscen`` pairs in the largest free component (as
``bench/anytime3d_bench.py`` picks them), one stream each
(``GET /maps/{id}/plan/stream?start=x,y,z&goal=x,y,z``, read with httpx as it arrives):
the time to its first feasible refinement and to its ``done`` event, both at the client,
and the refinements it sent; then the same stream resumed (``Last-Event-ID`` of its first
event), which must send the refinements after that one and no other. The baseline,
measured in this process in the same run, is the library alone on the same pairs
(:class:`planner_core.anytime.VolumePlanner` on the map prepared by
:func:`planner_core.sparse.prepare_sparse`): what the service adds is HTTP, JSON and the
pipe to the planner process. Every optimum must be the library's.
"""

from __future__ import annotations

import argparse
import json
import statistics
import sys
import time
from pathlib import Path

import httpx
from anytime3d_bench import A1, long_pairs
from maps import Report, describe_machine
from service_memory import service_memory

from mapio import read_voxel_map
from planner_core import CostParameters
from planner_core.anytime import VolumePlanner
from planner_core.sparse import prepare_sparse, sparse_costs

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))
from live import live_server  # noqa: E402  (the tests' one way to start a service)

MIB = 1024 * 1024


def stream(
    client: httpx.Client, map_id: str, start: tuple, goal: tuple, last_event_id: str | None = None
) -> dict:
    """One stream's events as they arrive: when the first feasible one and ``done`` came."""
    query = f"start={','.join(map(str, start))}&goal={','.join(map(str, goal))}"
    headers = {} if last_event_id is None else {"Last-Event-ID": last_event_id}
    began = time.perf_counter()
    first_feasible = None
    refinements: list[dict] = []
    ids: list[str] = []
    event, data, event_id = None, None, None
    with client.stream("GET", f"/maps/{map_id}/plan/stream?{query}", headers=headers) as response:
        response.raise_for_status()
        for line in response.iter_lines():
            if line.startswith("event:"):
                event = line.split(":", 1)[1].strip()
            elif line.startswith("id:"):
                event_id = line.split(":", 1)[1].strip()
            elif line.startswith("data:"):
                data = json.loads(line.split(":", 1)[1])
            elif line == "" and event is not None:
                if event == "refinement":
                    refinements.append(data)
                    ids.append(event_id)
                    if first_feasible is None and data["feasible"]:
                        first_feasible = time.perf_counter() - began
                elif event == "done":
                    return {
                        "first": first_feasible,
                        "done": time.perf_counter() - began,
                        "refinements": refinements,
                        "ids": ids,
                        "reason": data["reason"],
                    }
                event = data = event_id = None
    raise RuntimeError("the stream ended without its done event")


def library(prepared, costs, start: tuple, goal: tuple) -> dict:
    """The same run in this process: first feasible and the optimum, and their times."""
    began = time.perf_counter()
    first = None
    planner = VolumePlanner(prepared.forest, prepared.thresholds, costs, start, goal)
    for ref in planner.steps():
        if ref is not None:
            if first is None and ref.path.feasible:
                first = time.perf_counter() - began
            last = ref
    return {"first": first, "done": time.perf_counter() - began, "cost": last.path.cost}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=5, help="longest scenario pairs (5)")
    parser.add_argument("--workers", type=int, default=2, help="planner processes (2)")
    parser.add_argument("--map", type=Path, default=A1, help="a Moving AI .3dmap (A1)")
    parser.add_argument("--save", type=Path, help="also write the report to this file")
    args = parser.parse_args()
    report = Report()
    for line in describe_machine():
        report(line)

    data = args.map.read_bytes()
    voxel_map = read_voxel_map(data, max_voxels=None, max_blocks=None)
    free = voxel_map.dense(voxel_map.total_voxels) <= CostParameters().epsilon
    pairs = long_pairs(Path(f"{args.map}.3dscen"), free, args.pairs)
    del free
    prepared = prepare_sparse(
        voxel_map.blocks, voxel_map.probabilities, voxel_map.default, voxel_map.shape
    )
    costs = sparse_costs(prepared.forest, CostParameters())
    for start, goal, _ in pairs:  # compile the kernels before timing them
        library(prepared, costs, start, goal)

    settings = {"QTREE_WORKERS": str(args.workers), "QTREE_LOG_LEVEL": "warning"}
    with (
        live_server(**settings) as server,
        httpx.Client(base_url=server.url, timeout=600) as client,
    ):
        pids = [server.process.pid, *server.worker_pids()]
        began = time.perf_counter()
        uploaded = client.post("/maps", files={"file": (args.map.name, data)})
        upload_s = time.perf_counter() - began
        uploaded.raise_for_status()
        info = uploaded.json()
        web_rss, workers_rss, web_pss, workers_pss = service_memory(pids)
        report(
            f"map {args.map.name}: {info['height']} x {info['width']} x {info['depth']} voxels "
            f"({len(data):,} bytes of file); upload (read, stored, prepared in one planner "
            f"process) {upload_s:.2f} s; after it RSS web {web_rss / MIB:,.0f} MiB, "
            f"{args.workers} planner processes {workers_rss / MIB:,.0f} MiB "
            f"(PSS {web_pss / MIB:,.0f} and {workers_pss / MIB:,.0f} MiB)"
        )
        report()
        header = (
            f"{'start':>13} {'goal':>13}  {'lib first':>9} {'lib done':>9}  "
            f"{'http first':>10} {'http done':>9} {'sent':>4}  {'resumed':>7}"
        )
        report("ms; lib: the library in this process; http: the stream at the client")
        report(header)
        rows = []
        for start, goal, _ in pairs:
            alone = library(prepared, costs, start, goal)
            served = stream(client, info["id"], start, goal)
            resumed = stream(client, info["id"], start, goal, last_event_id=served["ids"][0])
            sent = served["refinements"]
            assert served["reason"] == "optimal" and sent[-1]["optimal"]
            assert abs(sent[-1]["cost"] - alone["cost"]) <= 1e-9 * alone["cost"]
            assert [r["seq"] for r in resumed["refinements"]] == [r["seq"] for r in sent[1:]]
            rows.append((alone, served))
            report(
                f"{','.join(map(str, start)):>13} {','.join(map(str, goal)):>13}  "
                f"{alone['first'] * 1e3:9.1f} {alone['done'] * 1e3:9.1f}  "
                f"{served['first'] * 1e3:10.1f} {served['done'] * 1e3:9.1f} {len(sent):4d}  "
                f"{len(resumed['refinements']):7d}"
            )
        for name in ("first", "done"):
            added = [served[name] - alone[name] for alone, served in rows]
            report(
                f"http {name} minus the library's: median {statistics.median(added) * 1e3:.1f} "
                f"ms, worst {max(added) * 1e3:.1f} ms"
            )
        report("every optimum equals the library's; every resume sent only what came after")
    if args.save:
        report.save(args.save)


if __name__ == "__main__":
    main()
