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
``2^shift`` quanta, rounded down; the search allows for the rounding. They
are stored cell by cell (shape (height, width, landmarks)), so the search
reads a cell's bounds from one cache line.
"""

from __future__ import annotations

from collections.abc import Generator, Mapping
from dataclasses import dataclass
from typing import TYPE_CHECKING

import numba
import numpy as np

from planner_core.arrays import stored_array
from planner_core.graph import MAX_MOVES, move_buffers, uniform_block, uniform_moves
from planner_core.heap import heap_empty, heap_pop, heap_push, heap_reserve
from planner_core.parallel import KERNEL_LOCK

if TYPE_CHECKING:
    from planner_core.costs import BlockCosts
    from planner_core.graph import UniformBlocks

__all__ = [
    "LANDMARKS",
    "UNREACHED",
    "Landmarks",
    "end_distances",
    "landmark_bound",
    "landmark_distances",
    "landmark_floods",
]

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
    distances : ndarray of int32, shape (height, width, k)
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
        distances = stored_array(arrays, "landmark_distances", np.int32, (*shape, cells.size))
        return cls(cells=cells, distances=distances, shift=int(arrays["landmark_shift"]))


@numba.njit(cache=True, nogil=True)
def _flood_start(sides, source):
    """A flood's state before its first step: distances (-1 unreached) and its heap."""
    height, width = sides.shape
    dist = np.full(height * width, -1, dtype=np.int64)
    keys, items = heap_empty()
    dist[source] = 0
    size = heap_push(keys, items, 0, 0, 0, source)
    return dist, keys, items, size


@numba.njit(cache=True, nogil=True)
def _flood_advance(sides, units, source, dist, keys, items, size, pops):
    """Dijkstra over the T_W search's graph from a cell, up to ``pops`` more vertices
    settled: d(source, x) in quanta into ``dist``; the heap as it is left (size 0: done).

    ``units`` are the cells' costs, 0 for epsilon-obstacles (never entered).
    """
    width = sides.shape[1]
    move_rows, move_cols, steps = move_buffers()
    ends = np.empty((1, 2), dtype=np.int64)
    ends[0, 0], ends[0, 1] = source // width, source % width
    settled = 0
    while size > 0 and settled < pops:
        g, _, here, size = heap_pop(keys, items, size)
        if g > dist[here]:
            continue  # stale entry
        settled += 1
        if size + MAX_MOVES > items.shape[0]:
            keys, items = heap_reserve(keys, items, size, MAX_MOVES)
        here_row = here // width
        count = uniform_moves(
            here_row, here - here_row * width, ends, sides, move_rows, move_cols, steps
        )
        for n in range(count):
            there = move_rows[n] * width + move_cols[n]
            cost = units[move_rows[n], move_cols[n]]
            if cost == 0:
                continue
            cand = g + steps[n] * cost
            if dist[there] < 0 or cand < dist[there]:
                dist[there] = cand
                size = heap_push(keys, items, size, cand, 0, there)
    return keys, items, size


@numba.njit(cache=True, nogil=True)
def _store(dist, shift, out, k):
    """A flood's distances as stored: ``floor(d / 2^shift)``, -1 unreached, landmark ``k``."""
    height, width = out.shape[0], out.shape[1]
    for cell in range(height * width):
        out[cell // width, cell % width, k] = dist[cell] >> shift if dist[cell] >= 0 else -1


@numba.njit(cache=True, nogil=True, parallel=True)
def _floods(sides, units, sources, shift):
    height, width = sides.shape
    out = np.empty((height, width, sources.shape[0]), dtype=np.int32)
    for k in numba.prange(sources.shape[0]):
        dist, keys, items, size = _flood_start(sides, sources[k])
        _flood_advance(sides, units, sources[k], dist, keys, items, size, height * width)
        _store(dist, shift, out, k)
    return out


def _sources(costs: BlockCosts, uniform: UniformBlocks) -> tuple[np.ndarray, int]:
    """The landmarks (the feasible rim cells nearest the corners) and the distances' shift."""
    sides = uniform.sides
    height, width = sides.shape
    units = costs.cell_units
    candidates = np.flatnonzero((uniform.rim_mask() & (units[:height, :width] > 0)).ravel())
    if candidates.size == 0:
        return np.empty(0, dtype=np.int64), 0
    r, c = candidates // width, candidates % width
    corners = ((0, 0), (0, width - 1), (height - 1, 0), (height - 1, width - 1))
    sources = np.unique(
        [candidates[np.argmin(np.abs(r - a) + np.abs(c - b))] for a, b in corners[:LANDMARKS]]
    ).astype(np.int64)
    # Every path visits each real cell at most once: its cost fits the map's total.
    total = int(units.sum())
    return sources, max(0, total.bit_length() - 31)


def _landmarks(sources: np.ndarray, distances: np.ndarray, shift: int) -> Landmarks:
    distances.setflags(write=False)
    sources.setflags(write=False)
    return Landmarks(cells=sources, distances=distances, shift=shift)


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
    sources, shift = _sources(costs, uniform)
    with KERNEL_LOCK:
        distances = _floods(uniform.sides, costs.cell_units, sources, shift)
    return _landmarks(sources, distances, shift)


def landmark_floods(
    costs: BlockCosts, uniform: UniformBlocks, pops: int
) -> Generator[None, None, Landmarks]:
    """:func:`landmark_distances` in steps of at most ``pops`` settled vertices, one flood
    after another, for a process that runs other work between them (the same result)."""
    sides, units = uniform.sides, costs.cell_units
    sources, shift = _sources(costs, uniform)
    distances = np.empty((*sides.shape, sources.size), dtype=np.int32)
    for k, source in enumerate(sources):
        dist, keys, items, size = _flood_start(sides, source)
        while size > 0:
            yield
            keys, items, size = _flood_advance(sides, units, source, dist, keys, items, size, pops)
        _store(dist, shift, distances, k)
    return _landmarks(sources, distances, shift)


@numba.njit(cache=True)
def end_distances(distances, shift, sides, units, cell):
    """``floor(d(L, cell) / 2^shift)`` per landmark for a start or goal, within 2 units.

    A rim cell has its stored distance; a cell inside a uniform block is
    reached from one of the four rim cells in line with it, walking the
    block's cost per cell. Each term is rounded down, so the result is at
    most two units below the distance; -1 where no landmark reaches it.
    """
    width = sides.shape[1]
    row, col = cell // width, cell % width
    top, left, bottom, right = uniform_block(row, col, sides)
    walk = units[row, col]
    out = np.full(distances.shape[2], -1, dtype=np.int64)
    for k in range(distances.shape[2]):
        if distances[row, col, k] >= 0:
            out[k] = distances[row, col, k]
            continue
        for r, c in ((top, col), (bottom, col), (row, left), (row, right)):
            stored = distances[r, c, k]
            if stored < 0:
                continue
            via = stored + ((abs(r - row) + abs(c - col)) * walk >> shift)
            if out[k] < 0 or via < out[k]:
                out[k] = via
    return out


@numba.njit(cache=True, inline="always")
def landmark_bound(here_d, goal_d, shift, here_cost, goal_cost, bound):
    """The largest of ``bound`` and the landmarks' lower bounds on d(x, g).

    ``here_d`` and ``goal_d`` are the rounded distances of x and g from each
    landmark (-1: none); each bound is lowered by two units for the rounding.
    """
    for k in range(goal_d.shape[0]):
        if here_d[k] >= 0 and goal_d[k] >= 0:
            ahead = (goal_d[k] - here_d[k] - 2) << shift
            behind = ((here_d[k] - goal_d[k] - 2) << shift) - here_cost + goal_cost
            bound = max(bound, ahead, behind)
    return bound
