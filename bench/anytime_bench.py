"""The anytime planner against plain A* on every map class: first feasible path and whole run.

Run from the repository root::

    python bench/anytime_bench.py [--pairs 11] [--maps NAME ...] [--quick] [--save FILE]

Issue 20's table, for every map class, in one run. For each map, ``--pairs``
long start/goal pairs (L1 >= half the longer side) and as many random pairs
(any two cells of the largest epsilon-feasible component), drawn by
``maps.random_pairs``. Per pair, one after the other on the same pair:

* A*: ``pyastar2d.astar_path`` (4-connected) on ``c / c.min()`` as float32,
  c = :func:`planner_core.cell_costs` at the default :class:`CostParameters`,
  best of 3;
* first: wall time from creating the :class:`AnytimePlanner` (with the map's
  cost table for the default parameters, made once per map) to its first
  epsilon-feasible refinement, best of 3 runs (the planner is deterministic:
  the same refinements each time);
* whole: wall time of the whole run, to the optimal refinement (T_W), best of
  the same 3 runs.

Both sides get their best of 3, so a hiccup of the shared machine in one run
does not make a pair the worst.

Reported per map and pair kind: A*'s median time, and the median and the
worst (largest) of the per-pair ratios first/A* and whole/A*, beside the
goals of issue 20:

* whole run: <= 2.0 x A* on every pair, or within A* + 0.5 ms where that is
  more (pairs whose A* takes well under a millisecond); and <= 1.2 x A* at the
  median, or within A* + 0.5 ms at the median on tiny maps (A* median under
  1 ms);
* first feasible path, at the median: <= 0.10 x A* where A*'s median is >= 20
  ms, <= 0.5 x where it is >= 5 ms (not on the maze whose corridors are one
  cell wide, where the only feasible path is the optimum).

The planner's optimal cost is checked against pyastar2d's path cost (relative
1e-6) on every pair. Map classes:

* ROS maps at their native resolution (turtlebot3_map, depot, lse_arena from
  ``../shared/maps/ros``), and each scaled to 1024^2 and 2048^2
  (``maps.scale_to_square``);
* Moving AI maps (``../shared/maps/movingai``): arena, maze-32-32-2 and
  random-32-32-10 scaled by an integer factor, and the game map brc202d, the
  maze maze512-1-0 (corridors one cell wide) and random512-10-0 at their
  native size and x4;
* synthetic cluttered maps at 1024^2 and 2048^2 (:func:`cluttered`): smooth
  fields (``maps.noise_grid`` with sigma = side/64, and a finer one with
  sigma = side/256), many small obstacles, and rooms joined by narrow doors.

The per-map caches (``prepare_map`` and the map's cost table for the default
parameters, with its landmark distances) are made before the runs, as the
service makes them at upload, and reported in their own column. The run's
work weights (:mod:`planner_core.budget`) are printed too: they are what
the budget counts instead of seconds.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pyastar2d
from maps import MAPS_DIR, Report, describe_machine, load_ros_map, noise_grid, random_pairs
from maps import scale_to_square as scale
from scipy import ndimage

from mapio import read_map
from planner_core import (
    AnytimePlanner,
    BlockCosts,
    CostParameters,
    PlanningMap,
    PlanningProblem,
    cell_costs,
    prepare_map,
)
from planner_core import budget as work

PARAMS = CostParameters()
COST_RTOL = 1e-6
WHOLE_MEDIAN_GOAL = 1.2
WHOLE_WORST_GOAL = 2.0
TINY_A_STAR = 1e-3
"""A* median below which a map is tiny: the whole run's goal is then A* + 0.5 ms."""
TINY_SLACK = 0.5e-3
FIRST_GOALS = ((20e-3, 0.10), (5e-3, 0.5))
"""(A* median at least, first/A* median at most)."""
ONE_CELL_MAZES = ("maze512-1-0 x1",)
"""Maps whose only feasible path is the optimum: no first-feasible goal."""


def small_obstacles(side: int, seed: int) -> np.ndarray:
    """Many small square obstacles (2-8 cells, p = 1) with a probabilistic halo, 20 % cover."""
    rng = np.random.default_rng(seed)
    occ = np.zeros((side, side))
    count = int(0.2 * side * side / 25)
    rows, cols = rng.integers(0, side, size=(2, count))
    sizes = rng.integers(2, 9, size=count)
    for r, c, s in zip(rows, cols, sizes, strict=True):
        occ[r : r + s, c : c + s] = 1.0
    halo = ndimage.uniform_filter(occ, size=5)
    return np.maximum(occ, np.round(np.clip(halo * 0.8, 0.0, 0.6), 2))


def narrow_passages(side: int, seed: int) -> np.ndarray:
    """Rooms of side/16 cells whose walls (2 cells, p = 1) have one or two doors of 3 cells."""
    rng = np.random.default_rng(seed)
    occ = rng.random((side, side)) * 0.1 * (rng.random((side, side)) < 0.3)
    room = side // 16
    for k in range(room, side, room):
        occ[k : k + 2, :] = 1.0
        occ[:, k : k + 2] = 1.0
    for k in range(room, side, room):
        for start in range(0, side, room):
            for _ in range(int(rng.integers(1, 3))):
                at = start + int(rng.integers(2, room - 5))
                occ[k : k + 2, at : at + 3] = 0.0
                at = start + int(rng.integers(2, room - 5))
                occ[at : at + 3, k : k + 2] = 0.0
    return occ


def cluttered(kind: str, side: int, seed: int = 0) -> np.ndarray:
    """A synthetic cluttered map of one kind."""
    if kind == "smooth":
        return noise_grid(side, seed, side / 64)
    if kind == "fine":
        return noise_grid(side, seed, side / 256)
    if kind == "obstacles":
        return small_obstacles(side, seed)
    return narrow_passages(side, seed)


def movingai(name: str, factor: int) -> np.ndarray:
    occ = read_map((MAPS_DIR / "movingai" / f"{name}.map").read_bytes()).occupancy
    return np.repeat(np.repeat(occ, factor, axis=0), factor, axis=1)


def map_classes(quick: bool) -> list[tuple[str, Callable[[], np.ndarray]]]:
    """(name, loader) of every benchmark map."""
    sizes = (1024,) if quick else (1024, 2048)
    maps: list[tuple[str, Callable[[], np.ndarray]]] = []
    for name in ("turtlebot3_map", "depot", "lse_arena"):
        maps.append((f"{name} native", lambda n=name: load_ros_map(n)))
    for size in sizes:
        for name in ("turtlebot3_map", "depot", "lse_arena"):
            maps.append((f"{name} {size}", lambda n=name, s=size: scale(load_ros_map(n), s)))
    for name, factor in (("arena", 16), ("maze-32-32-2", 32), ("random-32-32-10", 32)):
        maps.append((f"{name} x{factor}", lambda n=name, f=factor: movingai(n, f)))
    for name in ("brc202d", "maze512-1-0", "random512-10-0"):
        for factor in (1, 4):
            maps.append((f"{name} x{factor}", lambda n=name, f=factor: movingai(n, f)))
    for size in sizes:
        for kind in ("smooth", "fine", "obstacles", "passages"):
            maps.append((f"{kind} {size}", lambda k=kind, s=size: cluttered(k, s)))
    return maps


@dataclass(frozen=True)
class PairTimes:
    astar: float
    first: float
    whole: float
    first_vertices: int
    refinements: int


@dataclass(frozen=True)
class Prepared:
    """A map's caches, made once per map as the service does at upload, and A*'s weights."""

    pmap: PlanningMap
    costs: BlockCosts
    seconds: float
    """``prepare_map`` and the default cost table (with its landmark floods)."""
    cell_costs: np.ndarray
    weights: np.ndarray
    """pyastar2d's float32 weights: c(x) over its smallest value (A*'s heuristic needs >= 1)."""


def prepared(occ: np.ndarray) -> Prepared:
    """Prepare a map for the runs of both solvers."""
    began = time.perf_counter()
    pmap = prepare_map(occ)
    costs = pmap.block_costs(PARAMS)
    seconds = time.perf_counter() - began
    c = cell_costs(pmap.grid, PARAMS)
    return Prepared(pmap, costs, seconds, c, (c / c.min()).astype(np.float32))


def astar_time(weights: np.ndarray, c: np.ndarray, start, goal) -> tuple[float, float]:
    """Best of 3 pyastar2d searches, and its path's cost summed with c."""
    best = np.inf
    path = None
    for _ in range(3):
        began = time.perf_counter()
        path = pyastar2d.astar_path(weights, start, goal, allow_diagonal=False)
        best = min(best, time.perf_counter() - began)
    if path is None:
        raise RuntimeError(f"pyastar2d found no path from {start} to {goal}")
    return best, float(c[path[:, 0], path[:, 1]].sum())


def run_pair(ready: Prepared, start, goal) -> PairTimes:
    """A* and the planner on one pair, each its best of 3."""
    astar, astar_cost = astar_time(ready.weights, ready.cell_costs, start, goal)
    runs = [run_planner(ready.pmap, ready.costs, start, goal, astar_cost) for _ in range(3)]
    first = min(r[0] for r in runs)
    whole = min(r[1] for r in runs)
    return PairTimes(astar, first, whole, runs[0][2], runs[0][3])


def run_planner(pmap, costs, start, goal, astar_cost) -> tuple[float, float, int, int]:
    """One anytime run: first feasible and whole times, first vertices, refinements."""
    began = time.perf_counter()
    planner = AnytimePlanner(pmap, PlanningProblem(start, goal, PARAMS), costs=costs)
    first = first_vertices = None
    last = None
    count = 0
    for refinement in planner.refinements():
        if first is None and refinement.path.feasible:
            first = time.perf_counter() - began
            first_vertices = refinement.vertices
        last = refinement
        count += 1
    whole = time.perf_counter() - began
    if first is None or last is None or not last.optimal:
        raise RuntimeError(f"{start} -> {goal}: no feasible or no optimal refinement")
    if abs(last.path.cost - astar_cost) > COST_RTOL * astar_cost:
        raise AssertionError(f"{start} -> {goal}: J* {last.path.cost!r} vs A* {astar_cost!r}")
    return first, whole, first_vertices, count


def warm_up() -> None:
    """Compile every kernel a run uses: direct, corridor and refined runs, on two maps."""
    for occ in (noise_grid(256, 1, 4.0), movingai("random-32-32-10", 8)):
        ready = prepared(occ)
        for start, goal in random_pairs(occ, 4, 1):
            run_pair(ready, start, goal)


def whole_goal_met(times: list[PairTimes]) -> tuple[bool, str]:
    """The whole-run goals on a map's pairs, and a note on a tiny map's slack."""
    every = all(t.whole <= max(WHOLE_WORST_GOAL * t.astar, t.astar + TINY_SLACK) for t in times)
    if np.median([t.astar for t in times]) < TINY_A_STAR:
        slack = float(np.median([t.whole - t.astar for t in times]))
        return every and slack <= TINY_SLACK, f"tiny: median A* + {slack * 1e3:.2f} ms"
    return every and np.median([t.whole / t.astar for t in times]) <= WHOLE_MEDIAN_GOAL, ""


def first_goal(name: str, astar: float) -> float | None:
    if name in ONE_CELL_MAZES:
        return None
    return next((goal for least, goal in FIRST_GOALS if astar >= least), None)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=11, help="long pairs and random pairs each")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--maps", nargs="*", help="only maps whose name contains one of these")
    parser.add_argument("--quick", action="store_true", help="no 2048^2 maps")
    parser.add_argument("--save", help="also write the report to this file")
    args = parser.parse_args(argv)
    report = Report()
    for line in describe_machine():
        report(line)
    began = time.perf_counter()
    warm_up()
    report(f"warm-up {time.perf_counter() - began:.1f} s; A* = pyastar2d best of 3")
    report(
        f"budget: head start {work.HEAD_START}, shares {work.SHARE_BEFORE} / {work.SHARE_AFTER}; "
        f"weights: search {work.SEARCH_WEIGHT}, new leaf {work.PAINT_WEIGHT}, corridor block "
        f"{work.CORRIDOR_WEIGHT}, tree {work.STEP_WEIGHT} (T_W vertex = 1)"
    )
    report()
    header = (
        f"{'map':<22} {'pairs':<6} {'A* ms':>8} {'first/A* med':>12} {'worst':>7} {'goal':>6} "
        f"{'whole/A* med':>12} {'worst':>7} {'goal':>5} {'first V':>8} {'refs':>4} {'prep s':>6}"
    )
    report(header)
    report("-" * len(header))
    met_first = met_whole = rows_first = rows = 0
    for name, load in map_classes(args.quick):
        if args.maps and not any(m in name for m in args.maps):
            continue
        occ = load()
        ready = prepared(occ)
        for label, min_l1 in (("long", None), ("random", 0.0)):
            pairs = random_pairs(occ, args.pairs, args.seed, min_l1)
            times = [run_pair(ready, s, g) for s, g in pairs]
            astar = float(np.median([t.astar for t in times]))
            first = [t.first / t.astar for t in times]
            whole = [t.whole / t.astar for t in times]
            goal = first_goal(name, astar)
            first_ok = goal is None or np.median(first) <= goal
            whole_ok, note = whole_goal_met(times)
            rows += 1
            met_whole += whole_ok
            if goal is not None:
                rows_first += 1
                met_first += first_ok
            first_mark = "-" if goal is None else f"{'ok' if first_ok else 'MISS'} {goal:g}"
            report(
                f"{name:<22} {label:<6} {astar * 1e3:8.2f} {np.median(first):12.3f} "
                f"{max(first):7.2f} {first_mark:>6} {np.median(whole):12.3f} {max(whole):7.2f} "
                f"{'ok' if whole_ok else 'MISS':>5} "
                f"{np.median([t.first_vertices for t in times]):8.0f} "
                f"{np.median([t.refinements for t in times]):4.0f} {ready.seconds:6.2f}"
                + (f"  ({note})" if note else "")
            )
    report()
    report(
        f"goals met: whole run on {met_whole} of {rows} rows; first feasible on {met_first} of "
        f"{rows_first} rows that have a goal; {time.perf_counter() - began:.0f} s in all"
    )
    report(
        "columns: A* ms the median A* time; first/A* and whole/A* the median and the worst of the\n"
        "  per-pair ratios; first V the vertices of the first feasible tree (median); refs the\n"
        "  refinements of a run (median); prep s the per-map caches, not in the runs:\n"
        "  prepare_map + block_costs (with the landmark floods up to 2048^2)."
    )
    if args.save:
        report.save(Path(args.save))


if __name__ == "__main__":
    main()
