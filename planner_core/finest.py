"""The finest-resolution path (eq. 1): exact searches on T_W, run in slices.

Paper, Problem ``prob:frp_approx`` and eq. 1 (``eq:FRPpathProblem``): on T_W
every leaf is a cell, and the abstract path problem (eq. 16) is the optimal
4-connected, vertex-weighted grid path, costs summed exactly
(:class:`planner_core.costs.BlockCosts`).

Inside a block whose cells share one occupancy, and so one cost, a cheapest
path walks the L1 distance, so both searches here walk the graph of
:func:`planner_core.graph.uniform_moves`: the rim cells of the uniform blocks
and the two ends, joined by grid steps, rim walks and straight crossings.

- :class:`FinestSearch`, when the ends share a free component
  (:mod:`planner_core.feasibility`): the optimum is then feasible (Cor.
  ``cor:epsFeasibleFRP``), so epsilon-obstacle cells are never entered and a
  label is its feasible quanta alone. A* whose heuristic is the larger of the
  L1 distance times the cheapest cell and the landmark bounds
  (:mod:`planner_core.landmarks`); keys ``(g + h, -g)``, so among equal
  estimates the deepest label goes first and open space is crossed straight
  instead of filled. A bound (a known feasible path's cost: Theorem
  ``thm:monotonicCost``) prunes labels above it and may tighten between
  slices.
- :class:`LeastObstacleSearch`, when they do not: the optimum then costs at
  least M (Prop. ``prop:epsFeasibleAbsPath``), and it is the path through the
  fewest epsilon-obstacle cells, then the cheapest: labels are the exact
  pairs ``(infeasible cells, units)``, compared in order. Its heuristic is a
  pair too: the obstacle cells ahead (an obstacle goal's depth in its
  obstacle, or one for a feasible cell outside the goal's component), and the
  units ahead (the landmark bounds where the way on is obstacle-free, L1
  elsewhere).

Both advance by a number of settled vertices at a time (:meth:`FinestSearch.advance`),
so the anytime loop can share time between them and its abstract trees, and
check its termination condition, while the search is still running. Labels are
by flat cell index, zero meaning "none" (a feasible cell costs at least one
quantum), so a fresh workspace needs no fill; a search resets what it touched
when it ends and leaves the workspace for the next one
(:mod:`planner_core.scratch`). The heuristic is recomputed at each relaxation
rather than kept per cell: a cache measured no faster, the landmark bounds of
a cell being one cache line away.

In d dimensions (:func:`volume_finest_path`, a
:class:`~planner_core.grid.VolumeGrid`, the tests' oracle) the T_W search is A* on
the face-connected cells (6-connected voxels) with the exact pair labels of
:class:`LeastObstacleSearch` and the L1 distance times the cheapest cell as
its heuristic, in one call.
On a :class:`~planner_core.sparse.SparseForest` (:func:`sparse_finest_path`) the
labels live in hash maps, so the search holds what it touches, not the box: a
feasible-only A* with keys ``(g + h, -g)`` when the ends share a free component,
the least-obstacle search with exact pairs when they do not. Both move through
the free uniform blocks as 2-D's search does (eq. 14: each of a block's cells costs
the same): a path between two cells of such a block costs its L1 length, so only
the blocks' surface cells (and the two ends) are vertices; from a cell the moves are
its face steps that stay off the inside of its block, a straight crossing to the
block's far cell along each axis, and, in the goal's block, one move to the goal.
Every such path is walked a cell at a time when the path is made (:func:`_walked`).
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from typing import TYPE_CHECKING, NamedTuple

import numba
import numpy as np
from numba import types
from numba.typed import Dict

from planner_core import scratch
from planner_core.costs import BlockCosts
from planner_core.graph import MAX_MOVES, move_buffers, uniform_moves
from planner_core.grid import VolumeGrid
from planner_core.heap import heap_empty, heap_pop, heap_push, heap_reserve
from planner_core.landmarks import end_distances, landmark_bound
from planner_core.numbering import (
    cell_nodes,
    forest_cell_nodes,
    forest_first,
    level_view,
    row_major_strides,
)
from planner_core.paths import Path, predecessor_chain

if TYPE_CHECKING:
    from planner_core.sparse import SparseCosts

__all__ = [
    "EXHAUSTED",
    "FOUND",
    "RUNNING",
    "FinestSearch",
    "FinestWorkspace",
    "LeastObstacleSearch",
    "SparseFinestSearch",
    "finest_path",
    "sparse_finest_path",
    "volume_finest_path",
]

RUNNING, FOUND, EXHAUSTED = 0, 1, 2
"""A search's state after a slice: more to do, the goal settled, or no path within the bound."""

NO_BOUND = 2**62 - 1
"""A bound in quanta above every feasible path's cost."""


class FinestWorkspace:
    """Scratch arrays of one T_W search, by flat cell index; kept for the next once reset.

    Attributes
    ----------
    cost : ndarray of int64, shape (cells,)
        Each cell's label in quanta, 0 meaning unset: the cost g for
        :class:`FinestSearch`, the feasible part of it for :class:`LeastObstacleSearch`.
    obstacles : ndarray of int32, shape (cells,)
        For :class:`LeastObstacleSearch`, the label's epsilon-obstacle cells plus one
        (made on first use).
    pred : ndarray of int32, shape (cells,)
        The cell a label came from (-1 at the start).
    touched : ndarray of int32, shape (cells,)
        The cells labelled, in order, to reset them.
    """

    def __init__(self, height: int, width: int) -> None:
        cells = height * width
        self.shape = (height, width)
        self.cost = np.zeros(cells, dtype=np.int64)
        self._obstacles: np.ndarray | None = None
        self.pred = np.empty(cells, dtype=np.int32)
        self.touched = np.empty(cells, dtype=np.int32)

    @classmethod
    def take(cls, height: int, width: int) -> FinestWorkspace:
        """A kept workspace for a map of this shape (:mod:`planner_core.scratch`), or a new one."""
        return scratch.take(cls, (height, width)) or cls(height, width)

    def give_back(self, n_touched: int) -> None:
        """Reset the first ``n_touched`` cells touched; keep the workspace for the next search."""
        _reset(
            self.cost,
            self.obstacles if self._obstacles is not None else _NONE,
            self.touched,
            n_touched,
        )
        scratch.give_back(FinestWorkspace, self.shape, self)

    @property
    def obstacles(self) -> np.ndarray:
        if self._obstacles is None:
            self._obstacles = np.zeros(self.cost.size, dtype=np.int32)
        return self._obstacles

    @property
    def nbytes(self) -> int:
        held = self.cost.nbytes + self.pred.nbytes + self.touched.nbytes
        return held + (0 if self._obstacles is None else self._obstacles.nbytes)


_NONE = np.zeros(0, dtype=np.int32)


@numba.njit(cache=True, nogil=True)
def _reset(cost, obstacles, touched, n_touched):
    for k in range(n_touched):
        cost[touched[k]] = 0
        if obstacles.shape[0]:
            obstacles[touched[k]] = 0


class _Graph(NamedTuple):
    """The T_W search's graph and heuristic, as the kernels take them."""

    sides: np.ndarray  # (height, width) uint8: each cell's uniform block
    units: np.ndarray  # (height, width) int64: each cell's cost, 0 for epsilon-obstacles
    landmarks: np.ndarray  # (height, width, k) int32: rounded distances from the landmarks
    shift: int
    unit_floor: int
    start: int
    goal: int
    goal_d: np.ndarray  # (k,) int64: the goal's rounded landmark distances


@numba.njit(cache=True, inline="always")
def _estimate(landmarks, goal_d, shift, unit_floor, cost, goal_cost, row, col, goal_row, goal_col):
    """The heuristic of a cell: the L1 bound, raised by each landmark's (read in place)."""
    bound = unit_floor * (abs(goal_row - row) + abs(goal_col - col))
    for k in range(goal_d.shape[0]):
        here = landmarks[row, col, k]
        if here >= 0 and goal_d[k] >= 0:
            ahead = (goal_d[k] - here - 2) << shift
            behind = ((here - goal_d[k] - 2) << shift) - cost + goal_cost
            bound = max(bound, ahead, behind)
    return bound


@numba.njit(cache=True, inline="always")
def _ends(start, goal, width):
    """The two ends as ``(row, col)`` rows, for :func:`planner_core.graph.uniform_moves`."""
    ends = np.empty((2, 2), dtype=np.int64)
    ends[0, 0], ends[0, 1] = start // width, start % width
    ends[1, 0], ends[1, 1] = goal // width, goal % width
    return ends


@numba.njit(cache=True, nogil=True)
def _advance(graph, start_h, label, pred, touched, keys, items, size, n_touched, bound, pops):
    """Settle up to ``pops`` vertices; return the state, the heap, and the counts."""
    sides, units, landmarks, goal_d = graph.sides, graph.units, graph.landmarks, graph.goal_d
    shift, unit_floor = graph.shift, graph.unit_floor
    width = sides.shape[1]
    move_rows, move_cols, steps = move_buffers()
    ends = _ends(graph.start, graph.goal, width)
    goal_row, goal_col = ends[1, 0], ends[1, 1]
    goal_cost = units[goal_row, goal_col]
    if n_touched == 0:
        start_cost = units[graph.start // width, graph.start % width]
        label[graph.start] = start_cost
        pred[graph.start] = -1
        touched[0] = graph.start
        n_touched = 1
        if start_cost + start_h <= bound:
            size = heap_push(keys, items, 0, start_cost + start_h, -start_cost, graph.start)
    settled = 0
    while size > 0 and settled < pops:
        f, minus_g, here, size = heap_pop(keys, items, size)
        g = label[here]
        if -minus_g != g or f > bound:
            continue  # the label improved since, or the bound tightened past it
        settled += 1
        if here == graph.goal:
            return FOUND, keys, items, size, n_touched, settled
        if size + MAX_MOVES > items.shape[0]:
            keys, items = heap_reserve(keys, items, size, MAX_MOVES)
        here_row = here // width
        count = uniform_moves(
            here_row, here - here_row * width, ends, sides, move_rows, move_cols, steps
        )
        for n in range(count):
            row, col = move_rows[n], move_cols[n]
            there = row * width + col
            cost = units[row, col]
            if cost == 0:
                continue  # an epsilon-obstacle
            # Every cell a move walks costs what the cell it enters last does
            # (one uniform block).
            cand = g + steps[n] * cost
            known = label[there]
            if known and cand >= known:
                continue
            h = _estimate(
                landmarks, goal_d, shift, unit_floor, cost, goal_cost, row, col, goal_row, goal_col
            )
            if cand + h > bound:
                continue
            if not known:
                touched[n_touched] = there
                n_touched += 1
            label[there] = cand
            pred[there] = here
            size = heap_push(keys, items, size, cand + h, -cand, there)
    return (RUNNING if size > 0 else EXHAUSTED), keys, items, size, n_touched, settled


@numba.njit(cache=True, nogil=True)
def _route(pred, start, goal, width):
    """The cells from start to goal: the vertices, with the walks between them filled in.

    A move between two vertices walks along the first one's row, then the
    second one's column (inside one uniform block, so every such walk costs
    the same).
    """
    length = 0
    cell = goal
    while cell != start:
        before = pred[cell]
        length += abs(cell // width - before // width) + abs(cell % width - before % width)
        cell = before
    route = np.empty(length + 1, dtype=np.int64)
    at = length
    route[at] = goal
    cell = goal
    while cell != start:
        r, c = cell // width, cell % width
        target_row, target_col = pred[cell] // width, pred[cell] % width
        while c != target_col:
            c += 1 if target_col > c else -1
            at -= 1
            route[at] = r * width + c
        while r != target_row:
            r += 1 if target_row > r else -1
            at -= 1
            route[at] = r * width + c
        cell = pred[cell]
    return route


class _Sliced(ABC):
    """What both T_W searches share: the workspace, the heap, and slices of settled vertices."""

    def __init__(self, costs: BlockCosts, start: tuple[int, int], goal: tuple[int, int]) -> None:
        height, width = costs.shape
        self.costs = costs
        self.width = width
        self.start = start[0] * width + start[1]
        self.goal = goal[0] * width + goal[1]
        self.workspace: FinestWorkspace | None = FinestWorkspace.take(height, width)
        self.keys, self.items = heap_empty()
        self.size = 0
        self.n_touched = 0
        self.state = RUNNING
        self.settled = 0
        """Vertices settled so far: the search's work."""

    @abstractmethod
    def _goal_label(self, workspace: FinestWorkspace) -> tuple[int, int]:
        """The goal's label once FOUND: the path's cost ``(obstacle cells, units)``."""

    def _book(self, state: int, settled: int) -> int:
        """Take a slice's outcome: its work, the state, and the goal's label once FOUND;
        the workspace goes back once the search has ended."""
        self.settled += settled
        self.state = state
        if state == FOUND:
            self._cost = self._goal_label(self.workspace)
        if state != RUNNING:
            self.close()
        return state

    def path(self) -> Path | None:
        """The optimal path once :data:`FOUND`; None otherwise."""
        if self.state != FOUND:
            return None
        nodes = cell_nodes(self._route, self.width, self.costs.layout)
        return Path.of(nodes, self._cost, self.costs)

    def _finish(self) -> None:
        if self.workspace is not None:
            self.workspace.give_back(self.n_touched)
            self.workspace = None
            self.keys, self.items = heap_empty(0)

    def close(self) -> None:
        """Give the workspace back (the search ended or is no longer wanted)."""
        if self.state == FOUND and self.workspace is not None:
            self._route = _route(self.workspace.pred, self.start, self.goal, self.width)
        self._finish()

    def __del__(self) -> None:
        self._finish()


def _landmarked_graph(costs: BlockCosts, uniform_sides: np.ndarray, start: int, goal: int):
    """The T_W search's graph between two flat cells, with the cost table's landmark
    distances (none when it has no landmarks)."""
    height, width = costs.shape
    units = costs.cell_units
    if costs.landmarks is None:
        distances, shift = np.empty((height, width, 0), dtype=np.int32), 0
        distances.setflags(write=False)  # as stored landmarks are: one compiled signature
    else:
        distances, shift = costs.landmarks.distances, costs.landmarks.shift
    goal_d = end_distances(distances, shift, uniform_sides, units, goal)
    return _Graph(uniform_sides, units, distances, shift, costs.unit_floor, start, goal, goal_d)


class FinestSearch(_Sliced):
    """The exact T_W search for a problem with a feasible path, advanced in slices.

    Parameters
    ----------
    costs : BlockCosts
        With landmarks for tighter bounds (optional).
    uniform_sides : ndarray of uint8, shape (height, width)
        The map's :attr:`planner_core.graph.UniformBlocks.sides`.
    start, goal : tuple of int
        Real cells ``(row, col)``, both feasible.

    Attributes
    ----------
    state : int
        :data:`RUNNING`, :data:`FOUND` or :data:`EXHAUSTED`.
    settled : int
        Vertices settled so far.
    """

    def __init__(
        self,
        costs: BlockCosts,
        uniform_sides: np.ndarray,
        start: tuple[int, int],
        goal: tuple[int, int],
    ) -> None:
        super().__init__(costs, start, goal)
        graph = self._graph = _landmarked_graph(costs, uniform_sides, self.start, self.goal)
        start_d = end_distances(
            graph.landmarks,
            graph.shift,
            uniform_sides,
            graph.units,
            self.start,
        )
        distance = abs(start[0] - goal[0]) + abs(start[1] - goal[1])
        self._start_h = landmark_bound(
            start_d,
            graph.goal_d,
            graph.shift,
            graph.units[start],
            graph.units[goal],
            costs.unit_floor * distance,
        )

    def advance(self, pops: int, bound: int = NO_BOUND) -> int:
        """Settle up to ``pops`` more vertices, pruning labels above ``bound`` quanta.

        Returns the state; once it is not :data:`RUNNING` the workspace is
        given back and :meth:`path` answers.
        """
        if self.state != RUNNING:
            return self.state
        workspace = self.workspace
        state, self.keys, self.items, self.size, self.n_touched, settled = _advance(
            self._graph,
            self._start_h,
            workspace.cost,
            workspace.pred,
            workspace.touched,
            self.keys,
            self.items,
            self.size,
            self.n_touched,
            int(bound),
            int(pops),
        )
        return self._book(state, settled)

    def _goal_label(self, workspace: FinestWorkspace) -> tuple[int, int]:
        return 0, int(workspace.cost[self.goal])


@numba.njit(cache=True, nogil=True)
def _least_obstacle_advance(
    graph,
    components,
    goal_depths,
    obstacles,
    label,
    pred,
    touched,
    keys,
    items,
    size,
    n_touched,
    pops,
):
    """``_advance`` with lexicographic labels ``(obstacles + 1, units)``, every cell entered."""
    sides, units = graph.sides, graph.units
    width = sides.shape[1]
    move_rows, move_cols, steps = move_buffers()
    ends = _ends(graph.start, graph.goal, width)
    goal_row, goal_col = ends[1, 0], ends[1, 1]
    goal_component = components[goal_row, goal_col]
    goal_cost = units[goal_row, goal_col]
    if n_touched == 0:
        row, col = graph.start // width, graph.start % width
        start_k = 0 if units[row, col] else 1
        obstacles[graph.start] = start_k + 1
        label[graph.start] = units[row, col]
        pred[graph.start] = -1
        touched[0] = graph.start
        n_touched = 1
        ahead_k = _obstacles_ahead(
            components[row, col], goal_component, goal_depths, graph.start, graph.goal
        )
        ahead_u = _units_ahead(
            graph, components[row, col], goal_component, goal_cost, row, col, goal_row, goal_col,
            ahead_k,
        )  # fmt: skip
        size = heap_push(keys, items, 0, start_k + ahead_k, units[row, col] + ahead_u, graph.start)
    settled = 0
    while size > 0 and settled < pops:
        key_k, key_u, here, size = heap_pop(keys, items, size)
        here_row = here // width
        here_col = here - here_row * width
        g_k = obstacles[here] - 1
        g_u = label[here]
        component = components[here_row, here_col]
        ahead_k = _obstacles_ahead(component, goal_component, goal_depths, here, graph.goal)
        ahead_u = _units_ahead(
            graph, component, goal_component, goal_cost, here_row, here_col, goal_row, goal_col,
            ahead_k,
        )  # fmt: skip
        if key_k != g_k + ahead_k or key_u != g_u + ahead_u:
            continue  # stale
        settled += 1
        if here == graph.goal:
            return FOUND, keys, items, size, n_touched, settled
        if size + MAX_MOVES > items.shape[0]:
            keys, items = heap_reserve(keys, items, size, MAX_MOVES)
        count = uniform_moves(here_row, here_col, ends, sides, move_rows, move_cols, steps)
        for n in range(count):
            row, col = move_rows[n], move_cols[n]
            there = row * width + col
            cost = units[row, col]
            cand_k = g_k + (0 if cost else steps[n])
            cand_u = g_u + steps[n] * cost
            known = obstacles[there]
            if known and (cand_k > known - 1 or (cand_k == known - 1 and cand_u >= label[there])):
                continue
            if not known:
                touched[n_touched] = there
                n_touched += 1
            obstacles[there] = cand_k + 1
            label[there] = cand_u
            pred[there] = here
            component = components[row, col]
            ahead_k = _obstacles_ahead(component, goal_component, goal_depths, there, graph.goal)
            ahead_u = _units_ahead(
                graph, component, goal_component, goal_cost, row, col, goal_row, goal_col, ahead_k
            )
            size = heap_push(keys, items, size, cand_k + ahead_k, cand_u + ahead_u, there)
    return (RUNNING if size > 0 else EXHAUSTED), keys, items, size, n_touched, settled


@numba.njit(cache=True, inline="always")
def _units_ahead(
    graph, component, goal_component, goal_cost, row, col, goal_row, goal_col, ahead_k
):
    """A lower bound on the units after a cell up to the goal, where its obstacle bound
    ``ahead_k`` is met.

    A feasible cell of a feasible goal's component has an obstacle-free way on,
    so the lexicographic optimum from it costs its T_W distance, which the
    landmarks bound (:func:`_estimate`; admissible and consistent while costs
    only rose since their floods). Elsewhere the L1 bound on the free cells: a way
    on enters at least L1 cells, of which ``ahead_k`` are obstacles (no units) when
    the bound is met, and through obstacle cells it can be shorter than any the
    landmarks saw.
    """
    if component != 0 and component == goal_component:
        cost = graph.units[row, col]
        return _estimate(
            graph.landmarks,
            graph.goal_d,
            graph.shift,
            graph.unit_floor,
            cost,
            goal_cost,
            row,
            col,
            goal_row,
            goal_col,
        )
    return graph.unit_floor * max(abs(goal_row - row) + abs(goal_col - col) - ahead_k, 0)


@numba.njit(cache=True, inline="always")
def _obstacles_ahead(component, goal_component, goal_depths, cell, goal):
    """A lower bound on the obstacle cells after a cell up to the goal, the goal included.

    An obstacle goal is entered last, after :func:`_goal_depths` cells of its
    obstacle at least; a feasible cell outside a feasible goal's component is
    one obstacle cell from it at least. Consistent: a step keeps a feasible
    cell's component or enters an obstacle cell, and the depths grow by one a cell.
    """
    if cell == goal:
        return 0
    if goal_component == 0:
        return goal_depths[cell]
    return 1 if component != 0 and component != goal_component else 0


@numba.njit(cache=True, nogil=True)
def _goal_depths(units, height, width, goal):
    """For an obstacle goal: per cell of the ``height x width`` map (``units`` may be padded),
    the obstacle cells any way from it to the goal enters (the goal included) at least.

    Breadth-first from the goal through its obstacle, numbering each cell
    with the obstacle cells from it to the goal; ``depth`` is the least number at
    a cell beside free space, what every way in from free space pays. A cell
    gets ``min(its number - 1, depth)``, and every other cell ``depth``: a way
    from outside the goal's obstacle enters it from free space. The search
    stops past ``depth``, so it visits the obstacle's cells that are nearer
    the goal than its nearest free cell, and their ring.
    """
    numbers = np.zeros(height * width, dtype=np.int32)
    queue = np.empty(1024, dtype=np.int64)
    numbers[goal], queue[0], head, tail = 1, goal, 0, 1
    depth = height * width
    while head < tail:
        here = queue[head]
        head += 1
        number = numbers[here]
        if number >= depth:
            break
        row, col = here // width, here % width
        for dr, dc in ((-1, 0), (1, 0), (0, -1), (0, 1)):
            r, c = row + dr, col + dc
            if r < 0 or r >= height or c < 0 or c >= width:
                continue
            there = r * width + c
            if units[r, c] != 0:
                depth = min(depth, number)  # free space beside: a way in pays ``number``
            elif numbers[there] == 0:
                if tail == queue.shape[0]:
                    grown = np.empty(2 * tail, dtype=np.int64)
                    for k in range(tail):  # a loop: an array slice costs seconds to compile
                        grown[k] = queue[k]
                    queue = grown
                numbers[there] = number + 1
                queue[tail] = there
                tail += 1
    for cell in range(height * width):  # the numbers become the bounds, in place
        numbers[cell] = depth if numbers[cell] == 0 else min(numbers[cell] - 1, depth)
    return numbers


class LeastObstacleSearch(_Sliced):
    """The exact T_W search for a problem with no feasible path: fewest obstacle cells first.

    Parameters
    ----------
    costs : BlockCosts
    uniform_sides : ndarray of uint8, shape (height, width)
    start, goal : tuple of int
        Real cells ``(row, col)``.
    """

    def __init__(
        self,
        costs: BlockCosts,
        uniform_sides: np.ndarray,
        start: tuple[int, int],
        goal: tuple[int, int],
    ) -> None:
        super().__init__(costs, start, goal)
        self._graph = _landmarked_graph(costs, uniform_sides, self.start, self.goal)
        if costs.feasibility.components[goal] == 0:  # the kernel's test for an obstacle goal
            self._goal_depths = _goal_depths(costs.cell_units, *costs.shape, self.goal)
        else:
            self._goal_depths = np.empty(0, dtype=np.int32)  # read only for an obstacle goal

    def advance(self, pops: int) -> int:
        """Settle up to ``pops`` more vertices; return the state (see FinestSearch.advance)."""
        if self.state != RUNNING:
            return self.state
        workspace = self.workspace
        state, self.keys, self.items, self.size, self.n_touched, settled = _least_obstacle_advance(
            self._graph,
            self.costs.feasibility.components,
            self._goal_depths,
            workspace.obstacles,
            workspace.cost,
            workspace.pred,
            workspace.touched,
            self.keys,
            self.items,
            self.size,
            self.n_touched,
            int(pops),
        )
        return self._book(state, settled)

    def _goal_label(self, workspace: FinestWorkspace) -> tuple[int, int]:
        return int(workspace.obstacles[self.goal] - 1), int(workspace.cost[self.goal])


def finest_path(
    costs: BlockCosts,
    uniform_sides: np.ndarray,
    start: tuple[int, int],
    goal: tuple[int, int],
    bound: int = NO_BOUND,
) -> Path | None:
    """The optimal feasible finest-resolution path, in one go; None if none costs at most
    ``bound`` quanta (or none is feasible)."""
    if costs.cell_units[start] == 0 or costs.cell_units[goal] == 0:
        return None
    search = FinestSearch(costs, uniform_sides, start, goal)
    search.advance(NO_BOUND, bound)
    return search.path()


@numba.njit(cache=True, inline="always")
def _unravel(cell, strides, out):
    """A flat row-major cell index as its position along each axis, into ``out``."""
    rest = cell
    for axis in range(out.shape[0]):
        out[axis] = rest // strides[axis]
        rest -= out[axis] * strides[axis]


@numba.njit(cache=True, inline="always")
def _l1(a, b):
    distance = 0
    for axis in range(a.shape[0]):
        distance += abs(a[axis] - b[axis])
    return distance


@numba.njit(cache=True, inline="always")
def _steps_after(distance, along, here, goal):
    """The L1 distance to the goal from a face neighbour (``along`` on the axis where it
    differs from ``here``), given the distance from ``here``."""
    return distance - 1 if abs(along - goal) < abs(here - goal) else distance + 1


@numba.njit(cache=True, nogil=True)
def _cell_astar(infeasible, units, shape, strides, unit_floor, source, target):
    """A* over the cells of a grid in d dimensions (flat row-major indices), face neighbours
    only. Labels are exact ``(infeasible, units)`` pairs; the estimate adds ``unit_floor``
    per L1 step to the goal to the units: every step enters a cell costing at least that
    (or an obstacle, which raises the first member), so the estimate is consistent."""
    ndim = len(shape)
    n = infeasible.shape[0]
    goal = np.empty(ndim, dtype=np.int64)
    here = np.empty(ndim, dtype=np.int64)
    _unravel(target, strides, goal)
    best_k = np.full(n, NO_BOUND, dtype=np.int64)
    best_u = np.full(n, NO_BOUND, dtype=np.int64)
    pred = np.full(n, -1, dtype=np.int64)
    closed = np.zeros(n, dtype=np.bool_)
    keys, items = heap_empty(1024)
    best_k[source], best_u[source] = infeasible[source], units[source]
    size = heap_push(keys, items, 0, best_k[source], best_u[source], source)
    # An obstacle goal is entered last and carries no units (see _sparse_advance).
    goal_k = min(infeasible[target], 1)
    settled = 0
    while size > 0:
        _, _, v, size = heap_pop(keys, items, size)
        if closed[v]:
            continue
        closed[v] = True
        settled += 1
        if v == target:
            break
        if size + 2 * ndim > items.shape[0]:
            keys, items = heap_reserve(keys, items, size, 2 * ndim)
        _unravel(v, strides, here)
        distance = _l1(here, goal)
        for axis in range(ndim):
            for step in (-1, 1):
                along = here[axis] + step
                if along < 0 or along >= shape[axis]:
                    continue
                w = v + step * strides[axis]
                if closed[w]:
                    continue
                wk = best_k[v] + infeasible[w]
                wu = best_u[v] + units[w]
                if wk < best_k[w] or (wk == best_k[w] and wu < best_u[w]):
                    best_k[w], best_u[w], pred[w] = wk, wu, v
                    ahead = _steps_after(distance, along, here[axis], goal[axis])
                    obstacles = goal_k if w != target else 0
                    units_ahead = unit_floor * max(ahead - goal_k, 0)
                    size = heap_push(keys, items, size, wk + obstacles, wu + units_ahead, w)
    return predecessor_chain(pred, target), best_k[target], best_u[target], settled


def volume_finest_path(
    costs: BlockCosts, grid: VolumeGrid, start: tuple[int, ...], goal: tuple[int, ...]
) -> tuple[Path, int]:
    """The optimal path on T_W (eq. 1) of a grid in d dimensions, and the cells settled.

    Parameters
    ----------
    costs : BlockCosts
        The grid's block costs (:func:`planner_core.costs.volume_block_costs`).
    grid : VolumeGrid
    start, goal : tuple of int
        Real cells.

    Returns
    -------
    path : Path
        Its blocks are cells; J counts start and goal.
    settled : int
    """
    forest = grid.forest
    real = tuple(slice(0, n) for n in grid.shape)
    cells = [
        np.ascontiguousarray(level_view(table, forest.levels, forest)[real]).ravel()
        for table in (costs.infeasible.astype(np.int64), costs.units)
    ]
    chain, found_k, found_u, settled = _cell_astar(
        cells[0],
        cells[1],
        grid.shape,
        row_major_strides(grid.shape),
        costs.unit_floor,
        int(np.ravel_multi_index(start, grid.shape)),
        int(np.ravel_multi_index(goal, grid.shape)),
    )
    nodes = forest_cell_nodes(chain, grid.shape, forest)
    return Path.of(nodes, (int(found_k), int(found_u)), costs), int(settled)


class _SparseCells(NamedTuple):
    """What a cell's cost and free component are read from on a sparse map (:func:`_cost_of`,
    :func:`_component_at`), and the box."""

    shape: tuple
    strides: np.ndarray
    nodes: np.ndarray
    mixed: np.ndarray
    cell_k: np.ndarray
    cell_u: np.ndarray
    default_k: int
    default_u: int
    levels: int
    tiles: tuple
    unit_floor: int
    pure: np.ndarray
    component: np.ndarray


@numba.njit(cache=True, inline="always")
def _holding_node(cell, depth, cells):
    """The id of the node of a depth whose block holds a cell (a flat row-major index)."""
    shift = cells.levels - depth
    local = 0
    rest = cell
    for axis in range(len(cells.tiles)):
        position = rest // cells.strides[axis]
        rest -= position * cells.strides[axis]
        local = local * (cells.tiles[axis] << depth) + (position >> shift)
    return forest_first(depth, cells.tiles) + local


@numba.njit(cache=True, inline="always")
def _component_at(cell, cells):
    """A cell's free component (0 for an obstacle): the T_eps leaf holding it is its
    ancestor among ``cells.pure``, searched from the tile root down."""
    for depth in range(cells.levels + 1):
        node = _holding_node(cell, depth, cells)
        at = np.searchsorted(cells.pure, node)
        if at < cells.pure.shape[0] and cells.pure[at] == node:
            return cells.component[at]
    return 0


@numba.njit(cache=True, inline="always")
def _uniform_of(cell, cells):
    """The uniform node holding a cell on a sparse map: its depth and one cell's
    ``(infeasible, units)``; down from the tile root through the explicit mixed nodes
    holding the cell, to the uniform node that does (explicit or not)."""
    for depth in range(cells.levels + 1):
        node = _holding_node(cell, depth, cells)
        at = np.searchsorted(cells.nodes, node)
        if at == cells.nodes.shape[0] or cells.nodes[at] != node:
            return depth, cells.default_k, cells.default_u
        if not cells.mixed[at]:
            return depth, cells.cell_k[at], cells.cell_u[at]
    return cells.levels, cells.default_k, cells.default_u


@numba.njit(cache=True, inline="always")
def _cost_of(cell, cells):
    """A cell's ``(infeasible, units)`` on a sparse map (:func:`_uniform_of`)."""
    _, k, u = _uniform_of(cell, cells)
    return k, u


@numba.njit(cache=True, nogil=True)
def _sparse_begin(cells, source, feasible_only):
    """A fresh search's labels (hash maps) and heap, the source pushed."""
    best_k = Dict.empty(key_type=types.int64, value_type=types.int64)
    best_u = Dict.empty(key_type=types.int64, value_type=types.int64)
    pred = Dict.empty(key_type=types.int64, value_type=types.int64)
    closed = Dict.empty(key_type=types.int64, value_type=types.boolean)
    keys, items = heap_empty(1024)
    k0, u0 = _cost_of(source, cells)
    best_k[source], best_u[source], pred[source] = k0, u0, -1
    if feasible_only:
        size = heap_push(keys, items, 0, u0, -u0, source)
    else:
        size = heap_push(keys, items, 0, k0, u0, source)
    return best_k, best_u, pred, closed, keys, items, size


@numba.njit(cache=True, nogil=True)
def _sparse_advance(cells, target, feasible_only, budget, labels, keys, items, size):
    """Settle up to ``budget`` cells; return the state (RUNNING, FOUND or EXHAUSTED), the
    cells settled and the heap (its arrays may have grown)."""
    best_k, best_u, _, closed = labels
    shape = cells.shape
    strides = cells.strides
    ndim = len(shape)
    goal = np.empty(ndim, dtype=np.int64)
    here = np.empty(ndim, dtype=np.int64)
    _unravel(target, strides, goal)
    # Obstacle cells ahead, a lower bound (2-D's rule): for an obstacle goal, one for
    # every other cell (it is entered last and carries no units, so one cell fewer of
    # units); for a feasible goal, one for a feasible cell outside its free component.
    goal_k = 0 if feasible_only else min(_cost_of(target, cells)[0], 1)
    goal_component = _component_at(target, cells)
    lo = np.empty(ndim, dtype=np.int64)
    hi = np.empty(ndim, dtype=np.int64)
    settled = 0
    while size > 0 and settled < budget:
        _, _, v, size = heap_pop(keys, items, size)
        if v in closed:
            continue
        closed[v] = True
        settled += 1
        if v == target:
            return FOUND, settled, keys, items, size
        if size + 4 * ndim + 1 > items.shape[0]:
            keys, items = heap_reserve(keys, items, size, 4 * ndim + 1)
        _unravel(v, strides, here)
        distance = _l1(here, goal)
        vk, vu = best_k[v], best_u[v]
        # The free uniform block holding v (eq. 14: every cell costs one cell's units).
        depth, block_k, block_u = _uniform_of(v, cells)
        side = 1 << (cells.levels - depth)
        crossing = block_k == 0 and side > 2
        holds_goal = crossing
        for axis in range(ndim):
            lo[axis] = here[axis] - here[axis] % side
            hi[axis] = min(lo[axis] + side, shape[axis]) - 1
            holds_goal = holds_goal and lo[axis] <= goal[axis] <= hi[axis]
        for axis in range(ndim):
            for step in (-1, 1):
                along = here[axis] + step
                if along < 0 or along >= shape[axis]:
                    continue
                w = v + step * strides[axis]
                if w in closed:
                    continue
                if crossing and w != target and _inside(here, axis, along, lo, hi):
                    continue  # the block's inside is crossed in one move, below
                ck, cu = _cost_of(w, cells)
                if feasible_only and ck > 0:
                    continue
                ahead = _steps_after(distance, along, here[axis], goal[axis])
                size = _relax(
                    w, v, vk + ck, vu + cu, ck, ahead, feasible_only, goal_k, goal_component,
                    target, cells, labels, keys, items, size,
                )  # fmt: skip
        if not crossing:
            continue
        # Across the block: to the far cell of each line through v, and straight to the goal
        # when the block holds it; a path inside a uniform block costs its L1 length.
        for axis in range(ndim):
            for end in (lo[axis], hi[axis]):
                steps = abs(end - here[axis])
                if steps < 2:
                    continue
                w = v + (end - here[axis]) * strides[axis]
                if w in closed:
                    continue
                ahead = distance - abs(here[axis] - goal[axis]) + abs(end - goal[axis])
                size = _relax(
                    w, v, vk, vu + steps * block_u, 0, ahead, feasible_only, goal_k,
                    goal_component, target, cells, labels, keys, items, size,
                )  # fmt: skip
        if holds_goal and distance >= 2 and target not in closed:
            size = _relax(
                target, v, vk, vu + distance * block_u, 0, 0, feasible_only, goal_k,
                goal_component, target, cells, labels, keys, items, size,
            )  # fmt: skip
    return (RUNNING if size > 0 else EXHAUSTED), settled, keys, items, size


@numba.njit(cache=True, inline="always")
def _inside(here, axis, along, lo, hi):
    """Whether the face neighbour of ``here`` at ``along`` on ``axis`` is inside the block
    ``lo..hi``, off its surface."""
    for a in range(here.shape[0]):
        position = along if a == axis else here[a]
        if position <= lo[a] or position >= hi[a]:
            return False
    return True


@numba.njit(cache=True, inline="always")
def _relax(
    w, v, wk, wu, ck, ahead, feasible_only, goal_k, goal_component, target, cells, labels,
    keys, items, size,
):  # fmt: skip
    """Label ``w`` from ``v`` at ``(wk, wu)`` unless it has a label as good; push it with
    its estimate (``ahead``: L1 steps to the goal; ``ck``: w's own obstacle count)."""
    best_k, best_u, pred, _ = labels
    if w in best_k and (best_k[w] < wk or (best_k[w] == wk and best_u[w] <= wu)):
        return size
    best_k[w], best_u[w], pred[w] = wk, wu, v
    if feasible_only:
        return heap_push(keys, items, size, wu + cells.unit_floor * ahead, -wu, w)
    if goal_k:
        obstacles = 1 if w != target else 0
    else:
        obstacles = int(ck == 0 and _component_at(w, cells) != goal_component)
    units_ahead = cells.unit_floor * max(ahead - obstacles, 0)
    return heap_push(keys, items, size, wk + obstacles, wu + units_ahead, w)


class SparseFinestSearch:
    """The T_W search (eq. 1) on a sparse map, in slices of settled cells.

    When both ends lie in one free component (:class:`~planner_core.sparse.SparseFeasibility`)
    the optimum is feasible (Cor. ``cor:epsFeasibleFRP``): a feasible-only A* with keys
    ``(g + h, -g)``; otherwise the least-obstacle search with exact pairs. Free uniform
    blocks are crossed in one move (see the module's notes), so a block costs the search
    its surface, not its volume. :meth:`advance` settles up to a budget of cells and says
    RUNNING or FOUND.
    """

    def __init__(self, costs: SparseCosts, start: tuple[int, ...], goal: tuple[int, ...]) -> None:
        sparse = costs.sparse
        forest = sparse.forest
        self.costs = costs
        self.cells = _SparseCells(
            sparse.shape, row_major_strides(sparse.shape), sparse.nodes, np.isnan(sparse.value),
            costs.cell_infeasible, costs.cell_units, costs.default_infeasible,
            costs.default_units, forest.levels, forest.tiles, costs.unit_floor,
            costs.feasibility.leaves, costs.feasibility.component,
        )  # fmt: skip
        self.source, self.target = (
            int(np.ravel_multi_index(cell, sparse.shape)) for cell in (start, goal)
        )
        # Feasible-only when a feasible path exists: both ends in one free component (the
        # search would otherwise flood the start's before giving up).
        components = [costs.feasibility.component_of(cell, sparse) for cell in (start, goal)]
        self.feasible_only = components[0] > 0 and components[0] == components[1]
        self.settled = 0
        self.state = RUNNING
        self._begin()

    def _begin(self) -> None:
        *labels, self.keys, self.items, self.size = _sparse_begin(
            self.cells, self.source, self.feasible_only
        )
        self.labels = tuple(labels)

    def advance(self, budget: int) -> int:
        """Settle up to ``budget`` more cells; the search's state after."""
        while self.state == RUNNING and budget > 0:
            state, settled, self.keys, self.items, self.size = _sparse_advance(
                self.cells, self.target, self.feasible_only, budget, self.labels,
                self.keys, self.items, self.size,
            )  # fmt: skip
            self.settled += settled
            budget -= settled
            self.state = state
        return self.state

    def path(self) -> Path:
        """The optimum, once FOUND."""
        best_k, best_u, pred, _ = self.labels
        chain = _walked(predecessor_chain(pred, self.target), self.cells.strides)
        nodes = forest_cell_nodes(chain, self.costs.sparse.shape, self.costs.sparse.forest)
        return Path.of(nodes, _label_of(best_k, best_u, self.target), self.costs)


@numba.njit(cache=True, nogil=True)
def _walked(chain, strides):
    """A search's chain of cells, each move across a uniform block (a straight line, or a
    monotone walk to the goal) walked a face step at a time, axis by axis."""
    ndim = strides.shape[0]
    a = np.empty(ndim, dtype=np.int64)
    b = np.empty(ndim, dtype=np.int64)
    total = 1
    for k in range(1, chain.shape[0]):
        _unravel(chain[k - 1], strides, a)
        _unravel(chain[k], strides, b)
        total += _l1(a, b)
    walked = np.empty(total, dtype=np.int64)
    walked[0] = chain[0]
    n = 1
    for k in range(1, chain.shape[0]):
        _unravel(chain[k - 1], strides, a)
        _unravel(chain[k], strides, b)
        cell = chain[k - 1]
        for axis in range(ndim):
            step = strides[axis] if b[axis] > a[axis] else -strides[axis]
            for _ in range(abs(b[axis] - a[axis])):
                cell += step
                walked[n] = cell
                n += 1
    return walked


@numba.njit(cache=True, nogil=True)
def _label_of(best_k, best_u, cell):
    """A settled cell's exact label ``(obstacle cells, units)``: read in a kernel, as a hash
    map's Python accessors compile afresh in every process (numba caches kernels only)."""
    return best_k[cell], best_u[cell]


def sparse_finest_path(
    costs: SparseCosts, start: tuple[int, ...], goal: tuple[int, ...]
) -> tuple[Path, int]:
    """The optimal path on T_W (eq. 1) of a sparse map, and the cells settled
    (:class:`SparseFinestSearch` run to its end).

    Parameters
    ----------
    costs : SparseCosts
        The map's costs (:func:`planner_core.sparse.sparse_costs`).
    start, goal : tuple of int
        Real cells.

    Returns
    -------
    path : Path
        Its blocks are cells; J counts start and goal.
    settled : int
    """
    search = SparseFinestSearch(costs, start, goal)
    search.advance(NO_BOUND)
    return search.path(), search.settled
