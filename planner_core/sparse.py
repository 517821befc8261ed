"""A map in d dimensions held by its non-uniform nodes: memory that follows the structure.

Paper, Def. ``def:nodeHyperCube`` and eq. 11 (``eq:node-wiseDeltaL``): a node whose real
cells all have one occupancy has ``Delta I_Y = 0`` below it, so Q-tree search never
expands it (Prop. ``thm:convQtreeSearch``), and its cost is its volume times one cell's.
A voxel map such as Moving AI's A1 (896 x 390 x 255 = 89 M voxels, 123 k blocked) is
nearly all such nodes. So a :class:`SparseForest` keeps only the *explicit* nodes: the
map's own blocks (aligned cubes with one probability each, as :mod:`mapio` reads them)
and their ancestors, which are the only nodes that can be non-uniform. Every other node
holds the map's default probability throughout.

Built bottom-up, a depth at a time: the explicit nodes of a depth are its blocks and
the parents of the explicit nodes below; a parent's sums (eq. 11's ``p(n)``,
``sum p(x) p(y|x)``, ``E(n) = p(n) h(p(y|n))`` and the children's ``F(c) = -p(c) log2
p(c)``) are its explicit children's plus, for the others, the default's times their real
volume. The work and memory are the explicit nodes' (a few per blocked voxel), never the
box's: the uniform prior over the real cells (the paper's example) is the only prior.

The numbering is the forest's (:mod:`planner_core.numbering`); explicit nodes are kept
sorted by id, and tables over them are indexed by position (``np.searchsorted``).
"""

from __future__ import annotations

import dataclasses
from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np

from planner_core.arrays import stored_array
from planner_core.costs import CostParameters, cell_tables, cost_quantum
from planner_core.errors import InvalidInputError
from planner_core.feasibility import mixed_blocks
from planner_core.graph import face_graph, free_components, holding_leaf
from planner_core.grid import holds_cell, leaves_below, real_volumes, tile_forest, tile_roots
from planner_core.information import binary_entropies, mass_entropies, node_sums
from planner_core.numbering import (
    Forest,
    find_sorted,
    forest_children,
    forest_offsets,
    forest_parents,
    listed_parents,
    nodes_holding,
)
from planner_core.qtree import ExpansionThresholds, listed_thresholds

__all__ = [
    "SparseCosts",
    "SparseFeasibility",
    "SparseForest",
    "SparseMap",
    "prepare_sparse",
    "sparse_costs",
    "sparse_forest",
    "sparse_thresholds",
]


@dataclass(frozen=True, eq=False)
class SparseForest:
    """The explicit nodes of a d-dimensional map and their information tables.

    Attributes
    ----------
    forest : Forest
        The tiles (:func:`planner_core.grid.tile_forest` of ``shape``).
    shape : tuple of int
        The map's cells along each axis.
    default : float
        p(occupied) of every cell no explicit node gives another value.
    nodes : ndarray of int64
        The explicit nodes' ids, ascending.
    value : ndarray of float64
        Per explicit node, its cells' occupancy when it is uniform, NaN when not.
    delta_i_y, delta_i_x : ndarray of float64
        Eq. 11's tables per explicit node (0 for uniform nodes and cells), in bits.
    """

    forest: Forest
    shape: tuple[int, ...]
    default: float
    nodes: np.ndarray
    value: np.ndarray
    delta_i_y: np.ndarray
    delta_i_x: np.ndarray

    @property
    def real_cells(self) -> int:
        return int(np.prod(self.shape))

    @property
    def nbytes(self) -> int:
        return sum(a.nbytes for a in (self.nodes, self.value, self.delta_i_y, self.delta_i_x))

    def contains(self, cell: tuple[int, ...]) -> bool:
        """Whether a d-tuple is a real cell of the map."""
        return holds_cell(self.shape, cell)

    def positions(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Where node ids sit among the explicit nodes, and which of them are explicit."""
        return find_sorted(self.nodes, ids)

    def occupancy_at(self, cells: np.ndarray) -> np.ndarray:
        """p(occupied) of real cells (rows of an ``(m, d)`` array): the value of the
        explicit uniform node holding each, else the default; a search a depth."""
        cells = np.asarray(cells, dtype=np.int64).reshape(-1, len(self.shape))
        occupancy = np.full(len(cells), self.default)
        pending = np.arange(len(cells))
        for depth in range(self.forest.levels + 1):
            at, explicit = self.positions(nodes_holding(cells[pending], depth, self.forest))
            value = self.value[at]
            found = explicit & ~np.isnan(value)
            occupancy[pending[found]] = value[found]
            pending = pending[explicit & ~found]  # below an explicit mixed node: look deeper
        return occupancy


def _tile_sized(
    blocks: np.ndarray, values: np.ndarray, levels: int, shape: tuple[int, ...]
) -> tuple[np.ndarray, np.ndarray]:
    """The blocks with each one larger than a tile cut into the tiles it covers in the box."""
    large = blocks[:, -1] > levels
    if not large.any():
        return blocks, values
    pieces, piece_values = [blocks[~large]], [values[~large]]
    side = 1 << levels
    for block, value in zip(blocks[large], values[large], strict=True):
        corner, size = block[:-1], 1 << int(block[-1])
        ends = np.minimum(corner + size, shape)
        axes = [np.arange(c, e, side) for c, e in zip(corner, ends, strict=True)]
        corners = np.stack(np.meshgrid(*axes, indexing="ij"), axis=-1).reshape(-1, len(shape))
        pieces.append(np.column_stack([corners, np.full(len(corners), levels)]))
        piece_values.append(np.full(len(corners), value))
    return np.concatenate(pieces).astype(np.int64), np.concatenate(piece_values)


def sparse_forest(
    blocks: np.ndarray, values: np.ndarray, default: float, shape: tuple[int, ...]
) -> SparseForest:
    """The explicit nodes of a map given as disjoint aligned blocks, and their tables.

    Parameters
    ----------
    blocks : ndarray of int64, shape (n, d + 1)
        Rows ``(corner_1, ..., corner_d, log2_side)``: cubes of side ``2^log2_side`` whose
        corners are multiples of the side, inside the box, disjoint (``mapio``'s
        ``VoxelMap.blocks`` in 3-D).
    values : ndarray of float64, shape (n,)
        p(occupied) of each block's cells, in [0, 1].
    default : float
        p(occupied) of every other cell.
    shape : tuple of int
        The map's cells along each axis.

    Returns
    -------
    SparseForest

    Raises
    ------
    InvalidInputError
        ``field="occupancy"`` for a value outside [0, 1], or blocks that are not aligned,
        start outside the map or overlap.
    """
    shape = tuple(int(n) for n in shape)
    forest = tile_forest(shape)
    levels = forest.levels
    offsets = forest_offsets(forest)
    blocks = np.asarray(blocks, dtype=np.int64).reshape(-1, len(shape) + 1)
    values = np.asarray(values, dtype=np.float64)
    if not (np.all(values >= 0.0) and np.all(values <= 1.0) and 0.0 <= default <= 1.0):
        raise InvalidInputError("occupancy", "occupancies must be finite and in [0, 1]")
    corners, log_sides = blocks[:, :-1], blocks[:, -1]
    if not (
        np.all(log_sides >= 0)
        and np.all(corners >= 0)
        and np.all(corners < np.array(shape))
        and np.all(corners % (1 << np.maximum(log_sides, 0))[:, None] == 0)
    ):
        raise InvalidInputError(
            "occupancy", "blocks must start inside the map, at multiples of their side"
        )
    blocks, values = _tile_sized(blocks, values, levels, shape)
    log_sides = blocks[:, -1]
    real = float(np.prod(shape))
    depth_of_block = levels - log_sides
    # Per depth: explicit ids and their sums (mass, occupied, own E, own F, lo, hi).
    by_depth: dict[int, tuple[np.ndarray, ...]] = {}
    below = None
    for depth in range(levels, -1, -1):
        mine = depth_of_block == depth
        corner = blocks[mine, :-1] >> (levels - depth)
        block_ids = offsets[depth] + np.ravel_multi_index(
            tuple(corner.T), forest.level_shape(depth)
        )
        block_mass = real_volumes(block_ids, forest, shape) / real
        block_value = values[mine]
        stats = [
            block_mass,
            block_mass * block_value,
            block_mass * binary_entropies(block_value),
            mass_entropies(block_mass),
            block_value.copy(),
            block_value.copy(),
        ]
        ids = block_ids
        dy = np.zeros(ids.size)
        dx = np.zeros(ids.size)
        if np.unique(block_ids).size < block_ids.size:
            raise InvalidInputError("occupancy", "blocks must be disjoint: one is given twice")
        if below is not None and below[0].size:
            parents, group = np.unique(forest_parents(below[0], forest), return_inverse=True)
            if np.isin(block_ids, parents).any():
                raise InvalidInputError("occupancy", "blocks must be disjoint: one holds another")
            children = forest_children(parents, forest)  # (p, 2^d)
            child_mass = real_volumes(children, forest, shape) / real
            _, explicit = find_sorted(below[0], children)
            implicit_mass = np.where(explicit, 0.0, child_mass)
            implicit = implicit_mass.sum(axis=1)
            # Explicit children's sums, per parent.
            sums = [np.bincount(group, weights=s, minlength=parents.size) for s in below[1:5]]
            mass = sums[0] + implicit
            occupied = sums[1] + implicit * default
            child_info = sums[2] + implicit * binary_entropies(np.array(default))
            child_spread = sums[3] + mass_entropies(implicit_mass).sum(axis=1)
            lo = np.full(parents.size, np.inf)
            hi = np.full(parents.size, -np.inf)
            np.minimum.at(lo, group, below[5])
            np.maximum.at(hi, group, below[6])
            has_default = (implicit_mass > 0.0).any(axis=1)
            lo = np.where(has_default, np.minimum(lo, default), lo)
            hi = np.where(has_default, np.maximum(hi, default), hi)
            own_info, own_spread, relevant, split = node_sums(
                mass, occupied, child_info, child_spread, lo, hi
            )
            parent_stats = [mass, occupied, own_info, own_spread, lo, hi]
            ids = np.concatenate([block_ids, parents])
            stats = [np.concatenate([a, b]) for a, b in zip(stats, parent_stats, strict=True)]
            dy = np.concatenate([dy, relevant])
            dx = np.concatenate([dx, split])
        order = np.argsort(ids, kind="stable")
        ids = ids[order]
        stats = [s[order] for s in stats]
        by_depth[depth] = (ids, dy[order], dx[order], stats[4], stats[5])
        below = (ids, *stats)
    nodes, delta_y, delta_x, lo, hi = (
        np.concatenate(columns)
        for columns in zip(*(by_depth[k] for k in range(levels + 1)), strict=True)
    )
    value = np.where(lo == hi, lo, np.nan)
    return SparseForest(
        forest=forest,
        shape=shape,
        default=float(default),
        nodes=nodes,
        value=value,
        delta_i_y=delta_y,
        delta_i_x=delta_x,
    )


def sparse_thresholds(sparse: SparseForest) -> ExpansionThresholds:
    """``beta*_n`` for the explicit nodes (eqs. 12-13), indexed by their positions in
    :attr:`SparseForest.nodes`; every other node is uniform, and never expanded
    (:func:`planner_core.qtree.listed_thresholds`)."""
    return listed_thresholds(sparse.nodes, sparse.delta_i_y, sparse.delta_i_x, sparse.forest)


@dataclass(frozen=True, eq=False)
class SparseMap:
    """A map given as blocks, prepared once for many plans: what does not depend on beta or
    on the cost parameters (its explicit nodes and eq. 11's tables, and beta*_n).

    Attributes
    ----------
    forest : SparseForest
    thresholds : ExpansionThresholds
        :func:`sparse_thresholds` of ``forest``.
    """

    forest: SparseForest
    thresholds: ExpansionThresholds

    @property
    def nbytes(self) -> int:
        return self.forest.nbytes + self.thresholds.nbytes

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The map as named arrays (scalars as small arrays), for :meth:`from_arrays`; the
        map's own arrays, not copies."""
        forest, thresholds = self.forest, self.thresholds
        return {
            "shape": np.array(forest.shape, dtype=np.int64),
            "default": np.array([forest.default]),
            "nodes": forest.nodes,
            "value": forest.value,
            "delta_i_y": forest.delta_i_y,
            "delta_i_x": forest.delta_i_x,
            "beta_star": thresholds.beta_star,
            "node_beta": thresholds.node_beta,
            "order": thresholds.order,
            "rank": thresholds.rank,
            "sorted_finite": thresholds.sorted_finite,
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray]) -> SparseMap:
        """Rebuild a map from :meth:`to_arrays`, without copying (read-only memory maps
        welcome).

        Raises
        ------
        InvalidInputError
            ``field="arrays"``, if an array is missing or has another dtype or shape than a
            prepared map's.
        """
        try:
            shape = tuple(int(n) for n in stored_array(arrays, "shape", np.int64, None))
            nodes = stored_array(arrays, "nodes", np.int64, None)
            per_node = (nodes.shape[0],)
            forest = tile_forest(shape)
            sparse = SparseForest(
                forest=forest,
                shape=shape,
                default=float(stored_array(arrays, "default", np.float64, (1,))[0]),
                nodes=nodes,
                value=stored_array(arrays, "value", np.float64, per_node),
                delta_i_y=stored_array(arrays, "delta_i_y", np.float64, per_node),
                delta_i_x=stored_array(arrays, "delta_i_x", np.float64, per_node),
            )
            thresholds = ExpansionThresholds(
                beta_star=stored_array(arrays, "beta_star", np.float64, per_node),
                node_beta=stored_array(arrays, "node_beta", np.float64, per_node),
                order=stored_array(arrays, "order", np.int32, None),
                rank=stored_array(arrays, "rank", np.int32, per_node),
                sorted_finite=stored_array(arrays, "sorted_finite", np.float64, None),
                layout=forest,
            )
        except KeyError as exc:
            raise InvalidInputError("arrays", f"the array {exc.args[0]!r} is missing") from None
        return cls(sparse, thresholds)


def prepare_sparse(
    blocks: np.ndarray, values: np.ndarray, default: float, shape: tuple[int, ...]
) -> SparseMap:
    """:func:`sparse_forest` and its :func:`sparse_thresholds`; the same parameters."""
    forest = sparse_forest(blocks, values, default, shape)
    return SparseMap(forest, sparse_thresholds(forest))


@dataclass(frozen=True, eq=False)
class SparseFeasibility:
    """Where epsilon-feasible paths can go on a sparse map (Prop. 2, Cor. 1): the leaves of
    T_eps (every leaf free or an epsilon-obstacle throughout) and the free components.

    Attributes
    ----------
    leaves : ndarray of int64
        T_eps's real leaves, ascending ids.
    component : ndarray of int64
        Per leaf, its free component (1, 2, ...; face-connected free leaves), 0 for an
        epsilon-obstacle.
    """

    leaves: np.ndarray
    component: np.ndarray

    def component_of(self, cell: tuple[int, ...], sparse: SparseForest) -> int:
        """The free component holding a real cell, 0 for an epsilon-obstacle cell."""
        return int(self.component[holding_leaf(self.leaves, cell, sparse)])


_NOT_YET = SparseFeasibility(np.empty(0, dtype=np.int64), np.empty(0, dtype=np.int64))


def _feasibility(sparse: SparseForest, costs: SparseCosts) -> SparseFeasibility:
    """T_eps down from the tile roots (the mixed blocks split), and its free components."""

    def mixed(ids: np.ndarray) -> np.ndarray:
        return mixed_blocks(ids, costs.of(ids)[0], sparse)

    pure = np.sort(leaves_below(tile_roots(sparse), mixed, sparse))
    indptr, indices = face_graph(pure, sparse)
    free = costs.of(pure)[0] == 0
    return SparseFeasibility(pure, free_components(indptr, indices, free))


@dataclass(frozen=True, eq=False)
class SparseCosts:
    """Block costs (eq. 15) of a :class:`SparseForest` for one (epsilon, lambda): exact pairs
    ``(infeasible cells, feasible quanta)`` per explicit node, and one cell's for the rest
    (:class:`planner_core.costs.BlockCosts`'s meaning, its attributes where they agree).

    Attributes
    ----------
    infeasible, units : ndarray of int64
        Per explicit node (positions in :attr:`SparseForest.nodes`).
    cell_infeasible, cell_units : ndarray of int64
        Per explicit node, one of its cells' when it is uniform (0 when mixed).
    default_infeasible, default_units : int
        One default cell's.
    unit_floor : int
        The cheapest feasible cell, in quanta (0 when none is).
    params : CostParameters
    big_m, quantum : float
    feasibility : SparseFeasibility
        T_eps and the free components, for these costs' epsilon.
    layout : Forest
    shape : tuple of int
    """

    sparse: SparseForest
    infeasible: np.ndarray
    units: np.ndarray
    cell_infeasible: np.ndarray
    cell_units: np.ndarray
    default_infeasible: int
    default_units: int
    unit_floor: int
    params: CostParameters
    big_m: float
    quantum: float
    feasibility: SparseFeasibility

    @property
    def layout(self) -> Forest:
        return self.sparse.forest

    @property
    def nbytes(self) -> int:
        """Memory held by the tables and the free components."""
        held = (self.infeasible, self.units, self.cell_infeasible, self.cell_units)
        feasibility = (self.feasibility.leaves, self.feasibility.component)
        return sum(a.nbytes for a in held + feasibility)

    @property
    def shape(self) -> tuple[int, ...]:
        return self.sparse.shape

    def of(self, ids: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(infeasible, units)`` of any nodes, int64: an explicit node's own; otherwise its
        real volume of one cell's, that of its nearest explicit ancestor when that is
        uniform, the default's when there is none."""
        ids = np.asarray(ids, dtype=np.int64)
        at, explicit = self.sparse.positions(ids)
        volume = real_volumes(ids, self.sparse.forest, self.sparse.shape)
        infeasible = volume * self.default_infeasible
        units = volume * self.default_units
        infeasible[explicit] = self.infeasible[at[explicit]]
        units[explicit] = self.units[at[explicit]]
        inside = np.flatnonzero(~explicit & (ids >= forest_offsets(self.sparse.forest)[1]))
        above = ids[inside]
        while inside.size:  # up to the nearest explicit ancestor, if any
            above = forest_parents(above, self.sparse.forest)
            up, found = self.sparse.positions(above)
            uniform = found.copy()
            uniform[found] = ~np.isnan(self.sparse.value[up[found]])  # else: the default's
            held = inside[uniform]
            infeasible[held] = volume[held] * self.cell_infeasible[up[uniform]]
            units[held] = volume[held] * self.cell_units[up[uniform]]
            keep = ~found & (above >= forest_offsets(self.sparse.forest)[1])
            inside, above = inside[keep], above[keep]
        return infeasible, units

    def obstacle(self, ids: np.ndarray) -> np.ndarray:
        """Whether each block is an epsilon-obstacle (Prop. ``prop:vEpsAndObs``)."""
        return self.of(ids)[0] > 0

    def to_arrays(self) -> dict[str, np.ndarray]:
        """The table as named arrays (scalars as small arrays), for :meth:`from_arrays`."""
        params = self.params
        return {
            "infeasible": self.infeasible,
            "units": self.units,
            "cell_infeasible": self.cell_infeasible,
            "cell_units": self.cell_units,
            "defaults": np.array(
                [self.default_infeasible, self.default_units, self.unit_floor], dtype=np.int64
            ),
            "scales": np.array([self.big_m, self.quantum]),
            "params": np.array([params.epsilon, params.lambda1, params.lambda2]),
            "leaves": self.feasibility.leaves,
            "component": self.feasibility.component,
        }

    @classmethod
    def from_arrays(cls, arrays: Mapping[str, np.ndarray], sparse: SparseForest) -> SparseCosts:
        """Rebuild a table of ``sparse`` from :meth:`to_arrays`, without copying.

        Raises
        ------
        InvalidInputError
            ``field="arrays"``, if an array is missing or has another dtype or shape than a
            cost table's of that map.
        """
        per_node = (sparse.nodes.shape[0],)
        try:
            tables = [
                stored_array(arrays, name, np.int64, per_node)
                for name in ("infeasible", "units", "cell_infeasible", "cell_units")
            ]
            default_infeasible, default_units, unit_floor = (
                int(v) for v in stored_array(arrays, "defaults", np.int64, (3,))
            )
            big_m, quantum = (float(v) for v in stored_array(arrays, "scales", np.float64, (2,)))
            epsilon, lambda1, lambda2 = stored_array(arrays, "params", np.float64, (3,)).tolist()
            leaves = stored_array(arrays, "leaves", np.int64, None)
            feasibility = SparseFeasibility(
                leaves, stored_array(arrays, "component", np.int64, leaves.shape)
            )
        except KeyError as exc:
            raise InvalidInputError("arrays", f"the array {exc.args[0]!r} is missing") from None
        return cls(
            sparse,
            *tables,
            default_infeasible=default_infeasible,
            default_units=default_units,
            unit_floor=unit_floor,
            params=CostParameters(epsilon=epsilon, lambda1=lambda1, lambda2=lambda2),
            big_m=big_m,
            quantum=quantum,
            feasibility=feasibility,
        )


def sparse_costs(sparse: SparseForest, params: CostParameters) -> SparseCosts:
    """The block costs of every explicit node, summed exactly from the uniform ones up.

    A uniform node costs its real volume times its cell's cost; a mixed one the sum over
    its explicit children and its other cells (the default's), a depth at a time from the
    deepest.
    """
    quantum = cost_quantum(sparse.real_cells)
    nodes, forest = sparse.nodes, sparse.forest
    volume = real_volumes(nodes, forest, sparse.shape)
    uniform = ~np.isnan(sparse.value)
    cell_infeasible, cell_units = (
        a.astype(np.int64) for a in cell_tables(np.nan_to_num(sparse.value), params, quantum)
    )
    (default_infeasible,), (default_units,) = (
        a.astype(np.int64) for a in cell_tables(np.array([sparse.default]), params, quantum)
    )
    infeasible = np.where(uniform, volume * cell_infeasible, 0)
    units = np.where(uniform, volume * cell_units, 0)
    parent = listed_parents(nodes, forest)
    below = parent >= 0
    bounds = np.searchsorted(nodes, forest_offsets(forest))
    for depth in range(forest.levels - 1, -1, -1):
        at = np.arange(bounds[depth], bounds[depth + 1])
        mixed = at[~uniform[at]]
        children = np.arange(bounds[depth + 1], bounds[depth + 2])
        sums = []
        for values in (volume, infeasible, units):
            total = np.zeros(nodes.size, dtype=np.int64)
            np.add.at(total, parent[children], values[children])  # integers: exact
            sums.append(total[mixed])
        rest = volume[mixed] - sums[0]
        infeasible[mixed] = sums[1] + rest * default_infeasible
        units[mixed] = sums[2] + rest * default_units
    # The cheapest feasible cell, of the values covering a real cell: the largest uniform
    # explicit nodes' and, where they leave cells, the default's.
    largest = uniform & (volume > 0)
    largest[below] &= ~uniform[parent[below]]
    present = cell_units[largest]
    if int(volume[largest].sum()) < sparse.real_cells:
        present = np.append(present, default_units)
    feasible_units = present[present > 0]
    mixed = ~uniform
    cell_infeasible[mixed] = 0
    cell_units[mixed] = 0
    costs = SparseCosts(
        sparse=sparse,
        infeasible=infeasible,
        units=units,
        cell_infeasible=cell_infeasible,
        cell_units=cell_units,
        default_infeasible=int(default_infeasible),
        default_units=int(default_units),
        unit_floor=int(feasible_units.min()) if feasible_units.size else 0,
        params=params,
        big_m=params.big_m(int(np.prod(forest.level_shape(forest.levels)))),
        quantum=quantum,
        feasibility=_NOT_YET,
    )
    # T_eps and the free components are found with the costs of any node, made above.
    return dataclasses.replace(costs, feasibility=_feasibility(sparse, costs))
