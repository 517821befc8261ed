"""3-D: Moving AI's voxel benchmark, issue 23's table, the peer measured in the same run.

Run from the repository root::

    python bench/anytime3d_bench.py [--pairs 3] [--scales 4 2 1] [--map FILE.3dmap]
                                    [--save FILE]

The map (default ``../shared/maps/movingai3d/A1.3dmap``, 896 x 390 x 255 voxels,
123 k blocked; see ``../shared/maps/SOURCES.md``) is read with :mod:`mapio` and prepared
for the planner from its blocks (:mod:`planner_core.sparse`: the blocks and their
ancestors, never the box), with the time, bytes and peak resident memory that takes; then
made dense (``VoxelMap.dense``) for the peer. Pairs come from the map's ``.3dscen``: both
ends in the largest free component of the 6-connected voxel graph, the longest first by
the scenario's length. Those lengths are for 26-connected moves, so they choose pairs
and nothing else; the paper's costs are 6-connected.

The peer is scikit-image's ``MCP`` (Dijkstra on an N-dimensional array) restricted to
the six face offsets, on c(x) of eq. 3 at the default :class:`CostParameters`
(:func:`planner_core.occupancy_costs`), with the cells above epsilon impassable: where
a feasible path exists its optimum is the planner's (Prop. 2: J < M exactly then).
Its set-up (``MCP(...)``, once per map) is apart from each pair's search (``find_costs``
to the goal, then ``traceback``), as the planner's preparation is apart from its runs.

The table is made at ``1/F`` of the map's resolution for each F of ``--scales`` (1: the
map as read): a coarse voxel is blocked when any of its ``F^3`` voxels is, the pairs are
the ``.3dscen`` pairs divided by F, again the longest in the largest free component. Per
pair: the planner's first feasible path (J < M) and whole run to the optimum
(:func:`planner_core.anytime.volume_refinements`), its own T_W search alone
(:func:`planner_core.finest.sparse_finest_path`), and MCP; the optimum must equal MCP's.

The paper's hypothesis (Sec. DISCUSSION: the benefit grows with the dimension) is put as
the ratio first feasible / T_W search in 3-D beside the same ratio in 2-D, on a 2-D map of
the same cells and occupancy: the volume's z-slices laid side by side in a grid of tiles,
every slice's cells as they are (so the two maps have the same number of blocked cells),
planned by the same code with d = 2; each 3-D pair's ends are put at their places in
their slices. At full size MCP needs ~9 GB and ~100 s a pair.
"""

from __future__ import annotations

import argparse
import resource
import statistics
import time
from pathlib import Path

import numpy as np
from maps import MAPS_DIR, Report, describe_machine
from scipy import ndimage
from skimage.graph import MCP

from mapio import VoxelMap, read_voxel_map
from planner_core import CostParameters, occupancy_costs
from planner_core.anytime import volume_refinements
from planner_core.finest import sparse_finest_path
from planner_core.sparse import sparse_costs, sparse_forest, sparse_thresholds

A1 = MAPS_DIR / "movingai3d" / "A1.3dmap"
PARAMS = CostParameters()
FACE_OFFSETS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
"""The 6-connected moves of the paper's voxel graph (face adjacency)."""

Voxel = tuple[int, int, int]


def peak_rss_mib() -> float:
    """This process's peak resident set so far (Linux reports kilobytes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def largest_component(free: np.ndarray) -> np.ndarray:
    """The cells of the largest face-connected free component (any dimension)."""
    labels, _ = ndimage.label(free, structure=ndimage.generate_binary_structure(free.ndim, 1))
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    return labels == int(np.argmax(sizes))


def long_pairs(
    scenario: Path, free: np.ndarray, n: int, scale: int = 1
) -> list[tuple[Voxel, Voxel, float]]:
    """The ``n`` longest ``.3dscen`` pairs with both ends in the largest 6-connected free
    component, with their 26-connected lengths; ends divided by ``scale`` (``free`` is the
    map at that scale)."""
    largest = largest_component(free)
    rows = np.loadtxt(scenario, skiprows=2, ndmin=2)  # "version 1", the map's name
    starts, goals = rows[:, 0:3].astype(np.int64) // scale, rows[:, 3:6].astype(np.int64) // scale
    within = (starts < free.shape).all(axis=1) & (goals < free.shape).all(axis=1)
    starts, goals, rows = starts[within], goals[within], rows[within]
    inside = largest[tuple(starts.T)] & largest[tuple(goals.T)]
    order = [k for k in np.argsort(-rows[:, 6], kind="stable") if inside[k]][:n]
    return [
        (tuple(map(int, starts[k])), tuple(map(int, goals[k])), float(rows[k, 6])) for k in order
    ]


def tiles_with_blocked_voxels(voxel_map: VoxelMap, side: int) -> tuple[int, int]:
    """Of the box's tiles of ``side``^3 voxels, how many hold a blocked voxel, and how many
    there are: what memory that follows the blocks, not the box, would hold densely."""
    blocked = voxel_map.blocks[voxel_map.probabilities > PARAMS.epsilon]
    # An aligned block no larger than a tile lies in the one tile holding its corner.
    assert int(np.max(1 << blocked[:, 3], initial=1)) <= side, "a blocked block spans tiles"
    tiles = np.unique(blocked[:, :3] // side, axis=0)
    return len(tiles), int(np.prod([-(-n // side) for n in voxel_map.shape]))


def coarse(blocked: np.ndarray, scale: int) -> np.ndarray:
    """A boolean volume at ``1/scale`` of its resolution: a voxel is blocked when any of the
    ``scale^d`` it covers is (the last partial layers dropped)."""
    if scale == 1:
        return blocked
    kept = tuple(n // scale * scale for n in blocked.shape)
    view = blocked[tuple(slice(0, n) for n in kept)]
    split = tuple(x for n in kept for x in (n // scale, scale))
    return view.reshape(split).any(axis=tuple(range(1, 2 * blocked.ndim, 2)))


def slices_side_by_side(volume: np.ndarray) -> tuple[np.ndarray, int]:
    """The z-slices of an ``(X, Y, Z)`` volume laid out as a 2-D grid of ``X x Y`` tiles,
    ``per_row`` to a row (the grid's last row padded with blocked cells where it runs
    short), and ``per_row``."""
    x, y, z = volume.shape
    per_row = int(np.ceil(np.sqrt(z * x / y)))  # about square
    rows = -(-z // per_row)
    flat = np.ones((rows * x, per_row * y), dtype=volume.dtype)
    for k in range(z):
        r, c = divmod(k, per_row)
        flat[r * x : (r + 1) * x, c * y : (c + 1) * y] = volume[:, :, k]
    return flat, per_row


def in_slices(voxel: Voxel, x: int, y: int, per_row: int) -> tuple[int, int]:
    """Where a voxel lies on :func:`slices_side_by_side`'s 2-D map."""
    r, c = divmod(voxel[2], per_row)
    return r * x + voxel[0], c * y + voxel[1]


class Prepared:
    """A map prepared for the planner (any dimension, held sparsely: its blocks and their
    ancestors), with what preparing it took."""

    def __init__(self, blocks: np.ndarray, values: np.ndarray, shape: tuple[int, ...]) -> None:
        began = time.perf_counter()
        self.sparse = sparse_forest(blocks, values, 0.0, shape)
        self.thresholds = sparse_thresholds(self.sparse)
        self.costs = sparse_costs(self.sparse, PARAMS)
        self.seconds = time.perf_counter() - began
        held = (
            self.thresholds.beta_star,
            self.thresholds.node_beta,
            self.thresholds.order,
            self.thresholds.rank,
            self.costs.infeasible,
            self.costs.units,
            self.costs.cell_infeasible,
            self.costs.cell_units,
            self.costs.feasibility.leaves,
            self.costs.feasibility.component,
        )
        self.nbytes = self.sparse.nbytes + sum(a.nbytes for a in held)

    @classmethod
    def of_blocked(cls, blocked: np.ndarray) -> Prepared:
        """From a boolean array: every blocked cell a block of its own."""
        cells = np.argwhere(blocked)
        blocks = np.column_stack([cells, np.zeros(len(cells), dtype=np.int64)])
        return cls(blocks, np.ones(len(cells)), blocked.shape)

    def run(self, start: tuple[int, ...], goal: tuple[int, ...]) -> dict[str, float]:
        """The anytime run (first feasible, whole), then the T_W search alone."""
        began = time.perf_counter()
        first = first_vertices = None
        for refinement in volume_refinements(self.sparse, self.thresholds, self.costs, start, goal):
            if first is None and refinement.path.feasible:
                first = time.perf_counter() - began
                first_vertices = refinement.vertices
        whole = time.perf_counter() - began
        began = time.perf_counter()
        optimum, settled = sparse_finest_path(self.costs, start, goal)
        finest = time.perf_counter() - began
        assert refinement.path.exact_cost == optimum.exact_cost
        assert first is not None, "the pairs are in one free component"
        return {
            "first": first,
            "first_vertices": first_vertices,
            "whole": whole,
            "finest": finest,
            "settled": settled,
            "cost": optimum.cost,
        }


def peer_search(
    peer: MCP, costs: np.ndarray, start: Voxel, goal: Voxel
) -> tuple[float, float, int]:
    """MCP from ``start`` to ``goal``: seconds, optimal cost (start and goal included), the
    voxels it settled."""
    began = time.perf_counter()
    cumulative, _ = peer.find_costs([start], [goal])
    path = peer.traceback(goal)
    seconds = time.perf_counter() - began
    optimum = float(cumulative[goal])
    walked = float(sum(costs[v] for v in path))
    assert np.isclose(walked, optimum, rtol=1e-9), (walked, optimum)
    return seconds, optimum, int(np.count_nonzero(np.isfinite(cumulative)))


def planner_table(
    report: Report,
    blocked: np.ndarray,
    scenario: Path,
    scale: int,
    n: int,
    prepared: Prepared | None = None,
) -> None:
    """The issue's table on the map at ``1/scale``: the planner, its T_W search and MCP in
    3-D, and the same planner on the slices side by side in 2-D. ``prepared``: the map as
    read, at full size (otherwise prepared here from ``blocked``)."""
    volume = coarse(blocked, scale)
    x, y, z = volume.shape
    pairs = long_pairs(scenario, ~volume, n, scale)
    report(
        f"A1 at 1/{scale}: {x} x {y} x {z} = {volume.size:,} voxels, {int(volume.sum()):,} "
        f"blocked ({volume.mean():.2%}); {len(pairs)} pairs"
    )
    if prepared is None:
        prepared = Prepared.of_blocked(volume)
        report(
            f"  planner prepared in {prepared.seconds:.2f} s: {prepared.sparse.nodes.size:,} "
            f"nodes, {prepared.nbytes / 2**20:,.1f} MiB"
        )
    costs = occupancy_costs(volume.astype(np.float64), PARAMS, np.inf)
    began = time.perf_counter()
    peer = MCP(costs, offsets=FACE_OFFSETS)
    report(f"  MCP set-up {time.perf_counter() - began:.1f} s")
    flat, per_row = slices_side_by_side(volume)
    flat_prepared = Prepared.of_blocked(flat)
    flat_free = largest_component(~flat)
    report(
        f"  2-D counterpart: the {z} slices side by side, {flat.shape[0]} x {flat.shape[1]} = "
        f"{flat.size:,} cells ({flat.size - volume.size:,} of padding, blocked), "
        f"{int(flat.sum()) - (flat.size - volume.size):,} blocked; prepared in "
        f"{flat_prepared.seconds:.2f} s"
    )
    report(
        f"  {'start':>12} {'goal':>12} {'first ms':>9} {'(vert.)':>8} {'whole ms':>9} "
        f"{'T_W ms':>8} {'MCP ms':>9} {'first/MCP':>9} {'first/T_W':>9} {'whole/MCP':>9} "
        f"{'2-D f/T_W':>9}"
    )
    # Once untimed, so that no pair pays for loading the compiled kernels.
    prepared.run(*pairs[0][:2])
    flat_prepared.run(*(in_slices(v, x, y, per_row) for v in pairs[0][:2]))
    rows = []
    for start, goal, _ in pairs:
        run = prepared.run(start, goal)
        mcp_s, mcp_cost, _ = peer_search(peer, costs, start, goal)
        # The planner sums costs in quanta of 2^-34 at 89 M cells: relative 1e-8 apart.
        assert np.isclose(run["cost"], mcp_cost, rtol=1e-6), (run["cost"], mcp_cost)
        a, b = in_slices(start, x, y, per_row), in_slices(goal, x, y, per_row)
        flat_ratio = float("nan")
        if flat_free[a] and flat_free[b]:
            flat_run = flat_prepared.run(a, b)
            flat_ratio = flat_run["first"] / flat_run["finest"]
        row = {
            "first/MCP": run["first"] / mcp_s,
            "first/T_W": run["first"] / run["finest"],
            "whole/MCP": run["whole"] / mcp_s,
            "2-D": flat_ratio,
        }
        rows.append(row)
        report(
            f"  {','.join(map(str, start)):>12} {','.join(map(str, goal)):>12} "
            f"{1e3 * run['first']:9.1f} {run['first_vertices']:8,d} {1e3 * run['whole']:9.1f} "
            f"{1e3 * run['finest']:8.1f} {1e3 * mcp_s:9.1f} {row['first/MCP']:9.1e} "
            f"{row['first/T_W']:9.3f} {row['whole/MCP']:9.1e} {flat_ratio:9.3f}"
        )
    for key in ("first/MCP", "first/T_W", "whole/MCP", "2-D"):
        values = [r[key] for r in rows if np.isfinite(r[key])]
        if values:
            report(f"  {key}: median {statistics.median(values):.2g}, worst {max(values):.2g}")
    report("  every optimum equals MCP's (relative 1e-6: the planner sums in quanta)")
    report()


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=3, help="longest scenario pairs (3)")
    parser.add_argument("--map", type=Path, default=A1, help="a Moving AI .3dmap (A1)")
    parser.add_argument("--save", type=Path, help="also write the report to this file")
    parser.add_argument(
        "--scales", type=int, nargs="*", default=[4, 2, 1], help="the table at 1/F (4 2 1)"
    )
    args = parser.parse_args()
    report = Report()
    for line in describe_machine():
        report(line)

    began = time.perf_counter()
    data = args.map.read_bytes()
    voxel_map = read_voxel_map(data, max_voxels=None, max_blocks=None)
    read_s = time.perf_counter() - began
    prepared = Prepared(voxel_map.blocks, voxel_map.probabilities, voxel_map.shape)
    assert voxel_map.default == 0.0, "a .3dmap's unlisted voxels are free"
    prepared_rss = peak_rss_mib()
    began = time.perf_counter()
    occupancy = voxel_map.dense(voxel_map.total_voxels)
    dense_s = time.perf_counter() - began
    voxels = occupancy.size
    as_read = voxel_map.blocks.nbytes + voxel_map.probabilities.nbytes
    report(
        f"map {args.map.name}: {' x '.join(map(str, occupancy.shape))} = {voxels / 1e6:.1f} M "
        f"voxels, {voxel_map.count_voxels().blocked:,} blocked; read {read_s:.1f} s "
        f"({as_read / voxels:.4f} bytes per voxel as read), dense {dense_s:.1f} s; "
        f"peak RSS {peak_rss_mib():,.0f} MiB"
    )

    report(
        f"planner: read and prepared (sparse: the blocks and their ancestors; tables, "
        f"thresholds, costs, free components) in "
        f"{read_s + prepared.seconds:.2f} s, {prepared.sparse.nodes.size:,} nodes, "
        f"{prepared.nbytes / 2**20:,.1f} MiB ({prepared.nbytes / voxels:.3f} bytes per voxel, "
        f"{prepared.nbytes / prepared.sparse.nodes.size:.0f} per node); peak RSS after "
        f"reading and preparing {prepared_rss:,.0f} MiB"
    )
    for side in (16, 32, 64):
        held, tiles = tiles_with_blocked_voxels(voxel_map, side)
        report(
            f"tiles of {side}^3 holding a blocked voxel: {held:,} of {tiles:,} "
            f"({held * side**3 / voxels:.1%} of the box)"
        )
    report()
    blocked = occupancy > PARAMS.epsilon
    scenario = Path(f"{args.map}.3dscen")
    del occupancy
    for scale in args.scales:
        full = prepared if scale == 1 else None
        planner_table(report, blocked, scenario, scale, args.pairs, full)
    report(f"peak RSS of the run {peak_rss_mib():,.0f} MiB (the peer's dense volumes)")
    if args.save:
        report.save(args.save)


if __name__ == "__main__":
    main()
