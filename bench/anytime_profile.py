"""The anytime profile: path cost against time on three maps, with A*'s finish line.

Run from the repository root, after ``pip install -e '.[bench]'``::

    python bench/anytime_profile.py [--pairs 11] [--seed 0] [--maps NAME ...] [--out DIR]

Prints the machine, then one table row per start/goal pair and a median row
per map: A*'s time, the planner's first epsilon-feasible path (ms, / A*, and
its cost J1 / J*), its optimum (ms, / A*) and its refinements. Writes the
report to ``bench/results/anytime_profile.txt``, the figure to
``anytime_profile.png`` and every refinement of every pair to
``anytime_profile.csv`` (``--out`` another folder). About 40 s on 2 cores.

Maps (loaders of ``bench/anytime_bench.py``), chosen to show the planner's edge
and its limits:

* ``brc202d x4``: the Moving AI game map (Dragon Age: Origins) scaled x4,
  1924 x 2120: the first path in a few milliseconds, the optimum well before
  A*'s;
* ``obstacles 2048``: many small obstacles with probabilistic halos
  (``anytime_bench.cluttered``): the first path is quick, the optimum costs
  about an A*;
* ``random512-10-0 x1``: the Moving AI 512 x 512 map, 10 % random obstacles,
  where A* takes a few milliseconds and the planner's first answer is the
  optimum, about as late as A*'s.

Per map, ``--pairs`` long pairs (L1 >= half the longer side, ``maps.random_pairs``;
the default draws the same long pairs as ``anytime_bench.py``'s default) and
on each pair, as ``anytime_bench.py`` does:

* A*: ``pyastar2d`` 4-connected on ``c / c.min()``, best of 3 (``astar_time``);
* the planner: ``AnytimePlanner(pmap, PlanningProblem(start, goal, params),
  costs=costs).refinements()`` with the map's cost table made beforehand, 3
  runs, the one with the least total time kept. Each refinement's time is the
  wall time from creating the planner to its yield (the refinement's own
  ``elapsed`` starts with the iteration, a little later; both go to the CSV).

The optimum's cost J* is checked against A*'s path cost (relative 1e-6). A
refinement's cost is the abstract path's J on its tree (a block is paid for
whole, as in the seed paper), so J / J* can be large on coarse trees. Costs
are lexicographic: a refinement whose path is not epsilon-feasible has J >= M
and is drawn as "no feasible path yet", not at its value.

The figure: one panel per map, cost J / J* against time / A*'s time (per
pair, both log), every pair a thin line and the pair of median optimum/A* in
bold; A*'s finish (with the optimum) is the vertical line at 1.
"""

from __future__ import annotations

import argparse
import csv
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from anytime_bench import (
    PARAMS,
    Prepared,
    astar_time,
    cluttered,
    movingai,
    prepared,
    warm_up,
)
from maps import Report, describe_machine, random_pairs

from planner_core import AnytimePlanner, PlanningProblem

matplotlib.use("Agg")
import matplotlib.pyplot as plt
from matplotlib.lines import Line2D
from matplotlib.patches import Patch

RESULTS = Path(__file__).resolve().parent / "results"
COST_RTOL = 1e-6
RUNS = 3

MAPS: list[tuple[str, Callable[[], np.ndarray]]] = [
    ("brc202d x4", lambda: movingai("brc202d", 4)),
    ("obstacles 2048", lambda: cluttered("obstacles", 2048)),
    ("random512-10-0 x1", lambda: movingai("random512-10-0", 1)),
]
"""(name, loader) of the profiled maps."""


@dataclass(frozen=True)
class Step:
    """One refinement of a run."""

    wall: float
    """Seconds from creating the planner to the refinement's yield."""
    elapsed: float
    """The refinement's own ``elapsed``."""
    cost: float
    feasible: bool
    vertices: int
    optimal: bool
    tree: str


@dataclass(frozen=True)
class Profile:
    """A* and the planner's best run on one pair."""

    start: tuple[int, int]
    goal: tuple[int, int]
    astar: float
    steps: list[Step]

    @property
    def optimum(self) -> float:
        return self.steps[-1].cost

    @property
    def whole(self) -> float:
        return self.steps[-1].wall

    @property
    def first(self) -> Step:
        return next(s for s in self.steps if s.feasible)


def run_planner(pmap, costs, start, goal) -> list[Step]:
    """One anytime run, every refinement with its times."""
    began = time.perf_counter()
    planner = AnytimePlanner(pmap, PlanningProblem(start, goal, PARAMS), costs=costs)
    steps = []
    for ref in planner.refinements():
        steps.append(
            Step(
                time.perf_counter() - began,
                ref.elapsed,
                ref.path.cost,
                ref.path.feasible,
                ref.vertices,
                ref.optimal,
                str(ref.tree.kind),
            )
        )
    if not steps or not steps[-1].optimal:
        raise RuntimeError(f"{start} -> {goal}: the run ended without the optimum")
    return steps


def profile_pair(ready: Prepared, start, goal) -> Profile:
    """A*'s best of 3 and the planner's run of least total time of 3."""
    astar, astar_cost = astar_time(ready.weights, ready.cell_costs, start, goal)
    runs = [run_planner(ready.pmap, ready.costs, start, goal) for _ in range(RUNS)]
    steps = min(runs, key=lambda run: run[-1].wall)
    if abs(steps[-1].cost - astar_cost) > COST_RTOL * astar_cost:
        raise AssertionError(f"{start} -> {goal}: J* {steps[-1].cost!r} vs A* {astar_cost!r}")
    if not any(s.feasible for s in steps):
        raise RuntimeError(f"{start} -> {goal}: no feasible refinement")
    return Profile(start, goal, astar, steps)


def median_index(profiles: list[Profile]) -> int:
    """The pair of median optimum / A* (the lower median for an even count)."""
    order = np.argsort([p.whole / p.astar for p in profiles], kind="stable")
    return int(order[(len(order) - 1) // 2])


def columns(profiles: list[Profile]) -> np.ndarray:
    """Per pair: A*, first, first / A*, J1 / J*, optimum, optimum / A*, refinements."""
    return np.array(
        [
            (
                p.astar,
                p.first.wall,
                p.first.wall / p.astar,
                p.first.cost / p.optimum,
                p.whole,
                p.whole / p.astar,
                len(p.steps),
            )
            for p in profiles
        ]
    )


def row(label: str, values) -> str:
    astar, first, first_ratio, j1, whole, whole_ratio, refs = values
    return (
        f"  {label:<34} {astar * 1e3:8.2f} {first * 1e3:9.2f} {first_ratio:8.3f} {j1:7.2f} "
        f"{whole * 1e3:9.2f} {whole_ratio:8.3f} {refs:5.0f}"
    )


def report_map(report: Report, name: str, profiles: list[Profile], rep: int) -> None:
    report(f"{name}:")
    table = columns(profiles)
    for k, (p, values) in enumerate(zip(profiles, table, strict=True)):
        report(row(f"{p.start} -> {p.goal}" + (" *" if k == rep else ""), values))
    report(row("median (of each column)", np.median(table, axis=0)))


def curve(p: Profile, x_left: float, none_y: float) -> tuple[np.ndarray, np.ndarray]:
    """The profile as a step line: the band until the first feasible path, then each J / J*."""
    xs = [x_left]
    ys = [none_y]
    for s in p.steps:
        x = s.wall / p.astar
        y = s.cost / p.optimum if s.feasible else none_y
        xs += [x, x]
        ys += [ys[-1], y]
    return np.array(xs), np.array(ys)


def plot(
    results: list[tuple[str, tuple[int, int], list[Profile], int]], path: Path, machine: str
) -> None:
    """One panel per map: every pair's profile, the median pair bold, A*'s finish at 1."""
    ratios = [s.wall / p.astar for *_, ps, _ in results for p in ps for s in p.steps]
    costs = [s.cost / p.optimum for *_, ps, _ in results for p in ps for s in p.steps if s.feasible]
    x_left = min(ratios) / 2
    x_right = max(3.0, 2 * max(ratios))
    band_low = max(costs) * 2.5
    none_y = band_low * 1.7
    y_top = band_low * 5.0
    fig, axes = plt.subplots(1, len(results), figsize=(3.4 * len(results), 5.0), sharey=True)
    axes = np.atleast_1d(axes)
    for ax, (name, shape, profiles, rep) in zip(axes, results, strict=True):
        ax.axhspan(band_low, y_top, color="0.92", zorder=0)
        ax.text(
            0.04,
            0.975,
            "no feasible path yet",
            transform=ax.transAxes,
            fontsize=10,
            color="0.3",
            va="top",
        )
        ax.axhline(1.0, color="0.6", lw=0.8, ls=":", zorder=1)
        ax.axvline(1.0, color="k", lw=1.4, ls="--", zorder=2)
        ax.text(0.85, y_top / 1.25, "A* done", fontsize=10, va="top", ha="right")
        for k, p in enumerate(profiles):
            if k != rep:
                draw_profile(ax, p, x_left, none_y, bold=False)
        draw_profile(ax, profiles[rep], x_left, none_y, bold=True)
        table = np.median(columns(profiles), axis=0)
        numbers = (
            f"first feasible = optimum {table[2]:.2f}"
            if all(len(p.steps) == 1 for p in profiles)
            else f"first feasible {table[2]:.2f}, optimum {table[5]:.2f}"
        )
        ax.set_title(
            f"{name} ({shape[0]} x {shape[1]})\n"
            f"median A* {table[0] * 1e3:.1f} ms; median / A*:\n{numbers}",
            fontsize=10.5,
        )
        ax.set_xscale("log")
        ax.set_yscale("log")
        ax.set_xlim(x_left, x_right)
        ax.set_ylim(0.6, y_top)
        ax.set_xlabel("time / A*'s time, same pair", fontsize=10.5)
        ax.tick_params(labelsize=10)
        ax.grid(alpha=0.3, which="major")
    axes[0].set_ylabel("path cost J / J*  (optimum = 1)", fontsize=10.5)
    handles = [
        Line2D([], [], color="C0", lw=0.8, alpha=0.5, label="planner, one long pair"),
        Line2D([], [], color="C0", lw=2.2, label="planner, median pair"),
        Line2D([], [], color="C1", marker="o", ls="", label="first feasible path"),
        Line2D([], [], color="C2", marker="s", ls="", label="optimum reached"),
        Line2D([], [], color="k", ls="--", lw=1.4, label="A* finishes (optimum)"),
        Patch(color="0.92", label="no feasible path yet"),
    ]
    fig.legend(handles=handles, loc="lower center", ncol=3, fontsize=10, frameon=False)
    fig.suptitle(
        "Anytime profile: path cost against time, A* = pyastar2d (best of 3)\n" + machine,
        fontsize=10.5,
    )
    fig.tight_layout(rect=(0, 0.09, 1, 1), w_pad=0.6)
    fig.savefig(path, dpi=120)
    plt.close(fig)


def draw_profile(ax, p: Profile, x_left: float, none_y: float, bold: bool) -> None:
    """One pair's step line, its first feasible path and its optimum."""
    xs, ys = curve(p, x_left, none_y)
    size = 5.5 if bold else 3.5
    alpha = 1.0 if bold else 0.5
    ax.plot(xs, ys, color="C0", lw=2.2 if bold else 0.8, alpha=alpha, zorder=4 if bold else 3)
    first = p.first
    if not first.optimal:  # else the first feasible path is the optimum, drawn below
        ax.plot(
            first.wall / p.astar,
            first.cost / p.optimum,
            "o",
            ms=size,
            color="C1",
            alpha=alpha,
            zorder=5,
        )
    ax.plot(p.whole / p.astar, 1.0, "s", ms=size, color="C2", alpha=alpha, zorder=5)


def write_csv(path: Path, results) -> None:
    with path.open("w", newline="") as f:
        writer = csv.writer(f)
        writer.writerow(
            [
                "map",
                "pair",
                "start",
                "goal",
                "astar_ms",
                "refinement",
                "wall_ms",
                "elapsed_ms",
                "cost",
                "feasible",
                "cost_over_optimum",
                "vertices",
                "optimal",
                "tree",
            ]
        )
        for name, _shape, profiles, _rep in results:
            for k, p in enumerate(profiles):
                for i, s in enumerate(p.steps):
                    writer.writerow(
                        [
                            name,
                            k,
                            f"{p.start[0]} {p.start[1]}",
                            f"{p.goal[0]} {p.goal[1]}",
                            f"{p.astar * 1e3:.4f}",
                            i,
                            f"{s.wall * 1e3:.4f}",
                            f"{s.elapsed * 1e3:.4f}",
                            repr(s.cost),
                            s.feasible,
                            f"{s.cost / p.optimum:.6g}" if s.feasible else "",
                            s.vertices,
                            s.optimal,
                            s.tree,
                        ]
                    )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=11, help="long pairs per map")
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--maps", nargs="*", help="only maps whose name contains one of these")
    parser.add_argument("--out", type=Path, default=RESULTS, help="folder for the results")
    args = parser.parse_args(argv)
    report = Report()
    machine = describe_machine()
    for line in machine:
        report(line)
    began = time.perf_counter()
    warm_up()
    report(
        f"warm-up {time.perf_counter() - began:.1f} s; A* = pyastar2d best of 3; planner = the "
        f"run of least total time of {RUNS}; {args.pairs} long pairs a map, seed {args.seed}"
    )
    report()
    header = (
        f"  {'pair (row, col) -> (row, col)':<34} {'A* ms':>8} {'first ms':>9} {'first/A*':>8} "
        f"{'J1/J*':>7} {'opt ms':>9} {'opt/A*':>8} {'refs':>5}"
    )
    report(header)
    report("  " + "-" * (len(header) - 2))
    results = []
    for name, load in MAPS:
        if args.maps and not any(m in name for m in args.maps):
            continue
        occ = load()
        ready = prepared(occ)
        pairs = random_pairs(occ, args.pairs, args.seed)
        profiles = [profile_pair(ready, s, g) for s, g in pairs]
        rep = median_index(profiles)
        report_map(
            report,
            f"{name} ({occ.shape[0]} x {occ.shape[1]}, prep {ready.seconds:.1f} s)",
            profiles,
            rep,
        )
        results.append((name, occ.shape, profiles, rep))
    report()
    report(
        "columns: A* ms pyastar2d's best of 3; first ms the planner's first epsilon-feasible\n"
        "  path, from creating the planner, and J1/J* its cost over the optimum's (abstract\n"
        "  cost: blocks paid for whole); opt ms the optimum (the whole run); refs the\n"
        "  refinements of the run; * the median pair (median opt/A*), bold in the figure;\n"
        "  prep (prepare_map + block_costs, made once per map as at upload) not in the runs."
    )
    args.out.mkdir(parents=True, exist_ok=True)
    figure = args.out / "anytime_profile.png"
    plot(results, figure, machine[0].removeprefix("machine: "))
    write_csv(args.out / "anytime_profile.csv", results)
    where = args.out.resolve()
    if where.is_relative_to(Path.cwd()):
        where = where.relative_to(Path.cwd())
    report(
        f"wrote anytime_profile.png, anytime_profile.csv and anytime_profile.txt to {where}; "
        f"{time.perf_counter() - began:.0f} s in all"
    )
    report.save(args.out / "anytime_profile.txt")


if __name__ == "__main__":
    main()
