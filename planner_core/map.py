"""A map prepared for planning: the grid with its beta-independent tables.

Everything here is computed once per grid and shared by every plan on it: the
information tables (:mod:`planner_core.information`), the expansion
thresholds of Q-tree search (:mod:`planner_core.qtree`) and the uniform
blocks the finest-resolution search crosses in straight lines
(:func:`planner_core.graph.uniform_blocks`). Block costs depend on
(epsilon, lambda) and are computed on demand; callers that plan repeatedly
with the same parameters keep them (the service caches them per map).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from planner_core.costs import BlockCosts, CostParameters, block_costs
from planner_core.errors import InvalidInputError
from planner_core.graph import UniformBlocks, uniform_blocks
from planner_core.grid import Grid, finest_leaves, make_grid
from planner_core.information import InformationTables, information_tables
from planner_core.numbering import node_blocks
from planner_core.qtree import ExpansionThresholds, expansion_thresholds

__all__ = ["PlanningMap", "prepare_map"]


@dataclass(frozen=True, eq=False)
class PlanningMap:
    """A grid with its information tables, expansion thresholds and uniform blocks."""

    grid: Grid
    tables: InformationTables
    thresholds: ExpansionThresholds
    uniform: UniformBlocks

    def block_costs(self, params: CostParameters) -> BlockCosts:
        """Block costs and epsilon-obstacle flags for one (epsilon, lambda)."""
        return block_costs(self.grid, params)

    def blocks(self, node_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Top-left cell ``(row, col)`` and side of each node's block, as int64 arrays."""
        return node_blocks(node_ids, self.grid.layout)

    def leaves(self, beta: float | None) -> np.ndarray:
        """Node ids of the real leaves of T_beta; T_W for ``beta=None``."""
        if beta is None:
            return finest_leaves(self.grid)
        if not beta > 0.0:
            raise InvalidInputError("beta", f"beta must be > 0, got {beta!r}")
        return self.thresholds.leaves(beta, self.grid)

    @property
    def height(self) -> int:
        return self.grid.height

    @property
    def width(self) -> int:
        return self.grid.width

    @property
    def real_cells(self) -> int:
        return self.grid.real_cells

    @property
    def levels(self) -> int:
        """l, the depth of each tile's quadtree."""
        return self.grid.levels

    @property
    def tile_side(self) -> int:
        """s = 2^l, the side of a tile."""
        return self.grid.tile_side

    @property
    def tile_rows(self) -> int:
        return self.grid.layout.tile_rows

    @property
    def tile_cols(self) -> int:
        return self.grid.layout.tile_cols

    @property
    def nbytes(self) -> int:
        """Memory held by the grid and its tables."""
        arrays = [
            self.grid.occupancy,
            self.grid.prior,
            self.tables.delta_i_y,
            self.tables.delta_i_x,
            self.tables.uniform,
            self.uniform.sides,
            self.thresholds.beta_star,
            self.thresholds.sorted_finite,
        ]
        return sum(a.nbytes for a in arrays if a is not None)


def prepare_map(occupancy: np.ndarray, prior: np.ndarray | None = None) -> PlanningMap:
    """Validate a grid and compute its beta-independent tables.

    Parameters
    ----------
    occupancy : array_like, shape (height, width)
        p(occupied | cell) in [0, 1].
    prior : array_like, optional
        p(x); uniform over the cells by default.

    Returns
    -------
    PlanningMap
    """
    grid = make_grid(occupancy, prior)
    tables = information_tables(grid)
    return PlanningMap(
        grid=grid,
        tables=tables,
        thresholds=expansion_thresholds(tables),
        uniform=uniform_blocks(grid, tables.uniform),
    )
