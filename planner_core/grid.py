"""The world W as a probabilistic occupancy grid, covered by quadtree tiles.

Paper, Sec. PRELIMINARIES: the environment is contained in a square of side 2^l
(Def. ``def:nodeHyperCube``); a node at depth k has r-value r(n) = l - k and
covers a block of side 2^r(n). The occupancy grid gives p(y = 1 | x) per cell
and p(x) is a prior over cells (uniform in the paper's example).

A grid of height x width cells is covered by a ``TR x TC`` grid of square
tiles of side ``s = 2^l`` (:class:`planner_core.numbering.Layout`), each a
quadtree of depth l; together they are the paper's tree with the levels
above the tile roots always expanded. The tile side is chosen in
:func:`make_grid`. Padding (the last tile row and column past the map) is
outside the world: it has no prior mass, it is never a vertex of any graph
and block costs count only real cells. Real cells occupy rows ``[0, height)``
and columns ``[0, width)``, so a block holds a real cell exactly when its
top-left cell is real.

In d dimensions (:class:`VolumeGrid`, d = 3 for voxel maps) the same rules
make a ``T_1 x ... x T_d`` forest of ``2^d``-trees
(:class:`planner_core.numbering.Forest`); :func:`tile_forest` is the one
rule for the tile side, and :func:`tile_layout` its case d = 2.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from planner_core.arrays import patch_target
from planner_core.errors import InvalidInputError
from planner_core.numbering import Forest, Layout, forest_blocks, forest_children, level_offsets

__all__ = [
    "Grid",
    "VolumeGrid",
    "finest_leaves",
    "holds_cell",
    "leaves_below",
    "make_grid",
    "make_volume",
    "patched_grid",
    "real_area",
    "real_child_nodes",
    "real_node_mask",
    "real_volumes",
    "tile_forest",
    "tile_layout",
    "tile_roots",
]


@dataclass(frozen=True, eq=False)
class Grid:
    """A validated occupancy grid with its prior, and its tiles.

    Attributes
    ----------
    occupancy : ndarray of float64, shape (height, width)
        p(occupied | cell), read-only.
    prior : ndarray of float64, shape (height, width), or None
        p(x), normalised to sum 1, read-only; None means uniform over the real
        cells.
    layout : Layout
        Tile depth l and the ``tile_rows x tile_cols`` grid of tiles.
    """

    occupancy: np.ndarray
    prior: np.ndarray | None
    layout: Layout

    @property
    def height(self) -> int:
        return int(self.occupancy.shape[0])

    @property
    def width(self) -> int:
        return int(self.occupancy.shape[1])

    @property
    def levels(self) -> int:
        """l, the depth of each tile's quadtree."""
        return self.layout.levels

    @property
    def forest(self) -> Forest:
        """The tiles as a :class:`~planner_core.numbering.Forest` of dimension 2."""
        return self.layout.forest

    @property
    def shape(self) -> tuple[int, int]:
        return self.height, self.width

    @property
    def tile_side(self) -> int:
        """s = 2^l, the side of a tile."""
        return 1 << self.layout.levels

    @property
    def padded_width(self) -> int:
        """Columns of the forest, ``TC s``: cells per row in the numbering at depth l."""
        return self.layout.tile_cols << self.layout.levels

    @property
    def padded_height(self) -> int:
        """Rows of the forest, ``TR s``."""
        return self.layout.tile_rows << self.layout.levels

    @property
    def padded_shape(self) -> tuple[int, int]:
        return self.padded_height, self.padded_width

    @property
    def forest_cells(self) -> int:
        """Cells of the forest, padding included: ``TR TC 4^l``."""
        return self.padded_height * self.padded_width

    @property
    def real_cells(self) -> int:
        return self.height * self.width

    def contains(self, cell: tuple[int, int]) -> bool:
        """Whether ``(row, col)`` is a real cell of the map."""
        row, col = cell
        return 0 <= row < self.height and 0 <= col < self.width


@dataclass(frozen=True, eq=False)
class VolumeGrid:
    """A validated occupancy grid in d dimensions (voxels for d = 3), with its prior and tiles.

    Attributes
    ----------
    occupancy : ndarray of float64, shape (n_1, ..., n_d)
        p(occupied | cell), read-only.
    prior : ndarray of float64, same shape, or None
        p(x), normalised to sum 1, read-only; None means uniform over the real cells.
    forest : Forest
        Tile depth l and the tiles along each axis.
    """

    occupancy: np.ndarray
    prior: np.ndarray | None
    forest: Forest

    @property
    def shape(self) -> tuple[int, ...]:
        return tuple(int(n) for n in self.occupancy.shape)

    @property
    def levels(self) -> int:
        """l, the depth of each tile's tree."""
        return self.forest.levels

    @property
    def padded_shape(self) -> tuple[int, ...]:
        """The forest's cells along each axis, ``T_a 2^l``."""
        return self.forest.level_shape(self.forest.levels)

    @property
    def forest_cells(self) -> int:
        """Cells of the forest, padding included: ``T 2^(d l)``."""
        return int(np.prod(self.padded_shape))

    @property
    def real_cells(self) -> int:
        return int(self.occupancy.size)

    def positions(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where node ids sit in the tables over interior nodes (at their ids), and which
        are interior (:meth:`planner_core.sparse.SparseForest.positions` for a sparse map)."""
        n_interior = int(level_offsets(self.forest)[self.levels])
        ids = np.asarray(ids, dtype=np.int64)
        return np.minimum(ids, max(n_interior - 1, 0)), ids < n_interior

    def contains(self, cell: tuple[int, ...]) -> bool:
        """Whether a d-tuple is a real cell of the map."""
        return holds_cell(self.shape, cell)


def holds_cell(shape: tuple[int, ...], cell: tuple[int, ...]) -> bool:
    """Whether a tuple is a real cell of a map of this shape (any dimension)."""
    return len(cell) == len(shape) and all(0 <= i < n for i, n in zip(cell, shape, strict=True))


def _first_offender(bad: np.ndarray) -> tuple[int, ...]:
    return tuple(int(i) for i in np.unravel_index(int(np.argmax(bad)), bad.shape))


def _probabilities(values: np.ndarray, name: str, ndim: int = 2) -> np.ndarray:
    """``values`` as a new non-empty ``ndim``-D float64 array of probabilities, or an error
    naming ``name`` and the first offending cell."""
    values = np.array(values, dtype=np.float64)
    if values.ndim != ndim or min(values.shape, default=0) < 1:
        raise InvalidInputError(
            name, f"{name} must be a non-empty {ndim}-D array, got shape {values.shape}"
        )
    # min and max are NaN if any value is, so one pass each finds every bad value.
    if not (values.min() >= 0.0 and values.max() <= 1.0):
        cell = _first_offender(~((values >= 0.0) & (values <= 1.0)))
        raise InvalidInputError(
            name,
            f"{name} at {_cell_name(cell)} is {float(values[cell])!r}; "
            "probabilities must be finite and in [0, 1]",
            cell=cell,
        )
    return values


def _cell_name(cell: tuple[int, ...]) -> str:
    """``(row r, col c)`` for a 2-D cell, ``(x i, y j, z k)`` for a voxel, the index beyond."""
    axes = {2: ("row ", "col "), 3: ("x ", "y ", "z ")}.get(len(cell), ("",) * len(cell))
    return "(" + ", ".join(f"{axis}{i}" for axis, i in zip(axes, cell, strict=True)) + ")"


def _normalised_prior(prior: np.ndarray | None, shape: tuple[int, ...]) -> np.ndarray | None:
    """A prior checked against the grid's shape and normalised (read-only), or None."""
    if prior is None:
        return None
    weights = np.array(prior, dtype=np.float64)
    if weights.shape != shape:
        raise InvalidInputError("prior", f"prior has shape {weights.shape}, the grid has {shape}")
    bad = ~np.isfinite(weights) | (weights < 0.0)
    if bad.any():
        cell = _first_offender(bad)
        raise InvalidInputError(
            "prior",
            f"prior at {_cell_name(cell)} is {float(weights[cell])!r}; "
            "it must be finite and non-negative",
            cell=cell,
        )
    total = weights.sum()
    if total <= 0.0:
        raise InvalidInputError("prior", "prior has no mass: at least one cell must be positive")
    weights /= total
    weights.setflags(write=False)
    return weights


def patched_grid(
    grid: Grid, top: int, left: int, values: np.ndarray, in_place: bool = False
) -> tuple[Grid, tuple[int, int, int, int]]:
    """The grid with a rectangle of cells given new occupancies.

    Parameters
    ----------
    grid : Grid
    top, left : int
        The rectangle's first cell.
    values : array_like, shape (rows, cols)
        p(occupied | cell) in [0, 1] for the rectangle's cells.
    in_place : bool
        Write ``grid``'s occupancy (:func:`planner_core.arrays.patch_target`) rather than
        a copy; only once the values and the region are checked.

    Returns
    -------
    grid : Grid
        A new grid (same prior and tiles); ``grid`` is unchanged unless ``in_place``.
    region : tuple of int
        ``(top, left, bottom, right)``, half-open.

    Raises
    ------
    InvalidInputError
        ``field="values"`` for values that are not probabilities (with the first
        offending cell, counted in the rectangle), ``field="region"`` for a rectangle
        that does not lie inside the map.
    """
    patch = _probabilities(values, "values")
    rows, cols = patch.shape
    top, left = int(top), int(left)
    if not (top >= 0 and top + rows <= grid.height and left >= 0 and left + cols <= grid.width):
        raise InvalidInputError(
            "region",
            f"rows {top}..{top + rows - 1}, columns {left}..{left + cols - 1} are not all "
            f"inside the {grid.height} x {grid.width} map",
        )
    occupancy = patch_target(grid.occupancy, in_place)
    occupancy[top : top + rows, left : left + cols] = patch
    occupancy.setflags(write=False)
    return Grid(occupancy, grid.prior, grid.layout), (top, left, top + rows, left + cols)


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
    occ = _probabilities(occupancy, "occupancy")
    occ.setflags(write=False)
    weights = _normalised_prior(prior, occ.shape)
    return Grid(occupancy=occ, prior=weights, layout=tile_layout(*occ.shape))


def make_volume(occupancy: np.ndarray, prior: np.ndarray | None = None) -> VolumeGrid:
    """Validate an occupancy grid of any dimension d >= 2 and a prior (:func:`make_grid`'s
    rules), and fix the tiles (:func:`tile_forest`).

    Raises
    ------
    InvalidInputError
        As :func:`make_grid`, naming the first offending cell as ``(x, y, z)`` in 3-D.
    """
    values = np.asarray(occupancy)
    if values.ndim < 2:
        raise InvalidInputError(
            "occupancy", f"occupancy must have at least 2 dimensions, got shape {values.shape}"
        )
    occ = _probabilities(values, "occupancy", values.ndim)
    occ.setflags(write=False)
    weights = _normalised_prior(prior, occ.shape)
    return VolumeGrid(occupancy=occ, prior=weights, forest=tile_forest(occ.shape))


def tile_forest(shape: tuple[int, ...]) -> Forest:
    """The tiles covering a grid of any dimension: the side ``2^l`` is the largest power of two
    that fits the shortest side, and ``ceil(n_a / 2^l)`` tiles cover each axis."""
    levels = int(min(shape)).bit_length() - 1
    side = 1 << levels
    return Forest(levels, tuple(-(-int(n) // side) for n in shape))


def tile_layout(height: int, width: int) -> Layout:
    """The tiles covering a ``height x width`` grid.

    The tile side is ``s = 2^floor(log2(min(height, width)))``, the largest
    power of two that fits the shorter side, and ``ceil(height / s) x
    ceil(width / s)`` tiles cover the map. Each padded dimension is below
    twice the real one, so the forest has fewer than ``4 height width``
    cells, and memory and time follow the real cells: a 1 x N strip is N
    tiles of one cell. A square power-of-two map is one tile, the paper's
    single quadtree.
    """
    levels, (tile_rows, tile_cols) = tile_forest((height, width))
    return Layout(levels, tile_rows, tile_cols)


def real_area(blocks: np.ndarray, grid: Grid) -> np.ndarray:
    """Real cells in each ``(row, col, size)`` block (padding excluded)."""
    rows, cols, sizes = blocks[:, 0], blocks[:, 1], blocks[:, 2]
    return (np.minimum(rows + sizes, grid.height) - rows) * (
        np.minimum(cols + sizes, grid.width) - cols
    )


def real_child_nodes(ids: np.ndarray, grid: VolumeGrid) -> np.ndarray:
    """The children of interior nodes that hold a real cell, in d dimensions (flat);
    ``grid`` is anything with a ``forest`` and a ``shape``, a sparse map too."""
    children = forest_children(ids, grid.forest).ravel()
    corners, _ = forest_blocks(children, grid.forest)
    return children[(corners < np.array(grid.shape)).all(axis=1)]


def leaves_below(
    nodes: np.ndarray, opens: Callable[[np.ndarray], np.ndarray], grid: VolumeGrid
) -> np.ndarray:
    """The leaves of the tree below ``nodes`` in which a node is split exactly when
    ``opens`` (a mask over an array of ids) says so: a depth of real children at a time.
    ``grid`` is anything with a ``forest`` and a ``shape``."""
    leaves = [np.empty(0, dtype=np.int64)]
    frontier = np.asarray(nodes, dtype=np.int64)
    while frontier.size:
        split = opens(frontier)
        leaves.append(frontier[~split])
        frontier = real_child_nodes(frontier[split], grid)
    return np.concatenate(leaves)


def real_volumes(ids: np.ndarray, forest: Forest, shape: tuple[int, ...]) -> np.ndarray:
    """Real cells in each node's block, in d dimensions (padding excluded)."""
    corners, sizes = forest_blocks(ids, forest)
    ends = np.minimum(corners + sizes[..., None], np.array(shape))
    return np.prod(np.maximum(ends - corners, 0), axis=-1)


def tile_roots(grid: Grid | VolumeGrid) -> np.ndarray:
    """Node ids of the tile roots: the coarsest tree, T_beta for beta <= 1."""
    return np.arange(int(np.prod(grid.forest.tiles)), dtype=np.int64)


def finest_leaves(grid: Grid | VolumeGrid) -> np.ndarray:
    """Node ids of the real cells, row-major: the leaves of the finest tree (every node
    expanded), whose abstract paths are the cell paths of eq. 1."""
    # Every cell at once from np.indices: twice as fast on 2048^2 as unravelling each
    # index (numbering.forest_cell_nodes, for a path's cells).
    first = level_offsets(grid.forest)[grid.levels]
    return first + np.ravel_multi_index(
        np.indices(grid.shape).reshape(len(grid.shape), -1), grid.padded_shape
    )


def real_node_mask(grid: Grid, depth: int) -> np.ndarray:
    """Which nodes of a depth hold at least one real cell, shape (TR 2^k, TC 2^k)."""
    size = 1 << (grid.levels - depth)
    mask = np.zeros((grid.layout.tile_rows << depth, grid.layout.tile_cols << depth), dtype=bool)
    mask[: -(-grid.height // size), : -(-grid.width // size)] = True
    return mask
