"""The anytime promise on every map class: first epsilon-feasible path and whole run vs A*.

Run from the repository root::

    python bench/anytime_bench.py [--pairs 7] [--maps NAME ...] [--quick]

Issue 12's table, for every map class, in one run: for each map, ``--pairs``
long start/goal pairs (L1 >= half the longer side) and as many random pairs
(any two cells of the largest epsilon-feasible component), drawn by
``maps.random_pairs``. Per pair, one after the other on the same pair:

* A*: ``pyastar2d.astar_path`` (4-connected) on ``c / c.min()`` as float32,
  c = :func:`planner_core.cell_costs` at the default :class:`CostParameters`,
  best of 3;
* first: wall time from creating the :class:`AnytimePlanner` (with the map's
  cost table for the default parameters, made once per map) to its first
  epsilon-feasible refinement;
* whole: wall time of the whole run, to the optimal refinement (T_W).

Reported per map and pair kind: the median of the per-pair ratios first/A*
and whole/A*, beside the goals (0.10 and 1.0) and the numbers measured at
the start of issue 12 for the same kind of map (other code, other maps of
the kind: a guide, not a baseline; the baseline is A* in the same run). The
planner's optimal cost is checked against pyastar2d's path cost (relative
1e-6). Map classes:

* ROS maps at their native resolution (turtlebot3_map, depot, lse_arena from
  ``../shared/maps/ros``), and each scaled to 1024^2 and 2048^2
  (``maps.scale_to_square``);
* Moving AI maps (``../shared/maps/movingai``) scaled by an integer factor;
* synthetic cluttered maps at 1024^2 and 2048^2 (:func:`cluttered`): smooth
  fields (``maps.noise_grid`` with sigma = side/64, and a finer one with
  sigma = side/256), many small obstacles, and rooms joined by narrow doors.

The per-map caches (``prepare_map`` and the map's cost table for the default
parameters, with its landmark distances) are made before the runs, as the
service makes them at upload, and reported in their own column.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import pyastar2d
from maps import MAPS_DIR, Report, describe_machine, load_ros_map, noise_grid, random_pairs
from maps import scale_to_square as scale
from scipy import ndimage

from mapio import read_map
from planner_core import AnytimePlanner, CostParameters, PlanningProblem, cell_costs, prepare_map

FIRST_GOAL = 0.10
WHOLE_GOAL = 1.0
PARAMS = CostParameters()
COST_RTOL = 1e-6
ISSUE_START = {
    "ros native": (0.95, 2.10),
    "movingai": (0.43, 2.93),
    "smooth 1024": (0.15, 3.13),
    "smooth 2048": (4.00, 5.01),
}
"""Issue 12's starting numbers (first/A*, whole/A*) for the kind of map: office-floor
ROS map at native resolution, Moving AI game map x8, smooth random fields."""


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


def map_classes(quick: bool) -> list[tuple[str, str, Callable[[], np.ndarray]]]:
    """(name, class for the issue's numbers, loader) of every benchmark map."""
    sizes = (1024,) if quick else (1024, 2048)
    maps: list[tuple[str, str, Callable[[], np.ndarray]]] = []
    for name in ("turtlebot3_map", "depot", "lse_arena"):
        maps.append((f"{name} native", "ros native", lambda n=name: load_ros_map(n)))
    for size in sizes:
        for name in ("turtlebot3_map", "depot", "lse_arena"):
            maps.append(
                (f"{name} {size}", "ros scaled", lambda n=name, s=size: scale(load_ros_map(n), s))
            )
    for name, factor in (("arena", 16), ("maze-32-32-2", 32), ("random-32-32-10", 32)):
        maps.append((f"{name} x{factor}", "movingai", lambda n=name, f=factor: movingai(n, f)))
    for size in sizes:
        for kind in ("smooth", "fine", "obstacles", "passages"):
            label = f"smooth {size}" if kind == "smooth" else "synthetic"
            maps.append((f"{kind} {size}", label, lambda k=kind, s=size: cluttered(k, s)))
    return maps


@dataclass(frozen=True)
class PairTimes:
    astar: float
    first: float
    whole: float
    first_vertices: int
    refinements: int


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


def run_pair(pmap, costs, weights, c, start, goal) -> PairTimes:
    astar, astar_cost = astar_time(weights, c, start, goal)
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
    return PairTimes(astar, first, whole, first_vertices, count)


def warm_up() -> None:
    occ = noise_grid(128, 1, 2.0)
    pmap = prepare_map(occ)
    c = cell_costs(pmap.grid, PARAMS)
    weights = (c / c.min()).astype(np.float32)
    costs = pmap.block_costs(PARAMS)
    for start, goal in random_pairs(occ, 2, 1):
        run_pair(pmap, costs, weights, c, start, goal)


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=7, help="long pairs and random pairs each")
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
    report()
    header = (
        f"{'map':<24} {'pairs':<7} {'n':>2} {'A* ms':>8} {'first/A*':>9} {'goal':>5} "
        f"{'whole/A*':>9} {'goal':>5} {'first V':>8} {'refs':>4} {'prep s':>6}  "
        "issue start (first, whole)"
    )
    report(header)
    report("-" * len(header))
    summary = []
    for name, kind, load in map_classes(args.quick):
        if args.maps and not any(m in name for m in args.maps):
            continue
        occ = load()
        began_prep = time.perf_counter()
        pmap = prepare_map(occ)
        costs = pmap.block_costs(PARAMS)  # made once per map, as the service does at upload
        prep = time.perf_counter() - began_prep
        c = cell_costs(pmap.grid, PARAMS)
        weights = (c / c.min()).astype(np.float32)
        for label, min_l1 in (("long", None), ("random", 0.0)):
            pairs = random_pairs(occ, args.pairs, args.seed, min_l1)
            times = [run_pair(pmap, costs, weights, c, s, g) for s, g in pairs]
            first = float(np.median([t.first / t.astar for t in times]))
            whole = float(np.median([t.whole / t.astar for t in times]))
            start = ISSUE_START.get(kind)
            report(
                f"{name:<24} {label:<7} {len(times):>2} "
                f"{np.median([t.astar for t in times]) * 1e3:8.1f} {first:9.3f} "
                f"{'ok' if first <= FIRST_GOAL else 'MISS':>5} {whole:9.3f} "
                f"{'ok' if whole <= WHOLE_GOAL else 'MISS':>5} "
                f"{np.median([t.first_vertices for t in times]):8.0f} "
                f"{np.median([t.refinements for t in times]):4.0f} {prep:6.2f}  "
                + (f"{start[0]:.2f}, {start[1]:.2f}" if start and label == "long" else "")
            )
            summary.append((first <= FIRST_GOAL, whole <= WHOLE_GOAL))
    report()
    report(
        f"goals met: first/A* <= {FIRST_GOAL} on {sum(f for f, _ in summary)} of {len(summary)} "
        f"rows, whole/A* <= {WHOLE_GOAL} on {sum(w for _, w in summary)} of {len(summary)}; "
        f"{time.perf_counter() - began:.0f} s in all"
    )
    report(
        "columns: medians over the pairs of per-pair ratios; A* ms the median A* time; first V\n"
        "  the vertices of the first feasible tree (median); refs the refinements of a run;\n"
        "  prep s the per-map caches, not in the runs: prepare_map + block_costs (with the\n"
        "  landmark floods up to 2048^2)."
    )
    if args.save:
        from pathlib import Path

        report.save(Path(args.save))


if __name__ == "__main__":
    main()
