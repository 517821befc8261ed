"""The world W as a probabilistic occupancy grid on a 2^l x 2^l quadtree.

Paper, Sec. PRELIMINARIES: the environment is contained in a square of side 2^l
(Def. ``def:nodeHyperCube``); a node at depth k has r-value r(n) = l - k and
covers a block of side 2^r(n). The occupancy grid gives p(y = 1 | x) per cell
and p(x) is a prior over cells (uniform in the paper's example).

A grid of any height x width is padded to the smallest 2^l x 2^l square.
Padding is outside the world: it has no prior mass, it is never a vertex of
any graph and block costs count only real cells. Real cells occupy rows
``[0, height)`` and columns ``[0, width)``, so a block holds a real cell exactly
when its top-left cell is real.

Node layout
-----------
Node (k, i, j) is the block of side ``s = 2^(l-k)`` whose top-left padded cell
is ``(i s, j s)``. Nodes are numbered level by level, row-major inside a level:
``id = (4^k - 1) / 3 + i 2^k + j``. Interior nodes (k < l) are exactly the ids
below ``(4^l - 1) / 3``, so tables over interior nodes and tables over all
nodes share one numbering.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner_core.errors import InvalidInputError

__all__ = [
    "Grid",
    "finest_leaves",
    "level_offsets",
    "make_grid",
    "node_blocks",
    "real_area",
    "real_node_mask",
]


@dataclass(frozen=True, eq=False)
class Grid:
    """A validated occupancy grid with its prior, and its quadtree depth.

    Attributes
    ----------
    occupancy : ndarray of float64, shape (height, width)
        p(occupied | cell), read-only.
    prior : ndarray of float64, shape (height, width), or None
        p(x), normalised to sum 1, read-only; None means uniform over the real
        cells.
    levels : int
        l, the depth of the quadtree: the padded side is ``2**levels``.
    """

    occupancy: np.ndarray
    prior: np.ndarray | None
    levels: int

    @property
    def height(self) -> int:
        return int(self.occupancy.shape[0])

    @property
    def width(self) -> int:
        return int(self.occupancy.shape[1])

    @property
    def side(self) -> int:
        """Side of the padded square, 2^l."""
        return 1 << self.levels

    @property
    def real_cells(self) -> int:
        return self.height * self.width

    def contains(self, cell: tuple[int, int]) -> bool:
        """Whether ``(row, col)`` is a real cell of the map."""
        row, col = cell
        return 0 <= row < self.height and 0 <= col < self.width


def _first_offender(bad: np.ndarray) -> tuple[int, int]:
    row, col = np.unravel_index(int(np.argmax(bad)), bad.shape)
    return int(row), int(col)


def make_grid(occupancy: np.ndarray, prior: np.ndarray | None = None) -> Grid:
    """Validate an occupancy grid and a prior, and fix the quadtree depth.

    Parameters
    ----------
    occupancy : array_like, shape (height, width)
        p(occupied | cell) in [0, 1]; height and width >= 1.
    prior : array_like, shape (height, width), optional
        A non-negative p(x), normalised here. Uniform over the cells when
        omitted (the paper's example).

    Returns
    -------
    Grid

    Raises
    ------
    InvalidInputError
        If the grid is not 2-D or is empty, if a value is NaN, infinite or
        outside [0, 1] (the message names the first offending (row, col)), or
        if the prior has the wrong shape, a negative or non-finite value, or
        no mass at all.
    """
    occ = np.array(occupancy, dtype=np.float64)
    if occ.ndim != 2 or occ.shape[0] < 1 or occ.shape[1] < 1:
        raise InvalidInputError(
            "occupancy", f"occupancy must be a non-empty 2-D array, got shape {occ.shape}"
        )
    # min and max are NaN if any value is, so one pass each finds every bad value.
    if not (occ.min() >= 0.0 and occ.max() <= 1.0):
        row, col = _first_offender(~((occ >= 0.0) & (occ <= 1.0)))
        raise InvalidInputError(
            "occupancy",
            f"occupancy at (row {row}, col {col}) is {float(occ[row, col])!r}; "
            "probabilities must be finite and in [0, 1]",
            cell=(row, col),
        )
    occ.setflags(write=False)

    weights = None
    if prior is not None:
        weights = np.array(prior, dtype=np.float64)
        if weights.shape != occ.shape:
            raise InvalidInputError(
                "prior", f"prior has shape {weights.shape}, the grid has {occ.shape}"
            )
        bad = ~np.isfinite(weights) | (weights < 0.0)
        if bad.any():
            row, col = _first_offender(bad)
            raise InvalidInputError(
                "prior",
                f"prior at (row {row}, col {col}) is {float(weights[row, col])!r}; "
                "it must be finite and non-negative",
                cell=(row, col),
            )
        total = weights.sum()
        if total <= 0.0:
            raise InvalidInputError(
                "prior", "prior has no mass: at least one cell must be positive"
            )
        weights /= total
        weights.setflags(write=False)

    levels = int(max(occ.shape) - 1).bit_length()
    return Grid(occupancy=occ, prior=weights, levels=levels)


def level_offsets(levels: int) -> np.ndarray:
    """First node id of each depth 0..l+1: ``(4^k - 1) / 3``.

    ``offsets[l]`` is the number of interior nodes and ``offsets[l + 1]`` the
    number of all nodes.
    """
    return np.array([(4**k - 1) // 3 for k in range(levels + 2)], dtype=np.int64)


def node_blocks(ids: np.ndarray, levels: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blocks of nodes: top-left padded row and column, and side length.

    Parameters
    ----------
    ids : ndarray of int
        Node ids in the level-by-level numbering.
    levels : int
        l, the depth of the quadtree.

    Returns
    -------
    row, col, size : ndarray of int64
    """
    ids = np.asarray(ids, dtype=np.int64)
    offsets = level_offsets(levels)
    depth = np.searchsorted(offsets, ids, side="right") - 1
    local = ids - offsets[depth]
    per_row = np.left_shift(1, depth)
    size = np.left_shift(1, levels - depth)
    return (local // per_row) * size, (local % per_row) * size, size


def real_node_mask(grid: Grid, depth: int) -> np.ndarray:
    """Which nodes of a depth hold at least one real cell, shape (2^k, 2^k)."""
    size = 1 << (grid.levels - depth)
    rows = -(-grid.height // size)
    cols = -(-grid.width // size)
    mask = np.zeros((1 << depth, 1 << depth), dtype=bool)
    mask[:rows, :cols] = True
    return mask


def real_area(blocks: np.ndarray, grid: Grid) -> np.ndarray:
    """Real cells in each ``(row, col, size)`` block (padding excluded)."""
    rows, cols, sizes = blocks[:, 0], blocks[:, 1], blocks[:, 2]
    return (np.minimum(rows + sizes, grid.height) - rows) * (
        np.minimum(cols + sizes, grid.width) - cols
    )


def finest_leaves(grid: Grid) -> np.ndarray:
    """Node ids of the real cells: the leaves of T_W."""
    first = (4**grid.levels - 1) // 3
    rows = np.arange(grid.height, dtype=np.int64)[:, None]
    return (first + rows * grid.side + np.arange(grid.width, dtype=np.int64)).ravel()
