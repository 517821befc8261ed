"""Benchmark of the anytime planner against pyastar2d, with the per-map precompute cost.

Run from the repository root::

    .venv/bin/python bench/planner_bench.py [--sizes 1024 2048] [--pairs 20] [--quick]

What it measures
----------------
Grids: synthetic probabilistic grids of each ``--sizes`` side (recipe in
``bench/maps.py``), and the ROS maps turtlebot3_map and depot scaled to 1024 x
1024 (512 with ``--quick``). On each grid, over ``--pairs`` far-apart start/goal
pairs (``maps.random_pairs``), every time is reported as the median and the
min-max over the pairs, the planner's next to the baseline measured in the same
run, on the same pair, one after the other:

* baseline: one optimal search by ``pyastar2d.astar_path`` (4-connected,
  ``allow_diagonal=False``) on ``weights = c / c.min()`` as float32, where c is
  :func:`planner_core.cell_costs` at the default :class:`CostParameters`;
* first: wall time from creating the :class:`AnytimePlanner` to its first
  epsilon-feasible refinement (``path.feasible``), and its ratio to the baseline
  on the same pair. Target: ratio <= 0.10;
* optimal: wall time of the whole anytime run, up to and including the optimal
  refinement (T_W), and its ratio to the baseline. Target: ratio <= 1.0.

The map's tables (:func:`planner_core.prepare_map`) and block costs are per-map
caches, computed before the timed runs and not counted in them. The optimal
cost of the planner (its last refinement, which must be ``optimal``) is
asserted to agree with the cost of pyastar2d's path summed with c (start and
goal included, as in the planner's J) to a relative 1e-6: pyastar2d is optimal
for its float32 weights only, hence the tolerance; the largest relative
difference is reported.

Then, for maps of 4096 x 4096, 1 x 8192 and 64 x 16384 cells (the synthetic
recipe on each shape): the per-map precompute time (``make_grid``,
``information_tables``, ``expansion_thresholds``, ``uniform_blocks`` and one
cost table separately and in total) and the memory held, ``PlanningMap.nbytes
+ BlockCosts.nbytes`` per real cell, beside an estimate of what the single
padded 2^l x 2^l square that maps were padded to before tiles would hold.

numba functions are compiled (or loaded from their cache) by a warm-up plan on
a small grid before anything is timed. Times are ``time.perf_counter`` wall
times of a single run each, so a busy machine shows up in them.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from dataclasses import dataclass

import numba
import numpy as np
import pyastar2d
from maps import random_pairs, real_maps, synthetic_grid
from scipy import ndimage

from planner_core import (
    AnytimePlanner,
    BlockCosts,
    CostParameters,
    PlanningMap,
    PlanningProblem,
    cell_costs,
    make_grid,
    prepare_map,
)
from planner_core.graph import uniform_blocks
from planner_core.information import information_tables
from planner_core.qtree import expansion_thresholds

FIRST_TARGET = 0.10
"""Target for (time to the first epsilon-feasible refinement) / (pyastar2d time)."""
OPTIMAL_TARGET = 1.0
"""Target for (time of the whole anytime run) / (pyastar2d time)."""
COST_RTOL = 1e-6
"""Relative tolerance between the planner's optimal cost and pyastar2d's."""
SHAPES = ((4096, 4096), (1, 8192), (64, 16384))
"""Map shapes whose precompute and memory are measured: square first (one tile)."""
PARAMS = CostParameters()


@dataclass(frozen=True)
class PairResult:
    """Timings of one start/goal pair, in seconds, and the optimal costs."""

    astar: float
    first: float
    optimal: float
    refinements: int
    first_cost: float
    planner_cost: float
    astar_cost: float

    @property
    def rel_diff(self) -> float:
        return abs(self.planner_cost - self.astar_cost) / self.astar_cost


def astar_weights(c: np.ndarray) -> np.ndarray:
    """pyastar2d's weights: c scaled so the cheapest cell costs 1, as float32."""
    return (c / c.min()).astype(np.float32)


def astar(weights: np.ndarray, c: np.ndarray, start, goal) -> tuple[float, float]:
    """Time one pyastar2d search; return (seconds, cost of its path summed with c)."""
    began = time.perf_counter()
    path = pyastar2d.astar_path(weights, start, goal, allow_diagonal=False)
    seconds = time.perf_counter() - began
    if path is None:
        raise RuntimeError(f"pyastar2d found no path from {start} to {goal}")
    return seconds, float(c[path[:, 0], path[:, 1]].sum())


@dataclass(frozen=True)
class PlannerRun:
    """One anytime run: seconds to the first feasible and to the optimal refinement."""

    first: float
    optimal: float
    refinements: int
    first_cost: float
    optimal_cost: float


def run_planner(pmap: PlanningMap, costs: BlockCosts, start, goal) -> PlannerRun:
    """Time one anytime run, from creating the planner to its optimal refinement."""
    began = time.perf_counter()
    planner = AnytimePlanner(pmap, PlanningProblem(start=start, goal=goal), costs=costs)
    first = None
    last = None
    count = 0
    for refinement in planner.refinements():
        if first is None and refinement.path.feasible:
            first_time = time.perf_counter() - began
            first = refinement
        last = refinement
        count += 1
    total = time.perf_counter() - began
    if first is None or last is None or not last.optimal:
        raise RuntimeError(f"{start} -> {goal}: no feasible or no optimal refinement")
    return PlannerRun(first_time, total, count, first.path.cost, last.path.cost)


def bench_grid(occ: np.ndarray, n_pairs: int, seed: int) -> tuple[list[PairResult], float]:
    """All pairs on one grid; also returns the prepare_map time (not part of the runs)."""
    began = time.perf_counter()
    pmap = prepare_map(occ)
    costs = pmap.block_costs(PARAMS)
    prepare = time.perf_counter() - began
    c = cell_costs(pmap.grid, PARAMS)
    weights = astar_weights(c)
    results = []
    for start, goal in random_pairs(occ, n_pairs, seed):
        astar_s, astar_cost = astar(weights, c, start, goal)
        run = run_planner(pmap, costs, start, goal)
        result = PairResult(
            astar=astar_s,
            first=run.first,
            optimal=run.optimal,
            refinements=run.refinements,
            first_cost=run.first_cost,
            planner_cost=run.optimal_cost,
            astar_cost=astar_cost,
        )
        if not result.rel_diff <= COST_RTOL:
            raise AssertionError(
                f"{start} -> {goal}: planner optimal cost {result.planner_cost!r} vs "
                f"pyastar2d {result.astar_cost!r} (relative {result.rel_diff:.3g})"
            )
        results.append(result)
    return results, prepare


def warm_up() -> None:
    """Compile (or load) every numba function: one full anytime run on a small grid."""
    occ = synthetic_grid(128, seed=1)
    pmap = prepare_map(occ)
    costs = pmap.block_costs(PARAMS)
    ((start, goal),) = random_pairs(occ, 1, seed=1)
    run_planner(pmap, costs, start, goal)
    c = cell_costs(pmap.grid, PARAMS)
    astar(astar_weights(c), c, start, goal)


def number(x: float) -> str:
    """Three significant digits, without an exponent below 10^4."""
    return f"{x:.0f}" if abs(x) >= 1000 else f"{x:.3g}"


def spread(values, scale: float = 1.0) -> str:
    """``median [min-max]`` of ``values * scale``."""
    v = np.asarray(values, dtype=float) * scale
    return f"{number(np.median(v))} [{number(v.min())}-{number(v.max())}]"


def verdict(value: float, target: float) -> str:
    return "ok" if value <= target else "MISS"


def print_table(rows: list[tuple[str, list[PairResult], float]]) -> None:
    header = (
        f"{'grid':<20} {'pairs':>5} {'prep s':>6}  {'pyastar2d ms':<20} {'first ms':<20} "
        f"{'first/A*':<20} {'optimal ms':<20} {'optimal/A*':<20} {'refs':>4} "
        f"{'J1/J*':>6} {'max rel dJ':>10}"
    )
    print(header)
    print("-" * len(header))
    for name, results, prepare in rows:
        astar_s = np.array([r.astar for r in results])
        first = np.array([r.first for r in results])
        optimal = np.array([r.optimal for r in results])
        print(
            f"{name:<20} {len(results):>5} {prepare:>6.2f}  {spread(astar_s, 1e3):<20} "
            f"{spread(first, 1e3):<20} {spread(first / astar_s):<20} "
            f"{spread(optimal, 1e3):<20} {spread(optimal / astar_s):<20} "
            f"{np.median([r.refinements for r in results]):>4.0f} "
            f"{np.median([r.first_cost / r.planner_cost for r in results]):>6.2f} "
            f"{max(r.rel_diff for r in results):>10.2g}"
        )
    print()
    print(
        f"targets (on the median ratio): first/A* <= {FIRST_TARGET}, optimal/A* <= {OPTIMAL_TARGET}"
    )
    for name, results, _ in rows:
        first = np.median([r.first / r.astar for r in results])
        optimal = np.median([r.optimal / r.astar for r in results])
        print(
            f"  {name:<20} first/A* {first:.3f} {verdict(first, FIRST_TARGET):<4}  "
            f"optimal/A* {optimal:.3f} {verdict(optimal, OPTIMAL_TARGET)}"
        )
    print(
        "columns: medians [min-max] over the pairs, times in ms; first/A* and optimal/A* are\n"
        "  per-pair ratios to pyastar2d; prep s = prepare_map + block_costs (per-map cache, not\n"
        "  in the runs); refs = refinements per run (median); J1/J* = first feasible cost /\n"
        "  optimal cost (median); max rel dJ = largest |J_planner - J_pyastar2d| / J_pyastar2d."
    )


def shaped_grid(shape: tuple[int, int], seed: int) -> np.ndarray:
    """The synthetic recipe of ``bench/maps.py`` on any shape (smoothing by the shorter side)."""
    noise = np.random.default_rng(seed).random(shape)
    field = ndimage.gaussian_filter(noise, sigma=max(min(shape) / 64, 1.0))
    field = (field - field.min()) / (field.max() - field.min())
    return np.clip((field - 0.45) * 3.0, 0.0, 1.0)


def padded_square_cells(shape: tuple[int, int]) -> int:
    """Cells of the single 2^l x 2^l square that maps were padded to before tiles."""
    side = 1 << int(max(shape) - 1).bit_length()
    return side * side


def bench_shapes(seed: int) -> None:
    """Per-map precompute time and memory per real cell, for square and strip shapes."""
    print()
    print("per-map precompute and memory: prepared map + one cost table, per real cell")
    header = (
        f"  {'shape':<13} {'tiles':<16} {'make_grid':>9} {'tables':>7} {'thresh':>7} "
        f"{'uniform':>7} {'costs':>6} {'total s':>7}  {'map B':>6} {'costs B':>7} "
        f"{'landm. B':>8}  {'padded square (before), estimated':>33}"
    )
    print(header)
    per_forest_cell = None
    for shape in SHAPES:
        occ = shaped_grid(shape, seed)
        began = time.perf_counter()
        grid = make_grid(occ)
        t_grid = time.perf_counter()
        tables = information_tables(grid)
        t_tables = time.perf_counter()
        thresholds = expansion_thresholds(tables)
        t_thresholds = time.perf_counter()
        uniform = uniform_blocks(grid, tables.uniform)
        t_uniform = time.perf_counter()
        pmap = PlanningMap(grid=grid, tables=tables, thresholds=thresholds, uniform=uniform)
        costs = pmap.block_costs(PARAMS)
        t_costs = time.perf_counter()
        marks = 0 if costs.landmarks is None else costs.landmarks.nbytes
        held = pmap.nbytes + costs.nbytes - marks  # as before: the map and one cost table
        if grid.forest_cells == padded_square_cells(shape):
            per_forest_cell = held / grid.forest_cells  # one tile: the same as before
        before = (
            "n/a"
            if per_forest_cell is None
            else f"{per_forest_cell * padded_square_cells(shape) / occ.size:.0f} bytes/cell, "
            f"{per_forest_cell * padded_square_cells(shape) / 2**30:.2f} GiB"
        )
        layout = grid.layout
        tiles = f"{layout.tile_rows}x{layout.tile_cols} of {grid.tile_side}"
        print(
            f"  {shape[0]}x{shape[1]:<{12 - len(str(shape[0]))}} {tiles:<16} "
            f"{t_grid - began:9.3f} {t_tables - t_grid:7.3f} {t_thresholds - t_tables:7.3f} "
            f"{t_uniform - t_thresholds:7.3f} {t_costs - t_uniform:6.3f} {t_costs - began:7.3f}  "
            f"{pmap.nbytes / occ.size:6.2f} {(costs.nbytes - marks) / occ.size:7.2f} "
            f"{marks / occ.size:8.2f}  {before:>33}"
        )
    print(
        "  bytes per real cell: map B = PlanningMap.nbytes, costs B = one cost table, landm. B =\n"
        "  its landmark distances (maps up to 2^22 cells); costs includes the landmark floods'\n"
        "  time. The padded-square figure is the map + cost-table bytes per forest cell\n"
        "  measured on the square map above times the cells of the 2^l x 2^l square the map\n"
        "  used to be padded to (not allocated here)."
    )


def print_machine() -> None:
    print(
        f"machine: processor={platform.processor() or platform.machine()!r}, "
        f"cpu_count={os.cpu_count()}, {platform.system()} {platform.release()}"
    )
    print(f"python {platform.python_version()}, numpy {np.__version__}, numba {numba.__version__}")
    try:
        load = os.getloadavg()
    except OSError:
        return
    print(f"load average at start: {load[0]:.2f} {load[1]:.2f} {load[2]:.2f}")


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--sizes", type=int, nargs="+", default=[1024, 2048])
    parser.add_argument("--pairs", type=int, default=20)
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument(
        "--quick", action="store_true", help="sizes 512, 5 pairs, real maps at 512, skip 4096"
    )
    args = parser.parse_args(argv)
    sizes, n_pairs, real_size = args.sizes, args.pairs, 1024
    if args.quick:
        sizes, n_pairs, real_size = [512], 5, 512

    began = time.perf_counter()
    print_machine()
    warm_up()
    print(f"warm-up done in {time.perf_counter() - began:.1f} s")
    print()

    grids = [(f"synthetic {s}", synthetic_grid(s, args.seed)) for s in sizes]
    grids += [(f"{name} {real_size}", occ) for name, occ in real_maps(real_size).items()]
    rows = []
    for name, occ in grids:
        results, prepare = bench_grid(occ, n_pairs, args.seed)
        rows.append((name, results, prepare))
    print_table(rows)

    bench_shapes(args.seed)
    print()
    print(f"total benchmark time {time.perf_counter() - began:.1f} s")


if __name__ == "__main__":
    main()
