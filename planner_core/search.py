"""Optimal paths on a leaf graph: abstract paths and the finest-resolution path.

Paper, eq. ``eq:abstractPathProblem``: the abstract path minimises
``J = sum_{z in path} 2^(d r(z)) V(z)`` (eq. ``eq:abstractObjectiveFunction``),
the block costs of every vertex on it, start and goal included. On T_W, where
every leaf is a cell, this is the finest-resolution path problem
(eq. ``eq:FRPpathProblem``): the optimal 4-connected, vertex-weighted grid path.
By Prop. ``prop:epsFeasibleAbsPath``, ``J < M`` exactly when the path is
epsilon-feasible.

The search is A* on the implicit graph of :mod:`planner_core.graph`,
compiled with numba, stopped when the goal is settled. Its heuristic is the
cheapest feasible cell cost times the L1 distance from a block to the goal
cell: the blocks after a vertex hold a 4-connected chain of at least that many
cells, so it is admissible and consistent, and the path found is optimal.
An upper bound on J (a previous, coarser path's cost: Theorem
``thm:monotonicCost``) prunes every label above it. Costs are summed exactly
(:class:`planner_core.costs.BlockCosts`), so that bound is exact too.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from planner_core.costs import BlockCosts
from planner_core.graph import LeafRaster, neighbours
from planner_core.grid import node_blocks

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
    exact_cost : tuple of int
        J exactly, as ``(infeasible cells, feasible quanta)``
        (:class:`planner_core.costs.BlockCosts`).
    feasible : bool
        ``J < M``: every cell of every block is epsilon-feasible.
    """

    nodes: np.ndarray
    blocks: np.ndarray
    cost: float
    exact_cost: tuple[int, int]
    feasible: bool


_UNSET = np.iinfo(np.int64).max


class SearchWorkspace:
    """Per-map scratch arrays for repeated searches (labels, predecessors).

    A label is a path cost as the exact pair (infeasible cells, feasible
    quanta) of :class:`planner_core.costs.BlockCosts`, compared
    lexicographically: M exceeds every feasible path's cost, so that order is
    the order of J. Labels are reset after each search for the cells it
    touched only, so a search on a small tree of a large map costs what the
    small tree costs.
    """

    def __init__(self, height: int, width: int) -> None:
        self.infeasible = np.full(height * width, _UNSET, dtype=np.int64)
        self.units = np.zeros(height * width, dtype=np.int64)
        self.pred = np.empty(height * width, dtype=np.int32)
        self.touched = np.empty(height * width, dtype=np.int32)


@numba.njit(cache=True, inline="always")
def _below(k1: int, u1: int, k2: int, u2: int) -> bool:
    return k1 < k2 or (k1 == k2 and u1 < u2)


@numba.njit(cache=True, inline="always")
def _distance_to(row: int, col: int, size: int, height: int, width: int, target: int) -> int:
    """L1 distance in cells from a block's real part to the target cell."""
    target_row, target_col = target // width, target % width
    last_row = min(row + size, height) - 1
    last_col = min(col + size, width) - 1
    return max(0, row - target_row, target_row - last_row) + max(
        0, col - target_col, target_col - last_col
    )


@numba.njit(cache=True, nogil=True)
def _astar(
    ids,
    log_sizes,
    height,
    width,
    infeasible,
    units,
    origin,
    target,
    goal_cell,
    unit_floor,
    bound_k,
    bound_u,
    labels,
    pred,
    touched,
):
    """A* over leaves named by their top-left cells; labels are (k, u) pairs."""
    label_k, label_u = labels
    out = np.empty(4 * (height + width) + 4, dtype=np.int64)
    heap_k = np.empty(1024, dtype=np.int64)
    heap_u = np.empty(1024, dtype=np.int64)
    items = np.empty(1024, dtype=np.int64)

    node = ids[origin]
    label_k[origin] = infeasible[node]
    label_u[origin] = units[node]
    pred[origin] = -1
    touched[0] = origin
    n_touched = 1
    heap_k[0] = infeasible[node]
    heap_u[0] = units[node] + unit_floor * _distance_to(
        origin // width, origin % width, 1 << log_sizes[origin], height, width, goal_cell
    )
    items[0] = origin
    size = 1  # of the heap
    found = False

    while size > 0:
        top_k, top_u, here = heap_k[0], heap_u[0], items[0]
        size -= 1
        if size > 0:  # sift the last item down from the root
            k, u, v = heap_k[size], heap_u[size], items[size]
            i = 0
            while True:
                child = 2 * i + 1
                if child >= size:
                    break
                if child + 1 < size and _below(
                    heap_k[child + 1], heap_u[child + 1], heap_k[child], heap_u[child]
                ):
                    child += 1
                if not _below(heap_k[child], heap_u[child], k, u):
                    break
                heap_k[i], heap_u[i], items[i] = heap_k[child], heap_u[child], items[child]
                i = child
            heap_k[i], heap_u[i], items[i] = k, u, v

        g_k = label_k[here]
        g_u = label_u[here]
        row = here // width
        col = here - row * width
        estimate = unit_floor * _distance_to(
            row, col, 1 << log_sizes[here], height, width, goal_cell
        )
        if _below(g_k, g_u + estimate, top_k, top_u):
            continue  # stale entry
        if here == target:
            found = True
            break
        count = neighbours(here, log_sizes, height, width, out)
        for n in range(count):
            there = out[n]
            other = ids[there]
            cand_k = g_k + infeasible[other]
            cand_u = g_u + units[other]
            if not _below(cand_k, cand_u, label_k[there], label_u[there]):
                continue
            other_row = there // width
            key_u = cand_u + unit_floor * _distance_to(
                other_row,
                there - other_row * width,
                1 << log_sizes[there],
                height,
                width,
                goal_cell,
            )
            if _below(bound_k, bound_u, cand_k, key_u):
                continue
            if label_k[there] == _UNSET:
                touched[n_touched] = there
                n_touched += 1
            label_k[there], label_u[there], pred[there] = cand_k, cand_u, here
            if size == items.shape[0]:
                heap_k = np.concatenate((heap_k, np.empty(size, dtype=np.int64)))
                heap_u = np.concatenate((heap_u, np.empty(size, dtype=np.int64)))
                items = np.concatenate((items, np.empty(size, dtype=np.int64)))
            i = size
            size += 1
            while i > 0:  # sift up
                parent = (i - 1) // 2
                if not _below(cand_k, key_u, heap_k[parent], heap_u[parent]):
                    break
                heap_k[i], heap_u[i], items[i] = heap_k[parent], heap_u[parent], items[parent]
                i = parent
            heap_k[i], heap_u[i], items[i] = cand_k, key_u, there

    found_k = label_k[target] if found else 0
    found_u = label_u[target] if found else 0
    steps = 0
    cell = target if found else -1
    while cell >= 0:
        steps += 1
        cell = pred[cell]
    route = np.empty(steps, dtype=np.int64)
    cell = target
    for s in range(steps - 1, -1, -1):
        route[s] = ids[cell]
        cell = pred[cell]
    for t in range(n_touched):
        label_k[touched[t]] = _UNSET
    return found, found_k, found_u, route


def shortest_path(
    raster: LeafRaster,
    costs: BlockCosts,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    bound: tuple[int, int] | None = None,
    workspace: SearchWorkspace | None = None,
) -> Path | None:
    """The optimal path on the leaf graph painted in ``raster``.

    Parameters
    ----------
    raster : LeafRaster
        The tree's leaves, painted (:func:`planner_core.graph.paint_leaves`).
    costs : BlockCosts
        Block costs of every node id.
    start, goal : tuple of int
        Real cells ``(row, col)``; the path runs between the leaves holding them.
    bound : tuple of int, optional
        An exact cost ``(infeasible, units)``; labels above it are pruned, and
        if the optimum lies above it, None is returned.
    workspace : SearchWorkspace, optional
        Scratch arrays to reuse; made afresh when omitted.

    Returns
    -------
    Path or None
        None only when ``bound`` cuts every path.
    """
    height, width = raster.ids.shape
    if workspace is None:
        workspace = SearchWorkspace(height, width)
    bound_k, bound_u = (_UNSET, _UNSET) if bound is None else bound
    log_sizes = raster.log_sizes.ravel()

    def top_left(cell: tuple[int, int]) -> int:
        mask = ~((1 << int(raster.log_sizes[cell])) - 1)
        return (cell[0] & mask) * width + (cell[1] & mask)

    found, found_k, found_u, route = _astar(
        raster.ids.ravel(),
        log_sizes,
        height,
        width,
        costs.infeasible,
        costs.units,
        top_left(start),
        top_left(goal),
        goal[0] * width + goal[1],
        costs.unit_floor,
        int(bound_k),
        int(bound_u),
        (workspace.infeasible, workspace.units),
        workspace.pred,
        workspace.touched,
    )
    if not found:
        return None
    rows, cols, sizes = node_blocks(route, costs.levels)
    return Path(
        nodes=route,
        blocks=np.stack([rows, cols, sizes], axis=1),
        cost=float(found_k * costs.big_m + found_u * costs.quantum),
        exact_cost=(int(found_k), int(found_u)),
        feasible=bool(found_k == 0),
    )
