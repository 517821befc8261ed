"""Optimal paths on a leaf graph: abstract paths and the finest-resolution path.

Paper, eq. 16 (``eq:abstractPathProblem``): the abstract path minimises
``J = sum_{z in path} 2^(d r(z)) V(z)`` (eq. 15, ``eq:abstractObjectiveFunction``),
the block costs of every vertex on it, start and goal included. On T_W, where
every leaf is a cell, this is the finest-resolution path problem
(eq. 1, ``eq:FRPpathProblem``): the optimal 4-connected, vertex-weighted grid path.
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

:func:`finest_path` solves eq. 1 (``eq:FRPpathProblem``) faster when a
feasible path is known (every path within its cost is then feasible, so costs
are one integer): its vertices are the rim cells of the map's uniform blocks,
which a cheapest path crosses in L1-shortest walks, and among equal estimates
it expands the deepest label first.

Both searches keep their queue in one binary heap (:func:`_heap_push`,
:func:`_heap_pop`) of ``(major, minor, item)`` rows, keys compared in order.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from planner_core.graph import LeafRaster, neighbours
from planner_core.numbering import (
    Layout,
    block_of,
    cell_node,
    level_offsets,
    node_at,
    node_blocks,
)

if TYPE_CHECKING:
    from planner_core.costs import BlockCosts

__all__ = ["Path", "SearchWorkspace", "finest_path", "shortest_path"]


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
    """Per-map scratch arrays for repeated searches, indexed by node id.

    A label is a path cost as the exact pair (infeasible cells, feasible
    quanta) of :class:`planner_core.costs.BlockCosts`, compared
    lexicographically: M exceeds every feasible path's cost, so that order is
    the order of J. ``infeasible`` holds the count plus one, so that zero,
    which fresh pages already hold, means "no label". Coarse nodes have small
    ids, so a search on a coarse tree touches only the start of the arrays,
    and labels are reset after each search for the nodes it touched only: a
    search on a small tree of a large map costs what the small tree costs.
    """

    def __init__(self, layout: Layout) -> None:
        self.n_nodes = int(level_offsets(layout)[-1])
        self.infeasible = np.zeros(self.n_nodes, dtype=np.int32)
        self.units = np.empty(self.n_nodes, dtype=np.int64)
        self.pred = np.empty(self.n_nodes, dtype=np.int32)
        self.touched = np.empty(self.n_nodes, dtype=np.int32)


@numba.njit(cache=True, inline="always")
def _below(k1: int, u1: int, k2: int, u2: int) -> bool:
    return k1 < k2 or (k1 == k2 and u1 < u2)


@numba.njit(cache=True, inline="always")
def _heap_push(heap: np.ndarray, size: int, major: int, minor: int, item: int):
    """Push onto a binary min-heap of rows ``(major, minor, item)``, keys compared in order.

    Returns the heap (a larger copy when it was full) and its new size.
    """
    if size == heap.shape[0]:
        heap = np.concatenate((heap, np.empty_like(heap)))
    i = size
    while i > 0:  # sift up
        parent = (i - 1) // 2
        if not _below(major, minor, heap[parent, 0], heap[parent, 1]):
            break
        heap[i, 0], heap[i, 1], heap[i, 2] = heap[parent, 0], heap[parent, 1], heap[parent, 2]
        i = parent
    heap[i, 0], heap[i, 1], heap[i, 2] = major, minor, item
    return heap, size + 1


@numba.njit(cache=True, inline="always")
def _heap_pop(heap: np.ndarray, size: int):
    """Pop the smallest row of the heap; returns ``major, minor, item`` and the new size."""
    major, minor, item = heap[0, 0], heap[0, 1], heap[0, 2]
    size -= 1
    if size > 0:  # sift the last row down from the root
        k, u, v = heap[size, 0], heap[size, 1], heap[size, 2]
        i = 0
        while True:
            child = 2 * i + 1
            if child >= size:
                break
            if child + 1 < size and _below(
                heap[child + 1, 0], heap[child + 1, 1], heap[child, 0], heap[child, 1]
            ):
                child += 1
            if not _below(heap[child, 0], heap[child, 1], k, u):
                break
            heap[i, 0], heap[i, 1], heap[i, 2] = heap[child, 0], heap[child, 1], heap[child, 2]
            i = child
        heap[i, 0], heap[i, 1], heap[i, 2] = k, u, v
    return major, minor, item, size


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
    log_sizes,
    height,
    width,
    layout,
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
    """A* over leaves; the heap holds top-left cells, labels are (k + 1, u) by node id."""
    label_k, label_u = labels
    out = np.empty(4 * (height + width) + 4, dtype=np.int64)
    heap = np.empty((1024, 3), dtype=np.int64)

    node = node_at(origin, log_sizes[origin], width, layout)
    target_node = node_at(target, log_sizes[target], width, layout)
    label_k[node] = infeasible[node] + 1
    label_u[node] = units[node]
    pred[node] = -1
    touched[0] = node
    n_touched = 1
    estimate = unit_floor * _distance_to(
        origin // width, origin % width, 1 << log_sizes[origin], height, width, goal_cell
    )
    heap, size = _heap_push(heap, 0, infeasible[node], units[node] + estimate, origin)
    found = False

    while size > 0:
        top_k, top_u, here, size = _heap_pop(heap, size)
        here_log = log_sizes[here]
        here_node = node_at(here, here_log, width, layout)
        g_k = label_k[here_node] - 1
        g_u = label_u[here_node]
        row = here // width
        col = here - row * width
        estimate = unit_floor * _distance_to(row, col, 1 << here_log, height, width, goal_cell)
        if _below(g_k, g_u + estimate, top_k, top_u):
            continue  # stale entry
        if here_node == target_node:
            found = True
            break
        count = neighbours(here, log_sizes, height, width, out)
        for n in range(count):
            there = out[n]
            there_log = log_sizes[there]
            other = node_at(there, there_log, width, layout)
            cand_k = g_k + infeasible[other]
            cand_u = g_u + units[other]
            known = label_k[other]
            if known and not _below(cand_k, cand_u, known - 1, label_u[other]):
                continue
            other_row = there // width
            key_u = cand_u + unit_floor * _distance_to(
                other_row, there - other_row * width, 1 << there_log, height, width, goal_cell
            )
            if _below(bound_k, bound_u, cand_k, key_u):
                continue
            if not known:
                touched[n_touched] = other
                n_touched += 1
            label_k[other], label_u[other], pred[other] = cand_k + 1, cand_u, here_node
            heap, size = _heap_push(heap, size, cand_k, key_u, there)

    found_k = label_k[target_node] - 1 if found else 0
    found_u = label_u[target_node] if found else 0
    steps = 0
    node = target_node if found else -1
    while node >= 0:
        steps += 1
        node = pred[node]
    route = np.empty(steps, dtype=np.int64)
    node = target_node
    for s in range(steps - 1, -1, -1):
        route[s] = node
        node = pred[node]
    for t in range(n_touched):
        label_k[touched[t]] = 0
    return found, found_k, found_u, route


@numba.njit(cache=True, inline="always")
def _block(cell, sides, width):
    """The real part of the uniform block holding a cell: top, left, bottom, right."""
    row = cell // width
    col = cell - row * width
    log_size = sides[row, col]
    mask = ~((1 << log_size) - 1)
    top, left = row & mask, col & mask
    height = sides.shape[0]
    return top, left, min(top + (1 << log_size), height) - 1, min(left + (1 << log_size), width) - 1


@numba.njit(cache=True, inline="always")
def _moves(here, ends, sides, width, cells, steps) -> int:
    """The moves out of a cell on T_W through uniform blocks: (cell, cells walked).

    In a uniform block (every cell the same cost) a cheapest path between two
    of its cells walks their L1 distance, and one between rim cells can follow
    the rim and straight lines across, so only the rim cells and the two ends
    (start and goal) are vertices: grid steps along the rim and out of the
    block, straight lines to the opposite side, between an end inside a block
    and the four rim cells in line with it, and between the ends when they
    share a block (along one column, then one row). Every move goes both
    ways, so searches from either end walk the same graph.
    """
    height = sides.shape[0]
    row = here // width
    col = here - row * width
    top, left, bottom, right = _block(here, sides, width)
    on_rim = row in (top, bottom) or col in (left, right)
    count = 0
    for direction in range(4):
        r, c = row, col
        if direction == 0:
            r -= 1
        elif direction == 1:
            r += 1
        elif direction == 2:
            c -= 1
        else:
            c += 1
        if r < 0 or r >= height or c < 0 or c >= width:
            continue
        inside = top <= r <= bottom and left <= c <= right
        if inside and not (r in (top, bottom) or c in (left, right)):
            continue  # block interior: crossed by the straight moves
        cells[count] = r * width + c
        steps[count] = 1
        count += 1
    if on_rim:
        if bottom - top > 1 and row in (top, bottom):
            cells[count] = (bottom if row == top else top) * width + col
            steps[count] = bottom - top
            count += 1
        if right - left > 1 and col in (left, right):
            cells[count] = row * width + (right if col == left else left)
            steps[count] = right - left
            count += 1
    else:  # an end inside its block: straight to each side
        for r, c in ((top, col), (bottom, col), (row, left), (row, right)):
            cells[count] = r * width + c
            steps[count] = abs(r - row) + abs(c - col)
            count += 1
    for end in ends:
        if end == here:
            continue
        end_row = end // width
        end_col = end - end_row * width
        if not (top <= end_row <= bottom and left <= end_col <= right):
            continue
        end_inside = end_row not in (top, bottom) and end_col not in (left, right)
        if (end_inside and (end_row == row or end_col == col)) or not on_rim:
            cells[count] = end
            steps[count] = abs(end_row - row) + abs(end_col - col)
            count += 1
    return count


@numba.njit(cache=True)
def _end_distances(distances, shift, sides, layout, units, cell):
    """``floor(d(L, cell) / 2^shift)`` per landmark for a start or goal, within 2 units.

    A rim cell has its stored distance; a cell inside a uniform block is
    reached from one of the four rim cells in line with it, walking the
    block's cost per cell. Each term is rounded down, so the result is at
    most two units below the distance.
    """
    height, width = sides.shape
    row, col = cell // width, cell % width
    log_size = sides[row, col]
    mask = ~((1 << log_size) - 1)
    top, left = row & mask, col & mask
    bottom = min(top + (1 << log_size), height) - 1
    right = min(left + (1 << log_size), width) - 1
    walk = units[cell_node(row, col, layout)]
    out = np.full(distances.shape[0], -1, dtype=np.int64)
    for k in range(distances.shape[0]):
        if distances[k, row, col] >= 0:
            out[k] = distances[k, row, col]
            continue
        for r, c in ((top, col), (bottom, col), (row, left), (row, right)):
            stored = distances[k, r, c]
            if stored < 0:
                continue
            via = stored + ((abs(r - row) + abs(c - col)) * walk >> shift)
            if out[k] < 0 or via < out[k]:
                out[k] = via
    return out


@numba.njit(cache=True, inline="always")
def _one_landmark(here_d, goal_d, shift, here_cost, goal_cost):
    """A lower bound on d(x, g) from one landmark's rounded distances (two units of slack)."""
    ahead = (goal_d - here_d - 2) << shift
    behind = ((here_d - goal_d - 2) << shift) - here_cost + goal_cost
    return max(ahead, behind)


@numba.njit(cache=True, inline="always")
def _landmark_bound(here_d, goal_d, shift, here_cost, goal_cost):
    bound = 0
    for k in range(here_d.shape[0]):
        if here_d[k] >= 0 and goal_d[k] >= 0:
            bound = max(bound, _one_landmark(here_d[k], goal_d[k], shift, here_cost, goal_cost))
    return bound


@numba.njit(cache=True, nogil=True)
def _finest_search(
    sides,
    layout,
    infeasible,
    units,
    start,
    goal,
    unit_floor,
    bound_u,
    labels,
    landmarks,
    shift,
    start_d,
    goal_d,
):
    """A* on T_W under a feasible bound, through uniform blocks.

    Every path within a feasible bound is feasible, so infeasible cells are
    never entered and a label is its feasible quanta alone (the cost from the
    start to a cell, both included). The heuristic is the larger of the L1
    bound and the landmark bounds (:mod:`planner_core.landmarks`), each
    lowered by two storage units for their rounding: admissible, so the
    path found is optimal (a label that improves is searched again). Keys
    are ``(g + h, -g)``: among equal estimates the deepest label first, so in
    open space, where the L1 bound is tight, the search runs straight to the
    goal instead of filling the rectangle of equally good paths. Labels are
    by the cells' node ids.
    """
    width = sides.shape[1]
    cells = np.empty(12, dtype=np.int64)
    steps = np.empty(12, dtype=np.int64)
    ends = np.array([start, goal], dtype=np.int64)
    goal_row, goal_col = goal // width, goal % width
    no_route = np.empty(0, dtype=np.int64)

    start_node = cell_node(start // width, start % width, layout)
    goal_node = cell_node(goal_row, goal_col, layout)
    start_cost = units[start_node]
    estimate = unit_floor * (abs(goal_row - start // width) + abs(goal_col - start % width))
    if infeasible[start_node] or infeasible[goal_node] or start_cost + estimate > bound_u:
        return False, 0, no_route

    is_set, label, pred, touched = labels
    goal_cost = units[goal_node]
    heap = np.empty((1024, 3), dtype=np.int64)
    is_set[start_node] = 1
    label[start_node] = start_cost
    pred[start_node] = -1
    touched[0] = start_node
    n_touched = 1
    estimate = max(estimate, _landmark_bound(start_d, goal_d, shift, start_cost, goal_cost))
    heap, size = _heap_push(heap, 0, start_cost + estimate, -start_cost, start)
    found = False
    while size > 0:
        _, minus_g, here, size = _heap_pop(heap, size)
        row = here // width
        col = here - row * width
        here_node = cell_node(row, col, layout)
        g = label[here_node]
        if -minus_g != g:
            continue  # stale entry: the label improved since
        if here_node == goal_node:
            found = True
            break
        count = _moves(here, ends, sides, width, cells, steps)
        for n in range(count):
            there = cells[n]
            there_row = there // width
            there_col = there - there_row * width
            other = cell_node(there_row, there_col, layout)
            if infeasible[other]:
                continue
            # Every cell a move walks costs what the cell it enters last does
            # (one uniform block).
            cand = g + steps[n] * units[other]
            known = is_set[other]
            if known and cand >= label[other]:
                continue
            h = unit_floor * (abs(goal_row - there_row) + abs(goal_col - there_col))
            if there == start:
                h = max(h, _landmark_bound(start_d, goal_d, shift, units[other], goal_cost))
            elif there != goal:
                for k in range(landmarks.shape[0]):
                    stored = landmarks[k, there]
                    if stored >= 0 and goal_d[k] >= 0:
                        h = max(h, _one_landmark(stored, goal_d[k], shift, units[other], goal_cost))
            f = cand + h
            if f > bound_u:
                continue
            if not known:
                is_set[other] = 1
                touched[n_touched] = other
                n_touched += 1
            label[other], pred[other] = cand, here_node
            heap, size = _heap_push(heap, size, f, -cand, there)

    route = no_route
    if found:
        # The vertices' cells with the walks between them filled in, from the goal back.
        length = 0
        node = goal_node
        while pred[node] >= 0:
            a_row, a_col, _ = block_of(node, layout)
            b_row, b_col, _ = block_of(pred[node], layout)
            length += abs(a_row - b_row) + abs(a_col - b_col)
            node = pred[node]
        route = np.empty(length + 1, dtype=np.int64)
        at = length
        route[at] = goal_node
        node = goal_node
        while pred[node] >= 0:
            r, c, _ = block_of(node, layout)
            target_row, target_col, _ = block_of(pred[node], layout)
            while c != target_col:  # along this vertex's row, then the next one's column
                c += 1 if target_col > c else -1
                at -= 1
                route[at] = cell_node(r, c, layout)
            while r != target_row:
                r += 1 if target_row > r else -1
                at -= 1
                route[at] = cell_node(r, c, layout)
            node = pred[node]
    found_u = label[goal_node] if found else 0
    for t in range(n_touched):
        is_set[touched[t]] = 0
    return found, found_u, route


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
    height, width = raster.log_sizes.shape
    if workspace is None:
        workspace = SearchWorkspace(costs.layout)
    bound_k, bound_u = (_UNSET, _UNSET) if bound is None else bound
    found, found_k, found_u, route = _astar(
        raster.log_sizes.ravel(),
        height,
        width,
        costs.layout,
        costs.infeasible,
        costs.units,
        raster.top_left(start),
        raster.top_left(goal),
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
    return _path(route, found_k, found_u, costs)


def finest_path(
    costs: BlockCosts,
    uniform_sides: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    bound_units: int,
    workspace: SearchWorkspace | None = None,
) -> Path | None:
    """The optimal finest-resolution path (eq. 1, ``eq:FRPpathProblem``) under a feasible bound.

    The same cost as :func:`shortest_path` on T_W with the bound
    ``(0, bound_units)``, without a raster: on T_W the leaf graph is the
    4-connected grid, searched through its uniform blocks along their rims
    and straight across (:func:`planner_core.graph.uniform_blocks`), which
    visits far fewer cells where the map has large uniform areas.

    Parameters
    ----------
    costs : BlockCosts
    uniform_sides : ndarray of uint8, shape (height, width)
        The map's :attr:`planner_core.graph.UniformBlocks.sides`.
    start, goal : tuple of int
        Real cells ``(row, col)``.
    bound_units : int
        The feasible cost, in quanta, of a known path; costlier labels are
        pruned.
    workspace : SearchWorkspace, optional

    Returns
    -------
    Path or None
        None when no path costs at most the bound.
    """
    height, width = uniform_sides.shape
    if workspace is None:
        workspace = SearchWorkspace(costs.layout)
    start_cell, goal_cell = start[0] * width + start[1], goal[0] * width + goal[1]
    landmarks = costs.landmarks
    if landmarks is None:
        distances, shift = np.empty((0, height, width), dtype=np.int32), 0
    else:
        distances, shift = landmarks.distances, landmarks.shift
    ends = [
        _end_distances(distances, shift, uniform_sides, costs.layout, costs.units, cell)
        for cell in (start_cell, goal_cell)
    ]
    found, found_u, route = _finest_search(
        uniform_sides,
        costs.layout,
        costs.infeasible,
        costs.units,
        start_cell,
        goal_cell,
        costs.unit_floor,
        int(bound_units),
        (workspace.infeasible, workspace.units, workspace.pred, workspace.touched),
        distances.reshape(distances.shape[0], height * width),
        shift,
        ends[0],
        ends[1],
    )
    if not found:
        return None
    return _path(route, 0, found_u, costs)


def _path(route: np.ndarray, found_k: int, found_u: int, costs: BlockCosts) -> Path:
    rows, cols, sizes = node_blocks(route, costs.layout)
    return Path(
        nodes=route,
        blocks=np.stack([rows, cols, sizes], axis=1),
        cost=float(found_k * costs.big_m + found_u * costs.quantum),
        exact_cost=(int(found_k), int(found_u)),
        feasible=bool(found_k == 0),
    )
