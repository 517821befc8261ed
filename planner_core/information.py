"""Information tables Delta I_Y(n) and Delta I_X(n), the per-map cache.

Paper, Sec. ``sec:ITIB_Abstractions``, eq. ``eq:node-wiseDeltaL``: expanding an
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

import numpy as np
from scipy.special import entr, xlogy

from planner_core.grid import Grid, level_offsets

__all__ = ["InformationTables", "information_tables"]

_LN2 = np.log(2.0)


@dataclass(frozen=True, eq=False)
class InformationTables:
    """Delta I_Y and Delta I_X for every interior node, in bits.

    Attributes
    ----------
    delta_i_y, delta_i_x : ndarray of float64, shape (n_interior,)
        Indexed by node id (see :mod:`planner_core.grid`); read-only.
    levels : int
        l, the quadtree depth.
    """

    delta_i_y: np.ndarray
    delta_i_x: np.ndarray
    levels: int

    def at_depth(self, depth: int) -> tuple[np.ndarray, np.ndarray]:
        """Both tables at one depth as (2^k, 2^k) arrays (views)."""
        offsets = level_offsets(self.levels)
        part = slice(offsets[depth], offsets[depth + 1])
        shape = (1 << depth, 1 << depth)
        return self.delta_i_y[part].reshape(shape), self.delta_i_x[part].reshape(shape)


def _blocks(a: np.ndarray) -> np.ndarray:
    """View a (2n, 2n) level as (n, 2, n, 2): axes 1 and 3 run over children."""
    n = a.shape[0] // 2
    return a.reshape(n, 2, n, 2)


def _binary_entropy(q: np.ndarray) -> np.ndarray:
    return (entr(q) + entr(1.0 - q)) / _LN2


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
    With ``E(n) = p(n) h(p(y | n))`` (h the binary entropy), the definition
    reduces to ``Delta I_Y(n) = E(n) - sum_i E(c_i)``, and
    ``Delta I_X(n) = -sum_i p(c_i) log2 pi_i``. One pass per level, bottom-up.
    """
    levels = grid.levels
    offsets = level_offsets(levels)
    delta_y = np.zeros(offsets[levels])
    delta_x = np.zeros(offsets[levels])

    side = grid.side
    occ = np.zeros((side, side))
    occ[: grid.height, : grid.width] = grid.occupancy
    mass = grid.cell_mass()
    # Per-block min and max occupancy over real cells tell uniform blocks exactly.
    lo = np.full((side, side), np.inf)
    hi = np.full((side, side), -np.inf)
    lo[: grid.height, : grid.width] = grid.occupancy
    hi[: grid.height, : grid.width] = grid.occupancy
    occupied = mass * occ
    info = mass * _binary_entropy(occ)

    for depth in range(levels - 1, -1, -1):
        child_mass = _blocks(mass)
        child_info = _blocks(info)
        mass = child_mass.sum(axis=(1, 3))
        occupied = _blocks(occupied).sum(axis=(1, 3))
        lo = _blocks(lo).min(axis=(1, 3))
        hi = _blocks(hi).max(axis=(1, 3))
        has_mass = mass > 0.0
        q = np.divide(occupied, mass, out=np.zeros_like(mass), where=has_mass)
        np.clip(q, 0.0, 1.0, out=q)
        info = mass * _binary_entropy(q)

        relevant = info - child_info.sum(axis=(1, 3))
        relevant[(lo == hi) | ~has_mass] = 0.0
        np.maximum(relevant, 0.0, out=relevant)
        parent_mass = np.where(has_mass, mass, 1.0)[:, None, :, None]
        split = -xlogy(child_mass, child_mass / parent_mass).sum(axis=(1, 3)) / _LN2

        part = slice(offsets[depth], offsets[depth + 1])
        delta_y[part] = relevant.ravel()
        delta_x[part] = split.ravel()

    delta_y.setflags(write=False)
    delta_x.setflags(write=False)
    return InformationTables(delta_i_y=delta_y, delta_i_x=delta_x, levels=levels)
