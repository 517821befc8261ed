"""The leaf graph G(T) of a tree: its vertices and nodal neighbours.

Paper, Sec. PRELIMINARIES: the vertices of G(T) are the leaves of T, and two
vertices are joined when their nodes are nodal neighbours, i.e. their blocks
share a side of positive length (touching corners do not count). Here a
vertex is a leaf holding at least one real cell, and blocks are compared by
their real parts, so padding never joins or separates anything.

The graph is never stored: a raster holds, for every real cell, the id of the
leaf containing it, and a leaf's neighbours are read off the cells just
outside its four sides. Walking a side jumps a whole neighbour at a time, so
listing a leaf's neighbours costs O(its degree). Expanding a leaf repaints
only its own block, which is how the anytime loop reuses the graph between
trees.
"""

from __future__ import annotations

import numba
import numpy as np

from planner_core.grid import level_offsets

__all__ = ["leaf_edges", "new_raster", "paint_leaves"]


def new_raster(height: int, width: int) -> np.ndarray:
    """An unpainted leaf raster: one int32 leaf id per real cell."""
    return np.full((height, width), -1, dtype=np.int32)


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


@numba.njit(cache=True)
def _paint(raster: np.ndarray, leaves: np.ndarray, offsets: np.ndarray, levels: int) -> None:
    height, width = raster.shape
    for node in leaves:
        row, col, size = block_of(node, offsets, levels)
        for r in range(row, min(row + size, height)):
            for c in range(col, min(col + size, width)):
                raster[r, c] = node


def paint_leaves(raster: np.ndarray, leaves: np.ndarray, levels: int) -> None:
    """Write each leaf's id over the real cells of its block, in place."""
    _paint(raster, np.asarray(leaves, dtype=np.int64), level_offsets(levels), levels)


@numba.njit(cache=True, inline="always")
def neighbours(
    node: int, raster: np.ndarray, offsets: np.ndarray, levels: int, out: np.ndarray
) -> int:
    """Write the nodal neighbours of a leaf into ``out``; return how many."""
    height, width = raster.shape
    row, col, size = block_of(node, offsets, levels)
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
            other = raster[fixed, along] if side < 2 else raster[along, fixed]
            out[count] = other
            count += 1
            other_row, other_col, other_size = block_of(other, offsets, levels)
            along = (other_col if side < 2 else other_row) + other_size
    return count


@numba.njit(cache=True)
def _edges(raster: np.ndarray, offsets: np.ndarray, levels: int) -> np.ndarray:
    height, width = raster.shape
    out = np.empty(4 * (height + width) + 4, dtype=np.int64)
    pairs = []
    for r in range(height):
        for c in range(width):
            node = raster[r, c]
            row, col, _ = block_of(node, offsets, levels)
            if row != r or col != c:
                continue
            count = neighbours(node, raster, offsets, levels, out)
            for k in range(count):
                if node < out[k]:
                    pairs.append((node, out[k]))
    result = np.empty((len(pairs), 2), dtype=np.int64)
    for k in range(len(pairs)):
        result[k, 0] = pairs[k][0]
        result[k, 1] = pairs[k][1]
    return result


def leaf_edges(raster: np.ndarray, levels: int) -> np.ndarray:
    """Every edge of G(T) once, as an (n_edges, 2) array of node ids (smaller first).

    For inspection and tests; planning never materialises the edges.
    """
    return _edges(raster, level_offsets(levels), levels)
