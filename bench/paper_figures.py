"""The seed paper's numerical example: path cost and planning time against compression.

Run from the repository root, after ``pip install -e '.[bench]'``::

    python bench/paper_figures.py [--pairs 200] [--time-pairs 100] [--quick]

Writes PNG figures and their CSV data to ``bench/results/`` and prints the
headline numbers next to the paper's (sections NUMERICAL EXAMPLE and
DISCUSSION of Larsson, Maity and Tsiotras). The printed report is also saved
as ``bench/results/paper_figures.txt``. The default run takes about 2.5
minutes on 2 cores.

Cost vs compression (``fig:aveCostVsCompression``)
--------------------------------------------------
epsilon 0.5, lambda (0.001, 1), ``--pairs`` (200) start/goal pairs per map
from ``maps.random_pairs`` (feasible cells of the largest feasible component,
L1 distance >= side / 2). The paper's 128 x 128 map is not published; the maps
used instead:

* ``synthetic 128``: ``maps.synthetic_grid(128, seed)``, the benchmark recipe
  (uniform noise smoothed with sigma = side / 64, rescaled, ``clip((f - 0.45) *
  3, 0, 1)``);
* ``synthetic 128 coarse``: the same recipe with sigma = side / 32
  (``maps.noise_grid``), larger blobs: shown because the headline numbers
  depend on the feature scale, not because it matches the paper better;
* ``turtlebot3_map`` and ``depot``: ROS maps of ``../shared/maps/ros`` at their
  own resolution, cut to the bounding box of their known cells
  (``maps.crop_known``; unknown cells load as p = 0.5). That keeps
  turtlebot3_map's arena (106 x 115): uncut, its largest feasible component is
  the unknown margin around the arena and every pair would lie there. depot
  has no unknown cell and stays 307 x 604.

The tree T_beta changes only at the values of ``thresholds.sorted_finite``:
with ``u`` its distinct values, tree k (k = 1..len(u)) expands the nodes with
``beta* <= u[k-1]`` and is planned at ``beta = sqrt(u[k-1] u[k])`` (the last at
``2 u[-1]``), tree 0 is the root alone. About ``--samples`` (40) trees are
swept (all of them when there are fewer), spread geometrically in the number
of expanded nodes from the first split tree's, plus the root alone and T_W
(``beta=None``, compression 1): for each pair and tree, ``plan(...)`` gives the
abstract cost J_beta and J* on T_W. Compression is ``vertices / cells``; the
trees do not depend on the pair, so every pair has the same compressions and
the mean ratio is taken per tree, with no interpolation.

Headline numbers, exact to the tree (not only to the sweep):

* first feasible: per pair, the first tree whose path is epsilon-feasible
  (J < M), found by bisection over all trees (feasibility is monotone in beta:
  Theorem 1 with Prop. 3); the mean of its compression over the pairs (the
  paper: 15 % to 18 %);
* within 30 %: the first tree whose mean J_beta / J* is <= 1.3, found by
  bisection between the sweep's trees (the mean is monotone, Theorem 1); the
  paper: about 70 %. A pair without a feasible path has a ratio of the order
  of M / J* (10^3 and more), so the mean only gets within 30 % once every pair
  is feasible; the same for the median is printed next to it.

Time vs compression (``fig:aveTimeVsCompression``)
--------------------------------------------------
Synthetic grids 128, 256, 512 (``maps.synthetic_grid``), ``--time-pairs``
(100, as the paper) pairs each, about 25 trees swept as above. Per tree, the
mean time over the pairs to get an abstract path, divided by the mean time of
the finest-resolution search ``plan(pmap, problem, None, costs)`` (A* with an
L1 heuristic on T_W, tables and costs cached; the cost table from
``block_costs`` alone, without the landmark bounds the map's own table
carries), for three ways of running:

* ``service``: ``plan(pmap, problem, beta, costs)`` with the map's tables and
  block costs cached: the threshold cut of the cached beta* (the tree), its
  leaf raster and the search, what the service pays per plan;
* ``scratch, paper's steps``: what the paper timed, everything rebuilt for the
  beta: ``make_grid`` + ``information_tables`` (i) + ``block_costs`` + one
  per-beta Q pass by the recursion of eqs. (nodeWiseQfunction1-2) and Q-tree
  search from the root, vectorised numpy in this script (ii, iii) + raster and
  search (iv). The Q pass's leaves are checked to equal the threshold cut's.
  Its time is ``prep + Q(beta) + plan(beta) - cut(beta)``, the pair-independent
  parts timed once per map or tree (median of 5), ``plan`` per pair;
* ``scratch, upper bound``: ``make_grid`` + ``information_tables`` +
  ``block_costs`` + ``expansion_thresholds`` + ``plan(beta)``:
  ``expansion_thresholds`` computes beta* for every beta at once (pairing heap
  merges, O(N log N)), more work than one O(N) Q pass, so this bounds the
  paper's per-beta recomputation from above.

Both the finest search and the abstract searches are this library's A*, not
the paper's Dijkstra. Times are ``time.perf_counter`` wall times of single
runs, on a shared machine: its load average is printed.
"""

from __future__ import annotations

import argparse
import csv
import time
from dataclasses import dataclass
from pathlib import Path

import matplotlib
import numpy as np
from maps import (
    Report,
    crop_known,
    describe_machine,
    load_ros_map,
    noise_grid,
    random_pairs,
    synthetic_grid,
)

from planner_core import (
    CostParameters,
    PlanningMap,
    PlanningProblem,
    block_costs,
    make_grid,
    plan,
    prepare_map,
)
from planner_core.graph import uniform_blocks
from planner_core.grid import real_node_mask
from planner_core.information import information_tables
from planner_core.numbering import level_offsets
from planner_core.qtree import expansion_thresholds

matplotlib.use("Agg")
import matplotlib.pyplot as plt

PARAMS = CostParameters(epsilon=0.5, lambda1=0.001, lambda2=1.0)
RESULTS = Path(__file__).resolve().parent / "results"
WITHIN = 1.3
"""The paper's "within 30 % of the optimum": mean J_beta / J* <= 1.3."""
PAPER_FIRST = "15-18 %"
PAPER_WITHIN = "about 70 %"
PAPER_BEATS_512 = "about 65 %"
REPEATS = 5
"""Repeats (median) of the pair-independent pieces of the timing figure."""


@dataclass(frozen=True)
class Trees:
    """The distinct trees T_beta of a map, tree 0 being the root alone."""

    betas: np.ndarray
    """The beta at which each tree is planned."""
    expanded: np.ndarray
    """Expanded (interior) nodes of each tree."""

    @classmethod
    def of(cls, pmap: PlanningMap) -> Trees:
        ordered = pmap.thresholds.sorted_finite
        distinct = np.unique(ordered)
        if distinct.size == 0:
            return cls(betas=np.array([1.0]), expanded=np.array([0]))
        upper = np.append(distinct[1:], 4.0 * distinct[-1])
        inside = np.sqrt(distinct * upper)
        betas = np.concatenate([[distinct[0] / 2.0], inside])
        expanded = np.concatenate([[0], np.searchsorted(ordered, distinct, side="right")])
        return cls(betas=betas, expanded=expanded)

    def __len__(self) -> int:
        return int(self.betas.size)

    def sample(self, count: int) -> np.ndarray:
        """About ``count`` tree indices, geometric in the expanded count; all if few.

        The root alone (tree 0) and the last tree are always in. The targets
        run from the first split tree's count, since no tree lies between the
        root and it.
        """
        if len(self) <= count + 1:
            return np.arange(len(self))
        targets = np.geomspace(self.expanded[1], self.expanded[-1], count)
        picks = np.searchsorted(self.expanded, targets, side="left")
        picks = np.clip(picks, 1, len(self) - 1)
        return np.unique(np.concatenate([[0], picks, [len(self) - 1]]))


def warm_up() -> None:
    """Compile (or load) the numba functions before anything is timed."""
    occ = synthetic_grid(64, seed=1)
    pmap = prepare_map(occ)
    costs = pmap.block_costs(PARAMS)
    ((start, goal),) = random_pairs(occ, 1, seed=1)
    problem = PlanningProblem(start, goal, PARAMS)
    plan(pmap, problem, None, costs)
    plan(pmap, problem, float(Trees.of(pmap).betas[-1]), costs)


# --------------------------------------------------------------------------- cost figure


@dataclass
class CostMap:
    """Cost-vs-compression results of one map."""

    name: str
    shape: tuple[int, int]
    cells: int
    trees: int
    rows: list[dict]
    first: list[dict]
    within: dict | None
    within_median: dict | None
    uniform: float
    """Fraction of the depth l-1 nodes (2 x 2 blocks) with Delta I_Y = 0."""
    last_tree: dict


def compression_of(pmap: PlanningMap, beta: float | None) -> tuple[int, float]:
    vertices = int(pmap.leaves(beta).size)
    return vertices, vertices / pmap.grid.real_cells


def cost_map(name: str, occ: np.ndarray, n_pairs: int, n_samples: int, seed: int) -> CostMap:
    """Sweep the trees of one map over the pairs; bisect the two headline numbers."""
    pmap = prepare_map(occ)
    costs = pmap.block_costs(PARAMS)
    trees = Trees.of(pmap)
    problems = [PlanningProblem(s, g, PARAMS) for s, g in random_pairs(occ, n_pairs, seed)]
    optimal = np.array([plan(pmap, p, None, costs).path.cost for p in problems])

    evaluated: dict[int, dict] = {}
    pair_costs: dict[int, np.ndarray] = {}

    def evaluate(k: int, source: str) -> dict:
        if k not in evaluated:
            beta = float(trees.betas[k])
            ratios, feasible = [], []
            for problem in problems:
                path = plan(pmap, problem, beta, costs).path
                ratios.append(path.cost)
                feasible.append(path.feasible)
            pair_costs[k] = np.array(ratios)
            ratio = pair_costs[k] / optimal
            vertices, compression = compression_of(pmap, beta)
            evaluated[k] = {
                "map": name,
                "tree": k,
                "beta": beta,
                "expanded": int(trees.expanded[k]),
                "vertices": vertices,
                "compression": compression,
                "mean_ratio": float(ratio.mean()),
                "log10_mean_ratio": float(np.log10(ratio.mean())),
                "median_ratio": float(np.median(ratio)),
                "max_ratio": float(ratio.max()),
                "feasible_fraction": float(np.mean(feasible)),
                "source": source,
            }
        return evaluated[k]

    for k in trees.sample(n_samples):
        evaluate(int(k), "sweep")

    # Within 30 %: the mean (and the median) ratio never rises with k (Theorem 1), so
    # bisect between the sweep's trees.
    def first_within(key: str) -> dict | None:
        swept = sorted(evaluated)
        hits = [k for k in swept if evaluated[k][key] <= WITHIN]
        if not hits:
            return None
        high = hits[0]
        low = max((k for k in swept if k < high), default=None)
        if low is not None:
            while high - low > 1:
                mid = (low + high) // 2
                if evaluate(mid, "bisection")[key] <= WITHIN:
                    high = mid
                else:
                    low = mid
        return evaluated[high]

    within = first_within("mean_ratio")
    within_median = first_within("median_ratio")

    # First feasible tree per pair: feasibility never reverts as k grows.
    last = len(trees) - 1
    first = []
    for i, problem in enumerate(problems):

        def feasible(k: int, problem: PlanningProblem = problem) -> bool:
            return plan(pmap, problem, float(trees.betas[k]), costs).path.feasible

        if not feasible(last):
            k, beta, vertices, compression = None, None, pmap.grid.real_cells, 1.0
        else:
            low, high = -1, last
            while high - low > 1:
                mid = (low + high) // 2
                if feasible(mid):
                    high = mid
                else:
                    low = mid
            k, beta = high, float(trees.betas[high])
            vertices, compression = compression_of(pmap, beta)
        path = plan(pmap, problem, beta, costs).path
        first.append(
            {
                "map": name,
                "pair": i,
                "start": problem.start,
                "goal": problem.goal,
                "tree": k,
                "beta": beta,
                "vertices": vertices,
                "compression": compression,
                "first_cost": path.cost,
                "optimal_cost": float(optimal[i]),
            }
        )

    # Theorem 1, checked: per pair, J never rises along the trees, and J* is the least.
    ordered = np.array([pair_costs[k] for k in sorted(pair_costs)] + [optimal])
    rises = np.diff(ordered, axis=0) > 1e-12 * ordered[1:]
    if rises.any():
        raise AssertionError(f"{name}: an abstract cost rose with beta (Theorem 1)")

    # Prop. convQtreeSearch: T_beta -> T_W iff Delta I_Y > 0 on every node of depth l-1.
    depth = pmap.grid.levels - 1
    delta_y, _ = pmap.tables.at_depth(depth)
    real = real_node_mask(pmap.grid, depth)
    uniform = float(np.mean(delta_y[real] <= 0.0))

    rows = [evaluated[k] for k in sorted(evaluated)]
    rows.append(
        {
            "map": name,
            "tree": "T_W",
            "beta": None,
            "expanded": None,
            "vertices": pmap.grid.real_cells,
            "compression": 1.0,
            "mean_ratio": 1.0,
            "log10_mean_ratio": 0.0,
            "median_ratio": 1.0,
            "max_ratio": 1.0,
            "feasible_fraction": 1.0,
            "source": "finest",
        }
    )
    return CostMap(
        name=name,
        shape=occ.shape,
        cells=int(occ.size),
        trees=len(trees),
        rows=rows,
        first=first,
        within=within,
        within_median=within_median,
        uniform=uniform,
        last_tree=evaluated[last],
    )


def cost_maps(seed: int) -> list[tuple[str, np.ndarray]]:
    return [
        ("synthetic 128", synthetic_grid(128, seed)),
        ("synthetic 128 coarse", noise_grid(128, seed, 128 / 32)),
        ("turtlebot3_map", crop_known(load_ros_map("turtlebot3_map"))),
        ("depot", crop_known(load_ros_map("depot"))),
    ]


def plot_cost(results: list[CostMap], path: Path, machine: str) -> None:
    fig, axes = plt.subplots(2, 2, figsize=(11, 8.5), sharey=False)
    for ax, res in zip(axes.ravel(), results, strict=False):
        x = np.array([r["compression"] for r in res.rows])
        y = np.array([r["log10_mean_ratio"] for r in res.rows])
        ax.plot(100 * x, y, "o-", ms=3, lw=1.2, label="log10 mean J_beta / J*")
        median = np.log10([r["median_ratio"] for r in res.rows])
        ax.plot(100 * x, median, "-", color="0.55", lw=0.9, label="log10 median J_beta / J*")
        mean_first = np.mean([f["compression"] for f in res.first])
        ax.axvline(
            100 * mean_first, color="C3", ls="--", label=f"mean first feasible {mean_first:.1%}"
        )
        ax.axhline(np.log10(WITHIN), color="0.5", ls=":", label="within 30 % (ratio 1.3)")
        if res.within is not None:
            ax.axvline(
                100 * res.within["compression"],
                color="C2",
                ls="-.",
                lw=1,
                label=f"mean within 30 % at {res.within['compression']:.1%}",
            )
        ax.set_title(f"{res.name} ({res.shape[0]} x {res.shape[1]}, {len(res.first)} pairs)")
        ax.set_xlabel("compression: vertices / cells (%)")
        ax.set_ylabel("log10 mean J_beta / J*")
        ax.set_xlim(0, 101)
        ax.grid(alpha=0.3)
        ax.legend(fontsize=7.5, loc="upper right")
    fig.suptitle(
        "Cost vs compression (paper fig:aveCostVsCompression), eps 0.5, lambda (0.001, 1)\n"
        + machine,
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def write_csv(path: Path, rows: list[dict]) -> None:
    with path.open("w", newline="") as f:
        writer = csv.DictWriter(f, fieldnames=list(rows[0]))
        writer.writeheader()
        writer.writerows(rows)


def run_cost_figure(report: Report, args, machine: str) -> list[CostMap]:
    report("== cost vs compression (fig:aveCostVsCompression) ==")
    results = []
    for name, occ in cost_maps(args.seed):
        began = time.perf_counter()
        res = cost_map(name, occ, args.pairs, args.samples, args.seed)
        results.append(res)
        report(
            f"  {name}: {res.shape[0]} x {res.shape[1]}, {res.trees} distinct trees, "
            f"{len(res.rows) - 1} evaluated, {time.perf_counter() - began:.1f} s"
        )
    write_csv(RESULTS / "cost_vs_compression.csv", [r for res in results for r in res.rows])
    write_csv(
        RESULTS / "cost_vs_compression_first_feasible.csv",
        [f for res in results for f in res.first],
    )
    plot_cost(results, RESULTS / "cost_vs_compression.png", machine)
    report()
    header = (
        f"  {'map':<22} {'pairs':>5} {'trees':>5}  {'first feasible (mean [min-max])':<32} "
        f"{'J1/J* med':>9}  {'within 30 %: mean, median':>25}  {'last tree: compr, mean J/J*':>27}"
    )
    report(header)
    report("  " + "-" * (len(header) - 2))
    for res in results:
        comp = np.array([f["compression"] for f in res.first])
        j1 = np.median([f["first_cost"] / f["optimal_cost"] for f in res.first])
        first = f"{comp.mean():.1%} [{comp.min():.1%}-{comp.max():.1%}]"
        within = ", ".join(
            f"{row['compression']:.1%}" if row else "only T_W"
            for row in (res.within, res.within_median)
        )
        last = f"{res.last_tree['compression']:.1%}, {res.last_tree['mean_ratio']:.3g}"
        report(
            f"  {res.name:<22} {len(res.first):>5} {res.trees:>5}  {first:<32} "
            f"{j1:>9.3g}  {within:>25}  {last:>27}"
        )
    report(
        f"  the paper (its 128 x 128 map): first feasible {PAPER_FIRST}, within 30 % {PAPER_WITHIN}"
    )
    report("  first feasible = first tree with an epsilon-feasible path, per pair (exact, by")
    report("  bisection); J1/J* = its cost over the optimum; within 30 % = first tree with the")
    report("  mean (median) J_beta / J* <= 1.3 over the pairs; last tree = the largest T_beta")
    report("  (every node with a finite beta* expanded), short of T_W where uniform blocks are")
    report("  never split; trees = distinct T_beta, the root alone included.")
    return results


# --------------------------------------------------------------------------- time figure


def q_tree_leaves(pmap: PlanningMap, beta: float) -> np.ndarray:
    """Leaves of T_beta the paper's way: one Q pass bottom-up, Q-tree search top-down.

    ``Q(n) = max(Delta I_Y(n) - Delta I_X(n) / beta + sum_children Q(c), 0)``,
    Q = 0 on cells; Q-tree search expands from the root every node whose Q is
    positive. Returns the real leaves' node ids (level by level).
    """
    tables, grid = pmap.tables, pmap.grid
    levels = grid.levels
    q_values: list[np.ndarray] = [np.empty(0)] * levels
    below = None
    for depth in range(levels - 1, -1, -1):
        delta_y, delta_x = tables.at_depth(depth)
        q = delta_y - delta_x / beta
        if below is not None:
            rows, cols = q.shape
            q = q + below.reshape(rows, 2, cols, 2).sum(axis=(1, 3))
        q_values[depth] = below = np.maximum(q, 0.0)
    offsets = level_offsets(grid.layout)
    leaves = []
    # "The parent is expanded", for the tile roots (the levels above them always are).
    opened = np.ones((grid.layout.tile_rows, grid.layout.tile_cols), dtype=bool)
    for depth in range(levels + 1):
        here = opened if depth == 0 else np.repeat(np.repeat(opened, 2, axis=0), 2, axis=1)
        opened = here & (q_values[depth] > 0.0) if depth < levels else np.zeros_like(here)
        leaves.append(offsets[depth] + np.flatnonzero(here & ~opened & real_node_mask(grid, depth)))
    return np.concatenate(leaves)


def median_time(fn, repeats: int = REPEATS):
    times = []
    result = None
    for _ in range(repeats):
        began = time.perf_counter()
        result = fn()
        times.append(time.perf_counter() - began)
    return float(np.median(times)), result


@dataclass
class TimeGrid:
    side: int
    pairs: int
    pieces: dict[str, float]
    finest: float
    rows: list[dict]


def time_grid(side: int, n_pairs: int, n_samples: int, seed: int) -> TimeGrid:
    occ = synthetic_grid(side, seed)
    pieces = {}
    pieces["make_grid"], grid = median_time(lambda: make_grid(occ))
    pieces["information_tables"], tables = median_time(lambda: information_tables(grid))
    pieces["expansion_thresholds"], thresholds = median_time(lambda: expansion_thresholds(tables))
    pieces["uniform_blocks"], uniform = median_time(lambda: uniform_blocks(grid, tables.uniform))
    pmap = PlanningMap(grid=grid, tables=tables, thresholds=thresholds, uniform=uniform)
    # The bare cost table: the paper's example has no per-map lower bounds, so
    # the finest search here runs on the L1 bound alone (no landmarks).
    pieces["block_costs"], costs = median_time(lambda: block_costs(pmap.grid, PARAMS))
    trees = Trees.of(pmap)
    picks = trees.sample(n_samples)
    betas = [float(trees.betas[k]) for k in picks]

    cut, q_pass, vertices = [], [], []
    for beta in betas:
        t_cut, leaves = median_time(lambda beta=beta: pmap.leaves(beta))
        t_q, q_leaves = median_time(lambda beta=beta: q_tree_leaves(pmap, beta))
        if not np.array_equal(np.sort(leaves), np.sort(q_leaves)):
            raise AssertionError(f"side {side}, beta {beta}: Q pass and threshold cut differ")
        cut.append(t_cut)
        q_pass.append(t_q)
        vertices.append(leaves.size)

    problems = [PlanningProblem(s, g, PARAMS) for s, g in random_pairs(occ, n_pairs, seed)]
    finest = np.empty(len(problems))
    abstract = np.empty((len(problems), len(betas)))
    for i, problem in enumerate(problems):
        began = time.perf_counter()
        plan(pmap, problem, None, costs)
        finest[i] = time.perf_counter() - began
        for j, beta in enumerate(betas):
            began = time.perf_counter()
            plan(pmap, problem, beta, costs)
            abstract[i, j] = time.perf_counter() - began

    base = finest.mean()
    prep = pieces["make_grid"] + pieces["information_tables"] + pieces["block_costs"]
    rows = []
    for j, beta in enumerate(betas):
        service = abstract[:, j].mean()
        paper = prep + q_pass[j] + service - cut[j]
        upper = prep + pieces["expansion_thresholds"] + service
        rows.append(
            {
                "side": side,
                "tree": int(picks[j]),
                "beta": beta,
                "vertices": int(vertices[j]),
                "compression": vertices[j] / grid.real_cells,
                "finest_ms": 1e3 * base,
                "service_ms": 1e3 * service,
                "cut_ms": 1e3 * cut[j],
                "q_pass_ms": 1e3 * q_pass[j],
                "scratch_paper_ms": 1e3 * paper,
                "scratch_upper_ms": 1e3 * upper,
                "service_norm": service / base,
                "scratch_paper_norm": paper / base,
                "scratch_upper_norm": upper / base,
            }
        )
    return TimeGrid(side=side, pairs=len(problems), pieces=pieces, finest=base, rows=rows)


MODES = (
    ("service_norm", "service (tables, costs cached)"),
    ("scratch_paper_norm", "scratch, paper's steps (per-beta Q)"),
    ("scratch_upper_norm", "scratch, upper bound (beta* for all)"),
)


def beats_up_to(rows: list[dict], key: str) -> tuple[float | None, float | None]:
    """(compression of the last swept tree before the first ratio >= 1, that tree's).

    (None, first) when even the smallest tree is slower; (last, None) when no
    swept tree is. No interpolation: between two swept trees there may be none.
    """
    x = np.array([r["compression"] for r in rows])
    y = np.array([r[key] for r in rows])
    above = np.flatnonzero(y >= 1.0)
    if above.size == 0:
        return float(x[-1]), None
    k = int(above[0])
    return (float(x[k - 1]) if k else None), float(x[k])


def plot_time(results: list[TimeGrid], path: Path, machine: str, first_128: float | None) -> None:
    fig, axes = plt.subplots(1, 2, figsize=(12, 4.8))
    styles = {"service_norm": "-", "scratch_paper_norm": "--", "scratch_upper_norm": ":"}
    for ax, keys in zip(
        axes, (("scratch_paper_norm", "scratch_upper_norm"), ("service_norm",)), strict=True
    ):
        for i, res in enumerate(results):
            x = 100 * np.array([r["compression"] for r in res.rows])
            for key, label in MODES:
                if key in keys:
                    y = [r[key] for r in res.rows]
                    ax.plot(
                        x,
                        y,
                        styles[key],
                        color=f"C{i}",
                        marker="o",
                        ms=2.5,
                        lw=1.2,
                        label=f"{res.side} x {res.side}: {label}",
                    )
        ax.axhline(1.0, color="0.3", lw=0.8)
        if first_128 is not None:
            ax.axvline(
                100 * first_128,
                color="C3",
                ls="--",
                lw=0.8,
                label=f"128 x 128: mean first feasible ({first_128:.1%})",
            )
        ax.set_xlabel("compression: vertices / cells (%)")
        ax.set_ylabel("mean time / mean finest-resolution search time")
        ax.set_yscale("log")
        ax.set_xlim(0, 100)
        ax.grid(alpha=0.3, which="both")
        ax.legend(fontsize=7)
    axes[0].set_title("rebuilt from scratch for each beta (as the paper measured)")
    axes[1].set_title("as the service runs it (tables and block costs cached)")
    fig.suptitle(
        "Time vs compression (paper fig:aveTimeVsCompression), synthetic grids\n" + machine,
        fontsize=10,
    )
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)


def at_compression(res: TimeGrid, compression: float) -> dict:
    """The first swept tree at or above a compression (the last tree if none)."""
    for row in res.rows:
        if row["compression"] >= compression:
            return row
    return res.rows[-1]


def run_time_figure(report: Report, args, machine: str, first_128: float | None) -> list[TimeGrid]:
    report("== time vs compression (fig:aveTimeVsCompression) ==")
    results = []
    for side in args.sizes:
        began = time.perf_counter()
        res = time_grid(side, args.time_pairs, args.time_samples, args.seed)
        results.append(res)
        pieces = ", ".join(f"{k} {1e3 * v:.2f}" for k, v in res.pieces.items())
        report(
            f"  {side} x {side}: {res.pairs} pairs, {len(res.rows)} trees, finest search "
            f"{1e3 * res.finest:.2f} ms (mean); per-map pieces ms: {pieces}; "
            f"{time.perf_counter() - began:.1f} s"
        )
    write_csv(RESULTS / "time_vs_compression.csv", [r for res in results for r in res.rows])
    plot_time(results, RESULTS / "time_vs_compression.png", machine, first_128)
    report()
    report("  the abstraction beats the finest search (mean time ratio < 1) up to the compression")
    report("  of the last swept tree before the first one that does not (that one's in brackets):")
    report(f"  {'grid':<10} " + " ".join(f"{label:<38}" for _, label in MODES))
    for res in results:
        cells = []
        for key, _ in MODES:
            below, above = beats_up_to(res.rows, key)
            if below is None:
                cells.append(f"never (smallest tree {above:.1%})")
            elif below == res.rows[0]["compression"]:
                cells.append(f"root alone only (not at {above:.1%})")
            elif above is None:
                cells.append(f"every swept tree (up to {below:.1%})")
            else:
                cells.append(f"{below:.1%} (not at {above:.1%})")
        report(f"  {res.side:<10} " + " ".join(f"{c:<38}" for c in cells))
    first_col = []
    for res in results:
        low = res.rows[0]
        first_col.append(f"{res.side}: {low['scratch_paper_norm']:.2f}")
    report(
        "  from scratch at the smallest tree (the fixed cost of tables and costs, / finest): "
        + ", ".join(first_col)
    )
    report(f"  the paper, 512 x 512 from scratch: benefit up to {PAPER_BEATS_512}")
    for res in results:
        if res.side == 128 and first_128 is not None:
            row = at_compression(res, first_128)
            report(
                f"  128 x 128 at its mean first feasible compression ({first_128:.1%}; swept tree "
                f"at {row['compression']:.1%}): time / finest = "
                f"{row['scratch_paper_norm']:.2f} from scratch (paper's steps), "
                f"{row['scratch_upper_norm']:.2f} (upper bound), {row['service_norm']:.2f} cached; "
                "the paper: lower than the finest search"
            )
    return results


# --------------------------------------------------------------------------- main


def interpret(report: Report, costs: list[CostMap], times: list[TimeGrid]) -> None:
    report("== interpretation ==")
    for res in costs:
        comp = np.mean([f["compression"] for f in res.first])
        within = f"at {res.within['compression']:.0%}" if res.within else "only at T_W"
        median = f"{res.within_median['compression']:.0%}" if res.within_median else "T_W"
        split = res.rows[1]["compression"] if len(res.rows) > 2 else 1.0
        report(
            f"  {res.name}: first feasible path at {comp:.0%} of the cells on average (paper "
            f"{PAPER_FIRST}); mean cost within 30 % {within} (median: {median}; paper "
            f"{PAPER_WITHIN}); the first split tree already holds {split:.0%} of the cells, "
            f"the largest T_beta {res.last_tree['compression']:.0%}."
        )
    uniform = ", ".join(f"{res.name} {res.uniform:.0%}" for res in costs)
    report("  The mean ratio is dominated by pairs still without a feasible path (J ~ M), so it")
    report("  gets within 30 % only where the last pair turns feasible. Beyond the largest")
    report("  T_beta the ratio stays above 1 until T_W: Prop. convQtreeSearch gives T_W as")
    report("  beta -> inf only if Delta I_Y > 0 on every 2 x 2 block (the paper ensured it);")
    report(f"  here uniform 2 x 2 blocks make up {uniform}, never split,")
    report("  and a path through a block pays for all its cells. Checked on every map and")
    report("  pair: the abstract cost never rises with beta (Theorem 1).")
    for res in times:
        parts = []
        for key in ("scratch_paper_norm", "scratch_upper_norm", "service_norm"):
            below, _ = beats_up_to(res.rows, key)
            if below is None:
                parts.append("never")
            elif below == res.rows[0]["compression"]:
                parts.append("the root alone only")
            else:
                parts.append(f"{below:.0%}")
        report(
            f"  {res.side} x {res.side}: abstraction + search beats the finest search up to "
            f"{parts[0]} of the cells rebuilt the paper's way ({parts[1]} with the upper "
            f"bound), up to {parts[2]} with the tables cached (the paper, 512: "
            f"{PAPER_BEATS_512} from scratch)."
        )


def main(argv: list[str] | None = None) -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--pairs", type=int, default=200, help="pairs per map, cost figure")
    parser.add_argument("--samples", type=int, default=40, help="trees swept, cost figure")
    parser.add_argument("--time-pairs", type=int, default=100, help="pairs per grid, time figure")
    parser.add_argument("--time-samples", type=int, default=25, help="trees swept, time figure")
    parser.add_argument("--sizes", type=int, nargs="+", default=[128, 256, 512])
    parser.add_argument("--seed", type=int, default=0)
    parser.add_argument("--quick", action="store_true", help="20 pairs, 10 time pairs")
    args = parser.parse_args(argv)
    if args.quick:
        args.pairs, args.time_pairs = 20, 10

    began = time.perf_counter()
    RESULTS.mkdir(parents=True, exist_ok=True)
    report = Report()
    machine = describe_machine()
    for line in machine:
        report(line)
    warm_up()
    report(f"warm-up done in {time.perf_counter() - began:.1f} s")
    report()
    short = f"{machine[0].removeprefix('machine: ')}"
    costs = run_cost_figure(report, args, short)
    report()
    syn = [c for c in costs if c.name == "synthetic 128"]
    first_128 = float(np.mean([f["compression"] for f in syn[0].first])) if syn else None
    times = run_time_figure(report, args, short, first_128)
    report()
    interpret(report, costs, times)
    report()
    written = sorted(p.name for p in RESULTS.glob("*_vs_compression*"))
    report(f"wrote {', '.join(written)} and paper_figures.txt to {RESULTS}")
    report(f"total time {time.perf_counter() - began:.1f} s")
    report.save(RESULTS / "paper_figures.txt")


if __name__ == "__main__":
    main()
