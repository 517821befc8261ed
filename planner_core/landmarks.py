"""Lower bounds for the T_W search: distances from a few landmark cells (ALT).

The finest-resolution path problem (eq. 1, ``eq:FRPpathProblem``) is solved
by A* (:func:`planner_core.search.finest_path`), exact whatever admissible
heuristic it uses. The L1 distance times the cheapest cell cost is nearly
blind where costs vary 500-fold (0.001 to 0.501 at the paper's lambda), so
the search floods most cells within the optimal cost. Landmarks give a far
tighter bound (Goldberg and Harrelson's ALT): with ``d(L, x)`` the cost from
a landmark L to x (cells after L, x included), the triangle inequality gives,
for the cost ``d(x, g)`` from x to the goal g,

- ``d(x, g) >= d(L, g) - d(L, x)``, and
- ``d(x, g) >= d(x, L) - d(g, L) = d(L, x) - d(L, g) - c(x) + c(g)``

(costs are on the cells entered, so reversing a path trades its first cell's
cost for its last's). The distances are computed once per map and cost
parameters, by Dijkstra from each landmark over the same graph the T_W search
walks (the rim cells of the uniform blocks), and stored as int32 in units of
``2^shift`` quanta, rounded down; the search allows for the rounding.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from planner_core.arrays import stored_array
from planner_core.numbering import cell_node, level_offsets
from planner_core.parallel import KERNEL_LOCK
from planner_core.search import _heap_pop, _heap_push, _moves

if TYPE_CHECKING:
    from planner_core.costs import BlockCosts
    from planner_core.graph import UniformBlocks

__all__ = ["LANDMARKS", "UNREACHED", "Landmarks", "landmark_distances"]

LANDMARKS = 4
"""Landmarks per map and cost parameters: the feasible rim cells nearest the four corners."""

UNREACHED = -1
"""The stored distance of a cell that is no vertex of the T_W search or not reached."""


@dataclass(frozen=True, eq=False)
class Landmarks:
    """Distances on T_W from a few landmark cells, in units of ``2^shift`` quanta.

    Attributes
    ----------
    cells : ndarray of int64, shape (k,)
        The landmarks' flat cell indices (row-major over the map).
    distances : ndarray of int32, shape (k, height, width)
        ``floor(d(L, x) / 2^shift)`` for every vertex x of the T_W search (rim
        cells of the uniform blocks), :data:`UNREACHED` elsewhere.
    shift : int
    """

    cells: np.ndarray
    distances: np.ndarray
    shift: int

    @property
    def nbytes(self) -> int:
        return self.cells.nbytes + self.distances.nbytes

    def to_arrays(self) -> dict[str, np.ndarray]:
        return {
            "landmark_cells": self.cells,
            "landmark_distances": self.distances,
            "landmark_shift": np.array(self.shift),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], shape: tuple[int, int]) -> Landmarks:
        cells = stored_array(arrays, "landmark_cells", np.int64, None)
        distances = stored_array(arrays, "landmark_distances", np.int32, (cells.size, *shape))
        return cls(cells=cells, distances=distances, shift=int(arrays["landmark_shift"]))


@numba.njit(cache=True, nogil=True)
def _flood(sides, layout, infeasible, units, source):
    """Dijkstra over the T_W search's graph from a cell: d(source, x) in quanta, -1 unreached."""
    height, width = sides.shape
    dist = np.full(height * width, -1, dtype=np.int64)
    cells = np.empty(12, dtype=np.int64)
    steps = np.empty(12, dtype=np.int64)
    ends = np.array([source], dtype=np.int64)
    heap = np.empty((1024, 3), dtype=np.int64)
    dist[source] = 0
    heap, size = _heap_push(heap, 0, 0, 0, source)
    while size > 0:
        g, _, here, size = _heap_pop(heap, size)
        if g > dist[here]:
            continue  # stale entry
        count = _moves(here, ends, sides, width, cells, steps)
        for n in range(count):
            there = cells[n]
            other = cell_node(there // width, there % width, layout)
            if infeasible[other]:
                continue
            cand = g + steps[n] * units[other]
            if dist[there] < 0 or cand < dist[there]:
                dist[there] = cand
                heap, size = _heap_push(heap, size, cand, 0, there)
    return dist


@numba.njit(cache=True, nogil=True, parallel=True)
def _floods(sides, layout, infeasible, units, sources, shift):
    height, width = sides.shape
    out = np.empty((sources.shape[0], height, width), dtype=np.int32)
    for k in numba.prange(sources.shape[0]):
        dist = _flood(sides, layout, infeasible, units, sources[k])
        flat = out[k].ravel()
        for cell in range(height * width):
            flat[cell] = dist[cell] >> shift if dist[cell] >= 0 else -1
    return out


def landmark_distances(costs: BlockCosts, uniform: UniformBlocks) -> Landmarks:
    """Distances from :data:`LANDMARKS` landmarks over the T_W search's graph.

    Parameters
    ----------
    costs : BlockCosts
        The cost table (one parameter set).
    uniform : UniformBlocks
        The map's uniform blocks, whose rim cells are the search's vertices.

    Returns
    -------
    Landmarks
        No landmark when the map has no feasible cell.
    """
    sides = uniform.sides
    height, width = sides.shape
    layout = costs.layout
    rows, cols = np.indices(sides.shape)
    mask = ~((1 << sides.astype(np.int64)) - 1)
    top, left = rows & mask, cols & mask
    bottom = np.minimum(top + (1 << sides.astype(np.int64)), height) - 1
    right = np.minimum(left + (1 << sides.astype(np.int64)), width) - 1
    on_rim = (rows == top) | (rows == bottom) | (cols == left) | (cols == right)
    first = int(level_offsets(layout)[layout.levels])
    stride = layout.tile_cols << layout.levels
    feasible = costs.infeasible[first + rows * stride + cols] == 0
    candidates = np.flatnonzero((on_rim & feasible).ravel())
    if candidates.size == 0:
        return Landmarks(np.empty(0, dtype=np.int64), np.empty((0, height, width), np.int32), 0)
    r, c = candidates // width, candidates % width
    corners = ((0, 0), (0, width - 1), (height - 1, 0), (height - 1, width - 1))
    sources = np.unique(
        [candidates[np.argmin(np.abs(r - a) + np.abs(c - b))] for a, b in corners[:LANDMARKS]]
    ).astype(np.int64)
    # Every path visits each real cell at most once: its cost fits the map's total.
    total = int(costs.units[first + rows * stride + cols].sum())
    shift = max(0, total.bit_length() - 31)
    with KERNEL_LOCK:
        distances = _floods(sides, layout, costs.infeasible, costs.units, sources, shift)
    distances.setflags(write=False)
    sources.setflags(write=False)
    return Landmarks(cells=sources, distances=distances, shift=shift)
