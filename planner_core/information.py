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
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from planner_core.grid import Grid
from planner_core.numbering import Layout, level_offsets, node_id
from planner_core.parallel import KERNEL_LOCK

__all__ = ["InformationTables", "information_tables"]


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
    layout : Layout
        The forest's tiles (:mod:`planner_core.numbering`).
    """

    delta_i_y: np.ndarray
    delta_i_x: np.ndarray
    uniform: np.ndarray
    layout: Layout

    def at_depth(self, depth: int) -> tuple[np.ndarray, np.ndarray]:
        """Both tables at one depth as (TR 2^k, TC 2^k) arrays (views)."""
        offsets = level_offsets(self.layout)
        part = slice(offsets[depth], offsets[depth + 1])
        shape = (self.layout.tile_rows << depth, self.layout.tile_cols << depth)
        return self.delta_i_y[part].reshape(shape), self.delta_i_x[part].reshape(shape)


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


@numba.njit(cache=True, nogil=True, parallel=True)
def _from_cells(occupancy, prior, cell_mass, layout, delta_y, delta_x, same):
    """Depth l-1: each node's statistics from its four cells."""
    height, width = occupancy.shape
    depth = layout.levels - 1
    per_col = layout.tile_rows << depth
    per_row = layout.tile_cols << depth
    uniform = prior.shape[0] == 0
    cell_spread = _mass_entropy(cell_mass)
    stats = np.empty((6, per_col, per_row))
    for i in numba.prange(per_col):
        for j in range(per_row):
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
            node = node_id(depth, i, j, layout)
            _store(stats, i, j, delta_y, delta_x, same, node, mass, occupied, info, spread, lo, hi)
    return stats


@numba.njit(cache=True, nogil=True, parallel=True)
def _from_children(below, depth, layout, delta_y, delta_x, same):
    """Depth k < l-1: each node's statistics from its four children's."""
    per_col = layout.tile_rows << depth
    per_row = layout.tile_cols << depth
    stats = np.empty((6, per_col, per_row))
    for i in numba.prange(per_col):
        for j in range(per_row):
            mass = occupied = info = spread = 0.0
            lo = np.inf
            hi = -np.inf
            for di in range(2):
                for dj in range(2):
                    r, c = 2 * i + di, 2 * j + dj
                    mass += below[0, r, c]
                    occupied += below[1, r, c]
                    info += below[2, r, c]
                    spread += below[3, r, c]
                    lo = min(lo, below[4, r, c])
                    hi = max(hi, below[5, r, c])
            node = node_id(depth, i, j, layout)
            _store(stats, i, j, delta_y, delta_x, same, node, mass, occupied, info, spread, lo, hi)
    return stats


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
    n_interior = int(level_offsets(layout)[levels])
    delta_y = np.zeros(n_interior)
    delta_x = np.zeros(n_interior)
    uniform = np.zeros(n_interior, dtype=np.bool_)
    prior = np.empty((0, 0)) if grid.prior is None else grid.prior
    if levels:
        with KERNEL_LOCK:
            stats = _from_cells(
                grid.occupancy, prior, 1.0 / grid.real_cells, layout, delta_y, delta_x, uniform
            )
            for depth in range(levels - 2, -1, -1):
                stats = _from_children(stats, depth, layout, delta_y, delta_x, uniform)
    for table in (delta_y, delta_x, uniform):
        table.setflags(write=False)
    return InformationTables(delta_i_y=delta_y, delta_i_x=delta_x, uniform=uniform, layout=layout)
