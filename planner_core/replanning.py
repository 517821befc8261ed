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
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

__all__ = ["GridChange", "optimum_holds"]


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
