"""Paths: what a search returns, and the blocks where a path turns.

A :class:`Path` is an abstract path (Def. of an AP, Sec.
``sec:planningOnAbstractions``): a sequence of distinct leaves from the
start's block to the goal's, each a nodal neighbour of the next, with its
cost J (eq. 15, ``eq:abstractObjectiveFunction``) held exactly.

Waypoints: a follower of an optimal path on T_W needs its corners, not its
2,000 cells: between two corners the path runs straight, so the cells in
between follow from the corners alone. The same holds for abstract paths
once "straight" is read on blocks: equal-size blocks side by side along a
row or a column.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from planner_core.numbering import as_forest, forest_blocks

if TYPE_CHECKING:
    from planner_core.costs import BlockCosts

__all__ = ["Path", "predecessor_chain", "waypoint_indices"]


@numba.njit(cache=True, nogil=True)
def predecessor_chain(pred: np.ndarray, end: int) -> np.ndarray:
    """The items from a search's start to ``end``, following ``pred`` (-1 ends the chain):
    an array by item, or a numba hash map of the items a search touched."""
    count = 0
    item = end
    while item >= 0:
        count += 1
        item = pred[item]
    chain = np.empty(count, dtype=np.int64)
    item = end
    for k in range(count - 1, -1, -1):
        chain[k] = item
        item = pred[item]
    return chain


@dataclass(frozen=True, eq=False)
class Path:
    """An optimal path on a leaf graph.

    Attributes
    ----------
    nodes : ndarray of int64
        Node ids of the blocks, start first.
    blocks : ndarray of int64, shape (n, 3)
        ``(row, col, size)`` of each block: its top-left cell and side; in d dimensions,
        shape (n, d + 1), the block's first cell and side.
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

    @classmethod
    def of(cls, nodes: np.ndarray, exact_cost: tuple[int, int], costs: BlockCosts) -> Path:
        """The path through ``nodes`` whose cost is ``exact_cost`` in ``costs``."""
        infeasible, units = (int(v) for v in exact_cost)
        corners, sizes = forest_blocks(nodes, as_forest(costs.layout))
        return cls(
            nodes=nodes,
            blocks=np.column_stack([corners, sizes]),
            cost=float(infeasible * costs.big_m + units * costs.quantum),
            exact_cost=(infeasible, units),
            feasible=infeasible == 0,
        )


def waypoint_indices(blocks: np.ndarray) -> np.ndarray:
    """Indices of a path's waypoints: its two ends and every block where it turns.

    A path is a sequence of blocks ``(row, col, size)`` (top-left cell and
    side, as :attr:`Path.blocks`), each sharing a side
    with the next. A *straight run* is a stretch of blocks of one size, each
    one step from the last in the same direction; since blocks of side ``s``
    sit on the ``s``-aligned grid, the step is ``s`` along a row or a column.
    A block inside a straight run, of the same size as both neighbours and
    reached by the same step it leaves by, is dropped; every other block is a
    waypoint. On T_W (every block a cell) the waypoints are the start, the
    goal and the cells where the path turns; on an abstract path a change of
    block size is a turn too.

    The path comes back from its waypoints: between consecutive waypoints
    ``a`` and ``b``, when they have one size ``s`` and lie on one row or
    column, the path's blocks are ``a``, ``a + d``, ..., ``b`` with ``d``
    the step of length ``s`` from ``a`` towards ``b``; otherwise ``a`` and
    ``b`` are neighbours on the path. So the waypoints have the path's cost
    and its cells.

    In d dimensions the same holds of blocks ``(corner_1, ..., corner_d, size)``: a step
    is ``s`` along one axis.

    Parameters
    ----------
    blocks : ndarray of int, shape (n, 3) or (n, d + 1)
        The path's blocks, start first; ``n >= 1``.

    Returns
    -------
    ndarray of int64, shape (m,)
        Increasing indices into ``blocks``, ``0`` and ``n - 1`` included.

    Raises
    ------
    ValueError
        If ``blocks`` is not a non-empty ``(n, d + 1)`` array with ``d >= 2``.

    Examples
    --------
    An L-shaped path of cells: right along row 0, then down column 2.

    >>> cells = np.array([[0, 0, 1], [0, 1, 1], [0, 2, 1], [1, 2, 1], [2, 2, 1]])
    >>> waypoint_indices(cells).tolist()
    [0, 2, 4]

    On an abstract path, a change of size keeps both blocks.

    >>> mixed = np.array([[0, 0, 2], [0, 2, 2], [0, 4, 1], [0, 5, 1], [0, 6, 1]])
    >>> waypoint_indices(mixed).tolist()
    [0, 1, 2, 4]
    """
    blocks = np.asarray(blocks)
    if blocks.ndim != 2 or blocks.shape[1] < 3 or blocks.shape[0] == 0:
        raise ValueError(
            f"blocks must be a non-empty (n, d + 1) array, d >= 2, got shape {blocks.shape}"
        )
    n = blocks.shape[0]
    steps = np.diff(blocks[:, :-1], axis=0)  # (n - 1, d): from block i to block i + 1
    sizes = blocks[:, -1]
    same_size = (sizes[:-2] == sizes[1:-1]) & (sizes[1:-1] == sizes[2:])
    same_step = (steps[:-1] == steps[1:]).all(axis=1)
    keep = np.ones(n, dtype=bool)
    keep[1:-1] = ~(same_size & same_step)
    return np.flatnonzero(keep).astype(np.int64)
