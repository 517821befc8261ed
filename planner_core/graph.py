"""The leaf graph G(T) of a tree: its vertices and nodal neighbours.

Paper, Sec. PRELIMINARIES: the vertices of G(T) are the leaves of T, and two
vertices are joined when their nodes are nodal neighbours, i.e. their blocks
share a side of positive length (touching corners do not count). Here a
vertex is a leaf holding at least one real cell, and blocks are compared by
their real parts, so padding never joins or separates anything.

The graph is never stored: a raster holds, for every real cell, the id and
the side of the leaf containing it, and a leaf's neighbours are read off the
cells just outside its four sides. Walking a side jumps a whole neighbour at a time, so
listing a leaf's neighbours costs O(its degree). Expanding a leaf repaints
only its own block, which is how the anytime loop reuses the graph between
trees.
"""

from __future__ import annotations

import numba
import numpy as np

from planner_core.grid import level_offsets

__all__ = ["LeafRaster", "block_of", "leaf_edges", "neighbours", "paint_leaves"]


class LeafRaster:
    """The leaves of a tree, painted over the cells the graph reads.

    Only each leaf's rim is painted (its first and last row and column): the
    neighbour walk reads only cells just outside a leaf's sides, which lie on
    the neighbours' rims, and a split repaints the children's rims, which cover
    the parent's. So painting a tree costs its leaves' perimeters, not its
    area. The ``marked`` cells (a plan's start and goal) are painted wherever
    they lie. Other cells hold stale values and are never read.

    Attributes
    ----------
    ids : ndarray of int32, shape (height, width)
        The node id of the leaf holding each painted cell.
    log_sizes : ndarray of uint8, shape (height, width)
        log2 of that leaf's side: with it, a cell gives its leaf's top-left
        cell by masking, since blocks sit at multiples of their side.
    marked : ndarray of int64
        Flat indices of the cells painted wherever they lie.
    """

    def __init__(self, height: int, width: int, marked: tuple[tuple[int, int], ...] = ()):
        self.ids = np.empty((height, width), dtype=np.int32)
        self.log_sizes = np.empty((height, width), dtype=np.uint8)
        self.marked = np.array([r * width + c for r, c in marked], dtype=np.int64)


@numba.njit(cache=True, inline="always")
def block_of(node: int, offsets: np.ndarray, levels: int) -> tuple[int, int, int]:
    """Top-left row, column and side of a node's block."""
    # Depth k holds the ids with 4^k <= 3 id + 1 < 4^(k+1); log2 is exact at
    # powers of two and the gap below them is far above its rounding.
    depth = int(np.log2(3.0 * node + 1.0)) >> 1
    local = node - offsets[depth]
    per_row = 1 << depth
    size = 1 << (levels - depth)
    return (local // per_row) * size, (local % per_row) * size, size


@numba.njit(cache=True, nogil=True)
def _paint(ids, log_sizes, marked, leaves, offsets, levels) -> None:
    height, width = ids.shape
    for node in leaves:
        row, col, size = block_of(node, offsets, levels)
        log_size = levels - (int(np.log2(3.0 * node + 1.0)) >> 1)
        row_end = min(row + size, height)
        col_end = min(col + size, width)
        for r in (row, row_end - 1):
            for c in range(col, col_end):
                ids[r, c] = node
                log_sizes[r, c] = log_size
        for r in range(row + 1, row_end - 1):
            for c in (col, col_end - 1):
                ids[r, c] = node
                log_sizes[r, c] = log_size
        for cell in marked:
            r = cell // width
            c = cell % width
            if row <= r < row_end and col <= c < col_end:
                ids[r, c] = node
                log_sizes[r, c] = log_size


def paint_leaves(raster: LeafRaster, leaves: np.ndarray, levels: int) -> None:
    """Paint new leaves (their rims and the marked cells inside them), in place."""
    leaves = np.asarray(leaves, dtype=np.int64)
    _paint(raster.ids, raster.log_sizes, raster.marked, leaves, level_offsets(levels), levels)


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
def _edges(ids, log_sizes, leaves, offsets, levels, height, width) -> np.ndarray:
    out = np.empty(4 * (height + width) + 4, dtype=np.int64)
    pairs = []
    for node in leaves:
        row, col, _ = block_of(node, offsets, levels)
        count = neighbours(row * width + col, log_sizes, height, width, out)
        for k in range(count):
            other = ids[out[k]]
            if node < other:
                pairs.append((node, other))
    result = np.empty((len(pairs), 2), dtype=np.int64)
    for k in range(len(pairs)):
        result[k, 0] = pairs[k][0]
        result[k, 1] = pairs[k][1]
    return result


def leaf_edges(raster: LeafRaster, leaves: np.ndarray, levels: int) -> np.ndarray:
    """Every edge of G(T) once, as an (n_edges, 2) array of node ids (smaller first).

    For inspection and tests; planning never materialises the edges.
    """
    height, width = raster.ids.shape
    leaves = np.asarray(leaves, dtype=np.int64)
    ids, log_sizes = raster.ids.ravel(), raster.log_sizes.ravel()
    return _edges(ids, log_sizes, leaves, level_offsets(levels), levels, height, width)
