"""planner_core in d dimensions (issue 23): octrees against the independent reference.

The reference (``tests/reference.py``) computes the tables, Q-tree search, the leaf graph
and the abstract and finest costs in any dimension with plain loops and scipy's Dijkstra;
here the numpy/numba code for a :class:`~planner_core.grid.VolumeGrid` is checked against
it in 3-D, and against the 2-D core when d = 2.
"""

from __future__ import annotations

import itertools

import numpy as np
import pytest
from scipy import ndimage

from planner_core import InfeasibleReason, StopReason, Termination
from planner_core.anytime import VolumePlanner, volume_refinements
from planner_core.budget import FINEST_SLICE
from planner_core.costs import CostParameters, block_costs, volume_block_costs
from planner_core.errors import InvalidInputError
from planner_core.finest import (
    RUNNING,
    SparseFinestSearch,
    sparse_finest_path,
    volume_finest_path,
)
from planner_core.graph import face_graph, holding_leaf
from planner_core.grid import VolumeGrid, finest_leaves, make_grid, make_volume, real_volumes
from planner_core.information import information_tables, volume_information_tables
from planner_core.numbering import forest_blocks, forest_children, forest_offsets, forest_parents
from planner_core.qtree import expansion_thresholds
from planner_core.search import volume_shortest_path
from planner_core.sparse import (
    SparseCosts,
    SparseMap,
    prepare_sparse,
    sparse_costs,
    sparse_forest,
    sparse_thresholds,
)
from planner_core.trees import MIXED_ON_PATH, TreeKind
from tests import reference as ref

BETAS = [0.05, 0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 10.0, 30.0, 100.0, 1e3, 1e4, 1e6]
SHAPES_3D = [(1, 1, 1), (2, 2, 2), (4, 4, 4), (5, 3, 6), (3, 7, 5), (8, 8, 8), (9, 4, 4)]
PARAMS = CostParameters()


def _occupancy(shape: tuple[int, ...], seed: int, free: float = 0.5) -> np.ndarray:
    """Random occupancies, with a share of exactly free cells so uniform blocks occur."""
    rng = np.random.default_rng(seed)
    occ = rng.uniform(size=shape)
    occ[rng.uniform(size=shape) < free] = 0.0
    return occ


def _assert_face_path(path, start: tuple[int, ...], goal: tuple[int, ...]) -> None:
    """A T_W path: unit cells from start to goal, each a face neighbour of the last."""
    steps = np.abs(np.diff(path.blocks[:, :-1], axis=0)).sum(axis=1)
    assert (steps == 1).all() and (path.blocks[:, -1] == 1).all()
    assert tuple(path.blocks[0, :-1]) == start and tuple(path.blocks[-1, :-1]) == goal


def _blocks(leaves: np.ndarray, grid: VolumeGrid) -> list[tuple[int, ...]]:
    corners, sizes = forest_blocks(leaves, grid.forest)
    return [
        tuple(int(v) for v in (*corner, size)) for corner, size in zip(corners, sizes, strict=True)
    ]


def _prepared(occ: np.ndarray, prior: np.ndarray | None = None):
    grid = make_volume(occ, prior)
    return grid, expansion_thresholds(volume_information_tables(grid))


@pytest.mark.parametrize("shape", SHAPES_3D)
@pytest.mark.parametrize("with_prior", [False, True])
def test_tables_equal_the_reference(shape, with_prior):
    occ = _occupancy(shape, seed=sum(shape))
    prior = np.random.default_rng(1).uniform(0.0, 3.0, size=shape) if with_prior else None
    grid = make_volume(occ, prior)
    tables = volume_information_tables(grid)
    y_ref, x_ref = ref.reference_tables(occ, prior)
    assert grid.levels == len(y_ref)
    for depth in range(grid.levels):
        y, x = tables.at_depth(depth)
        np.testing.assert_allclose(y, y_ref[depth], rtol=1e-12, atol=1e-15)
        np.testing.assert_allclose(x, x_ref[depth], rtol=1e-12, atol=1e-15)


@pytest.mark.parametrize("shape", SHAPES_3D)
def test_tree_leaves_equal_reference_qtree_search(shape):
    occ = _occupancy(shape, seed=7 + sum(shape))
    grid, thresholds = _prepared(occ)
    y_ref, x_ref = ref.reference_tables(occ)
    for beta in BETAS:
        expected = ref.reference_leaves(
            ref.reference_qtree(y_ref, x_ref, beta), grid.levels, *shape
        )
        assert sorted(_blocks(thresholds.leaves(beta, grid), grid)) == expected


def test_uniform_space_stays_one_block():
    occ = np.zeros((16, 16, 16))
    occ[3, 4, 5] = 0.9
    grid, thresholds = _prepared(occ)
    leaves = thresholds.leaves(1e9, grid)
    # One voxel differs: only the 4 nodes holding it open, 8 children each.
    assert leaves.size == 1 + 4 * 7
    _, sizes = forest_blocks(leaves, grid.forest)
    assert sizes.max() == 8 and (sizes == 1).sum() == 8


@pytest.mark.parametrize("shape", [(3, 5), (7, 12), (16, 16), (13, 9)])
def test_two_dimensions_are_the_2d_core(shape):
    """The d-generic code at d = 2 makes the 2-D core's tables, thresholds, trees and costs."""
    occ = _occupancy(shape, seed=3)
    volume, grid = make_volume(occ), make_grid(occ)
    tables, volume_tables = information_tables(grid), volume_information_tables(volume)
    np.testing.assert_allclose(volume_tables.delta_i_y, tables.delta_i_y, rtol=1e-13, atol=1e-16)
    np.testing.assert_array_equal(volume_tables.delta_i_x, tables.delta_i_x)
    np.testing.assert_array_equal(volume_tables.uniform, tables.uniform)
    thresholds = expansion_thresholds(tables)
    for beta in BETAS:
        assert sorted(_prepared(occ)[1].leaves(beta, volume)) == sorted(
            thresholds.leaves(beta, grid)
        )
    costs, volume_costs = block_costs(grid, PARAMS), volume_block_costs(volume, PARAMS)
    np.testing.assert_array_equal(volume_costs.infeasible, costs.infeasible)
    np.testing.assert_array_equal(volume_costs.units, costs.units)
    assert volume_costs.big_m == costs.big_m


def test_numbering_children_and_parents_invert():
    for forest in (
        make_volume(np.zeros((5, 3, 6))).forest,
        make_volume(np.zeros((8, 4, 4))).forest,
    ):
        offsets = forest_offsets(forest)
        interior = np.arange(offsets[forest.levels])
        children = forest_children(interior, forest)
        assert children.shape == (interior.size, 8)
        np.testing.assert_array_equal(
            forest_parents(children.ravel(), forest), np.repeat(interior, 8)
        )
        # Every node below the roots is exactly one node's child.
        np.testing.assert_array_equal(np.sort(children.ravel()), np.arange(offsets[1], offsets[-1]))
        corners, sizes = forest_blocks(children, forest)
        parent_corners, parent_sizes = forest_blocks(interior, forest)
        # Child c sits at its parent's corner plus the c-th corner of the unit cube.
        unit = np.array([[i, j, k] for i in (0, 1) for j in (0, 1) for k in (0, 1)])
        np.testing.assert_array_equal(
            corners, parent_corners[:, None, :] + unit[None, :, :] * sizes[..., None]
        )
        assert (parent_sizes[:, None] == 2 * sizes).all()


@pytest.mark.parametrize("shape", [(4, 4, 4), (5, 3, 6), (3, 7, 5), (8, 8, 8)])
def test_leaf_graph_is_face_adjacency(shape):
    occ = _occupancy(shape, seed=11)
    grid, thresholds = _prepared(occ)
    for beta in (1.0, 3.0, 30.0, 1e6):
        leaves = np.sort(thresholds.leaves(beta, grid))
        blocks = _blocks(leaves, grid)
        indptr, indices = face_graph(leaves, grid)
        edges = {
            frozenset((blocks[i], blocks[j]))
            for i in range(leaves.size)
            for j in indices[indptr[i] : indptr[i + 1]]
        }
        assert edges == ref.reference_leaf_edges(blocks, *shape)
        for cell in np.ndindex(*shape):
            *corner, size = blocks[holding_leaf(leaves, cell, grid)]
            assert all(c <= i < c + size for i, c in zip(cell, corner, strict=True))


@pytest.mark.parametrize("shape", [(4, 4, 4), (5, 3, 6), (3, 7, 5), (8, 8, 8), (9, 4, 4)])
@pytest.mark.parametrize("free", [0.3, 0.6])
def test_abstract_paths_theorem_1_and_proposition_2(shape, free):
    """At every beta: J is the reference's optimum; it never rises as the tree grows, each
    tree refining the last (Theorem 1); J < M exactly when every block of the path is
    epsilon-feasible (Prop. 2); the finest tree's J is the 6-connected optimum (scipy)."""
    occ = _occupancy(shape, seed=int(100 * free) + sum(shape), free=free)
    grid, thresholds = _prepared(occ)
    costs = volume_block_costs(grid, PARAMS)
    cell_costs, big_m = ref.reference_cell_costs(
        occ, PARAMS.epsilon, PARAMS.lambda1, PARAMS.lambda2
    )
    assert costs.big_m == pytest.approx(big_m, rel=1e-15)
    start, goal = (0,) * 3, tuple(n - 1 for n in shape)
    leaves = thresholds.leaves(BETAS[0], grid)
    last = None
    for beta in BETAS:
        kept, created = thresholds.grow(leaves, thresholds.expanded_count(beta), grid)
        leaves = np.concatenate([kept, created])
        assert sorted(leaves) == sorted(thresholds.leaves(beta, grid))
        path, settled = volume_shortest_path(leaves, costs, grid, start, goal)
        blocks = _blocks(leaves, grid)
        assert path.cost == pytest.approx(
            ref.reference_abstract_cost(blocks, cell_costs, start, goal), rel=1e-12
        )
        assert 1 <= settled <= leaves.size
        if last is not None:
            assert path.exact_cost <= last  # exact pairs: (infeasible cells, quanta)
        last = path.exact_cost
        path_blocks = [tuple(int(v) for v in b) for b in path.blocks]
        assert path.feasible == (path.cost < costs.big_m)
        assert path.feasible == ref.reference_is_eps_feasible(occ, PARAMS.epsilon, path_blocks)
    finest, _ = volume_shortest_path(finest_leaves(grid), costs, grid, start, goal)
    assert finest.cost == pytest.approx(
        ref.reference_finest_cost(cell_costs, start, goal), rel=1e-12
    )
    assert finest.exact_cost <= last


def test_optimum_on_64_cubed_equals_scipy():
    """A 64^3 voxel map (262,144 cells) with walls and noise: the finest tree's optimum is
    the 6-connected Dijkstra optimum of scipy, and its path is made of face neighbours."""
    rng = np.random.default_rng(64)
    occ = rng.uniform(0.0, 0.3, size=(64, 64, 64))
    occ[20, :, :60] = 1.0  # walls with a gap the path must find
    occ[44, 4:, :] = 1.0
    grid = make_volume(occ)
    costs = volume_block_costs(grid, PARAMS)
    cell_costs, _ = ref.reference_cell_costs(occ, PARAMS.epsilon, PARAMS.lambda1, PARAMS.lambda2)
    start, goal = (2, 60, 3), (62, 1, 61)
    path, _ = volume_shortest_path(finest_leaves(grid), costs, grid, start, goal)
    assert path.feasible
    assert path.cost == pytest.approx(ref.reference_finest_cost(cell_costs, start, goal), rel=1e-12)
    steps = np.abs(np.diff(path.blocks[:, :3], axis=0)).sum(axis=1)
    assert (steps == 1).all() and (path.blocks[:, 3] == 1).all()
    assert tuple(path.blocks[0, :3]) == start and tuple(path.blocks[-1, :3]) == goal


def test_volume_inputs_are_checked_naming_the_voxel():
    occ = np.zeros((3, 4, 5))
    occ[1, 2, 3] = 1.5
    with pytest.raises(InvalidInputError) as caught:
        make_volume(occ)
    assert caught.value.field == "occupancy" and caught.value.cell == (1, 2, 3)
    assert "(x 1, y 2, z 3)" in caught.value.reason
    with pytest.raises(InvalidInputError) as caught:
        make_volume(np.zeros(4))
    assert caught.value.field == "occupancy"
    with pytest.raises(InvalidInputError) as caught:
        make_volume(np.zeros((2, 2, 2)), prior=np.zeros((2, 2, 2)))
    assert caught.value.field == "prior"
    grid, thresholds = _prepared(np.zeros((3, 4, 5)))
    costs = volume_block_costs(grid, PARAMS)
    sparse = sparse_forest(np.zeros((0, 4), dtype=np.int64), np.zeros(0), 0.0, (3, 4, 5))
    maps = [(grid, thresholds, costs)]
    maps.append((sparse, sparse_thresholds(sparse), sparse_costs(sparse, PARAMS)))
    for field, start, goal in (("start", (3, 0, 0), (0, 0, 0)), ("goal", (0, 0, 0), (0, 4))):
        for planned in maps:
            with pytest.raises(InvalidInputError) as caught:
                next(volume_refinements(*planned, start, goal))
            assert caught.value.field == field


@pytest.mark.parametrize("shape", [(8, 8, 8), (16, 9, 12), (32, 32, 32), (24, 40)])
def test_anytime_loop_refines_to_the_scipy_optimum(shape):
    """Each refinement's tree refines the last and J never rises (Theorem 1): it falls
    strictly between trees of the schedule (a tree no cheaper is not yielded), and T_W may
    only confirm the last cost; J < M exactly when the path is epsilon-feasible and then
    stays so (Prop. 2); the last is T_W's optimum, the 6-connected (4-connected in 2-D)
    optimum of scipy, marked optimal, and only it."""
    rng = np.random.default_rng(sum(shape))
    occ = rng.uniform(0.0, 0.4, size=shape) * (rng.uniform(size=shape) < 0.5)
    occ[shape[0] // 2, 1:] = 0.95  # a wall, open at one end
    grid, thresholds = _prepared(occ)
    costs = volume_block_costs(grid, PARAMS)
    start, goal = (0,) * len(shape), tuple(n - 1 for n in shape)
    refinements = list(volume_refinements(grid, thresholds, costs, start, goal))
    assert len(refinements) >= 2
    for before, after in itertools.pairwise(refinements):
        if after.optimal:
            assert after.path.exact_cost <= before.path.exact_cost
        else:
            assert after.path.exact_cost < before.path.exact_cost
        assert after.elapsed >= before.elapsed
        if before.path.feasible:
            assert after.path.feasible
        # A refinement: every leaf after lies inside one leaf before.
        corners, sizes = forest_blocks(after.leaves, grid.forest)
        old = np.sort(before.leaves)
        holders = [holding_leaf(old, tuple(corner), grid) for corner in corners]
        _, old_sizes = forest_blocks(old[holders], grid.forest)
        assert (sizes <= old_sizes).all()
    for refinement in refinements:
        assert refinement.path.feasible == (refinement.path.cost < costs.big_m)
        assert refinement.optimal == (refinement.tree.kind == TreeKind.T_W)
        assert refinement.vertices == refinement.leaves.size
        assert refinement.epsilon_obstacles == int(costs.obstacle(refinement.leaves).sum())
    last = refinements[-1]
    cell_costs, _ = ref.reference_cell_costs(occ, PARAMS.epsilon, PARAMS.lambda1, PARAMS.lambda2)
    assert last.optimal and last.vertices == grid.real_cells
    assert last.path.cost == pytest.approx(ref.reference_finest_cost(cell_costs, start, goal))
    assert last.path.feasible
    steps = np.abs(np.diff(last.path.blocks[:, :-1], axis=0)).sum(axis=1)
    assert (steps == 1).all()


@pytest.mark.parametrize("wall", ["closed", "start inside"])
def test_anytime_loop_without_a_feasible_path(wall):
    """With no feasible path every refinement costs at least M (Prop. 2) and J still never
    rises; the rule stops once the path runs through epsilon-pure blocks only, and T_W's
    optimum is the reference's (the fewest obstacle cells, then the cheapest)."""
    occ = _occupancy((12, 10, 9), seed=5, free=0.7) * 0.4
    start, goal = (0, 0, 0), (11, 9, 8)
    if wall == "closed":
        occ[6] = 0.9  # no way around
    else:
        occ[start] = 0.8
    grid, thresholds = _prepared(occ)
    costs = volume_block_costs(grid, PARAMS)
    refinements = list(volume_refinements(grid, thresholds, costs, start, goal))
    assert all(not r.path.feasible and r.path.cost >= costs.big_m for r in refinements)
    assert [r.path.exact_cost for r in refinements] == sorted(
        (r.path.exact_cost for r in refinements), reverse=True
    )
    assert any(r.tree.rule == MIXED_ON_PATH for r in refinements)
    cell_costs, _ = ref.reference_cell_costs(occ, PARAMS.epsilon, PARAMS.lambda1, PARAMS.lambda2)
    optimum = ref.reference_finest_cost(cell_costs, start, goal)
    assert refinements[-1].optimal
    assert refinements[-1].path.cost == pytest.approx(optimum, rel=1e-12)
    assert refinements[-1].path.exact_cost[0] == 1  # one wall layer, or the start alone


def _block_map(shape: tuple[int, ...], default: float, seed: int, tries: int = 60):
    """Random disjoint aligned blocks (sides 1 to 8, some past the box's far faces) with
    their values, and the dense occupancy they make."""
    rng = np.random.default_rng(seed)
    occ = np.full(shape, default)
    taken = np.zeros(shape, dtype=bool)
    blocks, values = [], []
    for _ in range(tries):
        log_side = int(rng.integers(0, 4))
        side = 1 << log_side
        corner = tuple(int(rng.integers(0, n)) // side * side for n in shape)
        cube = tuple(slice(c, c + side) for c in corner)
        if taken[cube].any():
            continue
        taken[cube] = True
        value = float(rng.choice([0.0, 0.2, 0.9, 1.0, rng.uniform()]))
        occ[cube] = value
        blocks.append((*corner, log_side))
        values.append(value)
    return np.array(blocks, dtype=np.int64), np.array(values), occ


@pytest.mark.parametrize("shape", [(8, 8, 8), (5, 3, 6), (16, 9, 12), (13, 13, 7), (6, 10)])
@pytest.mark.parametrize("default", [0.0, 0.3])
def test_sparse_forest_is_the_dense_one(shape, default):
    """The explicit nodes (the blocks and their ancestors) carry the dense tables and
    thresholds; every other real node is uniform, never expanded; the trees are the same
    at every beta; memory is per explicit node."""
    blocks, values, occ = _block_map(shape, default, seed=sum(shape) + int(10 * default))
    sparse = sparse_forest(blocks, values, default, shape)
    grid, thresholds = _prepared(occ)
    tables = volume_information_tables(grid)
    n_interior = tables.delta_i_y.size
    interior = sparse.nodes < n_interior
    ids = sparse.nodes[interior]
    np.testing.assert_allclose(sparse.delta_i_y[interior], tables.delta_i_y[ids], atol=1e-14)
    mixed = interior & np.isnan(sparse.value)
    assert not tables.uniform[sparse.nodes[mixed]].any()
    assert tables.uniform[sparse.nodes[interior & ~np.isnan(sparse.value)]].all()
    np.testing.assert_allclose(
        sparse.delta_i_x[mixed], tables.delta_i_x[sparse.nodes[mixed]], atol=1e-14
    )
    others = np.setdiff1d(np.arange(n_interior), sparse.nodes)
    others = others[real_volumes(others, grid.forest, grid.shape) > 0]
    assert tables.uniform[others].all() and np.isinf(thresholds.beta_star[others]).all()
    listed = sparse_thresholds(sparse)
    np.testing.assert_allclose(listed.beta_star[interior], thresholds.beta_star[ids], rtol=1e-12)
    for beta in BETAS:
        assert sorted(listed.leaves(beta, sparse)) == sorted(thresholds.leaves(beta, grid))
    assert sparse.nbytes == 32 * sparse.nodes.size


def test_sparse_blocks_larger_than_a_tile_are_cut():
    """A block of side 8 on a map whose tiles have side 2 is the tiles it covers."""
    shape = (3, 9, 4)
    blocks = np.array([[0, 0, 0, 3]])
    sparse = sparse_forest(blocks, np.array([0.7]), 0.0, shape)
    occ = np.zeros(shape)
    occ[:, :8, :] = 0.7
    grid, thresholds = _prepared(occ)
    listed = sparse_thresholds(sparse)
    for beta in BETAS:
        assert sorted(listed.leaves(beta, sparse)) == sorted(thresholds.leaves(beta, grid))
    for bad, value in (
        (blocks, 1.5),  # not a probability
        (np.array([[1, 0, 0, 1]]), 0.5),  # side 2 at an odd corner
        (np.array([[3, 0, 0, 0]]), 0.5),  # outside the map
        (np.array([[0, 0, 0, 1], [1, 1, 1, 0]]), 0.5),  # one inside the other
        (np.array([[2, 2, 2, 0], [2, 2, 2, 0]]), 0.5),  # twice
    ):
        with pytest.raises(InvalidInputError) as caught:
            sparse_forest(bad, np.full(len(bad), value), 0.0, shape)
        assert caught.value.field == "occupancy"


@pytest.mark.parametrize("shape", [(8, 8, 8), (16, 9, 12), (13, 13, 7), (6, 10)])
@pytest.mark.parametrize("default", [0.0, 0.3, 0.8])
def test_sparse_costs_searches_and_loop_are_the_dense_ones(shape, default):
    """A sparse map's block costs are the dense ones, exactly, for every node; its T_W
    search (labels in hash maps) finds the scipy optimum; the loop on it refines as the
    dense loop does (Theorem 1, Prop. 2) and ends at the same optimum."""
    blocks, values, occ = _block_map(shape, default, seed=3 * sum(shape) + int(10 * default))
    sparse = sparse_forest(blocks, values, default, shape)
    grid = make_volume(occ)
    dense = volume_block_costs(grid, PARAMS)
    costs = sparse_costs(sparse, PARAMS)
    every = np.arange(dense.infeasible.size)
    real = every[real_volumes(every, grid.forest, grid.shape) > 0]
    infeasible, units = costs.of(real)
    np.testing.assert_array_equal(infeasible, dense.infeasible[real])
    np.testing.assert_array_equal(units, dense.units[real])
    assert (costs.big_m, costs.quantum, costs.unit_floor) == (
        dense.big_m,
        dense.quantum,
        dense.unit_floor,
    )
    cell_costs, _ = ref.reference_cell_costs(occ, PARAMS.epsilon, PARAMS.lambda1, PARAMS.lambda2)
    rng = np.random.default_rng(sum(shape))
    for _ in range(3):
        start, goal = (tuple(int(rng.integers(0, n)) for n in shape) for _ in range(2))
        path, settled = sparse_finest_path(costs, start, goal)
        assert path.cost == pytest.approx(ref.reference_finest_cost(cell_costs, start, goal))
        assert path.feasible == (path.cost < costs.big_m) and settled > 0
        _assert_face_path(path, start, goal)
        refinements = list(
            volume_refinements(sparse, sparse_thresholds(sparse), costs, start, goal)
        )
        exact = [r.path.exact_cost for r in refinements]
        assert exact == sorted(exact, reverse=True)
        assert all(r.path.feasible == (r.path.cost < costs.big_m) for r in refinements)
        assert refinements[-1].optimal and refinements[-1].path.exact_cost == path.exact_cost
        assert refinements[-1].vertices == grid.real_cells
        assert refinements[-1].epsilon_obstacles == int((occ > PARAMS.epsilon).sum())
        for refinement in refinements[:-1]:
            blocks_now = _blocks(refinement.leaves, grid)
            assert refinement.path.cost == pytest.approx(
                ref.reference_abstract_cost(blocks_now, cell_costs, start, goal), rel=1e-12
            )


def _wall_map(shape: tuple[int, int, int], gap: bool) -> tuple[np.ndarray, np.ndarray]:
    """Blocks of one voxel each: a wall across x = n/2 (with a 2 x 2 hole at the far
    corner when ``gap``)."""
    x = shape[0] // 2
    wall = np.zeros(shape[1:], dtype=bool)
    wall[:, :] = True
    if gap:
        wall[-2:, -2:] = False
    cells = np.argwhere(wall)
    blocks = np.column_stack([np.full(len(cells), x), cells, np.zeros(len(cells), dtype=int)])
    return blocks, np.ones(len(cells))


def test_sparse_loop_races_the_finest_search():
    """On a sparse map the T_W search advances before each tree by about the tree's work
    (its leaves), after a head start: in open space it ends first and is the only
    refinement; behind a wall it needs more, the trees' paths come first, and J still
    never rises to the optimum."""
    shape = (64, 64, 64)
    open_blocks = np.array([[40, 5, 5, 0]])
    sparse = sparse_forest(open_blocks, np.ones(1), 0.0, shape)
    costs = sparse_costs(sparse, PARAMS)
    start, goal = (1, 60, 2), (62, 3, 61)
    refinements = list(volume_refinements(sparse, sparse_thresholds(sparse), costs, start, goal))
    assert [r.optimal for r in refinements] == [True]
    assert (
        refinements[0].path.exact_cost[0] == 0
        and len(refinements[0].path.nodes) == 1 + 61 + 57 + 59
    )

    blocks, values = _wall_map(shape, gap=True)
    sparse = sparse_forest(blocks, values, 0.0, shape)
    costs = sparse_costs(sparse, PARAMS)
    start, goal = (10, 2, 2), (54, 3, 3)  # the hole is at y, z in {62, 63}
    refinements = list(volume_refinements(sparse, sparse_thresholds(sparse), costs, start, goal))
    search = SparseFinestSearch(costs, start, goal)
    assert search.advance(FINEST_SLICE) == RUNNING  # more than one slice
    assert not refinements[0].optimal and refinements[-1].optimal
    assert any(r.path.feasible and not r.optimal for r in refinements)
    exact = [r.path.exact_cost for r in refinements]
    assert exact == sorted(exact, reverse=True)
    optimum, _ = sparse_finest_path(costs, start, goal)
    assert refinements[-1].path.exact_cost == optimum.exact_cost
    # Around the wall through the hole: 44 steps in x, 60 + 59 in each of y and z.
    assert len(optimum.nodes) == 1 + 44 + 2 * (60 + 59)


def test_sparse_search_with_an_obstacle_end_does_not_flood():
    """A goal inside an obstacle has no feasible path: the least-obstacle search runs at
    once (it enters the obstacle once), without flooding the free space first."""
    shape = (64, 64, 64)
    blocks, values = _wall_map(shape, gap=False)
    sparse = sparse_forest(blocks, values, 0.0, shape)
    costs = sparse_costs(sparse, PARAMS)
    path, settled = sparse_finest_path(costs, (2, 2, 2), (32, 2, 2))
    assert path.exact_cost[0] == 1 and not path.feasible
    assert len(path.nodes) == 31  # straight in
    assert settled < 64 * 64  # the free side holds 32 x 64 x 64 cells


@pytest.mark.parametrize("seed", range(6))
def test_finest_searches_into_obstacles_are_optimal(seed):
    """Goals (and starts) inside epsilon-obstacles: both T_W searches, dense and sparse,
    find the reference's least-obstacle optimum (the fewest obstacle cells, then the
    cheapest), whose last cell carries no units: the estimate must allow for it."""
    shape = (12, 10, 9)
    blocks, values, occ = _block_map(shape, 0.2, seed=100 + seed, tries=120)
    grid = make_volume(occ)
    dense = volume_block_costs(grid, PARAMS)
    costs = sparse_costs(sparse_forest(blocks, values, 0.2, shape), PARAMS)
    cell_costs, _ = ref.reference_cell_costs(occ, PARAMS.epsilon, PARAMS.lambda1, PARAMS.lambda2)
    walls = np.argwhere(occ > PARAMS.epsilon)
    free = np.argwhere(occ <= PARAMS.epsilon)
    rng = np.random.default_rng(seed)
    for ends in ((free, walls), (walls, walls), (walls, free)):
        start, goal = (tuple(int(v) for v in e[rng.integers(len(e))]) for e in ends)
        expected = ref.reference_finest_cost(cell_costs, start, goal)
        for path, _ in (
            volume_finest_path(dense, grid, start, goal),
            sparse_finest_path(costs, start, goal),
        ):
            assert path.cost == pytest.approx(expected, rel=1e-12)


@pytest.mark.parametrize("seed", range(4))
def test_sparse_free_components_are_scipys(seed):
    """T_eps's leaves partition the cells into pure blocks, and two free cells share a
    component exactly when scipy's labelling of the 6-connected free voxels says so."""
    shape = (16, 9, 12)
    blocks, values, occ = _block_map(shape, 0.0, seed=200 + seed, tries=150)
    sparse = sparse_forest(blocks, values, 0.0, shape)
    feasibility = sparse_costs(sparse, PARAMS).feasibility
    free = occ <= PARAMS.epsilon
    expected, _ = ndimage.label(free, structure=ndimage.generate_binary_structure(3, 1))
    found = np.array(
        [feasibility.component_of(cell, sparse) for cell in np.ndindex(*shape)]
    ).reshape(shape)
    assert ((found == 0) == ~free).all()
    pairs = np.unique(np.stack([expected[free], found[free]], axis=1), axis=0)
    # One-to-one: each scipy label is one of ours and back.
    assert len(np.unique(pairs[:, 0])) == len(np.unique(pairs[:, 1])) == len(pairs)
    volumes = real_volumes(feasibility.leaves, sparse.forest, shape)
    assert volumes.sum() == occ.size


def test_sparse_search_into_a_closed_pocket_does_not_flood():
    """A goal in free space walled off from the start has no feasible path: the ends lie in
    two free components, so the least-obstacle search runs at once, not after a feasible
    search has flooded the start's component."""
    shape = (64, 64, 64)
    shell = np.zeros(shape, dtype=bool)
    shell[40:47, 40:47, 40:47] = True
    shell[41:46, 41:46, 41:46] = False  # a hollow box, the goal inside
    cells = np.argwhere(shell)
    blocks = np.column_stack([cells, np.zeros(len(cells), dtype=int)])
    sparse = sparse_forest(blocks, np.ones(len(cells)), 0.0, shape)
    costs = sparse_costs(sparse, PARAMS)
    start, goal = (2, 2, 2), (43, 43, 43)
    assert costs.feasibility.component_of(start, sparse) != costs.feasibility.component_of(
        goal, sparse
    )
    path, settled = sparse_finest_path(costs, start, goal)
    assert path.exact_cost[0] == 1 and not path.feasible
    assert settled < 64**3 // 8


def test_the_volume_planner_stops_where_its_termination_says():
    """VolumePlanner is volume_steps under a Termination: the whole run says optimal; a
    refinement cap stops after that many; a cancel stops at the next slice, and every step
    it made before is one of the whole run's."""
    shape = (64, 64, 64)
    blocks, values = _wall_map(shape, gap=True)
    sparse = sparse_forest(blocks, values, 0.0, shape)
    thresholds, costs = sparse_thresholds(sparse), sparse_costs(sparse, PARAMS)
    start, goal = (10, 2, 2), (54, 3, 3)
    whole = VolumePlanner(sparse, thresholds, costs, start, goal)
    steps = list(whole.steps())
    refinements = [s for s in steps if s is not None]
    assert whole.stop_reason == StopReason.OPTIMAL and refinements[-1].optimal
    assert None in steps  # the T_W search's slices
    assert [r.path.exact_cost for r in refinements] == [
        r.path.exact_cost for r in volume_refinements(sparse, thresholds, costs, start, goal)
    ]

    capped = VolumePlanner(sparse, thresholds, costs, start, goal)
    first_two = [s for s in capped.steps(Termination(max_refinements=2)) if s is not None]
    assert capped.stop_reason == StopReason.MAX_REFINEMENTS
    assert [r.path.exact_cost for r in first_two] == [r.path.exact_cost for r in refinements[:2]]

    polls = iter(range(10**6))
    cancelled = VolumePlanner(sparse, thresholds, costs, start, goal)
    made = list(cancelled.steps(Termination(cancelled=lambda: next(polls) >= 3)))
    assert cancelled.stop_reason == StopReason.CANCELLED

    def costs_of(made_steps: list) -> list:
        return [None if s is None else s.path.exact_cost for s in made_steps]

    assert costs_of(made) == costs_of(steps[:4]) and len(made) == 4  # checked after each step


def test_an_infeasible_sparse_problem_says_which_end_is_at_fault():
    shape = (32, 32, 32)
    blocks, values = _wall_map(shape, gap=False)
    sparse = sparse_forest(blocks, values, 0.0, shape)
    thresholds, costs = sparse_thresholds(sparse), sparse_costs(sparse, PARAMS)
    cases = {
        ((16, 0, 0), (30, 1, 1)): ("start", InfeasibleReason.START_OCCUPIED),
        ((1, 1, 1), (16, 5, 5)): ("goal", InfeasibleReason.GOAL_OCCUPIED),
        ((1, 1, 1), (30, 1, 1)): ("goal", InfeasibleReason.UNREACHABLE),
    }
    for (start, goal), (end, reason) in cases.items():
        last = list(volume_refinements(sparse, thresholds, costs, start, goal))[-1]
        assert last.optimal and not last.path.feasible
        assert (last.infeasibility.end, last.infeasibility.reason) == (end, reason)
    feasible = list(volume_refinements(sparse, thresholds, costs, (1, 1, 1), (2, 2, 2)))[-1]
    assert feasible.path.feasible and feasible.infeasibility is None


@pytest.mark.parametrize(
    ("start", "goal"),
    [
        ((10, 2, 2), (54, 3, 3)),  # around the wall, through its hole
        ((5, 40, 20), (50, 10, 30)),
        ((0, 0, 0), (63, 63, 63)),  # corner to corner, the hole on the way
        ((20, 20, 20), (21, 28, 17)),  # both inside one free block
    ],
)
def test_the_sparse_search_crosses_uniform_blocks_in_one_move(start, goal):
    """Inside a free uniform block every path between two cells costs its L1 length, so
    the sparse T_W search settles the blocks' surfaces (and the ends), crossing each block
    in one move: the cell-by-cell A*'s optimum, on a fraction of its cells."""
    occ = np.zeros((64, 64, 64))
    occ[32, :, :] = 1.0
    occ[32, 60:, 60:] = 0.0
    cells = np.argwhere(occ > 0)
    blocks = np.column_stack([cells, np.zeros(len(cells), dtype=np.int64)])
    sparse = sparse_forest(blocks, np.ones(len(cells)), 0.0, occ.shape)
    path, settled = sparse_finest_path(sparse_costs(sparse, PARAMS), start, goal)
    grid = make_volume(occ)
    cell_path, cell_settled = volume_finest_path(
        volume_block_costs(grid, PARAMS), grid, start, goal
    )
    assert path.feasible and path.exact_cost == cell_path.exact_cost
    _assert_face_path(path, start, goal)
    assert settled * 4 < cell_settled


def test_a_sparse_map_and_its_costs_come_back_from_their_arrays():
    """to_arrays / from_arrays: the same tables (no copy), the same refinements; a missing
    or mistyped array is refused naming ``arrays``."""
    shape = (24, 16, 12)
    blocks, values = _wall_map(shape, gap=True)
    prepared = prepare_sparse(blocks, values, 0.0, shape)
    costs = sparse_costs(prepared.forest, PARAMS)
    arrays, cost_arrays = prepared.to_arrays(), costs.to_arrays()
    again = SparseMap.from_arrays(arrays)
    again_costs = SparseCosts.from_arrays(cost_arrays, again.forest)
    assert np.shares_memory(again.forest.nodes, arrays["nodes"])
    assert again_costs.params == costs.params and again.forest.shape == shape
    ends = (2, 2, 2), (21, 3, 3)

    def exact(sparse_map: SparseMap, table: SparseCosts) -> list:
        refinements = volume_refinements(sparse_map.forest, sparse_map.thresholds, table, *ends)
        return [(r.tree, r.vertices, r.path.exact_cost) for r in refinements]

    assert exact(again, again_costs) == exact(prepared, costs)
    with pytest.raises(InvalidInputError) as missing:
        SparseMap.from_arrays({k: v for k, v in arrays.items() if k != "rank"})
    assert missing.value.field == "arrays" and "'rank'" in missing.value.reason
    with pytest.raises(InvalidInputError) as mistyped:
        SparseCosts.from_arrays({**cost_arrays, "units": cost_arrays["units"][:-1]}, again.forest)
    assert mistyped.value.field == "arrays" and "units" in mistyped.value.reason
