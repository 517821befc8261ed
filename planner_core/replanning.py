"""What a finest-resolution optimum keeps through patches of the grid (issue 22).

A patch changes p(occupied | cell) in a rectangle. The cell costs of
Problem 1 (``lambda1 + lambda2 p`` for an epsilon-feasible cell, M for an
epsilon-obstacle, :mod:`planner_core.costs`) never fall as p rises. So when
every patch since an optimum only raised p, no path got cheaper; when none
of them met the optimum's cells, its cost J stayed. It is then still the
optimum on T_W, with the same cost: the re-plan a follow-mode stream would
make is known without a search (the simplest case of the repairs of D* Lite
and Anytime D*, where no edge on the path and no edge made cheaper needs
one).

When a patch does change the optimum, its path is still a path: its cells
join the same start and goal on the patched grid, at a cost found by summing
theirs (:func:`kept_path`). When that cost is feasible (no cell of the path
became an epsilon-obstacle) it is a feasible path known before any search,
the anytime planner's incumbent (:class:`planner_core.anytime.AnytimePlanner`):
sent at once, and a bound for the T_W search that follows, whose optimum
costs no more (the incumbent is a path on T_W).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from planner_core.costs import BlockCosts
from planner_core.errors import InvalidInputError
from planner_core.numbering import cell_nodes
from planner_core.paths import Path

__all__ = ["GridChange", "kept_path", "optimum_holds"]


@dataclass(frozen=True)
class GridChange:
    """A patch as the optimum sees it: the cells it changed, and whether it only raised p.

    ``region`` is ``(top, left, bottom, right)``, half-open; ``raised`` is True
    when no cell of it got a lower p than it had.
    """

    version: int
    region: tuple[int, int, int, int]
    raised: bool


def optimum_holds(blocks: np.ndarray, changes: Sequence[GridChange]) -> bool:
    """Whether a T_W optimum is still the optimum after ``changes``.

    Parameters
    ----------
    blocks : ndarray of int, shape (n, 3)
        The optimum's blocks, ``(row, col, size)``
        (:attr:`planner_core.paths.Path.blocks`).
    changes : sequence of GridChange
        Every patch since the optimum was planned, in any order.

    Returns
    -------
    bool
        True when every change only raised p and none meets a block of the path
        (the optimum then keeps its cost, and no other path got cheaper).
    """
    if not all(change.raised for change in changes):
        return False
    rows, cols, sizes = (np.asarray(blocks, dtype=np.int64)[:, k] for k in range(3))
    for change in changes:
        top, left, bottom, right = change.region
        meets = (rows < bottom) & (rows + sizes > top) & (cols < right) & (cols + sizes > left)
        if meets.any():
            return False
    return True


def kept_path(
    cells: np.ndarray, costs: BlockCosts, start: tuple[int, int], goal: tuple[int, int]
) -> Path:
    """A path of cells (an earlier version's T_W optimum) as a path on ``costs``' map.

    Parameters
    ----------
    cells : ndarray of int, shape (n, 2)
        ``(row, col)`` of each cell, ``start`` first and ``goal`` last, each a
        4-neighbour of the next.
    costs : BlockCosts
        The cost table of the map now.
    start, goal : tuple of int

    Returns
    -------
    Path
        The cells as T_W blocks, with their cost J on this map, summed exactly
        (eq. 15 on T_W, where every block is a cell).

    Raises
    ------
    InvalidInputError
        ``field`` ``"incumbent"``: the cells are not such a path on this map.
    """
    cells = np.asarray(cells)
    height, width = costs.shape
    if cells.ndim != 2 or cells.shape[1:] != (2,) or cells.shape[0] == 0:
        raise InvalidInputError("incumbent", f"must be (n, 2) cells, got shape {cells.shape}")
    cells = cells.astype(np.int64)
    inside = (cells >= 0).all() and (cells[:, 0] < height).all() and (cells[:, 1] < width).all()
    if not inside:
        raise InvalidInputError("incumbent", f"has cells outside the {height} x {width} map")
    if tuple(cells[0]) != tuple(start) or tuple(cells[-1]) != tuple(goal):
        raise InvalidInputError("incumbent", f"must run from {start} to {goal}")
    if (np.abs(np.diff(cells, axis=0)).sum(axis=1) != 1).any():
        raise InvalidInputError("incumbent", "must step from each cell to a 4-neighbour")
    nodes = cell_nodes(cells[:, 0] * width + cells[:, 1], width, costs.layout)
    exact = (int(costs.infeasible[nodes].sum()), int(costs.units[nodes].sum()))
    return Path.of(nodes, exact, costs)
