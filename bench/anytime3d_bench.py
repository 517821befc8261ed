"""3-D: Moving AI's voxel benchmark, the peer's side of issue 23's table.

Run from the repository root::

    python bench/anytime3d_bench.py [--pairs 3] [--map FILE.3dmap] [--save FILE]

The map (default ``../shared/maps/movingai3d/A1.3dmap``, 896 x 390 x 255 voxels,
123 k blocked; see ``../shared/maps/SOURCES.md``) is read with :mod:`mapio` and made
dense (``VoxelMap.dense``) for the peer. Its pairs come from the map's ``.3dscen``:
both ends in the largest free component of the 6-connected voxel graph, the longest
first by the scenario's length. Those lengths are for 26-connected moves, so they
choose pairs and nothing else; the paper's costs are 6-connected.

The peer is scikit-image's ``MCP`` (Dijkstra on an N-dimensional array) restricted to
the six face offsets, on c(x) of eq. 3 at the default :class:`CostParameters`
(:func:`planner_core.occupancy_costs`), with the cells above epsilon impassable: where
a feasible path exists its optimum is the planner's (Prop. 2: J < M exactly then).
Its set-up (``MCP(...)``, once per map) is reported apart from each pair's search
(``find_costs`` to the goal, then ``traceback``), as the planner's preparation is
apart from its runs. Per pair: the search's time, the optimal cost (start and goal
included, as the planner counts them), the path's voxels and the voxels the search
settled. Peak resident memory is reported after the read and after the peer.

The planner's columns (first feasible path, whole run, the T_W search, and the 2-D
ratio beside the 3-D one) come with the 3-D core; until then this prints the peer's
numbers they will be set against.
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

A1 = MAPS_DIR / "movingai3d" / "A1.3dmap"
PARAMS = CostParameters()
FACE_OFFSETS = [(1, 0, 0), (-1, 0, 0), (0, 1, 0), (0, -1, 0), (0, 0, 1), (0, 0, -1)]
"""The 6-connected moves of the paper's voxel graph (face adjacency)."""

Voxel = tuple[int, int, int]


def peak_rss_mib() -> float:
    """This process's peak resident set so far (Linux reports kilobytes)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024


def long_pairs(scenario: Path, free: np.ndarray, n: int) -> list[tuple[Voxel, Voxel, float]]:
    """The ``n`` longest ``.3dscen`` pairs with both ends in the largest 6-connected free
    component, with their 26-connected lengths."""
    labels, _ = ndimage.label(free, structure=ndimage.generate_binary_structure(3, 1))
    sizes = np.bincount(labels.ravel())
    sizes[0] = 0
    largest = int(np.argmax(sizes))
    rows = np.loadtxt(scenario, skiprows=2, ndmin=2)  # "version 1", the map's name
    starts, goals = rows[:, 0:3].astype(np.int64), rows[:, 3:6].astype(np.int64)
    inside = (labels[tuple(starts.T)] == largest) & (labels[tuple(goals.T)] == largest)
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


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    parser.add_argument("--pairs", type=int, default=3, help="longest scenario pairs (3)")
    parser.add_argument("--map", type=Path, default=A1, help="a Moving AI .3dmap (A1)")
    parser.add_argument("--save", type=Path, help="also write the report to this file")
    args = parser.parse_args()
    report = Report()
    for line in describe_machine():
        report(line)

    began = time.perf_counter()
    data = args.map.read_bytes()
    voxel_map = read_voxel_map(data, max_voxels=None, max_blocks=None)
    read_s = time.perf_counter() - began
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

    for side in (16, 32, 64):
        held, tiles = tiles_with_blocked_voxels(voxel_map, side)
        report(
            f"tiles of {side}^3 holding a blocked voxel: {held:,} of {tiles:,} "
            f"({held * side**3 / voxels:.1%} of the box)"
        )
    free = occupancy <= PARAMS.epsilon
    pairs = long_pairs(Path(f"{args.map}.3dscen"), free, args.pairs)
    costs = occupancy_costs(occupancy, PARAMS, np.inf)
    del occupancy, free
    began = time.perf_counter()
    peer = MCP(costs, offsets=FACE_OFFSETS)
    setup_s = time.perf_counter() - began
    report(f"MCP set-up (once per map): {setup_s:.1f} s; peak RSS {peak_rss_mib():,.0f} MiB")
    report()
    report(
        f"{'start':>15} {'goal':>15} {'26-len':>7} {'MCP s':>7} {'optimal cost':>13} "
        f"{'path':>6} {'settled':>10}"
    )
    seconds = []
    for start, goal, length in pairs:
        began = time.perf_counter()
        cumulative, _ = peer.find_costs([start], [goal])
        path = peer.traceback(goal)
        seconds.append(time.perf_counter() - began)
        optimum = float(cumulative[goal])
        walked = float(sum(costs[v] for v in path))
        assert np.isclose(walked, optimum, rtol=1e-9), (walked, optimum)
        settled = int(np.count_nonzero(np.isfinite(cumulative)))
        report(
            f"{','.join(map(str, start)):>15} {','.join(map(str, goal)):>15} {length:7.1f} "
            f"{seconds[-1]:7.1f} {optimum:13.6f} {len(path):6d} {settled:10,d}"
        )
    report()
    report(
        f"MCP per pair: median {statistics.median(seconds):.1f} s, worst {max(seconds):.1f} s; "
        f"peak RSS {peak_rss_mib():,.0f} MiB ({peak_rss_mib() * 2**20 / voxels:.0f} bytes "
        f"per voxel)"
    )
    report("planner: its columns come with the 3-D core (issue 23); planner_core is 2-D")
    if args.save:
        report.save(args.save)


if __name__ == "__main__":
    main()
