"""Optimal paths on a leaf graph: abstract paths and the finest-resolution path.

Paper, eq. ``eq:abstractPathProblem``: the abstract path minimises
``J = sum_{z in path} 2^(d r(z)) V(z)`` (eq. ``eq:abstractObjectiveFunction``),
the block costs of every vertex on it, start and goal included. On T_W, where
every leaf is a cell, this is the finest-resolution path problem
(eq. ``eq:FRPpathProblem``): the optimal 4-connected, vertex-weighted grid path.
By Prop. ``prop:epsFeasibleAbsPath``, ``J < M`` exactly when the path is
epsilon-feasible.

The search is Dijkstra's algorithm on the implicit graph of
:mod:`planner_core.graph`, compiled with numba, stopped when the goal is
settled. An upper bound on J (a previous, coarser path's cost: Theorem
``thm:monotonicCost``) prunes every label above it.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from planner_core.grid import level_offsets, node_blocks
from planner_core.graph import block_of, neighbours

__all__ = ["Path", "SearchWorkspace", "shortest_path"]


@dataclass(frozen=True, eq=False)
class Path:
    """An optimal path on a leaf graph.

    Attributes
    ----------
    nodes : ndarray of int64
        Node ids of the blocks, start first.
    blocks : ndarray of int64, shape (n, 3)
        ``(row, col, size)`` of each block: its top-left cell and side.
    cost : float
        J, the sum of the blocks' costs, start and goal included.
    feasible : bool
        ``J < M``: every cell of every block is epsilon-feasible.
    """

    nodes: np.ndarray
    blocks: np.ndarray
    cost: float
    feasible: bool


class SearchWorkspace:
    """Per-map scratch arrays for repeated searches (labels, predecessors).

    Labels are reset after each search for the cells it touched only, so a
    search on a small tree of a large map costs what the small tree costs.
    """

    def __init__(self, height: int, width: int) -> None:
        self.dist = np.full(height * width, np.inf)
        self.pred = np.empty(height * width, dtype=np.int32)
        self.touched = np.empty(height * width, dtype=np.int32)


@numba.njit(cache=True)
def _dijkstra(raster, cost, offsets, levels, start, goal, bound, dist, pred, touched):
    height, width = raster.shape
    out = np.empty(4 * (height + width) + 4, dtype=np.int64)
    keys = np.empty(1024)
    items = np.empty(1024, dtype=np.int64)
    size = 0

    row, col, _ = block_of(start, offsets, levels)
    origin = row * width + col
    dist[origin] = cost[start]
    pred[origin] = -1
    touched[0] = origin
    n_touched = 1
    keys[0] = cost[start]
    items[0] = start
    size = 1
    found = np.inf

    while size > 0:
        label = keys[0]
        node = items[0]
        size -= 1
        if size > 0:  # sift the last item down from the root
            k, v = keys[size], items[size]
            i = 0
            while True:
                child = 2 * i + 1
                if child >= size:
                    break
                if child + 1 < size and keys[child + 1] < keys[child]:
                    child += 1
                if keys[child] >= k:
                    break
                keys[i] = keys[child]
                items[i] = items[child]
                i = child
            keys[i] = k
            items[i] = v

        row, col, _ = block_of(node, offsets, levels)
        here = row * width + col
        if label > dist[here]:
            continue
        if node == goal:
            found = label
            break
        count = neighbours(node, raster, offsets, levels, out)
        for n in range(count):
            other = out[n]
            other_row, other_col, _ = block_of(other, offsets, levels)
            there = other_row * width + other_col
            candidate = label + cost[other]
            if candidate < dist[there] and candidate <= bound:
                if dist[there] == np.inf:
                    touched[n_touched] = there
                    n_touched += 1
                dist[there] = candidate
                pred[there] = here
                if size == keys.shape[0]:
                    keys = np.concatenate((keys, np.empty(size)))
                    items = np.concatenate((items, np.empty(size, dtype=np.int64)))
                i = size
                size += 1
                while i > 0:  # sift up
                    parent = (i - 1) // 2
                    if keys[parent] <= candidate:
                        break
                    keys[i] = keys[parent]
                    items[i] = items[parent]
                    i = parent
                keys[i] = candidate
                items[i] = other

    steps = 0
    if found < np.inf:
        row, col, _ = block_of(goal, offsets, levels)
        cell = row * width + col
        while cell >= 0:
            steps += 1
            cell = pred[cell]
    route = np.empty(steps, dtype=np.int64)
    if found < np.inf:
        row, col, _ = block_of(goal, offsets, levels)
        cell = row * width + col
        for s in range(steps - 1, -1, -1):
            route[s] = raster[cell // width, cell % width]
            cell = pred[cell]
    for t in range(n_touched):
        dist[touched[t]] = np.inf
    return found, route


def shortest_path(
    raster: np.ndarray,
    cost: np.ndarray,
    big_m: float,
    levels: int,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    bound: float = np.inf,
    workspace: SearchWorkspace | None = None,
) -> Path | None:
    """The optimal path on the leaf graph painted in ``raster``.

    Parameters
    ----------
    raster : ndarray of int32, shape (height, width)
        The leaf id of every real cell (:func:`planner_core.graph.paint_leaves`).
    cost : ndarray of float64
        Block cost of every node id (:class:`planner_core.costs.BlockCosts`).
    big_m : float
        M, for the feasibility flag.
    levels : int
        l, the quadtree depth.
    start, goal : tuple of int
        Real cells ``(row, col)``; the path runs between the leaves holding them.
    bound : float, optional
        Prune labels above it; if the optimum lies above it, return None.
    workspace : SearchWorkspace, optional
        Scratch arrays to reuse; made afresh when omitted.

    Returns
    -------
    Path or None
        None only when ``bound`` cuts every path.
    """
    height, width = raster.shape
    if workspace is None:
        workspace = SearchWorkspace(height, width)
    first = int(raster[start])
    last = int(raster[goal])
    found, route = _dijkstra(
        raster,
        cost,
        level_offsets(levels),
        levels,
        first,
        last,
        float(bound),
        workspace.dist,
        workspace.pred,
        workspace.touched,
    )
    if not np.isfinite(found):
        return None
    rows, cols, sizes = node_blocks(route, levels)
    return Path(
        nodes=route,
        blocks=np.stack([rows, cols, sizes], axis=1),
        cost=float(found),
        feasible=bool(found < big_m),
    )
