"""Information tables Delta I_Y(n) and Delta I_X(n), the per-map cache.

Paper, Sec. ``sec:ITIB_Abstractions``, eq. 11 (``eq:node-wiseDeltaL``): expanding an
interior node n into its children c_i changes the information bottleneck
Lagrangian by ``Delta I_Y(n) - Delta I_X(n) / beta``, where, with weights
``pi_i = p(c_i) / p(n)`` and ``p(y | c)`` the p(x)-weighted mean occupancy of a
child,

- ``Delta I_Y(n) = p(n) JS_pi(p(y | c_1), ..., p(y | c_4))``, the Jensen-Shannon
  divergence of the children's occupancy distributions (relevant information);
- ``Delta I_X(n) = p(n) H(pi)``, the entropy of the child split.

Children with no prior mass (padding) carry no weight. Both tables are in bits,
are computed once per grid, level by level, and depend on neither beta nor the
cost parameters. A block whose real cells all have the same occupancy gets
``Delta I_Y = 0`` exactly, as the mathematics says, so Q-tree search never
expands uniform space (Prop. ``thm:convQtreeSearch``).

In d dimensions (:class:`planner_core.grid.VolumeGrid`, octrees for d = 3) a
node has ``2^d`` children and the same sums give the same tables
(:func:`volume_information_tables`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from planner_core.arrays import patch_target
from planner_core.grid import Grid, VolumeGrid
from planner_core.numbering import (
    Forest,
    Layout,
    forest_offsets,
    level_offsets,
    level_view,
    meeting_ranges,
    node_id,
)
from planner_core.parallel import KERNEL_LOCK

__all__ = [
    "InformationTables",
    "binary_entropies",
    "information_tables",
    "kept_depth",
    "kept_nodes",
    "mass_entropies",
    "node_sums",
    "patched_tables",
    "volume_information_tables",
]


@dataclass(frozen=True, eq=False)
class InformationTables:
    """Delta I_Y and Delta I_X for every interior node, in bits.

    Attributes
    ----------
    delta_i_y, delta_i_x : ndarray of float64, shape (n_interior,)
        Indexed by node id (see :mod:`planner_core.grid`); read-only.
    uniform : ndarray of bool, shape (n_interior,)
        Whether all the node's real cells have the same occupancy (a by-product
        of the pass: such nodes get ``Delta I_Y = 0``); read-only.
    kept : ndarray of float64, shape (6, first(kept_depth + 1))
        Per node down to :func:`kept_depth`, the sums its tables are made of (p(n),
        sum p(x) p(y|x), E(n), F(n) and the least and largest occupancy), for
        :func:`patched_tables`; read-only. Empty (shape (6, 0)) for a
        :class:`~planner_core.grid.VolumeGrid`, which is not patched.
    layout : Layout or Forest
        The forest's tiles (:mod:`planner_core.numbering`); a Forest in d dimensions.
    """

    delta_i_y: np.ndarray
    delta_i_x: np.ndarray
    uniform: np.ndarray
    kept: np.ndarray
    layout: Layout | Forest

    def at_depth(self, depth: int) -> tuple[np.ndarray, np.ndarray]:
        """Both tables at one depth as (T_1 2^k, ..., T_d 2^k) arrays (views)."""
        return level_view(self.delta_i_y, depth, self.layout), level_view(
            self.delta_i_x, depth, self.layout
        )


@numba.njit(cache=True, inline="always")
def _binary_entropy(q: float) -> float:
    if q <= 0.0 or q >= 1.0:
        return 0.0
    return -(q * np.log2(q) + (1.0 - q) * np.log2(1.0 - q))


@numba.njit(cache=True, inline="always")
def _mass_entropy(m: float) -> float:
    return -m * np.log2(m) if m > 0.0 else 0.0


@numba.njit(cache=True, inline="always")
def _store(stats, i, j, delta_y, delta_x, same, node, mass, occupied, info, spread, lo, hi):
    """Finish a node from its children's sums; keep its own statistics."""
    q = min(max(occupied / mass, 0.0), 1.0) if mass > 0.0 else 0.0
    own_info = mass * _binary_entropy(q)
    own_spread = _mass_entropy(mass)
    relevant = own_info - info
    if lo == hi or relevant < 0.0:
        relevant = 0.0  # uniform blocks carry no relevant information
    split = max(spread - own_spread, 0.0)
    # JS_pi <= H(pi), with equality for a split into cells of occupancy 0 and 1;
    # clipping keeps rounding from putting a beta_n below 1.
    delta_y[node] = min(relevant, split)
    delta_x[node] = split
    same[node] = lo == hi
    stats[0, i, j] = mass
    stats[1, i, j] = occupied
    stats[2, i, j] = own_info
    stats[3, i, j] = own_spread
    stats[4, i, j] = lo
    stats[5, i, j] = hi


@numba.njit(cache=True, inline="always")
def _cell_node(
    i, j, occupancy, prior, cell_mass, cell_spread, layout, rows, cols,
    delta_y, delta_x, same, stats,
):  # fmt: skip
    """Node (i, j) of depth l-1 from its four cells."""
    height, width = occupancy.shape
    uniform = prior.shape[0] == 0
    mass = occupied = info = spread = 0.0
    lo = np.inf
    hi = -np.inf
    for r in range(2 * i, min(2 * i + 2, height)):
        for c in range(2 * j, min(2 * j + 2, width)):
            p = occupancy[r, c]
            w = cell_mass if uniform else prior[r, c]
            mass += w
            occupied += w * p
            info += w * _binary_entropy(p)
            spread += cell_spread if uniform else _mass_entropy(w)
            lo = min(lo, p)
            hi = max(hi, p)
    node = node_id(layout.levels - 1, i, j, layout)
    si, sj = i - rows[0], j - cols[0]
    _store(stats, si, sj, delta_y, delta_x, same, node, mass, occupied, info, spread, lo, hi)


@numba.njit(cache=True, inline="always")
def _child_node(
    i, j, below, below_origin, depth, layout, rows, cols, delta_y, delta_x, same, stats
):
    """Node (i, j) of depth k < l-1 from its four children's statistics,
    ``below[:, r - below_origin[0], c - below_origin[1]]`` for child (r, c)."""
    r0, c0 = below_origin
    mass = occupied = info = spread = 0.0
    lo = np.inf
    hi = -np.inf
    for di in range(2):
        for dj in range(2):
            r, c = 2 * i + di - r0, 2 * j + dj - c0
            mass += below[0, r, c]
            occupied += below[1, r, c]
            info += below[2, r, c]
            spread += below[3, r, c]
            lo = min(lo, below[4, r, c])
            hi = max(hi, below[5, r, c])
    node = node_id(depth, i, j, layout)
    si, sj = i - rows[0], j - cols[0]
    _store(stats, si, sj, delta_y, delta_x, same, node, mass, occupied, info, spread, lo, hi)


# Each depth's nodes ``rows x cols`` (ranges), written to the tables, their statistics
# returned; in parallel over rows, or serially where the launch of numba's threads
# (~0.3 ms) would cost more than the nodes (:data:`PARALLEL_NODES`). The arrays go to the
# node functions one by one: numba's parallel loops lost the writes made through a tuple.


@numba.njit(cache=True, nogil=True, parallel=True)
def _from_cells(occupancy, prior, cell_mass, layout, rows, cols, delta_y, delta_x, same):
    stats = np.empty((6, rows[1] - rows[0], cols[1] - cols[0]))
    spread = _mass_entropy(cell_mass)
    for i in numba.prange(rows[0], rows[1]):
        for j in range(cols[0], cols[1]):
            _cell_node(
                i, j, occupancy, prior, cell_mass, spread, layout, rows, cols,
                delta_y, delta_x, same, stats,
            )  # fmt: skip
    return stats


@numba.njit(cache=True, nogil=True)
def _from_cells_serial(occupancy, prior, cell_mass, layout, rows, cols, delta_y, delta_x, same):
    stats = np.empty((6, rows[1] - rows[0], cols[1] - cols[0]))
    spread = _mass_entropy(cell_mass)
    for i in range(rows[0], rows[1]):
        for j in range(cols[0], cols[1]):
            _cell_node(
                i, j, occupancy, prior, cell_mass, spread, layout, rows, cols,
                delta_y, delta_x, same, stats,
            )  # fmt: skip
    return stats


@numba.njit(cache=True, nogil=True, parallel=True)
def _from_children(below, below_origin, depth, layout, rows, cols, delta_y, delta_x, same):
    stats = np.empty((6, rows[1] - rows[0], cols[1] - cols[0]))
    for i in numba.prange(rows[0], rows[1]):
        for j in range(cols[0], cols[1]):
            _child_node(
                i, j, below, below_origin, depth, layout, rows, cols,
                delta_y, delta_x, same, stats,
            )  # fmt: skip
    return stats


@numba.njit(cache=True, nogil=True)
def _from_children_serial(below, below_origin, depth, layout, rows, cols, delta_y, delta_x, same):
    stats = np.empty((6, rows[1] - rows[0], cols[1] - cols[0]))
    for i in range(rows[0], rows[1]):
        for j in range(cols[0], cols[1]):
            _child_node(
                i, j, below, below_origin, depth, layout, rows, cols,
                delta_y, delta_x, same, stats,
            )  # fmt: skip
    return stats


PARALLEL_NODES = 1 << 14
"""Nodes of a depth above which :func:`_fill` computes them in parallel."""


def kept_depth(levels: int) -> int:
    """The finest depth whose nodes' statistics a map keeps: blocks of 8 x 8 cells and larger
    (about one byte per cell), so a patch recomputes at most an 8-aligned box from its cells."""
    return max(levels - 1 - KEPT_BELOW, 0)


def kept_nodes(layout: Layout) -> int:
    """How many nodes' statistics a map keeps: those of depths 0 to :func:`kept_depth`."""
    return int(level_offsets(layout)[kept_depth(layout.levels) + 1]) if layout.levels else 0


KEPT_BELOW = 2
"""Depths below :func:`kept_depth` whose statistics a patch recomputes from the cells."""


def _fill(
    grid: Grid,
    region: tuple[int, int, int, int],
    delta_y: np.ndarray,
    delta_x: np.ndarray,
    uniform: np.ndarray,
    kept: np.ndarray,
) -> None:
    """Recompute every node whose block meets ``region``, writing the tables in place.

    The depths from l-1 to :func:`kept_depth` are computed from the cells, over the whole
    blocks of the kept depth's nodes that meet the region; the coarser ones from the kept
    statistics of their children (``kept``, updated in place). A node's sums are the same
    floating-point operations in the same order either way, so the tables are equal to the
    last bit to a pass over the whole map.
    """
    layout = grid.layout
    levels = layout.levels
    coarse = kept_depth(levels)
    kept_rows, kept_cols = meeting_ranges(region, coarse, levels)
    prior = np.empty((0, 0)) if grid.prior is None else grid.prior
    below = None
    origin = np.zeros(2, dtype=np.int64)
    with KERNEL_LOCK:
        for depth in range(levels - 1, -1, -1):
            if depth >= coarse:
                scale = depth - coarse
                rows, cols = kept_rows << scale, kept_cols << scale
            else:
                rows, cols = meeting_ranges(region, depth, levels)
            parallel = (rows[1] - rows[0]) * (cols[1] - cols[0]) > PARALLEL_NODES
            if depth == levels - 1:
                stats = (_from_cells if parallel else _from_cells_serial)(
                    grid.occupancy, prior, 1.0 / grid.real_cells, layout, rows, cols,
                    delta_y, delta_x, uniform,
                )  # fmt: skip
            else:
                if depth + 1 <= coarse:
                    # The children's kept statistics, copied: contiguous like ``stats``, so
                    # the kernels compile for one layout.
                    children = level_view(kept, depth + 1, layout)
                    below = np.ascontiguousarray(
                        children[:, 2 * rows[0] : 2 * rows[1], 2 * cols[0] : 2 * cols[1]]
                    )
                    origin = 2 * np.array([rows[0], cols[0]], dtype=np.int64)
                stats = (_from_children if parallel else _from_children_serial)(
                    below, origin, depth, layout, rows, cols, delta_y, delta_x, uniform
                )
            if depth <= coarse:
                level_view(kept, depth, layout)[:, rows[0] : rows[1], cols[0] : cols[1]] = stats
            below, origin = stats, np.array([rows[0], cols[0]], dtype=np.int64)


def information_tables(grid: Grid) -> InformationTables:
    """Compute Delta I_Y(n) and Delta I_X(n) for every interior node.

    Parameters
    ----------
    grid : Grid
        The occupancy grid and its prior p(x).

    Returns
    -------
    InformationTables

    Notes
    -----
    With ``E(n) = p(n) h(p(y | n))`` (h the binary entropy) and
    ``F(n) = -p(n) log2 p(n)``, the definitions reduce to
    ``Delta I_Y(n) = E(n) - sum_i E(c_i)`` and
    ``Delta I_X(n) = sum_i F(c_i) - F(n)``: one pass over the nodes, bottom-up,
    each reading its four children (compiled with numba, the nodes of a depth
    in parallel).
    """
    layout = grid.layout
    levels = layout.levels
    offsets = level_offsets(layout)
    n_interior = int(offsets[levels])
    delta_y = np.zeros(n_interior)
    delta_x = np.zeros(n_interior)
    uniform = np.zeros(n_interior, dtype=np.bool_)
    kept = np.zeros((6, kept_nodes(layout)))
    kept[4], kept[5] = np.inf, -np.inf  # what the pass leaves in blocks of padding alone
    if levels:
        _fill(grid, (0, 0, grid.height, grid.width), delta_y, delta_x, uniform, kept)
    return _tables(delta_y, delta_x, uniform, kept, layout)


def patched_tables(
    tables: InformationTables,
    grid: Grid,
    region: tuple[int, int, int, int],
    in_place: bool = False,
) -> InformationTables:
    """The tables of ``grid``, which differs from the tables' grid only inside ``region``.

    Parameters
    ----------
    tables : InformationTables
        The tables before the change.
    grid : Grid
        The changed grid (same shape and prior).
    region : tuple of int
        ``(top, left, bottom, right)``, the cells that changed (end exclusive).
    in_place : bool
        Write the tables' own arrays (:func:`planner_core.arrays.patch_target`).

    Returns
    -------
    InformationTables
        Equal, to the last bit, to ``information_tables(grid)``; only the nodes whose
        blocks meet the region (about ``k^2 / 3 + 2 k l`` for a k x k region, plus an
        8-aligned box from its cells) are computed.
    """
    delta_y, delta_x, uniform, kept = (
        patch_target(a, in_place)
        for a in (tables.delta_i_y, tables.delta_i_x, tables.uniform, tables.kept)
    )
    if grid.levels:
        _fill(grid, region, delta_y, delta_x, uniform, kept)
    return _tables(delta_y, delta_x, uniform, kept, tables.layout)


def volume_information_tables(grid: VolumeGrid) -> InformationTables:
    """Delta I_Y(n) and Delta I_X(n) for every interior node of a grid in d dimensions.

    The sums of :func:`information_tables` (``E`` and ``F`` of the Notes there), each depth
    from its ``2^d`` children's, in numpy: the children of a depth's nodes are the
    ``2 x ... x 2`` blocks of the depth below.

    Parameters
    ----------
    grid : VolumeGrid

    Returns
    -------
    InformationTables
        Indexed by the forest's node ids (:class:`planner_core.numbering.Forest`).
    """
    forest = grid.forest
    levels = forest.levels
    offsets = forest_offsets(forest)
    delta_y = np.zeros(int(offsets[levels]))
    delta_x = np.zeros(int(offsets[levels]))
    uniform = np.zeros(int(offsets[levels]), dtype=np.bool_)
    real = tuple(slice(0, n) for n in grid.shape)
    mass = np.zeros(grid.padded_shape)
    mass[real] = 1.0 / grid.real_cells if grid.prior is None else grid.prior
    occupancy = np.zeros(grid.padded_shape)
    occupancy[real] = grid.occupancy
    lo = np.full(grid.padded_shape, np.inf)
    hi = np.full(grid.padded_shape, -np.inf)
    lo[real] = hi[real] = grid.occupancy
    occupied = mass * occupancy
    info = mass * binary_entropies(occupancy)
    spread = mass_entropies(mass)
    ndim = forest.ndim
    child_axes = tuple(range(1, 2 * ndim, 2))
    for depth in range(levels - 1, -1, -1):
        blocks = tuple(x for n in forest.level_shape(depth) for x in (n, 2))
        mass_c, occupied_c, info_c, spread_c = (
            a.reshape(blocks).sum(axis=child_axes) for a in (mass, occupied, info, spread)
        )
        lo, hi = lo.reshape(blocks).min(axis=child_axes), hi.reshape(blocks).max(axis=child_axes)
        own_info, own_spread, relevant, split = node_sums(
            mass_c, occupied_c, info_c, spread_c, lo, hi
        )
        nodes = slice(offsets[depth], offsets[depth + 1])
        delta_y[nodes] = relevant.ravel()
        delta_x[nodes] = split.ravel()
        uniform[nodes] = (lo == hi).ravel()
        mass, occupied, info, spread = mass_c, occupied_c, own_info, own_spread
    return _tables(delta_y, delta_x, uniform, np.zeros((6, 0)), forest)


def node_sums(
    mass: np.ndarray,
    occupied: np.ndarray,
    child_info: np.ndarray,
    child_spread: np.ndarray,
    lo: np.ndarray,
    hi: np.ndarray,
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Nodes finished from their children's sums (numpy counterpart of :func:`_store`).

    Parameters
    ----------
    mass, occupied : ndarray
        ``p(n)`` and ``sum p(x) p(y|x)`` over each node's cells.
    child_info, child_spread : ndarray
        The sums of the children's ``E(c)`` and ``F(c)``.
    lo, hi : ndarray
        The least and largest occupancy of each node's real cells.

    Returns
    -------
    own_info, own_spread : ndarray
        The nodes' own ``E(n)`` and ``F(n)``.
    delta_i_y, delta_i_x : ndarray
        Eq. 11's tables: 0 relevant information for a uniform node, and never more than
        the split's entropy (``JS_pi <= H(pi)``).
    """
    q = np.clip(np.divide(occupied, mass, out=np.zeros_like(mass), where=mass > 0.0), 0.0, 1.0)
    own_info = mass * binary_entropies(q)
    own_spread = mass_entropies(mass)
    relevant = np.where((lo == hi) | (own_info - child_info < 0.0), 0.0, own_info - child_info)
    split = np.maximum(child_spread - own_spread, 0.0)
    return own_info, own_spread, np.minimum(relevant, split), split


def binary_entropies(q: np.ndarray) -> np.ndarray:
    """h(q) in bits, elementwise, 0 at 0 and 1 (numpy counterpart of :func:`_binary_entropy`)."""
    inside = (q > 0.0) & (q < 1.0)
    safe = np.where(inside, q, 0.5)
    return np.where(inside, -(safe * np.log2(safe) + (1.0 - safe) * np.log2(1.0 - safe)), 0.0)


def mass_entropies(m: np.ndarray) -> np.ndarray:
    """-m log2 m, elementwise, 0 at 0 (numpy counterpart of :func:`_mass_entropy`)."""
    return np.where(m > 0.0, -m * np.log2(np.where(m > 0.0, m, 1.0)), 0.0)


def _tables(delta_y, delta_x, uniform, kept, layout) -> InformationTables:
    for table in (delta_y, delta_x, uniform, kept):
        table.setflags(write=False)
    return InformationTables(
        delta_i_y=delta_y, delta_i_x=delta_x, uniform=uniform, kept=kept, layout=layout
    )
