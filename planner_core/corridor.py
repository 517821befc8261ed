"""A feasible corridor: a greedy search over the free epsilon-pure blocks.

Before the first epsilon-feasible path the planner needs a tree whose optimal
abstract path is feasible. The free leaves of T_eps, the epsilon-pure blocks
(:mod:`planner_core.feasibility`), connect the start to the goal exactly when
a feasible path exists; a greedy best-first search over them (ordered by the
L1 distance from a block to the goal, the last block pushed first among
equals) finds such a chain of blocks, not the cheapest, after visiting few
blocks: on a 0/1 map it moves through free space a block at a time, where a
grid search moves a cell at a time.

The corridor is then made part of the current tree (every ancestor of its
blocks split, :func:`planner_core.qtree.refine_to`). In that tree the
corridor's blocks, or their descendants, still join start and goal, and by
Lemma ``lemma:vProof1`` descendants cost no more than their block, so the
optimal abstract path costs at most the corridor's cost, which is below M:
it is feasible (Prop. ``prop:epsFeasibleAbsPath``), and the search for it,
bounded by that cost, enters only feasible leaves.

The search advances by a number of visited blocks at a time, like the T_W
search (:mod:`planner_core.finest`), so the anytime loop can weigh it against
that search.
"""

from __future__ import annotations

import numba
import numpy as np

from planner_core import scratch
from planner_core.costs import BlockCosts
from planner_core.finest import EXHAUSTED, FOUND, RUNNING
from planner_core.graph import block_distance, neighbour_buffers, neighbours
from planner_core.heap import heap_empty, heap_pop, heap_push, heap_reserve
from planner_core.numbering import aligned, nodes_at
from planner_core.paths import predecessor_chain

__all__ = ["CorridorSearch"]


class _Workspace:
    """The corridor search's scratch, by flat cell index: seen flags, predecessors, touched."""

    def __init__(self, height: int, width: int) -> None:
        cells = height * width
        self.shape = (height, width)
        self.seen = np.zeros(cells, dtype=np.uint8)
        self.pred = np.empty(cells, dtype=np.int32)
        self.touched = np.empty(cells, dtype=np.int32)

    @property
    def nbytes(self) -> int:
        return self.seen.nbytes + self.pred.nbytes + self.touched.nbytes

    def give_back(self, n_touched: int) -> None:
        self.seen[self.touched[:n_touched]] = 0
        scratch.give_back(_Workspace, self.shape, self)


@numba.njit(cache=True, nogil=True)
def _advance(sides, free, start, goal, seen, pred, touched, keys, items, size, n_touched, pops):
    """Visit up to ``pops`` blocks (by their top-left cells); return the state and counts."""
    height, width = sides.shape
    rows, cols = neighbour_buffers(height, width)
    goal_row, goal_col = goal // width, goal % width
    goal_top, goal_left = aligned(goal_row, goal_col, sides[goal_row, goal_col])
    goal_block = goal_top * width + goal_left
    if n_touched == 0:
        seen[start] = 1
        pred[start] = -1
        touched[0] = start
        n_touched = 1
        size = heap_push(keys, items, 0, 0, 0, start)
    visited = 0
    while size > 0 and visited < pops:
        _, _, here, size = heap_pop(keys, items, size)
        visited += 1
        if here == goal_block:
            return FOUND, keys, items, size, n_touched, visited
        here_row = here // width
        count = neighbours(here_row, here - here_row * width, sides, rows, cols)
        if size + count > items.shape[0]:
            keys, items = heap_reserve(keys, items, size, count)
        for k in range(count):
            row, col = rows[k], cols[k]
            there = row * width + col
            if seen[there] or not free[row, col]:
                continue
            seen[there] = 1
            pred[there] = here
            touched[n_touched] = there
            n_touched += 1
            distance = block_distance(
                row, col, 1 << sides[row, col], height, width, goal_row, goal_col
            )
            size = heap_push(keys, items, size, distance, -n_touched, there)
    return (RUNNING if size > 0 else EXHAUSTED), keys, items, size, n_touched, visited


class CorridorSearch:
    """A greedy search for a chain of free epsilon-pure blocks from start to goal.

    Parameters
    ----------
    costs : BlockCosts
        Its :attr:`~planner_core.costs.BlockCosts.feasibility` gives the blocks.
    start, goal : tuple of int
        Real cells ``(row, col)`` in one free component.

    Attributes
    ----------
    state : int
        :data:`~planner_core.finest.RUNNING`, :data:`~planner_core.finest.FOUND`
        or :data:`~planner_core.finest.EXHAUSTED`.
    visited : int
        Blocks visited so far: the search's work.
    """

    def __init__(self, costs: BlockCosts, start: tuple[int, int], goal: tuple[int, int]) -> None:
        self.costs = costs
        sides = costs.feasibility.pure_sides
        height, width = sides.shape
        self._sides = sides
        self._free = costs.feasibility.components
        top, left = aligned(start[0], start[1], int(sides[start]))
        self._start = top * width + left
        self._goal = goal[0] * width + goal[1]
        self._workspace: _Workspace | None = scratch.take(_Workspace, (height, width)) or (
            _Workspace(height, width)
        )
        self._keys, self._items = heap_empty()
        self._size = 0
        self._touched = 0
        self.state = RUNNING
        self.visited = 0
        self._route: np.ndarray | None = None

    def advance(self, pops: int) -> int:
        """Visit up to ``pops`` more blocks; return the state."""
        if self.state != RUNNING:
            return self.state
        workspace = self._workspace
        state, self._keys, self._items, self._size, self._touched, visited = _advance(
            self._sides,
            self._free,
            self._start,
            self._goal,
            workspace.seen,
            workspace.pred,
            workspace.touched,
            self._keys,
            self._items,
            self._size,
            self._touched,
            int(pops),
        )
        self.visited += visited
        self.state = state
        if state == FOUND:
            row, col = divmod(self._goal, self._sides.shape[1])
            top, left = aligned(row, col, int(self._sides[row, col]))
            self._route = predecessor_chain(workspace.pred, top * self._sides.shape[1] + left)
        if state != RUNNING:
            self.close()
        return state

    def close(self) -> None:
        """Give the workspace back."""
        if self._workspace is not None:
            self._workspace.give_back(self._touched)
            self._workspace = None

    def __del__(self) -> None:
        self.close()

    def nodes(self) -> np.ndarray:
        """Node ids of the corridor's blocks, start's first (once :data:`FOUND`)."""
        if self._route is None:
            raise RuntimeError("the corridor search has not found the goal")
        log_sizes = self._sides.ravel()[self._route]
        return nodes_at(self._route, log_sizes, self._sides.shape[1], self.costs.layout)
