"""Map patches: the tables updated incrementally, beside preparing the patched map afresh.

Run from the repository root::

    python bench/live_updates.py [--patches 40] [--pairs 11] [--save bench/results/live_updates.txt]

For each map (Moving AI random512-10-0 at 512^2, the turtlebot3 floor scaled to 2048^2,
a synthetic 4096^2 grid), prepared with the default cost table (landmark bounds where
the map has them), and each patch side k in 16, 64, 256: ``--patches`` patches of k x k
cells at random places, alternately a block of obstacles (costs only rise: the landmark
bounds stay) and cleared space (costs fall: they are dropped), each applied to the map
before it (:meth:`planner_core.PlanningMap.patched` and
:func:`planner_core.costs.patched_costs`, which update the information tables, beta*,
the expansion order, the uniform blocks and the cost table). The map and its cost table
are read from files as a planner process reads them, and patched both ways: into copies
(``mmap_mode="r"``), and in place (``mmap_mode="c"``, copy-on-write: the planner
processes' way). Printed: the median and worst time per patch, beside what the same map
costs prepared afresh in the same run (``prepare_map`` and its cost table with landmark
bounds: the least a re-upload costs the service). Every tenth patched map is checked
against the fresh one (the block costs exactly, beta* to rounding).

Then, on the first two maps: a 64^2 clearing drops the default table's landmarks, and a
version's write makes them afresh in steps (:meth:`PlanningMap.with_landmarks`): the
steps and their time, and the T_W search on ``--pairs`` random pairs without them (the
L1 bound) and with them, in the same run, to the same costs.

With ``--service``, the same through a real service (``tests/live.py``, one planner
process, the directory store) on 512^2 and 2048^2 maps: per patch, the ``PATCH
/maps/{id}`` answer, and the answer of the first plan after it that is planned on the
new version (on T_beta at beta = 1, the tile roots alone, so the plan itself costs
next to nothing): what a robot waits until its next plan sees the patch. Beside them,
a full re-upload of the patched grid (``POST /maps`` of an ``.npy``, which answers once
the map is prepared), in the same run.

Also with ``--service``, on the same two maps with two planner processes:

- 8 follow-mode streams (``follow=true``) through ``--follow-patches`` patches of 64^2:
  from each ``PATCH`` answer to each stream's first refinement on the new version and
  to its optimum (or to its ``settled`` when it kept the optimum it had), beside a
  stream opened after the patch (planning from scratch), and every stream's path
  checked against skimage's ``MCP`` on the patched grid;
- two replicas over one Redis (the tests' redis-server): a patch through one, heard by a
  follow-mode stream on the other (its ``event: map`` and first refinement);
- a load run: ``--rate`` patches a second for ``--seconds`` with the 8 streams open:
  refused patches, stream errors, the stored grid against the patches applied in order,
  the service's resident memory before and after (once the last version is written
  whole, ``QTREE_WRITE_VERSIONS_AFTER_SECONDS`` after the last patch), ``/healthz``
  meanwhile.
"""

from __future__ import annotations

import argparse
import io
import json
import sys
import tempfile
import threading
import time
from pathlib import Path

import httpx
import numpy as np
from httpx_sse import connect_sse
from scipy import ndimage
from skimage.graph import MCP

sys.path.insert(0, str(Path(__file__).resolve().parent))
from maps import MAPS_DIR, describe_machine, real_maps, synthetic_grid

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
from live import live_server  # the tests' one way to start a service
from redis_server import redis_server  # the tests' real redis-server
from reference import assert_same_components, reference_cell_costs  # the tests' references

from app.worker.maps import LANDMARK_POPS
from mapio import read_map
from planner_core import BlockCosts, CostParameters, PlanningMap, prepare_map
from planner_core.costs import patched_costs
from planner_core.finest import FinestSearch

SIDES = (16, 64, 256)


def _maps() -> list[tuple[str, callable]]:
    return [
        (
            "random512-10-0 (512^2)",
            lambda: read_map((MAPS_DIR / "movingai" / "random512-10-0.map").read_bytes()).occupancy,
        ),
        ("turtlebot3 2048^2", lambda: real_maps(2048)["turtlebot3_map"]),
        ("synthetic 4096^2", lambda: synthetic_grid(4096)),
    ]


def _fresh(occ: np.ndarray, params: CostParameters):
    began = time.perf_counter()
    pmap = prepare_map(occ)
    pmap.block_costs(params)
    return pmap, time.perf_counter() - began


def _table(title: str, header: str) -> list[str]:
    """A table's title, header and rule, printed now (its rows print as they come)."""
    lines = ["", title, header, "-" * len(header)]
    print("\n".join(lines), flush=True)
    return lines


def _mapped(folder: Path, mode: str) -> tuple[PlanningMap, BlockCosts]:
    """A prepared map and its cost table read from ``folder`` as a planner process reads
    them, memory-mapped (``mode``: ``"r"``, or ``"c"`` for copy-on-write)."""
    arrays = {path.stem: np.load(path, mmap_mode=mode) for path in folder.glob("*.npy")}
    return PlanningMap.from_arrays(arrays, cost_cache_size=0), BlockCosts.from_arrays(arrays)


def _check(patched, got: BlockCosts, fresh, params: CostParameters) -> None:
    want = fresh.block_costs(params)
    assert np.array_equal(got.units, want.units) and np.array_equal(got.infeasible, want.infeasible)
    assert_same_components(
        got.feasibility.components,
        got.feasibility.component_cells,
        want.feasibility.components,
        want.feasibility.component_cells,
    )
    assert np.allclose(patched.thresholds.beta_star, fresh.thresholds.beta_star, rtol=1e-12)
    assert np.array_equal(patched.uniform.sides, fresh.uniform.sides)


def _npy(occ: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, occ)
    return buffer.getvalue()


def _percentile(times: list[float], q: float) -> float:
    return float(np.percentile(times, q)) * 1e3


def _limits(occ: np.ndarray, workers: int, plans: int | None = None) -> dict[str, str]:
    """A service's settings for a map of ``occ``'s size and its patches."""
    cells = occ.size
    limits = {
        "QTREE_MAX_CELLS_PER_MAP": str(cells),
        "QTREE_MAX_BODY_BYTES": str(cells * 8 + 1024 * 1024),
        "QTREE_MAX_STORE_BYTES": str(64 * cells * 8),
        "QTREE_LOG_LEVEL": "warning",
        "QTREE_WORKERS": str(workers),
    }
    if plans is not None:
        limits["QTREE_MAX_CONCURRENT_PLANS"] = str(plans)
    return limits


def _upload(client: httpx.Client, occ: np.ndarray) -> str:
    """Upload ``occ`` as an ``.npy``; the map's URL path."""
    uploaded = client.post("/maps", files={"file": ("map.npy", _npy(occ))})
    assert uploaded.status_code == 201, uploaded.text
    return f"/maps/{uploaded.json()['id']}"


def _block(rng: np.random.Generator, shape: tuple[int, int], side: int, index: int) -> dict:
    """A side x side patch at a random place: obstacles for even ``index``, free space for odd."""
    top = int(rng.integers(0, shape[0] - side + 1))
    left = int(rng.integers(0, shape[1] - side + 1))
    value = 1.0 if index % 2 == 0 else 0.0
    return {"top": top, "left": left, "values": [[value] * side] * side}


def _apply(grid: np.ndarray, body: dict) -> None:
    """Write a patch body's rows into ``grid``."""
    values = np.asarray(body["values"], dtype=np.float64)
    top, left = body["top"], body["left"]
    grid[top : top + values.shape[0], left : left + values.shape[1]] = values


def service_rows(patches: int) -> list[str]:
    """PATCH answers and the first plan on the new version, through a live service."""
    rows = []
    rng = np.random.default_rng(1)
    for name, load in _maps()[:2]:
        occ = np.array(load(), dtype=np.float64)
        with (
            live_server(**_limits(occ, workers=1)) as server,
            httpx.Client(base_url=server.url, timeout=600) as c,
        ):
            began = time.perf_counter()
            map_url = _upload(c, occ)
            upload_s = time.perf_counter() - began
            plan = {"start": [0, 0], "goal": [1, 1], "beta": 1.0}
            assert c.post(f"{map_url}/plan", json=plan).status_code == 200
            for side in SIDES:
                answered, visible = [], []
                for index in range(patches):
                    body = _block(rng, occ.shape, side, index)
                    began = time.perf_counter()
                    response = c.patch(map_url, json=body)
                    answered.append(time.perf_counter() - began)
                    assert response.status_code == 200, response.text
                    version = response.json()["version"]
                    planned = c.post(f"{map_url}/plan", json=plan).json()
                    visible.append(time.perf_counter() - began)
                    assert planned["map_version"] == version, planned
                rows.append(
                    f"{name:<24} {f'{side}^2':>7} {_percentile(answered, 50):>9.1f} "
                    f"{_percentile(answered, 99):>8.1f} {_percentile(visible, 50):>9.1f} "
                    f"{_percentile(visible, 99):>8.1f} {upload_s * 1e3:>10.0f}"
                )
                print(rows[-1], flush=True)
    return rows


FOLLOWERS = 8
"""Follow-mode streams open while the map is patched (issue 22's target)."""


class _Follower(threading.Thread):
    """A follow-mode stream read in a thread: every event with the time it came."""

    def __init__(self, url: str, body: dict) -> None:
        super().__init__(daemon=True)
        self.url, self.body = url, body
        self.events: list[tuple[float, str, dict]] = []

    def run(self) -> None:
        with (
            httpx.Client(timeout=600) as client,
            connect_sse(client, "POST", self.url, json=self.body) as source,
        ):
            for sse in source.iter_sse():
                at = time.perf_counter()  # when it came, before this thread parses it
                data = json.loads(sse.data) if sse.data else None
                self.events.append((at, sse.event, data))

    def settled(self, version: int) -> bool:
        return any(
            kind == "settled" and data["map_version"] == version for _, kind, data in self.events
        )

    def on(self, version: int) -> list[tuple[float, dict]]:
        """The refinements on ``version``, with when they came; or, when the stream kept an
        earlier version's optimum on it (no refinement), its ``settled``."""
        refinements = [
            (at, data)
            for at, kind, data in self.events
            if kind == "refinement" and data["map_version"] == version
        ]
        settled = [
            (at, data)
            for at, kind, data in self.events
            if kind == "settled" and data["map_version"] == version
        ]
        return refinements or settled

    def path(self) -> dict:
        """The stream's path now: its last refinement (on the last version, or on one whose
        optimum later versions kept)."""
        return [data for _, kind, data in self.events if kind == "refinement"][-1]


def _settle(followers: list[_Follower], version: int, seconds: float = 600.0) -> None:
    """Wait until every stream has settled on ``version``."""
    until = time.monotonic() + seconds
    while not all(f.settled(version) for f in followers):
        if time.monotonic() > until:
            raise TimeoutError(f"the streams did not settle on version {version}")
        time.sleep(0.002)


def _follow(url: str, pairs: list[tuple]) -> list[_Follower]:
    """A follow-mode stream per start-goal pair on the stream ``url``, once settled on the
    map's first version."""
    followers = [_Follower(url, {"start": a, "goal": b, "follow": True}) for a, b in pairs]
    for follower in followers:
        follower.start()
    _settle(followers, 1)
    return followers


def _check_optima(
    followers: list[_Follower], pairs: list[tuple], grid: np.ndarray, version: int
) -> None:
    """Every stream settled on ``version``, its path the optimum of ``grid``, as an
    independent solver has it (:func:`_optimum`)."""
    for follower, (a, b) in zip(followers, pairs, strict=True):
        assert follower.settled(version)
        optimum = follower.path()
        assert optimum["optimal"], optimum
        assert np.isclose(optimum["cost"], _optimum(grid, a, b), rtol=1e-9), (optimum, a, b)


def _free_pairs(occ: np.ndarray, count: int, rng: np.random.Generator) -> list[tuple]:
    """Start-goal pairs on free cells of one 4-connected free component, far apart."""
    labels, _ = ndimage.label(occ <= 0.5)
    largest = np.bincount(labels.ravel())[1:].argmax() + 1
    free = np.argwhere(labels == largest)
    pairs = []
    while len(pairs) < count:
        a, b = free[rng.integers(len(free), size=2)]
        if np.abs(a - b).sum() >= max(occ.shape) // 2:
            pairs.append((tuple(map(int, a)), tuple(map(int, b))))
    return pairs


def follow_rows(patches: int) -> list[str]:
    """Follow-mode streams through patches: a patch's answer to each stream's first refinement
    on the new version, beside a new stream's first refinement (planning from scratch)."""
    rows = []
    rng = np.random.default_rng(2)
    for name, load in _maps()[:2]:
        occ = np.array(load(), dtype=np.float64)
        with (
            live_server(
                **{**_limits(occ, workers=2, plans=2 * FOLLOWERS), "QTREE_LOG_LEVEL": "info"}
            ) as server,
            httpx.Client(base_url=server.url, timeout=600) as c,
        ):
            map_url = _upload(c, occ)
            url = f"{server.url}{map_url}/plan/stream"
            pairs = _free_pairs(occ, FOLLOWERS, rng)
            followers = _follow(url, pairs)
            grid = occ.copy()
            first, feasible, fresh, last, kept, begun = [], [], [], [], 0, 0
            for index in range(patches):
                body = _block(rng, occ.shape, 64, index)
                response = c.patch(map_url, json=body)
                answered = time.perf_counter()
                assert response.status_code == 200, response.text
                _apply(grid, body)
                version = response.json()["version"]
                _settle(followers, version)
                for follower in followers:
                    run = follower.on(version)
                    first.append(run[0][0] - answered)
                    last.append(run[-1][0] - answered)
                    if run[-1][1].get("kept_from") is not None:
                        kept += 1  # an optimum kept is a feasible one
                    elif run[0][1].get("kept_from") is not None:
                        begun += 1  # the last path came first, then the optimum
                    if run[-1][1].get("feasible", True):
                        feasible.append(first[-1])
                a, b = pairs[0]
                began = time.perf_counter()
                with connect_sse(c, "POST", url, json={"start": a, "goal": b}) as source:
                    event = next(iter(source.iter_sse()))
                    fresh.append(time.perf_counter() - began)
                    assert json.loads(event.data)["map_version"] == version
            _check_optima(followers, pairs, grid, version)
        infeasible = 100.0 * (len(first) - len(feasible)) / len(first)
        rows.append(
            f"{name:<24} {_percentile(first, 50):>9.1f} {_percentile(first, 99):>8.1f} "
            f"{_percentile(feasible, 50):>9.1f} {_percentile(feasible, 99):>8.1f} "
            f"{infeasible:>10.0f} {100.0 * kept / len(first):>5.0f} "
            f"{100.0 * begun / len(first):>5.0f} "
            f"{_percentile(last, 50):>9.0f} {_percentile(last, 99):>8.0f} "
            f"{_percentile(fresh, 50):>9.1f} {_percentile(fresh, 99):>8.1f}"
        )
        print(rows[-1], flush=True)
    return rows


def _optimum(grid: np.ndarray, start: tuple, goal: tuple) -> float:
    """An independent solver's optimum of eq. 1: skimage's Dijkstra on the tests' c(x)."""
    costs, _ = reference_cell_costs(grid, 0.5, 0.001, 1.0)
    mcp = MCP(costs, offsets=[(1, 0), (-1, 0), (0, 1), (0, -1)], fully_connected=False)
    cumulative, _ = mcp.find_costs([start], [goal])
    return float(cumulative[goal])


def replica_rows(patches: int) -> list[str]:
    """Two replicas over one Redis: a patch through one, heard by a follow-mode stream on the
    other (its ``event: map``, then its first refinement on the version)."""
    rows = []
    rng = np.random.default_rng(4)
    for name, load in _maps()[:2]:
        occ = np.array(load(), dtype=np.float64)
        limits = _limits(occ, workers=1)
        with (
            redis_server() as url,
            live_server(QTREE_STORE_URL=url, **limits) as a,
            live_server(QTREE_STORE_URL=url, **limits) as b,
            httpx.Client(base_url=a.url, timeout=600) as via_a,
        ):
            map_url = _upload(via_a, occ)
            (follower,) = _follow(f"{b.url}{map_url}/plan/stream", _free_pairs(occ, 1, rng))
            heard, first = [], []
            for index in range(patches):
                response = via_a.patch(map_url, json=_block(rng, occ.shape, 64, index))
                answered = time.perf_counter()
                assert response.status_code == 200, response.text
                version = response.json()["version"]
                _settle([follower], version)
                (at,) = [
                    at
                    for at, kind, data in follower.events
                    if kind == "map" and data["version"] == version
                ]
                heard.append(at - answered)
                first.append(follower.on(version)[0][0] - answered)
        rows.append(
            f"{name:<24} {_percentile(heard, 50):>9.1f} {_percentile(heard, 99):>8.1f} "
            f"{_percentile(first, 50):>9.1f} {_percentile(first, 99):>8.1f}"
        )
        print(rows[-1], flush=True)
    return rows


def _probe(url: str, times: list[float], running: threading.Event) -> None:
    """``GET /healthz`` every 50 ms while ``running``: how long each answer took."""
    with httpx.Client(base_url=url, timeout=60) as client:
        while running.is_set():
            began = time.perf_counter()
            assert client.get("/healthz").status_code == 200
            times.append(time.perf_counter() - began)
            time.sleep(0.05)


def load_rows(rate: float, seconds: float) -> list[str]:
    """Patches at ``rate`` per second for ``seconds`` with follow-mode streams open: errors,
    the final grid against the patches applied in order, memory, and /healthz meanwhile."""
    rows = []
    rng = np.random.default_rng(3)
    for name, load in _maps()[:2]:
        occ = np.array(load(), dtype=np.float64)
        with (
            live_server(
                **{**_limits(occ, workers=2, plans=2 * FOLLOWERS), "QTREE_LOG_LEVEL": "info"}
            ) as server,
            httpx.Client(base_url=server.url, timeout=600) as c,
        ):
            map_url = _upload(c, occ)
            pairs = _free_pairs(occ, FOLLOWERS, rng)
            followers = _follow(f"{server.url}{map_url}/plan/stream", pairs)
            memory_before = [server.resident_bytes(shared) for shared in (False, True)]
            health: list[float] = []
            running = threading.Event()
            running.set()
            prober = threading.Thread(
                target=_probe, args=(server.url, health, running), daemon=True
            )
            prober.start()
            grid = occ.copy()
            statuses: dict[int, int] = {}
            count = int(rate * seconds)
            began = time.perf_counter()
            for index in range(count):
                time.sleep(max(0.0, began + index / rate - time.perf_counter()))
                side = int(rng.integers(16, 65))
                top = int(rng.integers(0, occ.shape[0] - side + 1))
                left = int(rng.integers(0, occ.shape[1] - side + 1))
                values = np.round(rng.uniform(0, 1, (side, side)) ** 4, 3)
                body = {"top": top, "left": left, "values": values.tolist()}
                response = c.patch(map_url, json=body)
                statuses[response.status_code] = statuses.get(response.status_code, 0) + 1
                if response.status_code == 200:
                    _apply(grid, body)
            took = time.perf_counter() - began
            version = c.get(map_url).json()["version"]
            _settle(followers, version)
            running.clear()
            prober.join()
            # The service writes the last version whole once the patches are quiet, and
            # the planner processes map it in place of their own pages.
            server.wait_log(
                lambda e, v=version: e["msg"] == "version written" and e["version"] == v
            )
            memory_after = [server.resident_bytes(shared) for shared in (False, True)]
            stored = np.load(io.BytesIO(c.get(f"{map_url}/grid.npy").content))
            assert np.array_equal(stored, grid.astype(np.float32)), "a patch was lost"
            errors = sum(kind == "error" for f in followers for _, kind, _ in f.events)
            _check_optima(followers, pairs, grid, version)
        rows.append(
            f"{name:<24} {count:>7} {count / took:>6.1f} {statuses.get(200, 0):>6} "
            f"{sum(n for s, n in statuses.items() if s != 200):>6} {errors:>6} "
            f"{version:>7} "
            + " ".join(
                f"{before / 2**20:>5.0f} {after / 2**20:>5.0f} {(after / before - 1) * 100:>+5.1f}"
                for before, after in zip(memory_before, memory_after, strict=True)
            )
            + f" {_percentile(health, 50):>7.1f} {_percentile(health, 99):>7.1f}"
        )
        print(rows[-1], flush=True)
    return rows


def landmark_rows(pairs: int) -> list[str]:
    """A 64^2 clearing (around the obstacle cell nearest the centre) drops the default
    table's landmarks; a version's write makes them
    afresh (:meth:`PlanningMap.with_landmarks`, in a planner process's steps). Per map: the
    floods' steps and time, and the T_W search on ``pairs`` random pairs of the largest
    free component, on the table without them (the L1 bound) and with them, same run."""
    params, rows = CostParameters(), []
    rng = np.random.default_rng(1)
    for name, load in _maps()[:2]:  # the 4096^2 map has no landmarks
        occ = np.array(load(), dtype=np.float64)
        pmap = prepare_map(occ)
        # Around the obstacle cell nearest the centre, so that a cost falls.
        walls = np.nonzero(occ > params.epsilon)
        middle = np.abs(walls[0] - occ.shape[0] // 2) + np.abs(walls[1] - occ.shape[1] // 2)
        nearest = np.argmin(middle)
        top = int(np.clip(walls[0][nearest] - 32, 0, occ.shape[0] - 64))
        left = int(np.clip(walls[1][nearest] - 32, 0, occ.shape[1] - 64))
        cleared = pmap.patched(top, left, np.zeros((64, 64)))
        region = (top, left, top + 64, left + 64)
        dropped = patched_costs(pmap.block_costs(params), cleared.grid, region)
        assert dropped.landmarks is None
        flooding, steps = cleared.with_landmarks(dropped, LANDMARK_POPS), 0
        began = time.perf_counter()
        while True:
            try:
                next(flooding)
                steps += 1
            except StopIteration as done:
                refreshed = done.value
                break
        floods = time.perf_counter() - began
        components = dropped.feasibility.components
        largest = int(np.argmax(dropped.feasibility.component_cells[1:])) + 1
        free = np.flatnonzero(components.ravel() == largest)
        width = occ.shape[1]
        times = {False: [], True: []}
        settled = {False: [], True: []}
        for a, b in rng.choice(free, size=(pairs, 2)):
            costs = []
            for landmarked, table in ((False, dropped), (True, refreshed)):
                began = time.perf_counter()
                search = FinestSearch(
                    table, cleared.uniform.sides, divmod(int(a), width), divmod(int(b), width)
                )
                while search.advance(1 << 20) == 0:
                    pass
                times[landmarked].append(time.perf_counter() - began)
                settled[landmarked].append(search.settled)
                costs.append(search.path().cost)
                search.close()
            assert costs[0] == costs[1], costs
        rows.append(
            f"{name:<24} {steps:>6} {floods:>8.2f} "
            + " ".join(
                f"{np.median(times[k]) * 1e3:>8.1f} {max(times[k]) * 1e3:>8.1f} "
                f"{np.median(settled[k]):>10,.0f}"
                for k in (False, True)
            )
        )
        print(rows[-1], flush=True)
    return rows


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--patches", type=int, default=40)
    parser.add_argument("--save", type=Path)
    parser.add_argument("--pairs", type=int, default=11, help="pairs per map (landmarks)")
    parser.add_argument("--service", action="store_true", help="also through a live service")
    parser.add_argument("--follow-patches", type=int, default=20)
    parser.add_argument("--rate", type=float, default=10.0, help="patches per second (load)")
    parser.add_argument("--seconds", type=float, default=60.0, help="length of the load run")
    args = parser.parse_args()
    params = CostParameters()
    lines = [*describe_machine(), ""]
    header = (
        f"{'map':<24} {'patch':>7} {'copy p50':>9} {'worst':>7} {'in place p50':>13} "
        f"{'worst':>7} {'afresh ms':>10} {'x':>6}"
    )
    lines += [header, "-" * len(header)]
    print("\n".join(lines), flush=True)
    rng = np.random.default_rng(0)
    for name, load in _maps():
        occ = np.array(load(), dtype=np.float64)
        fresh, afresh = _fresh(occ, params)
        _, afresh_again = _fresh(occ, params)
        afresh = min(afresh, afresh_again)
        with tempfile.TemporaryDirectory() as folder:
            arrays = {**fresh.to_arrays(), **fresh.block_costs(params).to_arrays()}
            for key, array in arrays.items():
                np.save(Path(folder) / f"{key}.npy", array)
            for side in SIDES:
                medians = []
                for in_place in (False, True):
                    pmap, costs = _mapped(Path(folder), "c" if in_place else "r")
                    grid, times = occ.copy(), []
                    for index in range(args.patches):
                        top = int(rng.integers(0, occ.shape[0] - side + 1))
                        left = int(rng.integers(0, occ.shape[1] - side + 1))
                        values = np.full((side, side), 1.0 if index % 2 == 0 else 0.0)
                        region = (top, left, top + side, left + side)
                        began = time.perf_counter()
                        pmap = pmap.patched(top, left, values, in_place)
                        costs = patched_costs(costs, pmap.grid, region, in_place)
                        pmap.finish_patch()  # the thresholds too: the whole of its work
                        times.append(time.perf_counter() - began)
                        grid[top : top + side, left : left + side] = values
                        if index % 10 == 9:
                            _check(pmap, costs, _fresh(grid, params)[0], params)
                    del pmap, costs
                    medians += [np.median(times) * 1e3, max(times) * 1e3]
                line = (
                    f"{name:<24} {f'{side}^2':>7} {medians[0]:>9.1f} {medians[1]:>7.1f} "
                    f"{medians[2]:>13.1f} {medians[3]:>7.1f} {afresh * 1e3:>10.0f} "
                    f"{afresh * 1e3 / medians[2]:>6.0f}"
                )
                lines.append(line)
                print(line, flush=True)
    title = (
        f"Landmarks made afresh at a version's write, after a 64^2 clearing ({args.pairs} "
        "pairs; T_W search ms, settled vertices; same costs both ways)"
    )
    header = (
        f"{'map':<24} {'steps':>6} {'floods s':>8} {'L1 p50':>8} {'worst':>8} {'settled':>10} "
        f"{'ALT p50':>8} {'worst':>8} {'settled':>10}"
    )
    lines += _table(title, header) + landmark_rows(args.pairs)
    if args.service:
        columns = ("map", "patch", "PATCH p50", "p99", "visible p50", "p99", "re-upload")
        header = "{:<24} {:>7} {:>9} {:>8} {:>9} {:>8} {:>10}".format(*columns)
        title = "Through the service (ms; visible: PATCH sent to a plan on the version):"
        lines += _table(title, header) + service_rows(args.patches)
        columns = ("map", "first p50", "p99", "feasible", "p99", "infeasible", "kept", "path")
        columns += ("optimum p50", "p99", "new p50", "p99")
        header = "{:<24} {:>9} {:>8} {:>9} {:>8} {:>10} {:>5} {:>5} {:>9} {:>8} {:>9} {:>8}"
        header = header.format(*columns)
        title = (
            f"{FOLLOWERS} follow-mode streams, {args.follow_patches} patches of 64^2 (ms after "
            "the PATCH answer: each stream's first refinement and its optimum on the new "
            "version, or its settled when it kept the optimum it had; feasible: the first "
            "refinements of the versions with a feasible path, infeasible: the share (%) of "
            "those without, whose first refinement is the least-obstacle optimum; kept: the "
            "share (%) of the streams' versions that kept their optimum (the patch only "
            "raised costs, off their path: no search); path: the share whose first refinement "
            "was the last optimum's path, still feasible (then the T_W search alone, to the "
            "optimum); new: a stream opened after the patch, to its first refinement):"
        )
        lines += _table(title, header) + follow_rows(args.follow_patches)
        columns = ("map", "map p50", "p99", "first p50", "p99")
        header = "{:<24} {:>9} {:>8} {:>9} {:>8}".format(*columns)
        title = (
            f"Two replicas over one Redis, {args.follow_patches} patches of 64^2 through one (ms "
            "after its PATCH answer: the other's follow-mode stream gets event: map, then its "
            "first refinement on the version):"
        )
        lines += _table(title, header) + replica_rows(args.follow_patches)
        columns = ("map", "patches", "per s", "200", "other", "errors", "version")
        columns += ("RSS", "after", "%", "PSS", "after", "%", "healthz p50", "p99")
        header = "{:<24} {:>7} {:>6} {:>6} {:>6} {:>6} {:>7}" + " {:>5} {:>5} {:>5}" * 2
        header = (header + " {:>7} {:>7}").format(*columns)
        title = (
            f"Load: {args.rate:g} patches/s (16^2-64^2, random values) for {args.seconds:g} s "
            f"with {FOLLOWERS} follow-mode streams open (memory in MiB: the service's resident "
            "sets, and its proportional set size (PSS: a page shared by k processes counted "
            "1/k), once the streams settled on version 1, and after the run once they settled "
            "on the last and it was written whole; healthz in ms); the stored grid equals the "
            "patches applied in order, and every stream's last optimum equals skimage's MCP on it:"
        )
        lines += _table(title, header) + load_rows(args.rate, args.seconds)
    if args.save:
        args.save.write_text("\n".join(lines) + "\n")


if __name__ == "__main__":
    main()
