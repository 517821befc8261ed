"""Grid, information tables, Q-tree thresholds and costs against the paper's definitions.

Every comparison is with the brute-force reference in ``tests/reference.py``,
which shares no code with planner_core.
"""

from __future__ import annotations

import math
import os
import subprocess
import sys
from concurrent.futures import ThreadPoolExecutor

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import (
    reference_block_cost,
    reference_cell_costs,
    reference_layout,
    reference_leaves,
    reference_qtree,
    reference_tables,
)
from strategies import betas, grids

from planner_core import (
    AnytimePlanner,
    BlockCosts,
    CostParameters,
    InvalidInputError,
    PlanningMap,
    PlanningProblem,
    block_costs,
    cell_costs,
    make_grid,
    occupancy_costs,
    prepare_map,
)
from planner_core.information import information_tables
from planner_core.numbering import level_offsets, node_blocks


def _blocks(ids: np.ndarray, layout) -> list[tuple[int, int, int]]:
    rows, cols, sizes = node_blocks(ids, layout)
    return sorted(zip(rows.tolist(), cols.tolist(), sizes.tolist(), strict=True))


@pytest.mark.parametrize(
    ("value", "where"),
    [(np.nan, (1, 2)), (1.5, (0, 3)), (-0.1, (2, 0)), (np.inf, (2, 3))],
)
def test_bad_values_name_the_first_offending_cell(value: float, where: tuple[int, int]) -> None:
    occ = np.zeros((3, 4))
    occ[where] = value
    occ[2, 3] = value  # a later offender must not be the one named
    with pytest.raises(ValueError, match=rf"\(row {where[0]}, col {where[1]}\)"):
        make_grid(occ)


@pytest.mark.parametrize("shape", [(0, 3), (3, 0), (4,), (2, 2, 2)])
def test_empty_or_not_two_dimensional_grids_are_refused(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match="non-empty 2-D"):
        make_grid(np.zeros(shape))


def test_prior_is_validated_and_normalised() -> None:
    with pytest.raises(ValueError, match="no mass"):
        make_grid(np.zeros((2, 2)), prior=np.zeros((2, 2)))
    with pytest.raises(ValueError, match=r"prior at \(row 0, col 1\)"):
        make_grid(np.zeros((2, 2)), prior=[[1, -1], [1, 1]])
    with pytest.raises(ValueError, match="shape"):
        make_grid(np.zeros((2, 2)), prior=np.ones((2, 3)))
    grid = make_grid(np.zeros((2, 2)), prior=[[1, 3], [0, 4]])
    assert grid.prior.sum() == pytest.approx(1.0)


@pytest.mark.parametrize(
    "shape", [(1, 1), (1, 2), (3, 5), (8, 8), (9, 2), (3, 17), (1, 8192), (64, 16384), (4096, 7)]
)
def test_tiles_match_the_reference_and_pad_less_than_four_times(shape: tuple[int, int]) -> None:
    grid = make_grid(np.zeros(shape))
    assert tuple(grid.layout) == reference_layout(*shape)
    assert grid.forest_cells < 4 * grid.real_cells or grid.real_cells == 1
    # Memory follows the real cells: fewer than 16/3 nodes per real cell.
    assert level_offsets(grid.layout)[-1] <= 16 / 3 * grid.real_cells


@settings(max_examples=80, deadline=None)
@given(grids(), st.booleans(), st.data())
def test_information_tables_match_the_definition(occ: np.ndarray, custom: bool, data) -> None:
    prior = None
    if custom:
        prior = data.draw(
            st.lists(st.sampled_from([0.0, 1.0, 2.5]), min_size=occ.size, max_size=occ.size)
        )
        prior = np.reshape(prior, occ.shape)
        if not prior.any():
            prior[0, 0] = 1.0
    grid = make_grid(occ, prior)
    tables = information_tables(grid)
    expected_y, expected_x = reference_tables(occ, prior)
    for depth in range(grid.levels):
        y, x = tables.at_depth(depth)
        np.testing.assert_allclose(y, expected_y[depth], rtol=1e-9, atol=1e-13)
        np.testing.assert_allclose(x, expected_x[depth], rtol=1e-9, atol=1e-13)
    # JS_pi <= H(pi): the relevant information never exceeds the split's entropy.
    assert np.all(tables.delta_i_y <= tables.delta_i_x * (1 + 1e-9) + 1e-15)


@settings(max_examples=100, deadline=None)
@given(grids(), st.lists(betas, min_size=1, max_size=6))
def test_threshold_cut_equals_recursive_q_tree_search(occ: np.ndarray, beta_list) -> None:
    pmap = prepare_map(occ)
    delta_y = [pmap.tables.at_depth(k)[0] for k in range(pmap.grid.levels)]
    delta_x = [pmap.tables.at_depth(k)[1] for k in range(pmap.grid.levels)]
    for beta in beta_list:
        expanded = reference_qtree(delta_y, delta_x, beta)
        expected = reference_leaves(expanded, pmap.grid.levels, *occ.shape)
        assert _blocks(pmap.leaves(beta), pmap.grid.layout) == expected
        assert pmap.thresholds.expanded_count(beta) == len(expanded)


@settings(max_examples=60, deadline=None)
@given(grids(), st.lists(betas, min_size=2, max_size=6))
def test_trees_are_nested_in_beta(occ: np.ndarray, beta_list) -> None:
    pmap = prepare_map(occ)
    previous: set[tuple[int, int, int]] | None = None
    for beta in sorted(beta_list):
        leaves = _blocks(pmap.leaves(beta), pmap.grid.layout)
        if previous is not None:
            # Every leaf of the larger tree lies inside a leaf of the smaller.
            for row, col, size in leaves:
                assert any(
                    r <= row and c <= col and row + size <= r + s and col + size <= c + s
                    for r, c, s in previous
                )
        previous = set(leaves)


@settings(max_examples=60, deadline=None)
@given(grids())
def test_beta_at_most_one_gives_the_tile_roots_alone(occ: np.ndarray) -> None:
    pmap = prepare_map(occ)
    assert pmap.leaves(1.0).tolist() == list(range(pmap.tile_rows * pmap.tile_cols))
    finite = pmap.thresholds.sorted_finite
    assert finite.size == 0 or finite[0] >= 1.0


@settings(max_examples=80, deadline=None)
@given(st.integers(0, 3), st.data())
def test_q_tree_reaches_t_w_iff_every_depth_l_minus_1_node_is_informative(levels, data) -> None:
    """Prop. thm:convQtreeSearch on unpadded 2^l x 2^l grids."""
    side = 1 << levels
    values = st.lists(st.sampled_from([0.0, 0.3, 1.0]), min_size=side * side, max_size=side * side)
    occ = np.reshape(data.draw(values), (side, side))
    pmap = prepare_map(occ)
    finite = pmap.thresholds.sorted_finite
    huge = 2.0 * finite[-1] if finite.size else 2.0
    reaches = pmap.leaves(huge).size == side * side
    if levels == 0:
        assert reaches
        return
    informative = bool(np.all(pmap.tables.at_depth(levels - 1)[0] > 0.0))
    assert reaches == informative


@settings(max_examples=80, deadline=None)
@given(
    grids(),
    st.sampled_from([0.0, 0.25, 0.5, 1.0]),
    st.sampled_from([0.001, 0.5, 1.0]),
    st.sampled_from([0.0, 0.3, 1.0]),
)
def test_costs_match_the_definitions(occ, epsilon, lambda1, lambda2) -> None:
    grid = make_grid(occ)
    params = CostParameters(epsilon, lambda1, lambda2)
    costs = block_costs(grid, params)
    expected_c, expected_m = reference_cell_costs(occ, epsilon, lambda1, lambda2)
    assert costs.big_m == expected_m
    np.testing.assert_array_equal(cell_costs(grid, params), expected_c)
    offsets = level_offsets(grid.layout)
    ids = np.arange(offsets[-1])
    rows, cols, sizes = node_blocks(ids, grid.layout)
    real = (rows < grid.height) & (cols < grid.width)
    value = costs.value()
    for node in ids[real]:
        r, c, s = int(rows[node]), int(cols[node]), int(sizes[node])
        block = expected_c[r : r + s, c : c + s]
        assert costs.cost(node) == pytest.approx(
            reference_block_cost(expected_c, r, c, s), rel=1e-12
        )
        # Prop. prop:vEpsAndObs, with the exactly rounded block sum: V(n) exceeds
        # lambda1 + epsilon lambda2 iff the block holds a cell with p > epsilon.
        holds_obstacle = bool((occ[r : r + s, c : c + s] > epsilon).any())
        assert (math.fsum(block.ravel()) / s**2 > params.feasible_bound) == holds_obstacle
        assert costs.obstacle(node) == holds_obstacle
    # Fact fact:vLeafsRelation: the recursive average of eq:defOfAbstractV equals
    # the block sum over 4^r(n).
    for depth in range(grid.levels):
        rows_k, cols_k = grid.layout.tile_rows << depth, grid.layout.tile_cols << depth
        part = value[offsets[depth] : offsets[depth + 1]].reshape(rows_k, cols_k)
        below = value[offsets[depth + 1] : offsets[depth + 2]]
        recursive = below.reshape(rows_k, 2, cols_k, 2).sum(axis=(1, 3)) / 4.0
        np.testing.assert_allclose(part, recursive, rtol=1e-12)


@settings(max_examples=30, deadline=None)
@given(grids(max_side=6), st.integers(1, 4), st.sampled_from([0.0, 0.5, 1.0]))
def test_voxel_costs_are_the_cell_costs_of_each_slice(occ, layers, epsilon) -> None:
    """eq. 3 per voxel: a volume's costs are those of its slices, each a 2-D map, with the
    impassable value given for the voxels above epsilon."""
    volume = np.stack([np.roll(occ, k, axis=0) for k in range(layers)])
    params = CostParameters(epsilon)
    costs = occupancy_costs(volume, params, np.inf)
    assert costs.shape == volume.shape
    for k in range(layers):
        expected, big_m = reference_cell_costs(volume[k], epsilon, params.lambda1, params.lambda2)
        np.testing.assert_array_equal(costs[k], np.where(expected == big_m, np.inf, expected))


@pytest.mark.parametrize(
    ("field", "kwargs"),
    [
        ("epsilon", {"epsilon": -0.1}),
        ("epsilon", {"epsilon": 1.5}),
        ("lambda1", {"lambda1": 0.0}),
        ("lambda1", {"lambda1": 1.1}),
        ("lambda2", {"lambda2": -1.0}),
        ("lambda2", {"lambda2": float("nan")}),
    ],
)
def test_cost_parameters_outside_problem_1_are_refused(field: str, kwargs: dict) -> None:
    with pytest.raises(ValueError, match=f"^{field} must be in"):
        CostParameters(**kwargs)


_CONCURRENT_PREPARE = """
import multiprocessing
from concurrent.futures import ThreadPoolExecutor
import numpy as np
from planner_core import prepare_map

def betas(occ):
    return prepare_map(occ).thresholds.beta_star

rng = np.random.default_rng(3)
grids = [rng.random((97, 130)) for _ in range(6)]
alone = [prepare_map(occ) for occ in grids]
with ThreadPoolExecutor(max_workers=6) as pool:
    together = list(pool.map(prepare_map, grids))
for a, b in zip(alone, together, strict=True):
    np.testing.assert_array_equal(a.tables.delta_i_y, b.tables.delta_i_y)
    np.testing.assert_array_equal(a.thresholds.beta_star, b.thresholds.beta_star)
    np.testing.assert_array_equal(a.uniform.sides, b.uniform.sides)
with multiprocessing.get_context("fork").Pool(1) as pool:
    forked = pool.map(betas, grids[:2])
for a, b in zip(alone, forked):
    np.testing.assert_array_equal(a.thresholds.beta_star, b)
"""


def test_maps_prepared_in_threads_and_forks_equal_those_prepared_alone() -> None:
    """Concurrent and forked preparations are safe and exact.

    In a child process, so that an abort (numba's workqueue layer on
    concurrent parallel kernels, libgomp in a forked child) fails the test
    rather than the run.
    """
    env = {k: v for k, v in os.environ.items() if k != "NUMBA_THREADING_LAYER"}
    done = subprocess.run(
        [sys.executable, "-c", _CONCURRENT_PREPARE],
        env=env,
        capture_output=True,
        text=True,
        timeout=120,
        check=False,
    )
    assert done.returncode == 0, done.stderr[-2000:]


def test_cost_tables_are_cached_per_parameter_set_and_bounded() -> None:
    pmap = prepare_map(np.random.default_rng(2).random((9, 20)))
    params = [CostParameters(epsilon) for epsilon in (0.1, 0.2, 0.3, 0.4, 0.5)]
    first = pmap.block_costs(params[0])
    assert pmap.block_costs(CostParameters(0.1)) is first
    made = {params[0]: first}
    for p in params[1:4]:
        made[p] = pmap.block_costs(p)
    assert pmap.block_costs(params[0]) is first  # used again: now the most recent
    made[params[4]] = pmap.block_costs(params[4])  # evicts params[1], the least recently used
    assert pmap.block_costs(params[0]) is first
    again = pmap.block_costs(params[1])
    assert again is not made[params[1]] and again.params == params[1]
    # Kept now: params 3, 4, 0 and the new table of 1 (2 went out for it).
    kept = [made[params[3]], made[params[4]], first, again]
    assert pmap.cached_nbytes == sum(table.nbytes for table in kept)
    expected = block_costs(pmap.grid, params[2])
    with ThreadPoolExecutor(max_workers=8) as pool:
        tables = list(pool.map(pmap.block_costs, [params[2]] * 16 + params * 3))
    for table in tables[:16]:
        np.testing.assert_array_equal(table.units, expected.units)
        np.testing.assert_array_equal(table.infeasible, expected.infeasible)


@pytest.mark.parametrize("shape", [(1, 1), (37, 50), (3, 17), (64, 5)])
def test_maps_and_cost_tables_round_trip_through_memory_mapped_files(tmp_path, shape) -> None:
    rng = np.random.default_rng(5)
    occ = rng.random(shape) * (rng.random(shape) < 0.7)
    prior = rng.random(shape) + 0.1 if shape[0] == 3 else None
    pmap = prepare_map(occ, prior)
    costs = pmap.block_costs(CostParameters(0.4, 0.01, 0.5))
    loaded = {}
    for kind, arrays in (("map", pmap.to_arrays()), ("costs", costs.to_arrays())):
        loaded[kind] = {}
        for name, array in arrays.items():
            path = tmp_path / f"{kind}-{name}.npy"
            np.save(path, array)
            loaded[kind][name] = np.load(path, mmap_mode="r")
    pmap2 = PlanningMap.from_arrays(loaded["map"])
    costs2 = BlockCosts.from_arrays(loaded["costs"])
    # No copies: the tables are the memory maps' own memory.
    assert np.shares_memory(pmap2.grid.occupancy, loaded["map"]["occupancy"])
    assert np.shares_memory(costs2.units, loaded["costs"]["units"])
    assert pmap2.nbytes == pmap.nbytes
    problem = PlanningProblem((0, 0), (shape[0] - 1, shape[1] - 1), costs.params)
    runs = [r.path.exact_cost for r in AnytimePlanner(pmap, problem, costs).refinements()]
    again = [r.path.exact_cost for r in AnytimePlanner(pmap2, problem, costs2).refinements()]
    assert again == runs


def test_stored_arrays_of_the_wrong_kind_are_refused() -> None:
    arrays = prepare_map(np.zeros((4, 6))).to_arrays()
    with pytest.raises(InvalidInputError, match="beta_star") as error:
        PlanningMap.from_arrays({**arrays, "beta_star": arrays["beta_star"].astype(np.float32)})
    assert error.value.field == "arrays"
    with pytest.raises(InvalidInputError, match="uniform_sides"):
        PlanningMap.from_arrays({k: v for k, v in arrays.items() if k != "uniform_sides"})
    with pytest.raises(InvalidInputError, match="layout"):
        PlanningMap.from_arrays({**arrays, "tile_cols": np.array(3)})
