"""Cell costs c(x), the big M, and abstract block costs.

Paper, Problem ``prob:frp_approx``, eq. 3 (``eq:FRPcost``): a cell costs
``lambda1 + lambda2 p(y = 1 | x)`` when it is epsilon-feasible (p <= epsilon)
and ``M = 2^(d l) (lambda1 + epsilon lambda2) + gamma`` otherwise, with d = 2 and
gamma = 2; on a forest of ``TR x TC`` tiles ``2^(d l)`` becomes the forest's
``TR TC 4^l`` cells, which still exceed the cells of any path, so M exceeds
every feasible path's cost and Prop. ``prop:epsFeasibleAbsPath`` holds
unchanged. Eq. 14 (``eq:defOfAbstractV``) averages costs up the tree, and eq. 15
(``eq:abstractObjectiveFunction``) charges a leaf ``2^(d r(n)) V(n)``, which by
Fact ``fact:vLeafsRelation`` is the sum of c over the block's cells; padding
costs nothing, so a block costs the sum over its real cells. A block is an
epsilon-obstacle when ``V(n) > lambda1 + epsilon lambda2`` (Prop.
``prop:vEpsAndObs``), i.e. when it holds a cell with p > epsilon.

A cost table also carries what depends on epsilon alone: the epsilon-pure
blocks and free components (:mod:`planner_core.feasibility`), which say at
once whether a problem has a feasible path.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numba
import numpy as np

from planner_core.arrays import patch_target, stored_array
from planner_core.budget import SearchCosts
from planner_core.errors import InvalidInputError
from planner_core.feasibility import Feasibility, epsilon_feasibility, patched_feasibility
from planner_core.grid import Grid, VolumeGrid
from planner_core.landmarks import Landmarks
from planner_core.numbering import Forest, Layout, level_offsets, level_view, meeting_ranges

__all__ = [
    "GAMMA",
    "BlockCosts",
    "CostParameters",
    "block_costs",
    "cell_costs",
    "cell_tables",
    "cost_quantum",
    "occupancy_costs",
    "patched_costs",
    "volume_block_costs",
]

GAMMA = 2.0
"""The paper's gamma > 0 in M (it uses 2)."""


@dataclass(frozen=True)
class CostParameters:
    """epsilon, lambda1 and lambda2 of Problem 1, validated.

    Defaults are the paper's numerical example.

    Raises
    ------
    InvalidInputError
        If epsilon is outside [0, 1], lambda1 outside (0, 1] or lambda2
        outside [0, 1] (or not a number); ``field`` names the parameter.
    """

    epsilon: float = 0.5
    lambda1: float = 0.001
    lambda2: float = 1.0

    def __post_init__(self) -> None:
        for name, value, low_open in (
            ("epsilon", self.epsilon, False),
            ("lambda1", self.lambda1, True),
            ("lambda2", self.lambda2, False),
        ):
            if isinstance(value, bool) or not isinstance(value, int | float | np.floating):
                raise InvalidInputError(name, f"{name} must be a number, got {value!r}")
            value = float(value)
            low_ok = value > 0.0 if low_open else value >= 0.0
            if not (np.isfinite(value) and low_ok and value <= 1.0):
                interval = "(0, 1]" if low_open else "[0, 1]"
                raise InvalidInputError(name, f"{name} must be in {interval}, got {value!r}")
            object.__setattr__(self, name, value)

    @property
    def feasible_bound(self) -> float:
        """``lambda1 + epsilon lambda2``: the most an epsilon-feasible cell costs."""
        return self.lambda1 + self.epsilon * self.lambda2

    def big_m(self, forest_cells: int) -> float:
        """M of eq. 3 (``eq:FRPcost``): forest cells x ``(lambda1 + epsilon lambda2) + gamma``.

        The paper's ``2^(d l)`` is the number of cells of its one quadtree;
        for a forest of tiles it is ``TR TC 4^l``
        (:attr:`planner_core.grid.Grid.forest_cells`), at least the real
        cells, so M still exceeds every feasible path's cost (a path visits
        each real cell at most once).
        """
        return float(forest_cells) * self.feasible_bound + GAMMA


def cell_costs(grid: Grid, params: CostParameters) -> np.ndarray:
    """c(x) for every real cell (eq. 3, ``eq:FRPcost``), shape (height, width)."""
    return occupancy_costs(grid.occupancy, params, params.big_m(grid.forest_cells))


def occupancy_costs(occupancy: np.ndarray, params: CostParameters, obstacle: float) -> np.ndarray:
    """c(x) of eq. 3 (``eq:FRPcost``) for p(occupied) of any shape (2-D cells, 3-D voxels).

    Parameters
    ----------
    occupancy : ndarray of float
    params : CostParameters
    obstacle : float
        The cost of a cell with p > epsilon: the map's M (:meth:`CostParameters.big_m`),
        or ``inf`` for a peer's search, to which such cells are impassable.

    Returns
    -------
    ndarray of float64, the shape of ``occupancy``
    """
    feasible_cost = params.lambda1 + params.lambda2 * occupancy
    return np.where(occupancy <= params.epsilon, feasible_cost, obstacle)


def cost_quantum(real_cells: int) -> float:
    """The unit in which feasible cell costs are summed exactly.

    A feasible cell costs at most 2, so any path's feasible part is below
    ``2^(bit_length(real cells) + 1)``; a quantum of that over 2^62 keeps every
    sum inside int64, exactly. For a 1024 x 1024 map it is 2^-41 (4.5e-13).
    """
    return 2.0 ** (int(real_cells).bit_length() + 1 - 62)


@dataclass(frozen=True, eq=False)
class BlockCosts:
    """Abstract costs of every node for one (grid, epsilon, lambda).

    A block's cost ``2^(d r(n)) V(n)`` is held exactly as the pair
    ``(infeasible cells, feasible cost in quanta)``: its value is
    ``infeasible * M + units * quantum``. Integer sums are exact, so a path's
    cost depends only on its cells, never on the order of summation, and
    Theorem ``thm:monotonicCost`` and Prop. ``prop:epsFeasibleAbsPath`` hold to
    the last bit. Feasible cell costs are rounded to the quantum
    (:func:`cost_quantum`), and are at least one quantum, so a cell's units are
    zero exactly when it is an epsilon-obstacle; M terms are exact.

    Attributes
    ----------
    infeasible : ndarray of int32, shape (n_nodes,)
        Real cells with p > epsilon in each block, by node id.
    units : ndarray of int64, shape (n_nodes,)
        Sum of the feasible cells' costs, in quanta.
    unit_floor : int
        The cheapest feasible cell, in quanta (0 when no cell is feasible).
    params : CostParameters
    big_m : float
    quantum : float
    layout : Layout or Forest
        A Forest for a map in d dimensions (:func:`volume_block_costs`).
    shape : tuple of int
        The map's ``(height, width)``, or its d sides.
    feasibility : Feasibility or None
        The epsilon-pure blocks and free components (:mod:`planner_core.feasibility`);
        None in d dimensions, where they are not made yet.
    landmarks : Landmarks or None
        Distances from a few landmarks on T_W, the lower bounds of the T_W
        search (:mod:`planner_core.landmarks`); :meth:`PlanningMap.block_costs`
        adds them, :func:`block_costs` alone does not.
    search_costs : SearchCosts or None
        What the map's searches cost, measured for this table
        (:func:`planner_core.budget.measure_searches`); like the landmarks,
        added by :meth:`PlanningMap.block_costs`.
    """

    infeasible: np.ndarray
    units: np.ndarray
    unit_floor: int
    params: CostParameters
    big_m: float
    quantum: float
    layout: Layout | Forest
    shape: tuple[int, ...]
    feasibility: Feasibility | None
    landmarks: Landmarks | None = None
    search_costs: SearchCosts | None = None

    @property
    def nbytes(self) -> int:
        """Memory held by the tables."""
        held = self.infeasible.nbytes + self.units.nbytes
        held += 0 if self.feasibility is None else self.feasibility.nbytes
        return held + (0 if self.landmarks is None else self.landmarks.nbytes)

    @property
    def cell_units(self) -> np.ndarray:
        """The cells' costs in quanta, 0 for epsilon-obstacles and padding: a view of shape
        (padded height, padded width), C-contiguous, indexed by ``(row, col)``."""
        first = int(level_offsets(self.layout)[self.layout.levels])
        return self.units[first:].reshape(-1, self.layout.tile_cols << self.layout.levels)

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The tables as named arrays (scalars as 0-d arrays), for :meth:`from_arrays`."""
        return {
            "infeasible": self.infeasible,
            "units": self.units,
            "unit_floor": np.array(self.unit_floor),
            "epsilon": np.array(self.params.epsilon),
            "lambda1": np.array(self.params.lambda1),
            "lambda2": np.array(self.params.lambda2),
            "big_m": np.array(self.big_m),
            "quantum": np.array(self.quantum),
            "levels": np.array(self.layout.levels),
            "tile_rows": np.array(self.layout.tile_rows),
            "tile_cols": np.array(self.layout.tile_cols),
            "height": np.array(self.shape[0]),
            "width": np.array(self.shape[1]),
            **self.feasibility.to_arrays(),
            **({} if self.landmarks is None else self.landmarks.to_arrays()),
            **({} if self.search_costs is None else self.search_costs.to_arrays()),
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> BlockCosts:
        """Rebuild from :meth:`to_arrays`, without copying (read-only memory maps welcome).

        Raises
        ------
        InvalidInputError
            ``field="arrays"`` if an array is missing or has another dtype or
            shape; the parameter's name if a cost parameter is out of range.
        """
        try:
            layout = Layout(
                int(arrays["levels"]), int(arrays["tile_rows"]), int(arrays["tile_cols"])
            )
            n_nodes = (int(level_offsets(layout)[-1]),)
            params = CostParameters(
                float(arrays["epsilon"]), float(arrays["lambda1"]), float(arrays["lambda2"])
            )
            shape = (int(arrays["height"]), int(arrays["width"]))
            landmarks = None
            if "landmark_cells" in arrays:
                landmarks = Landmarks.from_arrays(arrays, shape)
            search_costs = None
            if "finest_rate" in arrays:
                search_costs = SearchCosts.from_arrays(arrays)
            return cls(
                shape=shape,
                feasibility=Feasibility.from_arrays(arrays, shape),
                landmarks=landmarks,
                search_costs=search_costs,
                infeasible=stored_array(arrays, "infeasible", np.int32, n_nodes),
                units=stored_array(arrays, "units", np.int64, n_nodes),
                unit_floor=int(arrays["unit_floor"]),
                params=params,
                big_m=float(arrays["big_m"]),
                quantum=float(arrays["quantum"]),
                layout=layout,
            )
        except KeyError as missing:
            raise InvalidInputError("arrays", f"a cost table has {missing}") from None

    def cost(self, ids: np.ndarray | None = None) -> np.ndarray:
        """``2^(d r(n)) V(n)`` as floats, for the given node ids (all by default)."""
        infeasible = self.infeasible if ids is None else self.infeasible[ids]
        units = self.units if ids is None else self.units[ids]
        return infeasible * self.big_m + units * self.quantum

    def of(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(infeasible, units)`` of the given nodes, int64 (as
        :meth:`planner_core.sparse.SparseCosts.of`)."""
        return self.infeasible[ids].astype(np.int64), self.units[ids]

    def obstacle(self, ids: np.ndarray | None = None) -> np.ndarray:
        """Whether each block is an epsilon-obstacle (Prop. ``prop:vEpsAndObs``)."""
        return (self.infeasible if ids is None else self.infeasible[ids]) > 0

    def value(self) -> np.ndarray:
        """V(n) of eq. 14 (``eq:defOfAbstractV``) for every node."""
        levels = self.layout.levels
        ndim = len(self.shape)
        depth = np.repeat(np.arange(levels + 1), np.diff(level_offsets(self.layout)))
        return self.cost() / (2.0**ndim) ** (levels - depth)


def cell_tables(
    occupancy: np.ndarray, params: CostParameters, quantum: float
) -> tuple[np.ndarray, np.ndarray]:
    """Each cell's epsilon-obstacle flag and feasible cost in quanta (0 for obstacles): the
    one rounding of c(x) (eq. 3) to quanta."""
    feasible = occupancy <= params.epsilon
    costs = np.where(feasible, params.lambda1 + params.lambda2 * occupancy, 0.0)
    units = np.where(feasible, np.maximum(np.rint(costs / quantum), 1.0), 0.0)
    return ~feasible, units


def _unit_floor(cell_units: np.ndarray) -> int:
    """The cheapest feasible cell's cost in quanta (0 when no cell is feasible)."""
    return int(_least_positive(cell_units))


@numba.njit(cache=True, nogil=True)
def _least_positive(values):
    """The least positive value, 0 if none: one pass, no temporary arrays (a 2048^2 map's
    mask and copy took longer than the pass)."""
    least = 0
    for value in values.ravel():
        if value > 0 and (least == 0 or value < least):
            least = value
    return least


@numba.njit(cache=True, nogil=True)
def _holds(values, value):
    """Whether any entry equals ``value``: a scan that stops at the first (a map's cheapest
    cost is usually its free space's, met at once)."""
    rows, cols = values.shape
    for row in range(rows):
        for col in range(cols):
            if values[row, col] == value:
                return True
    return False


def block_costs(grid: Grid, params: CostParameters) -> BlockCosts:
    """Sum the cell costs up the quadtree, level by level, exactly.

    Parameters
    ----------
    grid : Grid
    params : CostParameters

    Returns
    -------
    BlockCosts
    """
    quantum = cost_quantum(grid.real_cells)
    cells = cell_tables(grid.occupancy, params, quantum)
    infeasible, units = (_summed_up(values, grid) for values in cells)
    return _costs(grid, params, infeasible.astype(np.int32), units, quantum, _unit_floor(cells[1]))


def volume_block_costs(grid: VolumeGrid, params: CostParameters) -> BlockCosts:
    """:func:`block_costs` in d dimensions (eq. 15 with ``2^(d r(n))`` cells a block).

    The epsilon-pure blocks and free components (``feasibility``) and the T_W search's
    tables are not made for a :class:`~planner_core.grid.VolumeGrid`.
    """
    quantum = cost_quantum(grid.real_cells)
    cells = cell_tables(grid.occupancy, params, quantum)
    infeasible, units = (_summed_up(values, grid) for values in cells)
    for table in (infeasible, units):
        table.setflags(write=False)
    return BlockCosts(
        shape=grid.shape,
        feasibility=None,
        infeasible=infeasible.astype(np.int32),
        units=units,
        unit_floor=_unit_floor(cells[1]),
        params=params,
        big_m=params.big_m(grid.forest_cells),
        quantum=quantum,
        layout=grid.forest,
    )


def _summed_up(cell_values: np.ndarray, grid: Grid | VolumeGrid) -> np.ndarray:
    """A per-cell integer table summed over every node's block (padding counts 0), by node
    id: each depth from the ``2 x ... x 2`` blocks of the depth below."""
    forest = grid.forest
    offsets = level_offsets(forest)
    total = np.zeros(offsets[-1], dtype=np.int64)
    level = np.zeros(grid.padded_shape, dtype=np.int64)
    level[tuple(slice(0, n) for n in grid.shape)] = cell_values
    child_axes = tuple(range(1, 2 * forest.ndim, 2))
    for depth in range(forest.levels, -1, -1):
        total[offsets[depth] : offsets[depth + 1]] = level.ravel()
        if depth:
            blocks = tuple(x for n in forest.level_shape(depth - 1) for x in (n, 2))
            level = level.reshape(blocks).sum(axis=child_axes)
    return total


def patched_costs(
    costs: BlockCosts,
    grid: Grid,
    region: tuple[int, int, int, int],
    in_place: bool = False,
) -> BlockCosts:
    """The block costs of ``grid``, which differs from the costs' grid only inside ``region``.

    Only the cells of the region and the nodes whose blocks meet it are summed again
    (integers, so the tables equal :func:`block_costs` exactly); the free components are
    searched again only where the region can have split or joined them
    (:func:`planner_core.feasibility.patched_feasibility`). The landmark distances stay
    when no cell got cheaper: they are then still lower bounds, and consistent (an edge's
    cost only rose); a patch that lowers a cost drops them, and the T_W search falls back
    on its L1 bound, still exact. The measured search costs stay, as the model they are.
    ``in_place`` writes ``costs``'s own arrays (:func:`planner_core.arrays.patch_target`).
    """
    top, left, bottom, right = region
    layout = costs.layout
    levels = layout.levels
    old_units = np.array(level_view(costs.units, levels, layout)[top:bottom, left:right])
    infeasible, units = (patch_target(a, in_place) for a in (costs.infeasible, costs.units))
    new_cells = cell_tables(grid.occupancy[top:bottom, left:right], costs.params, costs.quantum)
    new_units = new_cells[1]
    # A cell got cheaper if it is feasible now and was an obstacle or cost more.
    cheaper = bool(np.any((new_units > 0) & ((old_units == 0) | (new_units < old_units))))
    for total, cell_values in zip((infeasible, units), new_cells, strict=True):
        level_view(total, levels, layout)[top:bottom, left:right] = cell_values
        for depth in range(levels - 1, -1, -1):
            rows, cols = meeting_ranges(region, depth, levels)
            children = level_view(total, depth + 1, layout)
            below = children[2 * rows[0] : 2 * rows[1], 2 * cols[0] : 2 * cols[1]]
            sums = below.reshape(rows[1] - rows[0], 2, cols[1] - cols[0], 2).sum(axis=(1, 3))
            level_view(total, depth, layout)[rows[0] : rows[1], cols[0] : cols[1]] = sums
    unit_floor = costs.unit_floor
    new_feasible = new_units[new_units > 0]
    if new_feasible.size and (unit_floor == 0 or new_feasible.min() < unit_floor):
        unit_floor = int(new_feasible.min())
    elif (
        unit_floor > 0
        and np.any(old_units == unit_floor)
        # The padding scanned too (its units are 0): the whole level is one C-contiguous
        # array whatever the map's shape, so the scan has one signature, the warm-up's.
        and not _holds(level_view(units, levels, layout), unit_floor)
    ):
        unit_floor = None  # the cheapest cells are gone: look again
    feasibility = patched_feasibility(costs.feasibility, grid, infeasible, region, in_place)
    patched = _costs(grid, costs.params, infeasible, units, costs.quantum, unit_floor, feasibility)
    return dataclasses.replace(
        patched,
        landmarks=None if cheaper else costs.landmarks,
        search_costs=costs.search_costs,
    )


def _costs(grid, params, infeasible, units, quantum, unit_floor, feasibility=None) -> BlockCosts:
    for table in (infeasible, units):
        table.setflags(write=False)
    if unit_floor is None:
        cells = level_view(units, grid.levels, grid.layout)
        unit_floor = _unit_floor(cells[: grid.height, : grid.width])
    return BlockCosts(
        shape=(grid.height, grid.width),
        feasibility=feasibility or epsilon_feasibility(grid, infeasible),
        infeasible=infeasible,
        units=units,
        unit_floor=unit_floor,
        params=params,
        big_m=params.big_m(grid.forest_cells),
        quantum=quantum,
        layout=grid.layout,
    )
