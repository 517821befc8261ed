"""Where epsilon-feasible paths can go: epsilon-pure blocks and the free components.

Paper, Prop. 2 (``prop:epsFeasibleAbsPath``), Cor. 1 (``cor:epsFeasibleFRP``)
and Prop. 3 (``prop:vEpsAndObs``): a path costs less than M exactly when none
of its cells has p > epsilon, and a block is an epsilon-obstacle exactly when
it holds such a cell. So an epsilon-feasible path between two cells exists
exactly when both are epsilon-feasible and one 4-connected component of
feasible cells holds them both; otherwise the optimum of eq. 1
(``eq:FRPpathProblem``) costs at least M, on every tree (Theorem 1 bounds it
from above, Prop. 2 from below).

For one epsilon (one cost table) this module paints two rasters:

- the **epsilon-pure blocks**: each cell's largest block whose real cells are
  all feasible or all epsilon-obstacles. They are the leaves of the tree
  T_eps, the smallest tree on which every leaf is either free or an
  epsilon-obstacle (on a 0/1 map, the classic free-space quadtree, whose
  leaves follow the obstacles' boundary). A path of free T_eps leaves is an
  epsilon-feasible abstract path, and every feasible grid path crosses such
  leaves, so searching T_eps's free leaves finds a feasible path exactly
  when one exists (:mod:`planner_core.corridor`).
- the **free components**: a label per feasible cell, 0 for epsilon-obstacles,
  found by a search over the free T_eps leaves, so whether a problem has a
  feasible path is two lookups.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from planner_core.arrays import stored_array
from planner_core.graph import maximal_blocks, neighbour_buffers, neighbours
from planner_core.grid import Grid
from planner_core.numbering import aligned, level_offsets, real_end

__all__ = ["Feasibility", "epsilon_feasibility"]


@dataclass(frozen=True, eq=False)
class Feasibility:
    """The epsilon-pure blocks and free components of a map, for one epsilon.

    Attributes
    ----------
    pure_sides : ndarray of uint8, shape (height, width)
        log2 side of each cell's largest epsilon-pure block (the leaves of T_eps).
    components : ndarray of int32, shape (height, width)
        Each feasible cell's component, from 1; 0 for epsilon-obstacle cells.
    component_cells : ndarray of int64, shape (n_components + 1,)
        Cells per component (index 0: the epsilon-obstacle cells).
    """

    pure_sides: np.ndarray
    components: np.ndarray
    component_cells: np.ndarray

    @property
    def nbytes(self) -> int:
        return self.pure_sides.nbytes + self.components.nbytes + self.component_cells.nbytes

    def component(self, cell: tuple[int, int]) -> int:
        """The free component holding a cell; 0 when the cell is an epsilon-obstacle."""
        return int(self.components[cell])

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "pure_sides": self.pure_sides,
            "components": self.components,
            "component_cells": self.component_cells,
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], shape: tuple[int, int]) -> Feasibility:
        return cls(
            pure_sides=stored_array(arrays, "pure_sides", np.uint8, shape),
            components=stored_array(arrays, "components", np.int32, shape),
            component_cells=stored_array(arrays, "component_cells", np.int64, None),
        )


def _pure_nodes(grid: Grid, infeasible: np.ndarray) -> np.ndarray:
    """Per interior node: its real cells are all feasible, or all epsilon-obstacles."""
    layout = grid.layout
    offsets = level_offsets(layout)
    pure = np.empty(offsets[layout.levels], dtype=bool)
    for depth in range(layout.levels):
        size = 1 << (layout.levels - depth)
        starts_r = np.arange(layout.tile_rows << depth, dtype=np.int64) * size
        starts_c = np.arange(layout.tile_cols << depth, dtype=np.int64) * size
        rows = np.clip(np.minimum(starts_r + size, grid.height) - starts_r, 0, None)
        cols = np.clip(np.minimum(starts_c + size, grid.width) - starts_c, 0, None)
        area = np.outer(rows, cols).ravel()
        count = infeasible[offsets[depth] : offsets[depth + 1]]
        pure[offsets[depth] : offsets[depth + 1]] = (count == 0) | (count == area)
    return pure


@numba.njit(cache=True, nogil=True)
def _label_components(sides, free):
    """Label the free cells by component: a breadth-first search over the free pure blocks.

    Each block is visited once, from its top-left cell, and painted with its
    label, so the work is the cells painted plus the blocks' neighbours.
    """
    height, width = sides.shape
    labels = np.zeros((height, width), dtype=np.int32)
    counts = [0]
    queue = np.empty(height * width, dtype=np.int64)
    rows, cols = neighbour_buffers(height, width)
    label = 0
    for cell in range(height * width):
        row = cell // width
        col = cell - row * width
        if labels[row, col] or not free[row, col]:
            continue
        label += 1
        count = 0
        top, left = aligned(row, col, sides[row, col])
        queue[0] = top * width + left
        head, tail = 0, 1
        labels[top, left] = label
        while head < tail:
            block = queue[head]
            head += 1
            top = block // width
            left = block - top * width
            size = 1 << sides[top, left]
            bottom = real_end(top, size, height)
            right = real_end(left, size, width)
            for r in range(top, bottom):
                for c in range(left, right):
                    labels[r, c] = label
            count += (bottom - top) * (right - left)
            found = neighbours(top, left, sides, rows, cols)
            for k in range(found):
                other_row, other_col = rows[k], cols[k]
                if free[other_row, other_col] and not labels[other_row, other_col]:
                    labels[other_row, other_col] = label  # queued: not again
                    queue[tail] = other_row * width + other_col
                    tail += 1
        counts.append(count)
    cells = np.empty(len(counts), dtype=np.int64)
    for k in range(len(counts)):
        cells[k] = counts[k]
    cells[0] = height * width - cells[1:].sum()
    return labels, cells


def epsilon_feasibility(grid: Grid, infeasible: np.ndarray) -> Feasibility:
    """The epsilon-pure blocks and free components of a map.

    Parameters
    ----------
    grid : Grid
    infeasible : ndarray of int32, shape (n_nodes,)
        Epsilon-obstacle cells per node (:attr:`planner_core.costs.BlockCosts.infeasible`).

    Returns
    -------
    Feasibility
    """
    pure_sides, _ = maximal_blocks(grid, _pure_nodes(grid, infeasible))
    first = level_offsets(grid.layout)[grid.levels]
    cells = infeasible[first : first + grid.forest_cells].reshape(
        grid.padded_height, grid.padded_width
    )
    free = cells[: grid.height, : grid.width] == 0
    components, counts = _label_components(pure_sides, free)
    for table in (components, counts):
        table.setflags(write=False)
    return Feasibility(pure_sides=pure_sides, components=components, component_cells=counts)
