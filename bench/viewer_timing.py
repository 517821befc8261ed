"""The live viewer on big maps: bytes per refinement, time to first draw, draw and frame times.

Run from the repository root (needs the test and bench extras, and Debian's chromium)::

    python bench/viewer_timing.py [--bytes-side 2048] [--draw-side 4096] [--seed 1]

What it does
------------
1. Starts the service with ``tests/live.py`` (the tests' one way to start it), with
   ``QTREE_MAX_CELLS_PER_MAP`` raised to ``--draw-side`` squared.
2. Uploads ``maps.synthetic_grid(side, seed)`` for both sides as a grey PNG
   (``mapio.render.occupancy_png``; the service reads p = 1 - grey / 255), and
   picks a start and goal with ``maps.random_pairs`` on the grid the service
   stored (``GET /maps/{id}/grid.npy``).
3. Bytes (``--bytes-side`` map): streams the plan with httpx as the viewer does
   (``tree_changes=true``) and, per refinement, counts the bytes of its event's
   data (the tree's new and removed leaves included) and gzip-compressed (level
   6, what a compressing proxy would send), beside what fetching the same tree
   as columns cost before (``GET /maps/{id}/abstraction?beta=B&format=columns``,
   T_beta trees only).
4. Drawing (``--draw-side`` map): opens ``/?map=ID`` in headless Chromium
   (viewport 1400 x 900, device scale 1) for the time to first draw alone, then
   ``/?map=ID&start=..&goal=..``, and reads the page's own User Timing measures
   (``performance.measure``): ``map first draw`` (from the map's selection to
   the first frame with its picture: fetching and decoding ``image.png``
   included), ``refinement N drawn`` (from the event's arrival to the first
   frame showing its path and its tree's leaves: applying its tree changes and
   preparing the leaves included; a refinement superseded before its tree was
   ready is never drawn whole and has none), ``tree read`` and ``tree prepare``
   (turning a tree's columns into typed arrays, then grouping its leaves and
   painting its obstacle mask, both in the page's tree worker), and ``frame`` (one render:
   the page's drawing code, without the raster Chromium does after it). From
   the page's start it also records long tasks (the page's thread busy over
   50 ms, PerformanceObserver ``longtask``) and the time between animation
   frames (``requestAnimationFrame``: 16.7 ms at 60 Hz when nothing is late,
   raster included). Then
   the frame times of pan and zoom: replay to the refinement before the last
   (the tree with the most leaves short of T_W), zoom in 12 wheel steps at the
   centre, drag 12 times, zoom out again.

Times are wall clock on this machine, single runs; nothing is asserted. The
printout is also saved to ``bench/results/viewer_timing.txt``.
"""

from __future__ import annotations

import argparse
import contextlib
import gzip
import io
import itertools
import json
import statistics
import sys
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np
from httpx_sse import connect_sse
from maps import describe_machine, random_pairs, synthetic_grid

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT / "tests"))

from browser import chromium  # noqa: E402
from live import live_server  # noqa: E402

from mapio.render import occupancy_png  # noqa: E402

TIMEOUT = httpx.Timeout(600.0)
VIEWPORT = {"width": 1400, "height": 900}
RESULTS = Path(__file__).resolve().parent / "results"
INSTRUMENTS = """
window.longTasks = [];
new PerformanceObserver((list) => {
  for (const entry of list.getEntries()) window.longTasks.push([entry.startTime, entry.duration]);
}).observe({ type: "longtask", buffered: true });
window.frameTimes = [];
requestAnimationFrame(function tick(time) {
  window.frameTimes.push(time);
  requestAnimationFrame(tick);
});
"""


Cell = tuple[int, int]


def upload(client: httpx.Client, side: int, seed: int) -> tuple[str, Cell, Cell]:
    began = time.perf_counter()
    png = occupancy_png(synthetic_grid(side, seed))
    response = client.post("/maps", files={"file": (f"synthetic-{side}.png", png)})
    response.raise_for_status()
    map_id = response.json()["id"]
    grid = np.load(io.BytesIO(client.get(f"/maps/{map_id}/grid.npy").content))
    ((start, goal),) = random_pairs(grid, 1, seed)
    print(
        f"synthetic {side} x {side} (seed {seed}): PNG {len(png) / 1e6:.1f} MB, uploaded and "
        f"prepared in {time.perf_counter() - began:.1f} s; start {start}, goal {goal}"
    )
    return map_id, start, goal


def cell(point: Cell) -> str:
    return f"{point[0]},{point[1]}"


def bytes_per_refinement(client: httpx.Client, map_id: str, start: Cell, goal: Cell) -> None:
    params = {"start": cell(start), "goal": cell(goal), "tree_changes": "true"}
    events = []
    with connect_sse(client, "GET", f"/maps/{map_id}/plan/stream", params=params) as source:
        for sse in source.iter_sse():
            if sse.event == "refinement":
                events.append(sse.data)
    print(
        "\nbytes per refinement: the event's data with tree_changes (what the viewer reads), "
        "and the tree as columns from /abstraction (what it fetched before; T_beta only)"
    )
    print("seq  tree     vertices  event B    gzip B     fetch B    gzip B")
    totals = {"event": 0, "event_gzip": 0, "fetch": 0}
    for data in events:
        ref = json.loads(data)
        encoded = data.encode()
        sizes = [len(encoded), len(gzip.compress(encoded))]
        totals["event"] += sizes[0]
        totals["event_gzip"] += sizes[1]
        kind = ref["tree"]["kind"]
        if kind == "T_beta":
            url = f"/maps/{map_id}/abstraction"
            columns = client.get(url, params={"beta": ref["beta"], "format": "columns"}).content
            sizes += [len(columns), len(gzip.compress(columns))]
            totals["fetch"] += sizes[2]
        else:
            sizes += ["-", "-"]
        print(
            f"{ref['seq']:<4} {kind:<8} {ref['vertices']:<9} "
            + " ".join(f"{s!s:<10}" for s in sizes)
        )
    n = len(events)
    print(
        f"{n} refinements: events {totals['event'] / 1e6:.2f} MB "
        f"({totals['event_gzip'] / 1e6:.2f} MB gzipped), {totals['event'] / n / 1e6:.2f} MB "
        f"per refinement; fetching the T_beta trees instead: {totals['fetch'] / 1e6:.2f} MB"
    )


def summary(values: list[float]) -> str:
    if not values:
        return "none"
    ordered = sorted(values)
    p95 = ordered[min(len(ordered) - 1, int(0.95 * len(ordered)))]
    return (
        f"n {len(values)}, median {statistics.median(values):.1f} ms, p95 {p95:.1f} ms, "
        f"max {max(values):.1f} ms"
    )


def measures(page: Any, name: str | None = None) -> list[dict[str, Any]]:
    entries = page.evaluate(
        "performance.getEntriesByType('measure')"
        ".map(m => ({name: m.name, start: m.startTime, duration: m.duration}))"
    )
    return [e for e in entries if name is None or e["name"] == name]


def frame_intervals(page: Any) -> str:
    """Time between animation frames: what the page shows at (16.7 ms at 60 Hz), raster included."""
    times = page.evaluate("window.frameTimes")
    return summary([b - a for a, b in itertools.pairwise(times)])


def long_tasks(page: Any) -> str:
    tasks = [duration for _, duration in page.evaluate("window.longTasks")]
    return f"{len(tasks)}, longest {max(tasks, default=0):.0f} ms, total {sum(tasks):.0f} ms"


def first_draw(page: Any) -> str:
    (entry,) = measures(page, "map first draw")
    return (
        f"{entry['duration']:.0f} ms from the map's selection, "
        f"{entry['start'] + entry['duration']:.0f} ms from navigation"
    )


def drawing(server_url: str, map_id: str, start: Cell, goal: Cell, side: int) -> None:
    with chromium() as browser:
        print(f"\ndrawing on the {side} x {side} map in headless Chromium")
        page = browser.new_page(viewport=VIEWPORT, device_scale_factor=1)
        page.goto(f"{server_url}/?map={map_id}")
        page.wait_for_function(
            "performance.getEntriesByName('map first draw').length > 0", timeout=600_000
        )
        print(f"  time to first draw, no stream running: {first_draw(page)}")
        page.close()

        page = browser.new_page(viewport=VIEWPORT, device_scale_factor=1)
        page.add_init_script(INSTRUMENTS)
        errors: list[str] = []
        page.on("pageerror", lambda error: errors.append(str(error)))
        query = httpx.QueryParams({"map": map_id, "start": cell(start), "goal": cell(goal)})
        page.goto(f"{server_url}/?{query}")
        root = "document.getElementById('viewer').dataset"
        page.wait_for_function(f"{root}.state === 'settled'", timeout=600_000)
        page.wait_for_function(f"{root}.drawnSeq === {root}.refinements", timeout=600_000)
        print(f"  time to first draw, the stream starting with it: {first_draw(page)}")
        arrivals = {e["name"]: e for e in measures(page) if e["name"].endswith(" drawn")}
        refinements = page.evaluate(
            "Array.from(document.querySelectorAll('#replay')).map(r => Number(r.max))[0]"
        )
        print(f"  {refinements} refinements; per refinement, event arrival -> drawn:")
        for entry in measures(page):
            if entry["name"].startswith("tree "):
                print(f"    {entry['name']} (tree worker): {entry['duration']:.0f} ms")
        for name, entry in arrivals.items():
            print(f"    {name}: {entry['duration']:.0f} ms")
        resources = page.evaluate(
            "performance.getEntriesByType('resource')"
            ".filter(r => r.name.includes('/abstraction') || r.name.includes('image.png'))"
            ".map(r => [r.name.split('?')[0].split('/').pop(), r.encodedBodySize, r.duration])"
        )
        for name, size, duration in resources:
            print(f"    fetched {name}: {size / 1e6:.2f} MB in {duration:.0f} ms")
        stream_frames = [e["duration"] for e in measures(page, "frame")]
        print(f"  renders while streaming (the page's drawing code): {summary(stream_frames)}")
        print(f"  frame intervals since the page opened: {frame_intervals(page)}")
        print(f"  long tasks (main thread busy > 50 ms) since the page opened: {long_tasks(page)}")

        # Pan and zoom on the refinement with the most leaves short of T_W.
        page.evaluate("performance.clearMeasures('frame')")
        page.evaluate("window.longTasks = []")
        page.locator("#replay").fill(str(refinements - 1))
        page.wait_for_function(f"{root}.drawnSeq === '{refinements - 1}'", timeout=600_000)
        box = page.locator("#map-canvas").bounding_box()
        cx, cy = box["x"] + box["width"] / 2, box["y"] + box["height"] / 2
        page.evaluate("performance.clearMeasures('frame')")
        page.evaluate("window.frameTimes = []")
        page.mouse.move(cx, cy)
        for _ in range(12):
            page.mouse.wheel(0, -250)
            page.wait_for_timeout(50)
        zoomed = float(page.locator("#map-canvas").get_attribute("data-scale"))
        for i in range(12):
            page.mouse.move(cx, cy)
            page.mouse.down()
            page.mouse.move(cx + (60 if i % 2 else -60), cy + 40, steps=4)
            page.mouse.up()
        for _ in range(12):
            page.mouse.wheel(0, 250)
            page.wait_for_timeout(50)
        page.wait_for_timeout(200)
        frames = [e["duration"] for e in measures(page, "frame")]
        print(
            f"  pan and zoom on refinement {refinements - 1} (zoomed to {zoomed:.2f} px per cell): "
            f"renders {summary(frames)}; frame intervals {frame_intervals(page)}"
        )
        print(f"  long tasks during replay, pan and zoom: {long_tasks(page)}")
        if errors:
            print(f"  page errors: {errors}")


class Tee(io.TextIOBase):
    """Writes to the terminal and to a file."""

    def __init__(self, terminal: Any, file: Any) -> None:
        self.terminal, self.file = terminal, file

    def write(self, text: str) -> int:
        self.terminal.write(text)
        self.file.write(text)
        return len(text)

    def flush(self) -> None:
        self.terminal.flush()
        self.file.flush()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    parser.add_argument("--bytes-side", type=int, default=2048)
    parser.add_argument("--draw-side", type=int, default=4096)
    parser.add_argument("--seed", type=int, default=1)
    args = parser.parse_args()
    # Read before the report is rewritten: the report is in git, and would make the code "dirty".
    machine = describe_machine()
    RESULTS.mkdir(exist_ok=True)
    with (
        open(RESULTS / "viewer_timing.txt", "w") as report,
        contextlib.redirect_stdout(Tee(sys.stdout, report)),
    ):
        print("\n".join(machine))
        run(args)


def run(args: argparse.Namespace) -> None:
    cells = max(args.bytes_side, args.draw_side) ** 2
    with (
        live_server(QTREE_MAX_CELLS_PER_MAP=str(cells)) as server,
        httpx.Client(base_url=server.url, timeout=TIMEOUT) as client,
    ):
        bytes_map = upload(client, args.bytes_side, args.seed)
        bytes_per_refinement(client, *bytes_map)
        client.delete(f"/maps/{bytes_map[0]}")
        draw_map = upload(client, args.draw_side, args.seed)
        drawing(server.url, *draw_map, args.draw_side)


if __name__ == "__main__":
    main()
