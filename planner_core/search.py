"""Optimal abstract paths on a leaf graph (eq. 16).

Paper, eq. 16 (``eq:abstractPathProblem``): the abstract path minimises
``J = sum_{z in path} 2^(d r(z)) V(z)`` (eq. 15, ``eq:abstractObjectiveFunction``),
the block costs of every vertex on it, start and goal included. By Prop.
``prop:epsFeasibleAbsPath``, ``J < M`` exactly when the path is
epsilon-feasible. On T_W this is eq. 1, which :mod:`planner_core.finest`
solves faster.

The search is A* on the implicit graph of :mod:`planner_core.graph`,
compiled with numba, stopped when the goal is settled. Labels are exact
pairs (infeasible cells, feasible quanta) compared in order (M exceeds every
feasible path, so that is the order of J). The heuristic is the cheapest
feasible cell cost times the L1 distance from a block to the goal cell: the
blocks after a vertex hold a 4-connected chain of at least that many cells,
so it is admissible and consistent, and the path found is optimal. An upper
bound on J (a previous, coarser path's cost: Theorem ``thm:monotonicCost``,
or a known feasible corridor's) prunes every label above it; under a
feasible bound no epsilon-obstacle leaf is entered.

In d dimensions (:func:`volume_shortest_path`) the graph is the CSR matrix of
:func:`planner_core.graph.face_graph` and the search is Dijkstra's, with the
same exact labels.
"""

from __future__ import annotations

from typing import TYPE_CHECKING, NamedTuple

import numba
import numpy as np

from planner_core import scratch
from planner_core.costs import BlockCosts
from planner_core.graph import (
    LeafRaster,
    block_distance,
    face_graph,
    holding_leaf,
    neighbour_buffers,
    neighbours,
)
from planner_core.grid import VolumeGrid

if TYPE_CHECKING:
    from planner_core.sparse import SparseCosts, SparseForest
from planner_core.heap import heap_empty, heap_pop, heap_push, heap_reserve
from planner_core.numbering import Layout, level_offsets, node_holding
from planner_core.paths import Path, predecessor_chain

__all__ = ["SearchWorkspace", "shortest_path", "volume_shortest_path"]

_UNSET = np.iinfo(np.int64).max


class SearchWorkspace:
    """Per-map scratch arrays for repeated abstract searches, indexed by node id.

    ``infeasible`` holds a label's infeasible count plus one, so that zero,
    which fresh pages already hold, means "no label". Coarse nodes have small
    ids, so a search on a coarse tree touches only the start of the arrays,
    and labels are reset after each search for the nodes it touched only: a
    search on a small tree of a large map costs what the small tree costs.
    """

    def __init__(self, layout: Layout) -> None:
        self.layout = layout
        self.n_nodes = int(level_offsets(layout)[-1])
        self.infeasible = np.zeros(self.n_nodes, dtype=np.int32)
        self.units = np.empty(self.n_nodes, dtype=np.int64)
        self.pred = np.empty(self.n_nodes, dtype=np.int32)
        self.touched = np.empty(self.n_nodes, dtype=np.int32)

    @classmethod
    def take(cls, layout: Layout) -> SearchWorkspace:
        """A kept workspace for this layout (:mod:`planner_core.scratch`), or a new one."""
        return scratch.take(cls, layout) or cls(layout)

    def give_back(self) -> None:
        """Keep the workspace for the next search (each search resets what it touched)."""
        scratch.give_back(SearchWorkspace, self.layout, self)

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.infeasible, self.units, self.pred, self.touched))


class _LeafGraph(NamedTuple):
    """A tree's leaf graph and its block costs, as the kernel takes them."""

    log_sizes: np.ndarray  # (height, width) uint8: the leaf raster
    layout: Layout
    infeasible: np.ndarray  # by node id
    units: np.ndarray  # by node id
    unit_floor: int


class _Labels(NamedTuple):
    infeasible: np.ndarray
    units: np.ndarray
    pred: np.ndarray
    touched: np.ndarray


@numba.njit(cache=True, inline="always")
def _below(k1: int, u1: int, k2: int, u2: int) -> bool:
    return k1 < k2 or (k1 == k2 and u1 < u2)


@numba.njit(cache=True, nogil=True)
def _astar(graph, labels, origin, target, goal, bound_k, bound_u):
    """A* over leaves; the heap holds top-left cells, labels are (k + 1, u) by node id.

    ``origin`` and ``target`` are the top-left cells of the start's and goal's
    leaves, ``goal`` the goal cell, each ``(row, col)``.
    """
    log_sizes, layout = graph.log_sizes, graph.layout
    height, width = log_sizes.shape
    infeasible, units, unit_floor = graph.infeasible, graph.units, graph.unit_floor
    label_k, label_u, pred, touched = labels
    goal_row, goal_col = goal
    rows, cols = neighbour_buffers(height, width)
    keys, items = np.empty((1024, 2), dtype=np.int64), np.empty(1024, dtype=np.int64)

    row, col = origin
    log_size = log_sizes[row, col]
    node = node_holding(row, col, log_size, layout)
    target_node = node_holding(target[0], target[1], log_sizes[target[0], target[1]], layout)
    label_k[node] = infeasible[node] + 1
    label_u[node] = units[node]
    pred[node] = -1
    touched[0] = node
    n_touched = 1
    estimate = unit_floor * block_distance(
        row, col, 1 << log_size, height, width, goal_row, goal_col
    )
    size = heap_push(keys, items, 0, infeasible[node], units[node] + estimate, row * width + col)
    found = False
    settled = 0

    while size > 0:
        top_k, top_u, here, size = heap_pop(keys, items, size)
        row = here // width
        col = here - row * width
        log_size = log_sizes[row, col]
        here_node = node_holding(row, col, log_size, layout)
        g_k = label_k[here_node] - 1
        g_u = label_u[here_node]
        estimate = unit_floor * block_distance(
            row, col, 1 << log_size, height, width, goal_row, goal_col
        )
        if _below(g_k, g_u + estimate, top_k, top_u):
            continue  # stale entry
        settled += 1
        if here_node == target_node:
            found = True
            break
        count = neighbours(row, col, log_sizes, rows, cols)
        if size + count > items.shape[0]:
            keys, items = heap_reserve(keys, items, size, count)
        for n in range(count):
            there_row, there_col = rows[n], cols[n]
            there_log = log_sizes[there_row, there_col]
            other = node_holding(there_row, there_col, there_log, layout)
            cand_k = g_k + infeasible[other]
            cand_u = g_u + units[other]
            known = label_k[other]
            if known and not _below(cand_k, cand_u, known - 1, label_u[other]):
                continue
            key_u = cand_u + unit_floor * block_distance(
                there_row, there_col, 1 << there_log, height, width, goal_row, goal_col
            )
            if _below(bound_k, bound_u, cand_k, key_u):
                continue
            if not known:
                touched[n_touched] = other
                n_touched += 1
            label_k[other], label_u[other], pred[other] = cand_k + 1, cand_u, here_node
            size = heap_push(keys, items, size, cand_k, key_u, there_row * width + there_col)

    found_k = label_k[target_node] - 1 if found else 0
    found_u = label_u[target_node] if found else 0
    route = predecessor_chain(pred, target_node if found else -1)
    for t in range(n_touched):
        label_k[touched[t]] = 0
    return found, found_k, found_u, route, settled


def shortest_path(
    raster: LeafRaster,
    costs: BlockCosts,
    start: tuple[int, int],
    goal: tuple[int, int],
    *,
    bound: tuple[int, int] | None = None,
    workspace: SearchWorkspace | None = None,
) -> tuple[Path | None, int]:
    """The optimal path on the leaf graph painted in ``raster``, and the vertices settled.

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
        if the optimum lies above it, no path is returned.
    workspace : SearchWorkspace, optional
        Scratch arrays to reuse; made afresh when omitted.

    Returns
    -------
    path : Path or None
        None only when ``bound`` cuts every path.
    settled : int
        Vertices the search settled: its work.
    """
    width = raster.log_sizes.shape[1]
    if workspace is None:
        workspace = SearchWorkspace(costs.layout)
    bound_k, bound_u = (_UNSET, _UNSET) if bound is None else bound
    graph = _LeafGraph(
        raster.log_sizes, costs.layout, costs.infeasible, costs.units, costs.unit_floor
    )
    labels = _Labels(workspace.infeasible, workspace.units, workspace.pred, workspace.touched)
    found, found_k, found_u, route, settled = _astar(
        graph,
        labels,
        divmod(raster.top_left(start), width),
        divmod(raster.top_left(goal), width),
        (int(goal[0]), int(goal[1])),
        int(bound_k),
        int(bound_u),
    )
    if not found:
        return None, int(settled)
    return Path.of(route, (found_k, found_u), costs), int(settled)


@numba.njit(cache=True, nogil=True)
def _dijkstra(indptr, indices, infeasible, units, source, target):
    """Dijkstra on a CSR graph whose vertices cost ``(infeasible, units)``, from ``source``
    (its own cost counted) until ``target`` is settled."""
    n = indptr.shape[0] - 1
    best_k = np.full(n, _UNSET, dtype=np.int64)
    best_u = np.full(n, _UNSET, dtype=np.int64)
    pred = np.full(n, -1, dtype=np.int64)
    settled = np.zeros(n, dtype=np.bool_)
    keys, items = heap_empty(1024)
    best_k[source], best_u[source] = infeasible[source], units[source]
    size = heap_push(keys, items, 0, best_k[source], best_u[source], source)
    count = 0
    while size > 0:
        k, u, v, size = heap_pop(keys, items, size)
        if settled[v]:
            continue
        settled[v] = True
        count += 1
        if v == target:
            break
        if size + indptr[v + 1] - indptr[v] > items.shape[0]:
            keys, items = heap_reserve(keys, items, size, indptr[v + 1] - indptr[v])
        for e in range(indptr[v], indptr[v + 1]):
            w = indices[e]
            wk = k + infeasible[w]
            wu = u + units[w]
            if wk < best_k[w] or (wk == best_k[w] and wu < best_u[w]):
                best_k[w], best_u[w], pred[w] = wk, wu, v
                size = heap_push(keys, items, size, wk, wu, w)
    return predecessor_chain(pred, target), best_k[target], best_u[target], count


def volume_shortest_path(
    leaves: np.ndarray,
    costs: BlockCosts | SparseCosts,
    grid: VolumeGrid | SparseForest,
    start: tuple[int, ...],
    goal: tuple[int, ...],
) -> tuple[Path, int]:
    """The optimal abstract path (eq. 16) on the leaf graph of a tree in d dimensions.

    Parameters
    ----------
    leaves : ndarray of int64
        Node ids of the tree's real leaves.
    costs : BlockCosts or SparseCosts
        Block costs of the grid (:func:`planner_core.costs.volume_block_costs`,
        :func:`planner_core.sparse.sparse_costs`).
    grid : VolumeGrid or SparseForest
    start, goal : tuple of int
        Real cells; the path runs between the leaves holding them (connected: every leaf
        graph of a grid is).

    Returns
    -------
    path : Path
    settled : int
        Vertices the search settled: its work.
    """
    leaves = np.sort(np.asarray(leaves, dtype=np.int64))
    indptr, indices = face_graph(leaves, grid)
    chain, found_k, found_u, settled = _dijkstra(
        indptr,
        indices,
        *costs.of(leaves),
        holding_leaf(leaves, start, grid),
        holding_leaf(leaves, goal, grid),
    )
    return Path.of(leaves[chain], (int(found_k), int(found_u)), costs), int(settled)
