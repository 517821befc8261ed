"""A map prepared for planning: the grid with its beta-independent tables.

Everything here is computed once per grid and shared by every plan on it: the
information tables (:mod:`planner_core.information`), the expansion
thresholds of Q-tree search (:mod:`planner_core.qtree`) and the uniform
blocks the finest-resolution search crosses in straight lines
(:func:`planner_core.graph.uniform_blocks`). Block costs depend on
(epsilon, lambda): the map computes them on demand and keeps the last few
parameter sets (:meth:`PlanningMap.block_costs`), so planning with the same
parameters again costs no table.

A prepared map is plain arrays (:meth:`PlanningMap.to_arrays`), so it can be
written once and memory-mapped into several processes
(:meth:`PlanningMap.from_arrays` takes read-only memory maps as they are).
"""

from __future__ import annotations

import dataclasses
import functools
import threading
from collections.abc import Callable, Generator, Mapping

import numpy as np
from cachetools import LRUCache

from planner_core.arrays import stored_array
from planner_core.budget import measure_searches
from planner_core.costs import BlockCosts, CostParameters, block_costs, patched_costs
from planner_core.errors import InvalidInputError
from planner_core.graph import (
    UniformBlocks,
    meeting_flags,
    patched_maximal_blocks,
    uniform_blocks,
)
from planner_core.grid import Grid, finest_leaves, make_grid, patched_grid, tile_layout
from planner_core.information import (
    InformationTables,
    information_tables,
    kept_nodes,
    patched_tables,
)
from planner_core.landmarks import landmark_distances, landmark_floods
from planner_core.numbering import Layout, level_offsets, node_blocks
from planner_core.qtree import ExpansionThresholds, expansion_thresholds, patched_thresholds
from planner_core.schedule import checked_beta

__all__ = ["COST_CACHE_SIZE", "LANDMARK_MAX_CELLS", "PlanningMap", "prepare_map"]

COST_CACHE_SIZE = 4
"""Cost tables a map keeps by default, least recently used first out."""

LANDMARK_MAX_CELLS = 1 << 22
"""Maps of more real cells (2048^2) get no landmark distances: at 4096^2 the four
floods took 13 s, more than the searches they would save on a few streams."""


class _CostCache:
    """Block costs per parameter set, the least recently used dropped past a bound; thread-safe."""

    def __init__(self, size: int) -> None:
        self.size = size
        self._tables: LRUCache[tuple[CostParameters, bool], BlockCosts] = LRUCache(max(size, 1))
        self._lock = threading.Lock()

    def get(
        self,
        key: tuple[CostParameters, bool],
        make: Callable[[CostParameters, bool], BlockCosts],
    ) -> BlockCosts:
        with self._lock:
            costs = self._tables.get(key)
        if costs is not None:
            return costs
        # Computed outside the lock so that other parameters are not held up;
        # two threads asking for the same new table both compute it, equally.
        costs = make(*key)
        self.put(key, costs)
        return costs

    @property
    def nbytes(self) -> int:
        with self._lock:
            return sum(costs.nbytes for costs in self._tables.values())

    def items(self) -> list[tuple[tuple[CostParameters, bool], BlockCosts]]:
        """The tables kept, least recently used first."""
        with self._lock:
            return list(self._tables.items())[::-1]

    def put(self, key: tuple[CostParameters, bool], costs: BlockCosts) -> None:
        if self.size > 0:
            with self._lock:
                self._tables[key] = costs


class PlanningMap:
    """A grid with its information tables, expansion thresholds and uniform blocks.

    Attributes
    ----------
    grid, tables, uniform
        The grid and its beta-independent tables.
    thresholds : ExpansionThresholds
        The expansion thresholds; after a patch (:meth:`patched`), made on first use.
    cost_cache_size : int
        Cost tables kept by :meth:`block_costs` (:data:`COST_CACHE_SIZE`).
    """

    def __init__(
        self,
        grid: Grid,
        tables: InformationTables,
        thresholds: ExpansionThresholds | Callable[[], ExpansionThresholds],
        uniform: UniformBlocks,
        cost_cache_size: int = COST_CACHE_SIZE,
    ) -> None:
        self.grid = grid
        self.tables = tables
        self.uniform = uniform
        self.cost_cache_size = cost_cache_size
        self._thresholds = thresholds
        self._thresholds_lock = threading.Lock()
        self._costs = _CostCache(cost_cache_size)

    @property
    def thresholds(self) -> ExpansionThresholds:
        with self._thresholds_lock:
            if callable(self._thresholds):
                self._thresholds = self._thresholds()
            return self._thresholds

    @property
    def thresholds_pending(self) -> bool:
        """Whether a patch left the expansion thresholds to be made on first use."""
        return callable(self._thresholds)

    def finish_patch(self) -> None:
        """Make now what the last patch left to first use: the expansion thresholds."""
        _ = self.thresholds

    def block_costs(self, params: CostParameters, *, landmarks: bool = True) -> BlockCosts:
        """Block costs, epsilon-obstacles and landmark bounds for one (epsilon, lambda), cached.

        The landmark distances (:mod:`planner_core.landmarks`) make the T_W
        search several times faster on cluttered maps; they cost four
        Dijkstra floods when the table is made (1.2 s at 1024^2, 2.9 s at
        2048^2 on 2 cores) and 16 bytes per cell, so maps above
        :data:`LANDMARK_MAX_CELLS` get none (the L1 bound alone). The floods
        cost about four unbounded T_W searches, so a table for one or two
        searches is cheaper without them: ``landmarks=False``.
        """
        return self._costs.get((params, landmarks), self._make_costs)

    def _make_costs(self, params: CostParameters, landmarks: bool) -> BlockCosts:
        costs = block_costs(self.grid, params)
        if not landmarks:
            return costs
        if self._takes_landmarks:
            costs = dataclasses.replace(costs, landmarks=landmark_distances(costs, self.uniform))
        return dataclasses.replace(costs, search_costs=measure_searches(costs, self.uniform))

    @property
    def _takes_landmarks(self) -> bool:
        return self.grid.real_cells <= LANDMARK_MAX_CELLS

    def with_landmarks(self, costs: BlockCosts, pops: int) -> Generator[None, None, BlockCosts]:
        """A cost table of this map with its landmark distances made afresh, in steps of at
        most ``pops`` settled vertices (:func:`~planner_core.landmarks.landmark_floods`):
        for a table whose landmarks a patch dropped. As it is on a map past
        :data:`LANDMARK_MAX_CELLS`."""
        if not self._takes_landmarks:
            return costs
        landmarks = yield from landmark_floods(costs, self.uniform, pops)
        return dataclasses.replace(costs, landmarks=landmarks)

    def patched(
        self, top: int, left: int, values: np.ndarray, in_place: bool = False
    ) -> PlanningMap:
        """The map with a rectangle of cells given new occupancies, its tables updated.

        Only what depends on the changed cells is computed again: the information
        tables, ``beta_n`` and the uniform blocks of the nodes whose blocks meet the
        rectangle, the moved nodes of the expansion order, and each cost table this map
        keeps (:func:`planner_core.costs.patched_costs`, which says what becomes of the
        landmark bounds). The result equals :func:`prepare_map` on the patched grid:
        exactly for the integer and boolean tables, up to rounding for ``beta``
        (:func:`planner_core.qtree.patched_thresholds`). This map is unchanged, unless
        ``in_place``. The thresholds are made when first asked for, or by the next patch
        (:attr:`thresholds_pending`): from the same inputs, so the same values.

        Parameters
        ----------
        top, left : int
            The rectangle's first cell.
        values : array_like, shape (rows, cols)
            The new p(occupied | cell) of its cells.
        in_place : bool
            Write this map's arrays and its cost tables' rather than copies, so the work
            and the memory a patch costs follow the region, not the map; this map must
            not be used again (a planner process's latest version, which no job reads).
            Its arrays must be writable, or copy-on-write file mappings (``mmap_mode="c"``);
            nothing is written before the values and the region are checked.

        Raises
        ------
        InvalidInputError
            ``field="values"`` or ``field="region"`` (:func:`planner_core.grid.patched_grid`).
        """
        # Made now if still pending: they are made from the tables this patch may write.
        thresholds = self.thresholds
        grid, region = patched_grid(self.grid, top, left, values, in_place)
        uniform_before = meeting_flags(self.tables.uniform, region, grid.layout)
        tables = patched_tables(self.tables, grid, region, in_place)
        sides, rim_cells = patched_maximal_blocks(
            grid,
            self.uniform.sides,
            self.uniform.rim_cells,
            tables.uniform,
            uniform_before,
            region,
            in_place,
        )
        # The thresholds are made on first use (a tree; most of a patch's work): a planner
        # that starts from a known path, or whose T_W search ends first, needs none.
        patched = PlanningMap(
            grid=grid,
            tables=tables,
            thresholds=functools.partial(
                patched_thresholds, thresholds, tables, region, grid, in_place
            ),
            uniform=UniformBlocks(sides=sides, rim_cells=rim_cells),
            cost_cache_size=self.cost_cache_size,
        )
        for key, costs in self._costs.items():
            patched._costs.put(key, patched_costs(costs, grid, region, in_place))
        if "finest_leaves" in self.__dict__:  # the cells' ids: the same on every version
            patched.__dict__["finest_leaves"] = self.finest_leaves
        return patched

    def blocks(self, node_ids: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """Top-left cell ``(row, col)`` and side of each node's block, as int64 arrays."""
        return node_blocks(node_ids, self.grid.layout)

    @functools.cached_property
    def finest_leaves(self) -> np.ndarray:
        """Node ids of the real cells, the leaves of T_W: made on first use, then shared."""
        cells = finest_leaves(self.grid)
        cells.setflags(write=False)
        return cells

    def leaves(self, beta: float | None) -> np.ndarray:
        """Node ids of the real leaves of T_beta; T_W for ``beta=None``."""
        if beta is None:
            return self.finest_leaves
        return self.thresholds.leaves(checked_beta(beta), self.grid)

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
        """Memory held by the grid and its tables (cached cost tables excluded)."""
        return sum(a.nbytes for a in self.to_arrays().values())

    @property
    def cached_nbytes(self) -> int:
        """Memory held by what the map made on demand: cost tables and T_W's leaf ids."""
        made = self.__dict__.get("finest_leaves")
        return self._costs.nbytes + (0 if made is None else made.nbytes)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The map as named arrays (scalars as 0-d arrays), for :meth:`from_arrays`.

        The arrays are the map's own (read-only), not copies; the prior is
        absent when it is uniform.
        """
        arrays = {
            "occupancy": self.grid.occupancy,
            "levels": np.array(self.grid.layout.levels),
            "tile_rows": np.array(self.grid.layout.tile_rows),
            "tile_cols": np.array(self.grid.layout.tile_cols),
            "delta_i_y": self.tables.delta_i_y,
            "delta_i_x": self.tables.delta_i_x,
            "uniform": self.tables.uniform,
            "kept": self.tables.kept,
            "beta_star": self.thresholds.beta_star,
            "node_beta": self.thresholds.node_beta,
            "order": self.thresholds.order,
            "rank": self.thresholds.rank,
            "sorted_finite": self.thresholds.sorted_finite,
            "uniform_sides": self.uniform.sides,
            "rim_cells": np.array(self.uniform.rim_cells),
        }
        if self.grid.prior is not None:
            arrays["prior"] = self.grid.prior
        return arrays

    @classmethod
    def from_arrays(
        cls, arrays: Mapping[str, np.ndarray], cost_cache_size: int = COST_CACHE_SIZE
    ) -> PlanningMap:
        """Rebuild a map from :meth:`to_arrays`, without copying (read-only memory maps welcome).

        ``cost_cache_size`` bounds its cost tables kept, as in the constructor
        (0 for a caller that keeps its own).

        Raises
        ------
        InvalidInputError
            ``field="arrays"``, if an array is missing or has another dtype or
            shape than a prepared map's.
        """
        try:
            layout = Layout(
                int(arrays["levels"]), int(arrays["tile_rows"]), int(arrays["tile_cols"])
            )
            occupancy = stored_array(arrays, "occupancy", np.float64, None)
            if occupancy.ndim != 2 or layout != tile_layout(*occupancy.shape):
                raise InvalidInputError("arrays", f"layout {layout} does not fit the occupancy")
            prior = arrays.get("prior")
            if prior is not None:
                prior = stored_array(arrays, "prior", np.float64, occupancy.shape)
            n_interior = int(level_offsets(layout)[layout.levels])
            tables = InformationTables(
                delta_i_y=stored_array(arrays, "delta_i_y", np.float64, (n_interior,)),
                delta_i_x=stored_array(arrays, "delta_i_x", np.float64, (n_interior,)),
                uniform=stored_array(arrays, "uniform", np.bool_, (n_interior,)),
                kept=stored_array(arrays, "kept", np.float64, (6, kept_nodes(layout))),
                layout=layout,
            )
            thresholds = ExpansionThresholds(
                beta_star=stored_array(arrays, "beta_star", np.float64, (n_interior,)),
                node_beta=stored_array(arrays, "node_beta", np.float64, (n_interior,)),
                order=stored_array(arrays, "order", np.int32, None),
                rank=stored_array(arrays, "rank", np.int32, (n_interior,)),
                sorted_finite=stored_array(arrays, "sorted_finite", np.float64, None),
                layout=layout,
            )
            uniform = UniformBlocks(
                sides=stored_array(arrays, "uniform_sides", np.uint8, occupancy.shape),
                rim_cells=int(arrays["rim_cells"]),
            )
        except KeyError as missing:
            raise InvalidInputError("arrays", f"a prepared map has {missing}") from None
        grid = Grid(occupancy=occupancy, prior=prior, layout=layout)
        return cls(
            grid=grid,
            tables=tables,
            thresholds=thresholds,
            uniform=uniform,
            cost_cache_size=cost_cache_size,
        )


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
