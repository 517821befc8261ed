"""The leaf graph G(T) of a tree: its vertices and nodal neighbours.

Paper, Sec. PRELIMINARIES: the vertices of G(T) are the leaves of T, and two
vertices are joined when their nodes are nodal neighbours, i.e. their blocks
share a side of positive length (touching corners do not count). Here a
vertex is a leaf holding at least one real cell, and blocks are compared by
their real parts, so padding never joins or separates anything. Leaves of
neighbouring tiles are nodal neighbours like any others: the forest is one
tree whose levels above the tile roots are expanded.

The graph is never stored: a raster holds, for every real cell, the side of
the leaf containing it (which gives the leaf's top-left cell and id), and a
leaf's neighbours are read off the cells just outside its four sides.
Walking a side jumps a whole neighbour at a time, so listing a leaf's
neighbours costs O(its degree). Expanding a leaf repaints only its own block,
which is how the anytime loop reuses the graph between trees.

On T_W the graph is the 4-connected grid, but its shortest paths need not
visit every cell: inside a block whose real cells all have the same
occupancy (so the same cost), a cheapest crossing follows its rim and
straight lines between opposite sides. :func:`uniform_blocks` gives each
cell the largest such block around it, which
:func:`planner_core.search.finest_path` searches through.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from planner_core.grid import Grid, tile_roots
from planner_core.numbering import Layout, block_of, depth_of, first_id, node_at, real_children

__all__ = [
    "LeafRaster",
    "UniformBlocks",
    "leaf_edges",
    "neighbours",
    "paint_leaves",
    "uniform_blocks",
]


class LeafRaster:
    """The leaves of a tree, painted over the cells the graph reads.

    A cell holds the log2 side of the leaf containing it. Since blocks sit at
    multiples of their side, that gives the leaf's top-left cell by masking,
    and from it the leaf's node id (:func:`node_at`), so no id is stored.
    Only each leaf's rim is painted (its first and last row and column): the
    neighbour walk reads only cells just outside a leaf's sides, which lie on
    the neighbours' rims, and a split repaints the children's rims, which
    cover the parent's. So painting a tree costs its leaves' perimeters, not
    its area. The ``marked`` cells (a plan's start and goal) are painted
    wherever they lie. Other cells hold stale values and are never read.

    Attributes
    ----------
    log_sizes : ndarray of uint8, shape (height, width)
        log2 of the side of the leaf holding each painted cell.
    marked : ndarray of int64
        Flat indices of the cells painted wherever they lie.
    """

    def __init__(self, height: int, width: int, marked: tuple[tuple[int, int], ...] = ()):
        self.log_sizes = np.empty((height, width), dtype=np.uint8)
        self.marked = np.array([r * width + c for r, c in marked], dtype=np.int64)

    def top_left(self, cell: tuple[int, int]) -> int:
        """Flat index of the top-left cell of the leaf holding a painted cell."""
        mask = ~((1 << int(self.log_sizes[cell])) - 1)
        return (cell[0] & mask) * self.log_sizes.shape[1] + (cell[1] & mask)


@numba.njit(cache=True, nogil=True)
def _paint(log_sizes, marked, leaves, layout) -> None:
    height, width = log_sizes.shape
    cells_from = first_id(layout.levels, layout)
    for node in leaves:
        row, col, size = block_of(node, layout)
        if node >= cells_from:  # a cell: its own rim and mark
            log_sizes[row, col] = 0
            continue
        log_size = layout.levels - depth_of(node, layout)
        row_end = min(row + size, height)
        col_end = min(col + size, width)
        for r in (row, row_end - 1):
            for c in range(col, col_end):
                log_sizes[r, c] = log_size
        for r in range(row + 1, row_end - 1):
            for c in (col, col_end - 1):
                log_sizes[r, c] = log_size
        for cell in marked:
            r = cell // width
            c = cell % width
            if row <= r < row_end and col <= c < col_end:
                log_sizes[r, c] = log_size


def paint_leaves(raster: LeafRaster, leaves: np.ndarray, layout: Layout) -> None:
    """Paint new leaves (their rims and the marked cells inside them), in place."""
    _paint(raster.log_sizes, raster.marked, np.asarray(leaves, dtype=np.int64), layout)


@numba.njit(cache=True, inline="always")
def neighbours(cell: int, log_sizes: np.ndarray, height: int, width: int, out: np.ndarray) -> int:
    """Write the top-left cells of a leaf's nodal neighbours into ``out``.

    ``cell`` is the leaf's top-left cell (flat index) and ``log_sizes`` the
    flat raster of log2 sides. Returns how many neighbours were written.
    """
    row = cell // width
    col = cell - row * width
    size = 1 << log_sizes[cell]
    row_end = min(row + size, height)
    col_end = min(col + size, width)
    count = 0
    for side in range(4):
        if side == 0:  # above
            if row == 0:
                continue
            fixed, along, end = row - 1, col, col_end
        elif side == 1:  # below
            if row + size >= height:
                continue
            fixed, along, end = row_end, col, col_end
        elif side == 2:  # left
            if col == 0:
                continue
            fixed, along, end = col - 1, row, row_end
        else:  # right
            if col + size >= width:
                continue
            fixed, along, end = col_end, row, row_end
        while along < end:
            if side < 2:
                other_size = 1 << log_sizes[fixed * width + along]
                mask = ~(other_size - 1)
                out[count] = (fixed & mask) * width + (along & mask)
            else:
                other_size = 1 << log_sizes[along * width + fixed]
                mask = ~(other_size - 1)
                out[count] = (along & mask) * width + (fixed & mask)
            count += 1
            along = (along & mask) + other_size
    return count


@numba.njit(cache=True)
def _edges(log_sizes, leaves, layout, height, width) -> np.ndarray:
    out = np.empty(4 * (height + width) + 4, dtype=np.int64)
    pairs = []
    for node in leaves:
        row, col, _ = block_of(node, layout)
        count = neighbours(row * width + col, log_sizes, height, width, out)
        for k in range(count):
            other = node_at(out[k], log_sizes[out[k]], width, layout)
            if node < other:
                pairs.append((node, other))
    result = np.empty((len(pairs), 2), dtype=np.int64)
    for k in range(len(pairs)):
        result[k, 0] = pairs[k][0]
        result[k, 1] = pairs[k][1]
    return result


def leaf_edges(raster: LeafRaster, leaves: np.ndarray, layout: Layout) -> np.ndarray:
    """Every edge of G(T) once, as an (n_edges, 2) array of node ids (smaller first).

    For inspection and tests; planning never materialises the edges.
    """
    leaves = np.asarray(leaves, dtype=np.int64)
    height, width = raster.log_sizes.shape
    return _edges(raster.log_sizes.ravel(), leaves, layout, height, width)


@numba.njit(cache=True, nogil=True)
def _uniform_sides(uniform, roots, layout, height, width):
    """Depth-first from each tile root: paint each maximal uniform block with its log2 side.

    Also counts the rim cells, uniform blocks' and lone cells'.
    """
    levels = layout.levels
    sides = np.zeros((height, width), dtype=np.uint8)
    rim_cells = height * width
    stack = np.empty(4 * levels + 4, dtype=np.int64)
    lone_children_from = first_id(levels - 1, layout)
    for root in roots:
        stack[0] = root
        size = 1
        while size > 0:
            size -= 1
            node = stack[size]
            if not uniform[node]:
                # Children that are cells are lone cells already (side 0).
                if node < lone_children_from:
                    size += real_children(node, layout, height, width, stack[size:])
                continue
            row, col, block = block_of(node, layout)
            rows = min(row + block, height) - row
            cols = min(col + block, width) - col
            rim_cells -= max(rows - 2, 0) * max(cols - 2, 0)
            log_size = levels - depth_of(node, layout)
            for r in range(row, row + rows):
                for c in range(col, col + cols):
                    sides[r, c] = log_size
    return sides, rim_cells


@dataclass(frozen=True, eq=False)
class UniformBlocks:
    """The largest blocks of uniform occupancy, painted over the cells.

    A block is uniform when all its real cells have the same occupancy;
    padding is ignored. Blocks are quadtree nodes, so a cell's side gives the
    block's top-left cell by masking, as in :class:`LeafRaster`.

    Attributes
    ----------
    sides : ndarray of uint8, shape (height, width)
        log2 side of the uniform block holding each cell (0: a lone cell).
    rim_cells : int
        Cells on the rim of their block: the vertices of the T_W search.
    """

    sides: np.ndarray
    rim_cells: int


def uniform_blocks(grid: Grid, uniform: np.ndarray) -> UniformBlocks:
    """Paint every cell with the largest uniform block holding it.

    Parameters
    ----------
    grid : Grid
    uniform : ndarray of bool, shape (n_interior,)
        Per interior node, whether its real cells share one occupancy
        (:attr:`planner_core.information.InformationTables.uniform`).

    Returns
    -------
    UniformBlocks
    """
    if grid.levels == 0:
        return UniformBlocks(
            sides=np.zeros((grid.height, grid.width), dtype=np.uint8), rim_cells=grid.real_cells
        )
    sides, rim_cells = _uniform_sides(
        uniform, tile_roots(grid), grid.layout, grid.height, grid.width
    )
    sides.setflags(write=False)
    return UniformBlocks(sides=sides, rim_cells=int(rim_cells))
