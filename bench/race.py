"""The race: this planner against what a user would pick instead, same grids, same pairs.

Run from the repository root, after ``pip install -e '.[bench]'``::

    python bench/race.py [--sizes 512 1024 2048] [--pairs 20] [--large] [--quick] [--out DIR]

Grids, per size: the synthetic probabilistic grid ``maps.synthetic_grid(size,
seed)`` and the ROS maps turtlebot3_map and depot scaled up to ``size x size``
(``maps.real_maps``; recipes in ``bench/maps.py``). ``--large`` adds 4096 with
``--large-pairs`` (5) pairs, when the machine's available memory allows
(about 7 GiB for 4096). The default run takes about 5.5 minutes on 2 cores;
``--large`` adds about 8.
Pairs: ``maps.random_pairs(occ, pairs, seed)``, the same for every solver.
Cost: epsilon 0.5, lambda (0.001, 1); every solver minimises
J = sum of c over the path's cells, start and goal included, with c from
:func:`planner_core.cell_costs` (M for cells with p > epsilon).

Solvers, each run on every pair one after the other in one process, each
timed with ``time.perf_counter`` from its query to its optimal path:

* ``pyastar2d``: ``astar_path(weights, start, goal, allow_diagonal=False)`` on
  ``weights = c / c.min()`` as float32 (it requires weights >= 1); per map:
  the weights;
* ``skimage MCP``: ``MCP(c, fully_connected=False)`` built once per map (timed
  apart), then per pair ``find_costs([start], [goal])`` (it stops once the goal
  is settled) and ``traceback(goal)``. Its cumulative cost includes the start
  cell's cost: J = ``cumulative[goal]``;
* ``scipy dijkstra``: per map, the 4-connected directed CSR graph with edge
  u -> v of weight c(v), built with vectorised numpy (timed apart); per pair
  ``dijkstra(graph, indices=start, return_predecessors=True, min_only=True)``
  (single-source, no early exit) and the path walked back from the goal. J =
  ``dist[goal] + c(start)``;
* this planner: per map, ``prepare_map`` + ``block_costs`` (the tables, timed
  apart); per pair an :class:`AnytimePlanner` run, timed from its creation to
  the first epsilon-feasible refinement (``first``) and to the optimal one,
  on T_W (``optimal``).

Every solver's J is computed from its own path (summed with c) and asserted
equal to the planner's optimal J: relative 1e-6 for pyastar2d (optimal for
its float32 weights only), 1e-8 for the float64 solvers (the planner sums
costs in integer quanta, see ``planner_core.costs``).

Peak memory: for each solver (first pair of each grid) and each per-map
step, the run is repeated in a child process forked for it; the child trims
glibc's free memory (``malloc_trim(0)``), resets its peak resident set
(``echo 5 > /proc/self/clear_refs``), runs, and reports its peak resident set
(``VmHWM``) minus its resident set just before the run: the growth of the
resident set, C/C++ allocations (pyastar2d, scipy's heap) and numba's
included, inputs already in memory excluded. Not tracemalloc, which misses
allocations that bypass Python's allocator (pyastar2d's C++ vectors, scipy's
C heap). Where ``clear_refs`` cannot be written, ``ru_maxrss`` is used.

Reported per grid: medians with min-max over the pairs, and each figure's
ratio to pyastar2d (per-pair ratios for per-pair times; per-map steps divided
by pyastar2d's median). The printed report is saved to
``bench/results/race.txt``, the per-pair times to ``race_pairs.csv`` and the
table to ``race.csv``. Single runs on a shared machine; the load average is
printed.
"""

from __future__ import annotations

import argparse
import contextlib
import csv
import ctypes
import os
import resource
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import pyastar2d
from maps import Report, describe_machine, random_pairs, real_maps, synthetic_grid
from scipy.sparse import csr_matrix
from scipy.sparse.csgraph import dijkstra
from skimage.graph import MCP

from planner_core import (
    AnytimePlanner,
    BlockCosts,
    CostParameters,
    PlanningMap,
    PlanningProblem,
    cell_costs,
    prepare_map,
)

PARAMS = CostParameters(epsilon=0.5, lambda1=0.001, lambda2=1.0)
RESULTS = Path(__file__).resolve().parent / "results"
RTOL_FLOAT32 = 1e-6
RTOL_FLOAT64 = 1e-8
LARGE = 4096
BYTES_PER_CELL = 400
"""A generous bound on the memory one grid's race needs per cell (grids run one at a time)."""
SOLVERS = ("pyastar2d", "skimage MCP", "scipy dijkstra", "planner first", "planner optimal")
PER_MAP = ("planner tables", "MCP construction", "scipy graph build", "pyastar2d weights")


# --------------------------------------------------------------------------- memory


def _status_bytes(key: str) -> int:
    """A ``/proc/self/status`` memory line (``VmRSS``, ``VmHWM``) in bytes."""
    with open("/proc/self/status") as status:
        for line in status:
            if line.startswith(key + ":"):
                return int(line.split()[1]) * 1024
    raise OSError(f"no {key} in /proc/self/status")


def _reset_peak() -> bool:
    """Trim glibc's free memory, then reset the peak RSS (VmHWM) to the current RSS."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)
    try:
        with open("/proc/self/clear_refs", "w") as clear:
            clear.write("5")
    except OSError:
        return False
    return True


def peak_bytes(run: Callable[[], object]) -> tuple[int | None, int | None]:
    """Peak and retained resident-set growth of ``run()``, measured in a forked child.

    The child trims glibc's free memory (``malloc_trim(0)``), resets its peak
    resident set to the current one (``5 > /proc/self/clear_refs``), runs, and
    reports ``VmHWM`` minus the resident set before the run (the peak), and,
    trimmed again, ``VmRSS`` with the run's result still alive minus the same
    (what the result keeps). Without ``clear_refs`` the peak falls back to ``ru_maxrss``, which
    starts at the resident set at the fork. (None, None) when the run fails or
    there is no fork.
    """
    if not hasattr(os, "fork"):
        return None, None
    read, write = os.pipe()
    pid = os.fork()
    if pid == 0:  # the child: measure, report, leave without cleanup
        code = 0
        try:
            os.close(read)
            reset = _reset_peak()
            before = _status_bytes("VmRSS")
            result = run()
            if reset:
                peak = _status_bytes("VmHWM")
            else:
                peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024
            _reset_peak()  # trims the run's freed temporaries
            retained = _status_bytes("VmRSS") - before
            os.write(write, f"{max(peak - before, 0)} {max(retained, 0)}".encode())
            del result
        except BaseException:
            code = 1
        finally:
            os._exit(code)
    os.close(write)
    with os.fdopen(read) as pipe:
        text = pipe.read()
    _, status = os.waitpid(pid, 0)
    if status != 0 or not text:
        return None, None
    peak, retained = (int(v) for v in text.split())
    return peak, retained


def available_bytes() -> int | None:
    try:
        with open("/proc/meminfo") as meminfo:
            for line in meminfo:
                if line.startswith("MemAvailable:"):
                    return int(line.split()[1]) * 1024
    except OSError:
        pass
    return None


# --------------------------------------------------------------------------- solvers


def path_cost(c: np.ndarray, cells: np.ndarray, start, goal) -> float:
    """J of a cell path, after checking it is a 4-connected walk from start to goal."""
    cells = np.asarray(cells, dtype=np.int64).reshape(-1, 2)
    if tuple(cells[0]) != tuple(start) or tuple(cells[-1]) != tuple(goal):
        raise AssertionError(f"path runs {tuple(cells[0])} -> {tuple(cells[-1])}")
    steps = np.abs(np.diff(cells, axis=0)).sum(axis=1)
    if not np.all(steps == 1):
        raise AssertionError("path is not a 4-connected walk")
    return float(c[cells[:, 0], cells[:, 1]].sum())


def scipy_graph(c: np.ndarray) -> csr_matrix:
    """The 4-connected directed graph, edge u -> v weighing c(v), as CSR (vectorised)."""
    height, width = c.shape
    n = height * width
    ids = np.arange(n, dtype=np.int32).reshape(height, width)
    near = np.full((height, width, 4), -1, dtype=np.int32)
    near[1:, :, 0] = ids[:-1, :]  # up; the columns of each row stay ascending
    near[:, 1:, 1] = ids[:, :-1]  # left
    near[:, :-1, 2] = ids[:, 1:]  # right
    near[:-1, :, 3] = ids[1:, :]  # down
    near = near.reshape(n, 4)
    valid = near >= 0
    indptr = np.zeros(n + 1, dtype=np.int64)
    np.cumsum(valid.sum(axis=1), out=indptr[1:])
    indices = near[valid]
    return csr_matrix((c.ravel()[indices], indices, indptr), shape=(n, n))


def solve_pyastar(weights: np.ndarray, start, goal) -> np.ndarray:
    path = pyastar2d.astar_path(weights, start, goal, allow_diagonal=False)
    if path is None:
        raise AssertionError(f"pyastar2d found no path {start} -> {goal}")
    return path


def solve_mcp(mcp: MCP, start, goal) -> tuple[np.ndarray, float]:
    cumulative, _ = mcp.find_costs([start], [goal])
    return np.array(mcp.traceback(goal)), float(cumulative[goal])


def solve_scipy(graph: csr_matrix, width: int, c_flat: np.ndarray, start, goal):
    origin = start[0] * width + start[1]
    target = goal[0] * width + goal[1]
    dist, pred, _ = dijkstra(
        graph, directed=True, indices=origin, return_predecessors=True, min_only=True
    )
    node = target
    walk = [node]
    while node != origin:
        node = int(pred[node])
        if node < 0:
            raise AssertionError(f"scipy dijkstra found no path {start} -> {goal}")
        walk.append(node)
    walk.reverse()
    cells = np.divmod(np.array(walk), width)
    return np.stack(cells, axis=1), float(dist[target] + c_flat[origin])


@dataclass(frozen=True)
class PlannerRun:
    first: float
    optimal: float
    refinements: int
    first_cost: float
    cost: float
    cells: np.ndarray


def solve_planner(pmap: PlanningMap, costs: BlockCosts, start, goal, stop_at_first=False):
    began = time.perf_counter()
    planner = AnytimePlanner(pmap, PlanningProblem(start=start, goal=goal, params=PARAMS), costs)
    first = first_cost = None
    last = None
    count = 0
    for refinement in planner.refinements():
        count += 1
        last = refinement
        if first is None and refinement.path.feasible:
            first = time.perf_counter() - began
            first_cost = refinement.path.cost
            if stop_at_first:
                break
    total = time.perf_counter() - began
    if stop_at_first:
        return None
    if first is None or last is None or not last.optimal:
        raise AssertionError(f"planner: no feasible or no optimal refinement {start} -> {goal}")
    return PlannerRun(first, total, count, first_cost, last.path.cost, last.path.blocks[:, :2])


# --------------------------------------------------------------------------- one grid


@dataclass
class GridResult:
    name: str
    size: int
    pairs: int
    times: dict[str, list[float]] = field(default_factory=dict)
    per_map: dict[str, float] = field(default_factory=dict)
    peak: dict[str, int | None] = field(default_factory=dict)
    held: dict[str, int] = field(default_factory=dict)
    max_rel: dict[str, float] = field(default_factory=dict)
    pair_rows: list[dict] = field(default_factory=list)
    first_over_optimal_cost: list[float] = field(default_factory=list)


def timed(fn, *args):
    began = time.perf_counter()
    result = fn(*args)
    return time.perf_counter() - began, result


def race_grid(name: str, occ: np.ndarray, n_pairs: int, seed: int) -> GridResult:
    size = occ.shape[0]
    res = GridResult(name=name, size=size, pairs=n_pairs)
    res.times = {s: [] for s in SOLVERS}
    res.max_rel = {s: 0.0 for s in ("pyastar2d", "skimage MCP", "scipy dijkstra")}

    # Per-map steps, timed once; their peak memory in forked children.
    res.per_map["planner tables"], pmap = timed(lambda: prepare_map(occ))
    t_costs, costs = timed(lambda: pmap.block_costs(PARAMS))
    res.per_map["planner tables"] += t_costs

    def tables() -> tuple[PlanningMap, BlockCosts]:
        fresh = prepare_map(occ)
        return fresh, fresh.block_costs(PARAMS)

    res.peak["planner tables"], _ = peak_bytes(tables)
    res.held["planner tables"] = pmap.nbytes + costs.infeasible.nbytes + costs.units.nbytes
    c = cell_costs(pmap.grid, PARAMS)
    c_flat = c.ravel()
    res.per_map["pyastar2d weights"], weights = timed(lambda: (c / c.min()).astype(np.float32))
    res.held["pyastar2d weights"] = weights.nbytes
    res.per_map["MCP construction"], mcp = timed(lambda: MCP(c, fully_connected=False))
    res.peak["MCP construction"], retained = peak_bytes(lambda: MCP(c, fully_connected=False))
    if retained is not None:
        res.held["MCP construction"] = retained  # its arrays are internal: measured
    res.per_map["scipy graph build"], graph = timed(lambda: scipy_graph(c))
    res.peak["scipy graph build"], _ = peak_bytes(lambda: scipy_graph(c))
    res.held["scipy graph build"] = graph.data.nbytes + graph.indices.nbytes + graph.indptr.nbytes
    width = occ.shape[1]

    pairs = random_pairs(occ, n_pairs, seed)
    for i, (start, goal) in enumerate(pairs):
        t_astar, path = timed(solve_pyastar, weights, start, goal)
        j_astar = path_cost(c, path, start, goal)
        t_mcp, (path, j_mcp_cum) = timed(solve_mcp, mcp, start, goal)
        j_mcp = path_cost(c, path, start, goal)
        t_scipy, (path, j_scipy_dist) = timed(solve_scipy, graph, width, c_flat, start, goal)
        j_scipy = path_cost(c, path, start, goal)
        run = solve_planner(pmap, costs, start, goal)
        j_planner = path_cost(c, run.cells, start, goal)

        checks = (
            ("pyastar2d", j_astar, RTOL_FLOAT32),
            ("skimage MCP", j_mcp, RTOL_FLOAT64),
            ("skimage MCP", j_mcp_cum, RTOL_FLOAT64),
            ("scipy dijkstra", j_scipy, RTOL_FLOAT64),
            ("scipy dijkstra", j_scipy_dist, RTOL_FLOAT64),
        )
        for solver, j, rtol in checks:
            rel = abs(j - run.cost) / run.cost
            res.max_rel[solver] = max(res.max_rel[solver], rel)
            if not rel <= rtol:
                raise AssertionError(
                    f"{name} {start} -> {goal}: {solver} J = {j!r}, planner J = {run.cost!r} "
                    f"(relative {rel:.3g} > {rtol})"
                )
        if not abs(j_planner - run.cost) <= RTOL_FLOAT64 * run.cost:
            raise AssertionError(f"{name}: planner path sums to {j_planner}, reports {run.cost}")

        row = {
            "pyastar2d": t_astar,
            "skimage MCP": t_mcp,
            "scipy dijkstra": t_scipy,
            "planner first": run.first,
            "planner optimal": run.optimal,
        }
        for solver, seconds in row.items():
            res.times[solver].append(seconds)
        res.first_over_optimal_cost.append(run.first_cost / run.cost)
        res.pair_rows.append(
            {
                "grid": name,
                "pair": i,
                "start": start,
                "goal": goal,
                **{f"{k} s": v for k, v in row.items()},
                "refinements": run.refinements,
                "optimal J": run.cost,
                "first J": run.first_cost,
            }
        )

    start, goal = pairs[0]
    runs = {
        "pyastar2d": lambda: solve_pyastar(weights, start, goal),
        "skimage MCP": lambda: solve_mcp(mcp, start, goal),
        "scipy dijkstra": lambda: solve_scipy(graph, width, c_flat, start, goal),
        "planner first": lambda: solve_planner(pmap, costs, start, goal, stop_at_first=True),
        "planner optimal": lambda: solve_planner(pmap, costs, start, goal),
    }
    for solver, run_once in runs.items():
        res.peak[solver], _ = peak_bytes(run_once)
    return res


# --------------------------------------------------------------------------- report


def number(x: float) -> str:
    return f"{x:.0f}" if abs(x) >= 1000 else f"{x:.3g}"


def spread(values, scale: float = 1.0) -> str:
    v = np.asarray(values, dtype=float) * scale
    return f"{number(np.median(v))} [{number(v.min())}-{number(v.max())}]"


def mib(value: int | None) -> str:
    return "n/a" if value is None else f"{value / 2**20:.1f}"


def table_rows(res: GridResult) -> list[dict]:
    """One row per solver and per-map step, with the ratios to pyastar2d."""
    astar = np.array(res.times["pyastar2d"])
    astar_median = float(np.median(astar))
    astar_peak = res.peak.get("pyastar2d")
    rows = []
    for solver in SOLVERS:
        t = np.array(res.times[solver])
        peak = res.peak.get(solver)
        rows.append(
            {
                "grid": res.name,
                "what": solver,
                "kind": "per pair",
                "ms": spread(t, 1e3),
                "x_pyastar2d": spread(t / astar),
                "median_ms": 1e3 * float(np.median(t)),
                "min_ms": 1e3 * float(t.min()),
                "max_ms": 1e3 * float(t.max()),
                "median_ratio": float(np.median(t / astar)),
                "peak_mib": mib(peak),
                "peak_x_pyastar2d": (
                    f"{peak / astar_peak:.3g}" if peak is not None and astar_peak else "n/a"
                ),
                "held_mib": "",
            }
        )
    for step in PER_MAP:
        seconds = res.per_map[step]
        peak = res.peak.get(step)
        held = res.held.get(step)
        rows.append(
            {
                "grid": res.name,
                "what": step,
                "kind": "per map",
                "ms": number(1e3 * seconds),
                "x_pyastar2d": f"{seconds / astar_median:.3g}",
                "median_ms": 1e3 * seconds,
                "min_ms": 1e3 * seconds,
                "max_ms": 1e3 * seconds,
                "median_ratio": seconds / astar_median,
                "peak_mib": mib(peak) if step in res.peak else "",
                "peak_x_pyastar2d": (
                    f"{peak / astar_peak:.3g}" if peak is not None and astar_peak else ""
                ),
                "held_mib": mib(held) if held is not None else "",
            }
        )
    return rows


def print_table(report: Report, results: list[GridResult]) -> list[dict]:
    header = (
        f"{'grid':<20} {'solver / per-map step':<22} {'ms: median [min-max]':<24} "
        f"{'x pyastar2d':<22} {'peak MiB':>9} {'x pyastar2d':>11} {'held MiB':>9}"
    )
    report(header)
    report("-" * len(header))
    all_rows = []
    for res in results:
        rows = table_rows(res)
        all_rows += rows
        for k, row in enumerate(rows):
            what = row["what"] if row["kind"] == "per pair" else f"(map) {row['what']}"
            report(
                f"{(res.name if k == 0 else ''):<20} {what:<22} {row['ms']:<24} "
                f"{row['x_pyastar2d']:<22} {row['peak_mib']:>9} {row['peak_x_pyastar2d']:>11} "
                f"{row['held_mib']:>9}"
            )
        rel = ", ".join(f"{k} {v:.1g}" for k, v in res.max_rel.items())
        j1 = np.median(res.first_over_optimal_cost)
        report(
            f"{'':<20} {res.pairs} pairs; optimal J agrees, max relative difference to the "
            f"planner's: {rel}; planner J_first / J* median {j1:.3g}"
        )
    return all_rows


def interpret(report: Report, results: list[GridResult]) -> None:
    report("== interpretation ==")
    for solver in SOLVERS[1:]:
        ratios = [
            float(np.median(np.array(r.times[solver]) / r.times["pyastar2d"])) for r in results
        ]
        worst = results[int(np.argmax(ratios))].name
        best = results[int(np.argmin(ratios))].name
        report(
            f"  {solver:<16} / pyastar2d, median per grid: {min(ratios):.3g} ({best}) to "
            f"{max(ratios):.3g} ({worst})"
        )
    first_wins = sum(
        np.median(np.array(r.times["planner first"]) / r.times["pyastar2d"]) < 1 for r in results
    )
    optimal_wins = sum(
        np.median(np.array(r.times["planner optimal"]) / r.times["pyastar2d"]) < 1 for r in results
    )
    report(
        f"  The planner's first feasible path beats pyastar2d's optimal path (median) on "
        f"{first_wins} of {len(results)} grids, its optimal path on {optimal_wins}."
    )
    amortise = []
    for r in results:
        gain = np.median(r.times["pyastar2d"]) - np.median(r.times["planner first"])
        if gain > 0:
            amortise.append(f"{r.name} {r.per_map['planner tables'] / gain:.1f}")
        else:
            amortise.append(f"{r.name} never")
    report(
        "  Queries after which the tables pay for themselves on time to a first feasible path "
        "(tables / (A* - first)): " + ", ".join(amortise)
    )


def write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def warm_up() -> None:
    """Compile (or load) the numba functions, load the C extensions: a tiny race."""
    occ = synthetic_grid(64, seed=1)
    race_grid("warm-up", occ, 1, 1)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[512, 1024, 2048])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--large", action="store_true", help=f"add {LARGE} (memory allowing)")
    parser.add_argument("--large-pairs", type=int, default=5, help=f"pairs at {LARGE}")
    parser.add_argument("--quick", action="store_true", help="size 512 only, 5 pairs")
    parser.add_argument("--out", type=Path, default=RESULTS, help="results folder")
    args = parser.parse_args(argv)
    out = args.out
    sizes = [(s, args.pairs) for s in args.sizes]
    if args.quick:
        sizes = [(512, 5)]
    if args.large:
        sizes.append((LARGE, args.large_pairs))

    began = time.perf_counter()
    out.mkdir(parents=True, exist_ok=True)
    report = Report()
    for line in describe_machine():
        report(line)
    warm_up()
    report(f"warm-up done in {time.perf_counter() - began:.1f} s")
    report()

    results = []
    for size, n_pairs in sizes:
        free = available_bytes()
        need = size * size * BYTES_PER_CELL
        if free is not None and need > free:
            report(
                f"size {size}: skipped, needs ~{need / 2**30:.1f} GiB, "
                f"{free / 2**30:.1f} GiB available"
            )
            continue
        grids = [(f"synthetic {size}", synthetic_grid(size, args.seed))]
        grids += [(f"{name} {size}", occ) for name, occ in real_maps(size).items()]
        for name, occ in grids:
            t0 = time.perf_counter()
            results.append(race_grid(name, occ, n_pairs, args.seed))
            report(f"  {name}: {n_pairs} pairs in {time.perf_counter() - t0:.1f} s")
    report()
    rows = print_table(report, results)
    report()
    report(
        "columns: per-pair rows are medians [min-max] over the pairs, x pyastar2d the per-pair\n"
        "  ratio to pyastar2d on the same pair; (map) rows are done once per map, their x is\n"
        "  over pyastar2d's median. peak MiB: resident-set growth during one run (first pair),\n"
        "  in a forked child; held MiB: what the per-map result keeps in memory."
    )
    report()
    interpret(report, results)
    write_csv(out / "race.csv", rows)
    write_csv(out / "race_pairs.csv", [p for r in results for p in r.pair_rows])
    report()
    report(f"wrote race.csv, race_pairs.csv and race.txt to {out}")
    report(f"total time {time.perf_counter() - began:.1f} s")
    report.save(out / "race.txt")


if __name__ == "__main__":
    main()
