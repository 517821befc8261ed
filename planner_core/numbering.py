"""Node numbering of the quadtree forest: one place for every formula.

Paper, Def. ``def:nodeHyperCube``: a node at depth k of a quadtree of depth l
has r-value ``r(n) = l - k`` and covers a block of side ``2^r(n)``; its
children partition the block. The map is covered by a ``TR x TC`` grid of
such trees (tiles) of side ``s = 2^l``; the forest is the paper's tree with
the levels above the tile roots always expanded, so every result about one
tree holds for each tile, and for the forest.

Numbering
---------
Depth k holds a ``(TR 2^k) x (TC 2^k)`` row-major grid of nodes; node
``(k, i, j)`` is the block of side ``2^(l-k)`` whose top-left padded cell is
``(i 2^(l-k), j 2^(l-k))``, and its id is ``first(k) + i (TC 2^k) + j`` with
``first(k) = TR TC (4^k - 1) / 3``. The children of ``(k, i, j)`` are
``(k+1, 2i+di, 2j+dj)``. With ``TR = TC = 1`` this is the classic
level-by-level numbering of one quadtree. Interior nodes (k < l) are exactly
the ids below ``first(l)``, so tables over interior nodes and over all nodes
share one numbering, and coarse nodes have small ids.

Blocks sit at multiples of their side, so the block of side ``2^r`` holding a
cell starts at the cell's coordinates with their low ``r`` bits cleared
(:func:`aligned`), and its real part ends at the map's edge
(:func:`real_end`).

In d dimensions (octrees for d = 3, Def. ``def:nodeHyperCube``: hypercubes
with ``2^d`` children) the same numbering holds with a ``T_1 x ... x T_d``
grid of tiles (:class:`Forest`): depth k is a row-major
``(T_1 2^k) x ... x (T_d 2^k)`` grid of nodes, ``first(k) = T (2^(dk) - 1) /
(2^d - 1)`` with ``T`` the number of tiles, and the children of a node are
the ``2^d`` nodes at twice its index plus each corner of the unit cube, in
row-major order. A :class:`Layout` is the forest with d = 2
(:attr:`Layout.forest`), and its numbering is this one.

The compiled helpers (numba, inlined) and their numpy counterparts below are
the only code that knows these formulas.
"""

from __future__ import annotations

import functools
from typing import NamedTuple

import numba
import numpy as np

__all__ = [
    "Forest",
    "Layout",
    "aligned",
    "aligned_cells",
    "as_forest",
    "block_of",
    "cell_ancestors",
    "cell_node",
    "cell_nodes",
    "corner_offsets",
    "depth_of",
    "find_sorted",
    "first_child",
    "first_id",
    "forest_blocks",
    "forest_cell_nodes",
    "forest_children",
    "forest_first",
    "forest_offsets",
    "forest_parents",
    "level_offsets",
    "level_view",
    "listed_parents",
    "meeting_nodes",
    "meeting_ranges",
    "node_at",
    "node_blocks",
    "node_depths",
    "node_holding",
    "node_id",
    "nodes_at",
    "parent_index",
    "parent_of",
    "parents_of",
    "real_blocks",
    "real_children",
    "real_end",
    "row_major_strides",
    "unit_corners",
]


class Forest(NamedTuple):
    """A forest of ``2^d``-trees in any dimension d: tile depth l and the tiles along each axis."""

    levels: int
    tiles: tuple[int, ...]

    @property
    def ndim(self) -> int:
        """d, the dimension."""
        return len(self.tiles)

    def level_shape(self, depth: int) -> tuple[int, ...]:
        """The grid of nodes at a depth, ``(T_1 2^k, ..., T_d 2^k)``."""
        return tuple(n << depth for n in self.tiles)


class Layout(NamedTuple):
    """The forest's shape: tile depth l and the grid of ``tile_rows x tile_cols`` tiles."""

    levels: int
    tile_rows: int
    tile_cols: int

    @property
    def forest(self) -> Forest:
        """The same forest, as a :class:`Forest` of dimension 2."""
        return Forest(self.levels, (self.tile_rows, self.tile_cols))


@numba.njit(cache=True, inline="always")
def first_id(depth: int, layout: Layout) -> int:
    """``first(k) = TR TC (4^k - 1) / 3``: the first id at a depth."""
    return layout.tile_rows * layout.tile_cols * (((1 << (2 * depth)) - 1) // 3)


@numba.njit(cache=True, inline="always")
def node_id(depth: int, i: int, j: int, layout: Layout) -> int:
    """Id of node (k, i, j): ``first(k) + i (TC 2^k) + j``."""
    return first_id(depth, layout) + i * (layout.tile_cols << depth) + j


@numba.njit(cache=True, inline="always")
def depth_of(node: int, layout: Layout) -> int:
    """The depth of a node id."""
    # first(k) is TR TC times the one-tree offset (4^k - 1) / 3, so the depth
    # is that of node // (TR TC) in one tree: 4^k <= 3 q + 1 < 4^(k+1). log2
    # is exact at powers of two and the gap below them is far above its
    # rounding.
    q = node // (layout.tile_rows * layout.tile_cols)
    return int(np.log2(3.0 * q + 1.0)) >> 1


@numba.njit(cache=True, inline="always")
def block_of(node: int, layout: Layout) -> tuple[int, int, int]:
    """Top-left padded row, column and side of a node's block."""
    depth = depth_of(node, layout)
    local = node - first_id(depth, layout)
    per_row = layout.tile_cols << depth
    size = 1 << (layout.levels - depth)
    return (local // per_row) * size, (local % per_row) * size, size


@numba.njit(cache=True, inline="always")
def parent_of(node: int, layout: Layout) -> int:
    """Id of a node's parent (the node must be below depth 0)."""
    depth = depth_of(node, layout)
    local = node - first_id(depth, layout)
    per_row = layout.tile_cols << depth
    return node_id(depth - 1, (local // per_row) >> 1, (local % per_row) >> 1, layout)


@numba.njit(cache=True, inline="always")
def aligned(row: int, col: int, log_size: int) -> tuple[int, int]:
    """Top-left cell of the block of side ``2^log_size`` holding cell ``(row, col)``."""
    mask = ~((1 << log_size) - 1)
    return row & mask, col & mask


@numba.njit(cache=True, inline="always")
def real_end(first: int, size: int, limit: int) -> int:
    """One past the last real row (or column) of a block starting at ``first``: the map's edge
    clips it."""
    return min(first + size, limit)


@numba.njit(cache=True, inline="always")
def node_at(cell: int, log_size: int, width: int, layout: Layout) -> int:
    """Id of the block of side ``2^log_size`` holding ``cell`` (flat index, row-major)."""
    row = cell // width
    col = cell - row * width
    return node_id(layout.levels - log_size, row >> log_size, col >> log_size, layout)


@numba.njit(cache=True, inline="always")
def node_holding(row: int, col: int, log_size: int, layout: Layout) -> int:
    """Id of the block of side ``2^log_size`` holding cell ``(row, col)`` (no division)."""
    return node_id(layout.levels - log_size, row >> log_size, col >> log_size, layout)


@numba.njit(cache=True, inline="always")
def cell_node(row: int, col: int, layout: Layout) -> int:
    """Id of a cell, a node at depth l."""
    return node_id(layout.levels, row, col, layout)


@numba.njit(cache=True, inline="always")
def real_children(node: int, layout: Layout, height: int, width: int, out: np.ndarray) -> int:
    """Write the ids of an interior node's children that hold a real cell; return how many."""
    depth = depth_of(node, layout)
    per_row = layout.tile_cols << depth
    local = node - first_id(depth, layout)
    i = local // per_row
    j = local % per_row
    child_size = 1 << (layout.levels - depth - 1)
    count = 0
    for di in range(2):
        for dj in range(2):
            if (2 * i + di) * child_size < height and (2 * j + dj) * child_size < width:
                out[count] = node_id(depth + 1, 2 * i + di, 2 * j + dj, layout)
                count += 1
    return count


@numba.njit(cache=True)
def forest_first(depth: int, tiles: tuple[int, ...]) -> int:
    """``first(k) = T (2^(dk) - 1) / (2^d - 1)`` in d dimensions (:func:`first_id` for d = 2)."""
    ndim = len(tiles)
    count = 1
    for n in tiles:
        count *= n
    return count * (((1 << (ndim * depth)) - 1) // ((1 << ndim) - 1))


@numba.njit(cache=True)
def first_child(local: int, depth: int, tiles: tuple[int, ...]) -> int:
    """Index within depth k+1 of the first child of the node of index ``local`` at depth k:
    its position doubled along every axis."""
    rest = local
    first = 0
    stride = 1
    for axis in range(len(tiles) - 1, -1, -1):
        per_axis = tiles[axis] << depth
        first += 2 * (rest % per_axis) * stride
        rest //= per_axis
        stride *= 2 * per_axis
    return first


@numba.njit(cache=True)
def parent_index(local: int, depth: int, tiles: tuple[int, ...]) -> int:
    """Index within depth k-1 of the parent of the node of index ``local`` at depth k."""
    rest = local
    parent = 0
    stride = 1
    for axis in range(len(tiles) - 1, -1, -1):
        per_axis = tiles[axis] << depth
        parent += ((rest % per_axis) >> 1) * stride
        rest //= per_axis
        stride *= per_axis >> 1
    return parent


def corner_offsets(depth: int, forest: Forest) -> np.ndarray:
    """For each corner of the unit cube (row-major), the offset of that child from a node's
    :func:`first_child`, at depth k+1."""
    return unit_corners(forest.ndim) @ row_major_strides(forest.level_shape(depth + 1))


def row_major_strides(shape: tuple[int, ...]) -> np.ndarray:
    """How far apart, in flat row-major indices, neighbours along each axis are (int64)."""
    return np.cumprod((1,) + tuple(shape)[:0:-1], dtype=np.int64)[::-1].copy()


def unit_corners(ndim: int) -> np.ndarray:
    """The corners of the unit cube in row-major order, shape ``(2^d, d)``: the children's
    positions within their parent."""
    return np.array(list(np.ndindex(*(2,) * ndim)), dtype=np.int64).reshape(-1, ndim)


def nodes_at(cells: np.ndarray, log_sizes: np.ndarray, width: int, layout: Layout) -> np.ndarray:
    """Ids of the blocks of side ``2^log_sizes`` holding cells given as flat indices (numpy
    counterpart of :func:`node_at`)."""
    rows, cols = np.divmod(np.asarray(cells, dtype=np.int64), width)
    log_sizes = np.asarray(log_sizes, dtype=np.int64)
    depths = layout.levels - log_sizes
    firsts = level_offsets(layout)[depths]
    return firsts + (rows >> log_sizes) * (layout.tile_cols << depths) + (cols >> log_sizes)


def cell_nodes(cells: np.ndarray, width: int, layout: Layout) -> np.ndarray:
    """Node ids of cells given as flat indices over a map ``width`` wide (numpy counterpart of
    :func:`cell_node`)."""
    rows, cols = np.divmod(np.asarray(cells, dtype=np.int64), width)
    padded_width = layout.tile_cols << layout.levels
    return first_id(layout.levels, layout) + rows * padded_width + cols


def level_offsets(layout: Layout | Forest) -> np.ndarray:
    """``first(k)`` for every depth 0..l+1 (read-only, one array per layout).

    ``offsets[l]`` is the number of interior nodes and ``offsets[l + 1]`` the
    number of all nodes.
    """
    return forest_offsets(as_forest(layout))


def as_forest(layout: Layout | Forest) -> Forest:
    """A layout as the :class:`Forest` it is (d = 2), a forest as itself."""
    return layout.forest if isinstance(layout, Layout) else layout


@functools.lru_cache(maxsize=64)
def forest_offsets(forest: Forest) -> np.ndarray:
    """``first(k) = T (2^(dk) - 1) / (2^d - 1)`` for every depth 0..l+1 (read-only)."""
    firsts = [forest_first(k, forest.tiles) for k in range(forest.levels + 2)]
    offsets = np.array(firsts, dtype=np.int64)
    offsets.setflags(write=False)
    return offsets


def level_view(table: np.ndarray, depth: int, layout: Layout | Forest) -> np.ndarray:
    """A table over node ids (last axis), at one depth, as a ``(..., T_1 2^k, ..., T_d 2^k)``
    view."""
    forest = as_forest(layout)
    offsets = forest_offsets(forest)
    shape = forest.level_shape(depth)
    return table[..., offsets[depth] : offsets[depth + 1]].reshape(table.shape[:-1] + shape)


def _level_positions(ids: np.ndarray, forest: Forest) -> tuple[np.ndarray, np.ndarray]:
    """The depth of each node id and its position in that depth's grid of nodes, shape
    ``ids.shape + (d,)``."""
    depth = node_depths(ids, forest)
    local = ids - forest_offsets(forest)[depth]
    index = np.empty(ids.shape + (forest.ndim,), dtype=np.int64)
    for axis in range(forest.ndim - 1, -1, -1):
        local, index[..., axis] = np.divmod(local, np.left_shift(forest.tiles[axis], depth))
    return depth, index


def _level_ids(index: np.ndarray, depth: np.ndarray, forest: Forest) -> np.ndarray:
    """The ids of the nodes at positions ``index`` (last axis: d) of depths ``depth``."""
    local = np.zeros(index.shape[:-1], dtype=np.int64)
    for axis in range(forest.ndim):
        local = local * np.left_shift(forest.tiles[axis], depth) + index[..., axis]
    return forest_offsets(forest)[depth] + local


def forest_blocks(ids: np.ndarray, forest: Forest) -> tuple[np.ndarray, np.ndarray]:
    """Blocks of nodes in d dimensions: corners, shape ``ids.shape + (d,)``, and sides, shape
    ``ids.shape`` (int64; padded cells)."""
    depth, index = _level_positions(np.asarray(ids, dtype=np.int64), forest)
    sizes = np.left_shift(1, forest.levels - depth)
    return index * sizes[..., None], sizes


def forest_children(ids: np.ndarray, forest: Forest) -> np.ndarray:
    """The ``2^d`` children of interior nodes, shape ``(n, 2^d)``, row-major over the unit
    cube's corners (padding children included)."""
    depth, index = _level_positions(np.asarray(ids, dtype=np.int64).ravel(), forest)
    children = 2 * index[:, None, :] + unit_corners(forest.ndim)[None, :, :]
    return _level_ids(children, depth[:, None] + 1, forest)


def forest_cell_nodes(cells: np.ndarray, shape: tuple[int, ...], forest: Forest) -> np.ndarray:
    """Node ids of cells given as flat row-major indices over a map of ``shape``, in d
    dimensions (:func:`cell_nodes` in 2-D)."""
    at = np.unravel_index(np.asarray(cells, dtype=np.int64), shape)
    padded = forest.level_shape(forest.levels)
    return forest_offsets(forest)[forest.levels] + np.ravel_multi_index(at, padded)


def nodes_holding(cells: np.ndarray, depth: int, forest: Forest) -> np.ndarray:
    """The ids of the depth-``depth`` nodes holding cells (rows of an ``(m, d)`` array)."""
    index = np.asarray(cells, dtype=np.int64) >> (forest.levels - depth)
    return _level_ids(index, np.int64(depth), forest)


def cell_ancestors(cell: tuple[int, ...], forest: Forest) -> np.ndarray:
    """The ids of the nodes holding a cell, one per depth from 0 (its tile root) to l."""
    depths = np.arange(forest.levels + 1)
    index = np.asarray(cell, dtype=np.int64)[None, :] >> (forest.levels - depths)[:, None]
    return _level_ids(index, depths, forest)


def find_sorted(sorted_ids: np.ndarray, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Where ids sit in an ascending array of ids (a position within it), and which of them
    are there."""
    ids = np.asarray(ids, dtype=np.int64)
    if not sorted_ids.size:
        return np.zeros(ids.shape, dtype=np.int64), np.zeros(ids.shape, dtype=bool)
    at = np.minimum(np.searchsorted(sorted_ids, ids), sorted_ids.size - 1)
    return at, sorted_ids[at] == ids


def listed_parents(nodes: np.ndarray, forest: Forest) -> np.ndarray:
    """For ascending node ids that list every listed node's parent, each one's parent's
    position in the list (-1 for tile roots)."""
    parent = np.full(nodes.size, -1, dtype=np.int64)
    below = nodes >= forest_offsets(forest)[1]
    parent[below] = np.searchsorted(nodes, forest_parents(nodes[below], forest))
    return parent


def forest_parents(ids: np.ndarray, forest: Forest) -> np.ndarray:
    """Parents of nodes below depth 0, in d dimensions."""
    depth, index = _level_positions(np.asarray(ids, dtype=np.int64), forest)
    return _level_ids(index >> 1, depth - 1, forest)


def node_depths(ids: np.ndarray, layout: Layout | Forest) -> np.ndarray:
    """Depth of each node id (numpy counterpart of :func:`depth_of`)."""
    return np.searchsorted(level_offsets(layout), ids, side="right") - 1


def node_blocks(ids: np.ndarray, layout: Layout) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Blocks of nodes (numpy counterpart of :func:`block_of`; :func:`forest_blocks` with d = 2).

    Parameters
    ----------
    ids : ndarray of int
        Node ids.
    layout : Layout

    Returns
    -------
    row, col, size : ndarray of int64
        Top-left padded cell and side of each block.
    """
    corners, sizes = forest_blocks(ids, layout.forest)
    return corners[..., 0], corners[..., 1], sizes


def aligned_cells(
    rows: np.ndarray, cols: np.ndarray, log_sizes: np.ndarray
) -> tuple[np.ndarray, np.ndarray]:
    """Top-left cells of the blocks of side ``2^log_sizes`` holding cells (numpy counterpart of
    :func:`aligned`)."""
    mask = ~((1 << np.asarray(log_sizes, dtype=np.int64)) - 1)
    return np.asarray(rows, dtype=np.int64) & mask, np.asarray(cols, dtype=np.int64) & mask


def real_blocks(
    rows: np.ndarray, cols: np.ndarray, sizes: np.ndarray, height: int, width: int
) -> np.ndarray:
    """Real parts of blocks (numpy counterpart of :func:`real_end`), shape ``(*rows.shape, 4)``.

    The last axis is ``(top, left, bottom, right)``, half-open: the block of
    side ``size`` at ``(row, col)`` clipped to the map.
    """
    rows, cols, sizes = (np.asarray(a, dtype=np.int64) for a in (rows, cols, sizes))
    return np.stack(
        [rows, cols, np.minimum(rows + sizes, height), np.minimum(cols + sizes, width)], axis=-1
    )


def meeting_ranges(
    region: tuple[int, int, int, int], depth: int, levels: int
) -> tuple[np.ndarray, np.ndarray]:
    """The nodes of a depth whose blocks meet a region of cells ``(top, left, bottom, right)``
    (half-open), as ``[first, end)`` ranges of node rows and columns (int64 arrays)."""
    shift = levels - depth
    top, left, bottom, right = region
    rows = np.array([top >> shift, ((bottom - 1) >> shift) + 1], dtype=np.int64)
    cols = np.array([left >> shift, ((right - 1) >> shift) + 1], dtype=np.int64)
    return rows, cols


def meeting_nodes(region: tuple[int, int, int, int], depth: int, layout: Layout) -> np.ndarray:
    """Ids of the nodes of a depth whose blocks meet a region (:func:`meeting_ranges`)."""
    rows, cols = meeting_ranges(region, depth, layout.levels)
    local = np.arange(*rows)[:, None] * (layout.tile_cols << depth) + np.arange(*cols)
    return first_id(depth, layout) + local.ravel()


def parents_of(ids: np.ndarray, layout: Layout) -> np.ndarray:
    """Parents of nodes below depth 0 (numpy counterpart of :func:`parent_of`)."""
    return forest_parents(ids, layout.forest)
