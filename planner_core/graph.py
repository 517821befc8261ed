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

In d dimensions (a :class:`~planner_core.grid.VolumeGrid`) nodal neighbours
share a face of positive (d-1)-volume, and :func:`face_graph` lists them all
at once, as a sparse matrix in CSR form: two leaves are neighbours exactly
when two face-adjacent cells lie one in each (6-connected voxels on T_W).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from planner_core.arrays import patch_target, read_only
from planner_core.grid import Grid, VolumeGrid, tile_roots
from planner_core.numbering import (
    Layout,
    aligned,
    block_of,
    cell_ancestors,
    depth_of,
    find_sorted,
    first_id,
    forest_first,
    meeting_nodes,
    node_holding,
    parents_of,
    real_children,
    real_end,
)

__all__ = [
    "MAX_MOVES",
    "LeafRaster",
    "UniformBlocks",
    "block_distance",
    "face_graph",
    "free_components",
    "holding_leaf",
    "leaf_edges",
    "maximal_blocks",
    "meeting_flags",
    "neighbours",
    "paint_leaves",
    "patched_maximal_blocks",
    "uniform_block",
    "uniform_blocks",
    "uniform_moves",
]

MAX_MOVES = 12
"""The most moves :func:`uniform_moves` writes for one cell."""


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
        top, left = aligned(cell[0], cell[1], int(self.log_sizes[cell]))
        return top * self.log_sizes.shape[1] + left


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
        row_end = real_end(row, size, height)
        col_end = real_end(col, size, width)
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
    _paint(raster.log_sizes, raster.marked, read_only(np.asarray(leaves, dtype=np.int64)), layout)


@numba.njit(cache=True, inline="always")
def neighbour_buffers(height: int, width: int) -> tuple[np.ndarray, np.ndarray]:
    """The rows and columns :func:`neighbours` writes, room for a leaf's most neighbours."""
    rows = np.empty(4 * (height + width) + 4, dtype=np.int64)
    return rows, np.empty_like(rows)


@numba.njit(cache=True, inline="always")
def neighbours(
    row: int, col: int, log_sizes: np.ndarray, rows: np.ndarray, cols: np.ndarray
) -> int:
    """Write the top-left cells of a leaf's nodal neighbours into ``rows`` and ``cols``.

    ``(row, col)`` is the leaf's top-left cell and ``log_sizes`` the raster of
    log2 sides, shape (height, width). Returns how many neighbours were
    written (at most ``4 (height + width)``). No division: searches call
    this once per vertex.
    """
    height, width = log_sizes.shape
    size = 1 << log_sizes[row, col]
    row_end = real_end(row, size, height)
    col_end = real_end(col, size, width)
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
                other_log = log_sizes[fixed, along]
                top, left = aligned(fixed, along, other_log)
                along = left + (1 << other_log)
            else:
                other_log = log_sizes[along, fixed]
                top, left = aligned(along, fixed, other_log)
                along = top + (1 << other_log)
            rows[count] = top
            cols[count] = left
            count += 1
    return count


@numba.njit(cache=True, inline="always")
def block_distance(
    row: int, col: int, size: int, height: int, width: int, target_row: int, target_col: int
) -> int:
    """L1 distance in cells from a block's real part to the target cell."""
    last_row = real_end(row, size, height) - 1
    last_col = real_end(col, size, width) - 1
    return max(0, row - target_row, target_row - last_row) + max(
        0, col - target_col, target_col - last_col
    )


@numba.njit(cache=True)
def _edges(log_sizes, leaves, layout) -> np.ndarray:
    height, width = log_sizes.shape
    rows, cols = neighbour_buffers(height, width)
    pairs = []
    for node in leaves:
        row, col, _ = block_of(node, layout)
        count = neighbours(row, col, log_sizes, rows, cols)
        for k in range(count):
            other = node_holding(rows[k], cols[k], log_sizes[rows[k], cols[k]], layout)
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
    return _edges(raster.log_sizes, np.asarray(leaves, dtype=np.int64), layout)


@numba.njit(cache=True, nogil=True)
def _paint_sides(whole, roots, layout, height, width, sides, paint):
    """Depth-first from each root: paint each maximal ``whole`` block below it with its log2
    side (the other cells 0), when ``paint``.

    Returns the cells inside the blocks' rims, so the rim cells are the rest. A root must
    have no ``whole`` ancestor.
    """
    levels = layout.levels
    inside = 0
    stack = np.empty(4 * levels + 4, dtype=np.int64)
    lone_children_from = first_id(levels - 1, layout)
    for root in roots:
        if paint:
            row, col, block = block_of(root, layout)
            sides[row : real_end(row, block, height), col : real_end(col, block, width)] = 0
        stack[0] = root
        size = 1
        while size > 0:
            size -= 1
            node = stack[size]
            if not whole[node]:
                # Children that are cells are lone cells already (side 0).
                if node < lone_children_from:
                    size += real_children(node, layout, height, width, stack[size:])
                continue
            row, col, block = block_of(node, layout)
            rows = real_end(row, block, height) - row
            cols = real_end(col, block, width) - col
            inside += max(rows - 2, 0) * max(cols - 2, 0)
            if paint:
                sides[row : row + rows, col : col + cols] = levels - depth_of(node, layout)
    return inside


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

    def rim_mask(self) -> np.ndarray:
        """Which cells lie on the rim of their block, shape (height, width)."""
        return _rim_mask(self.sides)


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
    sides, rim_cells = maximal_blocks(grid, uniform)
    return UniformBlocks(sides=sides, rim_cells=rim_cells)


def maximal_blocks(grid: Grid, whole: np.ndarray) -> tuple[np.ndarray, int]:
    """Paint every cell with the largest block holding it whose node is ``whole``.

    Parameters
    ----------
    grid : Grid
    whole : ndarray of bool, shape (n_interior,)
        Per interior node, whether it is one block (cells always are). The
        flag must hold for every child of a flagged node (a uniform block's
        children are uniform), so the largest block is unique.

    Returns
    -------
    sides : ndarray of uint8, shape (height, width)
        log2 side of each cell's block; read-only.
    rim_cells : int
        Cells on the rim of their block.
    """
    sides = np.zeros((grid.height, grid.width), dtype=np.uint8)
    rim_cells = grid.real_cells
    if grid.levels:
        layout = grid.layout
        rim_cells -= _paint_sides(
            read_only(whole), tile_roots(grid), layout, *sides.shape, sides, True
        )
    sides.setflags(write=False)
    return sides, int(rim_cells)


def meeting_flags(
    whole: np.ndarray, region: tuple[int, int, int, int], layout: Layout
) -> list[np.ndarray]:
    """The flags of the nodes meeting ``region``, per depth (copies): what
    :func:`patched_maximal_blocks` compares the patched flags with."""
    return [whole[meeting_nodes(region, depth, layout)] for depth in range(layout.levels)]


def patched_maximal_blocks(
    grid: Grid,
    sides: np.ndarray,
    rim_cells: int,
    whole: np.ndarray,
    flags_before: list[np.ndarray],
    region: tuple[int, int, int, int],
    in_place: bool = False,
) -> tuple[np.ndarray, int]:
    """:func:`maximal_blocks` after the flags changed only for nodes meeting ``region``.

    A cell's block is its highest ``whole`` ancestor, so only the cells below a node whose
    flag changed (from ``flags_before``, :func:`meeting_flags`) can change; they are
    painted again from the highest such nodes (whose parents kept their flags, so have
    none set above them), and the rim cells counted again there, before from ``sides``
    and after from the painting. Equal to :func:`maximal_blocks` on ``whole``; the work
    is the blocks repainted. ``in_place`` paints ``sides`` itself
    (:func:`planner_core.arrays.patch_target`).
    """
    layout = grid.layout
    changed = [
        nodes[before != whole[nodes]]
        for depth, before in enumerate(flags_before)
        for nodes in [meeting_nodes(region, depth, layout)]
    ]
    flipped = np.zeros(whole.shape, dtype=bool)
    roots = []
    for depth, nodes in enumerate(changed):
        flipped[nodes] = True
        if depth:
            nodes = nodes[~flipped[parents_of(nodes, layout)]]
        roots.append(nodes)
    roots = np.concatenate(roots + [np.empty(0, dtype=np.int64)])
    if roots.size == 0:
        return sides, rim_cells
    new_sides = patch_target(sides, in_place)
    shape = sides.shape
    before = _inside_cells(new_sides, roots, layout)
    after = _paint_sides(read_only(whole), roots, layout, *shape, new_sides, True)
    new_sides.setflags(write=False)
    return new_sides, int(rim_cells + before - after)


@numba.njit(cache=True, nogil=True)
def _inside_cells(sides, roots, layout):
    """The cells of the roots' blocks that lie inside their painted block (not on its rim)."""
    height, width = sides.shape
    inside = 0
    for root in roots:
        row, col, block = block_of(root, layout)
        for r in range(row, real_end(row, block, height)):
            for c in range(col, real_end(col, block, width)):
                top, left, bottom, right = uniform_block(r, c, sides)
                if top < r < bottom and left < c < right:
                    inside += 1
    return inside


@numba.njit(cache=True, inline="always")
def uniform_block(row: int, col: int, sides: np.ndarray) -> tuple[int, int, int, int]:
    """The real part of the uniform block holding a cell: top, left, bottom, right (inclusive)."""
    log_size = sides[row, col]
    top, left = aligned(row, col, log_size)
    size = 1 << log_size
    height, width = sides.shape
    return top, left, real_end(top, size, height) - 1, real_end(left, size, width) - 1


@numba.njit(cache=True, nogil=True)
def _rim_mask(sides):
    # A kernel, where whole-map index arrays took 0.5 s and 200 MB at 2048^2.
    height, width = sides.shape
    rim = np.empty((height, width), dtype=np.bool_)
    for row in range(height):
        for col in range(width):
            top, left, bottom, right = uniform_block(row, col, sides)
            rim[row, col] = row in (top, bottom) or col in (left, right)
    return rim


@numba.njit(cache=True, inline="always")
def move_buffers() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rows, columns and steps :func:`uniform_moves` writes, room for :data:`MAX_MOVES`."""
    return (
        np.empty(MAX_MOVES, dtype=np.int64),
        np.empty(MAX_MOVES, dtype=np.int64),
        np.empty(MAX_MOVES, dtype=np.int64),
    )


@numba.njit(cache=True, inline="always")
def uniform_moves(row, col, ends, sides, rows, cols, steps) -> int:
    """The moves out of cell ``(row, col)`` on T_W through uniform blocks.

    In a uniform block (every cell the same cost) a cheapest path between two
    of its cells walks their L1 distance, and one between rim cells can follow
    the rim and straight lines across, so only the rim cells and the two ends
    (start and goal) are vertices: grid steps along the rim and out of the
    block, straight lines to the opposite side, between an end inside a block
    and the four rim cells in line with it, and between the ends when they
    share a block (along one column, then one row). Every move goes both
    ways, so searches from either end walk the same graph.

    ``ends`` holds the ends as ``(row, col)`` rows. The moves are written to
    ``rows``, ``cols`` (the cell entered) and ``steps`` (the cells walked),
    at most :data:`MAX_MOVES`; their number is returned. No division: the
    searches call this once per vertex.
    """
    height, width = sides.shape
    top, left, bottom, right = uniform_block(row, col, sides)
    on_rim = row in (top, bottom) or col in (left, right)
    count = 0
    for direction in range(4):
        r, c = row, col
        if direction == 0:
            r -= 1
        elif direction == 1:
            r += 1
        elif direction == 2:
            c -= 1
        else:
            c += 1
        if r < 0 or r >= height or c < 0 or c >= width:
            continue
        inside = top <= r <= bottom and left <= c <= right
        if inside and not (r in (top, bottom) or c in (left, right)):
            continue  # block interior: crossed by the straight moves
        rows[count] = r
        cols[count] = c
        steps[count] = 1
        count += 1
    if on_rim:
        if bottom - top > 1 and row in (top, bottom):
            rows[count] = bottom if row == top else top
            cols[count] = col
            steps[count] = bottom - top
            count += 1
        if right - left > 1 and col in (left, right):
            rows[count] = row
            cols[count] = right if col == left else left
            steps[count] = right - left
            count += 1
    else:  # an end inside its block: straight to each side
        for r, c in ((top, col), (bottom, col), (row, left), (row, right)):
            rows[count] = r
            cols[count] = c
            steps[count] = abs(r - row) + abs(c - col)
            count += 1
    for k in range(ends.shape[0]):
        end_row, end_col = ends[k, 0], ends[k, 1]
        if end_row == row and end_col == col:
            continue
        if not (top <= end_row <= bottom and left <= end_col <= right):
            continue
        end_inside = not (end_row in (top, bottom) or end_col in (left, right))
        if (end_inside and (end_row == row or end_col == col)) or not on_rim:
            rows[count] = end_row
            cols[count] = end_col
            steps[count] = abs(end_row - row) + abs(end_col - col)
            count += 1
    return count


@numba.njit(cache=True, nogil=True)
def _face_graph(leaves, levels, tiles, shape):
    """CSR rows of G(T) in d dimensions from the sorted leaf ids alone.

    Beside each face of a leaf lies a block of its size (unless the map ends there); the
    leaf holding that block is it or an ancestor of it, found by binary search among the
    leaves. When neither is a leaf, the far side is finer, and its leaves list this one.
    Each pair is so found once, from its smaller leaf (or, between equal leaves, the one
    of smaller index), and written both ways.
    """
    ndim = len(tiles)
    n = leaves.shape[0]
    firsts = np.empty(levels + 2, dtype=np.int64)
    for k in range(levels + 2):
        firsts[k] = forest_first(k, tiles)
    tails = np.empty(2 * ndim * n + 16, dtype=np.int64)
    heads = np.empty(2 * ndim * n + 16, dtype=np.int64)
    count = 0
    index = np.empty(ndim, dtype=np.int64)
    for i in range(n):
        node = leaves[i]
        depth = 0
        while node >= firsts[depth + 1]:
            depth += 1
        rest = node - firsts[depth]
        for axis in range(ndim - 1, -1, -1):
            per_axis = tiles[axis] << depth
            index[axis] = rest % per_axis
            rest //= per_axis
        size = 1 << (levels - depth)
        for axis in range(ndim):
            for step in (-1, 1):
                along = index[axis] + step
                if along < 0 or along * size >= shape[axis]:
                    continue
                for up in range(depth + 1):
                    local = 0
                    for a in range(ndim):
                        position = along if a == axis else index[a]
                        local = local * (tiles[a] << (depth - up)) + (position >> up)
                    candidate = firsts[depth - up] + local
                    at = np.searchsorted(leaves, candidate)
                    if at < n and leaves[at] == candidate:
                        if up > 0 or at > i:
                            if count + 2 > tails.shape[0]:
                                tails = np.concatenate((tails, np.empty_like(tails)))
                                heads = np.concatenate((heads, np.empty_like(heads)))
                            tails[count], heads[count] = i, at
                            tails[count + 1], heads[count + 1] = at, i
                            count += 2
                        break
    indptr = np.zeros(n + 1, dtype=np.int64)
    for e in range(count):  # a counting sort by tail: the CSR rows
        indptr[tails[e] + 1] += 1
    for v in range(n):
        indptr[v + 1] += indptr[v]
    fill = indptr[:-1].copy()
    indices = np.empty(count, dtype=np.int64)
    for e in range(count):
        indices[fill[tails[e]]] = heads[e]
        fill[tails[e]] += 1
    return indptr, indices


def face_graph(leaves: np.ndarray, grid: VolumeGrid) -> tuple[np.ndarray, np.ndarray]:
    """The leaf graph G(T) of a tree in d dimensions, in CSR form.

    Parameters
    ----------
    leaves : ndarray of int64
        Node ids of the tree's real leaves, ascending.
    grid : VolumeGrid

    Returns
    -------
    indptr, indices : ndarray of int64
        The neighbours of ``leaves[i]`` are ``leaves[indices[indptr[i]:indptr[i + 1]]]``.

    Notes
    -----
    The work is O(n d l log n) for n leaves and tiles of depth l, whatever the number of
    cells: the graph is read off the numbering, not a raster.
    """
    forest = grid.forest
    return _face_graph(
        read_only(np.asarray(leaves, dtype=np.int64)), forest.levels, forest.tiles, grid.shape
    )


def holding_leaf(leaves: np.ndarray, cell: tuple[int, ...], grid: VolumeGrid) -> int:
    """The index in ``leaves`` (ascending node ids of a tree's leaves) of the leaf holding a
    real cell: of the cell's ancestors, the one among the leaves."""
    at, found = find_sorted(leaves, cell_ancestors(cell, grid.forest))
    return int(at[np.flatnonzero(found)[0]])


@numba.njit(cache=True, nogil=True)
def _components(indptr, indices, free):
    labels = np.zeros(free.shape[0], dtype=np.int64)
    stack = np.empty(free.shape[0], dtype=np.int64)
    count = 0
    for seed in range(free.shape[0]):
        if not free[seed] or labels[seed]:
            continue
        count += 1
        labels[seed] = count
        top = 1
        stack[0] = seed
        while top:
            top -= 1
            v = stack[top]
            for at in range(indptr[v], indptr[v + 1]):
                w = indices[at]
                if free[w] and not labels[w]:
                    labels[w] = count
                    stack[top] = w
                    top += 1
    return labels


def free_components(indptr: np.ndarray, indices: np.ndarray, free: np.ndarray) -> np.ndarray:
    """The connected components of a CSR graph's free vertices (:func:`face_graph`): a label
    per vertex, 1, 2, ... for the free ones and 0 for the rest."""
    return _components(indptr, indices, np.ascontiguousarray(free, dtype=np.bool_))
