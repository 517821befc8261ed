"""A patched map equals the map prepared afresh on the patched grid (issue 22, item 2).

After any sequence of patches, :meth:`PlanningMap.patched` must give the tables
:func:`prepare_map` gives on the patched grid: the integer and boolean tables (block
costs, epsilon-obstacle counts, uniform and pure blocks, free components, the
information tables' sums) exactly, ``beta_n`` and ``beta*`` up to rounding (they are the
same minimum ratio summed in another order), the expansion order sorted by (beta*, id),
and every tree and the optimum the same.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp
from reference import assert_same_components, reference_cell_costs, reference_finest_cost
from scipy import ndimage
from strategies import blocky_grids, grids

from planner_core import (
    AnytimePlanner,
    BlockCosts,
    CostParameters,
    InvalidInputError,
    PlanningMap,
    PlanningProblem,
    plan,
    prepare_map,
)
from planner_core.costs import patched_costs
from planner_core.feasibility import _relabel_patch
from planner_core.qtree import NEVER

PARAMS = (CostParameters(), CostParameters(epsilon=0.3, lambda1=0.01, lambda2=0.5))
_ROUNDED = {"beta_star", "node_beta", "sorted_finite"}
_ORDERED = {"order", "rank"}

_PATCH_VALUES = st.one_of(
    st.sampled_from([0.0, 0.0, 0.1, 0.5, 1.0]),
    st.floats(min_value=0.0, max_value=1.0, allow_nan=False),
)


@st.composite
def patches(draw: st.DrawFn, shape: tuple[int, int]) -> tuple[int, int, np.ndarray]:
    """A rectangle inside the map with new values: constant or arbitrary."""
    height, width = shape
    top, left = draw(st.integers(0, height - 1)), draw(st.integers(0, width - 1))
    rows = draw(st.integers(1, height - top))
    cols = draw(st.integers(1, width - left))
    if draw(st.booleans()):
        values = np.full((rows, cols), draw(_PATCH_VALUES))
    else:
        values = draw(hnp.arrays(np.float64, (rows, cols), elements=_PATCH_VALUES))
    return top, left, values


def _assert_same_map(patched, fresh) -> None:
    got, want = patched.to_arrays(), fresh.to_arrays()
    assert got.keys() == want.keys()
    for name in want.keys() - _ROUNDED - _ORDERED:
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    for name in _ROUNDED:
        np.testing.assert_array_equal(np.isinf(got[name]), np.isinf(want[name]), err_msg=name)
        np.testing.assert_allclose(got[name], want[name], rtol=1e-12, atol=0, err_msg=name)
    # The order is the finite nodes sorted by (beta*, id), and rank its inverse.
    order = got["order"]
    np.testing.assert_array_equal(np.sort(order), np.sort(want["order"]))
    by_value = np.lexsort((order, got["beta_star"][order]))
    np.testing.assert_array_equal(by_value, np.arange(order.size))
    rank = np.full(got["beta_star"].shape, NEVER, dtype=np.int32)
    rank[order] = np.arange(order.size)
    np.testing.assert_array_equal(got["rank"], rank)
    # Every tree is the same, at betas clear of the thresholds' rounding.
    thresholds = np.unique(want["sorted_finite"])
    for beta in [
        0.5,
        *(0.5 * (thresholds[:-1] + thresholds[1:]))[:20],
        2 * thresholds.max(initial=1),
    ]:
        np.testing.assert_array_equal(
            np.sort(patched.leaves(float(beta))), np.sort(fresh.leaves(float(beta)))
        )
    for params in PARAMS:
        got_costs = patched.block_costs(params).to_arrays()
        want_costs = fresh.block_costs(params).to_arrays()
        for name in ("infeasible", "units", "unit_floor", "pure", "pure_sides"):
            np.testing.assert_array_equal(got_costs[name], want_costs[name], err_msg=name)
        assert_same_components(
            got_costs["components"],
            got_costs["component_cells"],
            want_costs["components"],
            want_costs["component_cells"],
        )


@settings(max_examples=60, deadline=None)
@given(st.one_of(grids(max_side=20), blocky_grids(max_side=40)), st.booleans(), st.data())
def test_any_sequence_of_patches_gives_the_map_prepared_afresh(occ, with_prior, data) -> None:
    """Copied or in place (the planner processes' way), the same tables."""
    in_place = data.draw(st.booleans())
    prior = None
    if with_prior:
        prior = data.draw(hnp.arrays(np.float64, occ.shape, elements=st.sampled_from([0.0, 1, 3])))
        prior.flat[0] = 1.0  # some mass
    pmap = prepare_map(occ, prior)
    for params in PARAMS:
        pmap.block_costs(params)  # cached, so patched too
    grid = occ.copy()
    for _ in range(data.draw(st.integers(1, 4))):
        top, left, values = data.draw(patches(occ.shape))
        pmap = pmap.patched(top, left, values, in_place)
        grid[top : top + values.shape[0], left : left + values.shape[1]] = values
        _assert_same_map(pmap, prepare_map(grid, prior))


@settings(max_examples=40, deadline=None)
@given(st.one_of(grids(max_side=20), blocky_grids(max_side=40)), st.data())
def test_thresholds_left_to_first_use_are_the_ones_made_at_once(occ, data) -> None:
    """A patch leaves the expansion thresholds to first use, and the next patch makes them
    first: a map whose thresholds nobody asked for between patches has, bit for bit, the
    thresholds of one asked after each."""
    lazy = eager = prepare_map(occ)
    for _ in range(data.draw(st.integers(1, 4))):
        top, left, values = data.draw(patches(occ.shape))
        lazy = lazy.patched(top, left, values, in_place=True)
        eager = eager.patched(top, left, values)
        assert lazy.thresholds_pending and eager.thresholds_pending
        eager.finish_patch()
        assert not eager.thresholds_pending
    got, want = lazy.to_arrays(), eager.to_arrays()
    assert not lazy.thresholds_pending
    for key in ("beta_star", "node_beta", "order", "rank", "sorted_finite"):
        np.testing.assert_array_equal(got[key], want[key], err_msg=key)


def test_a_patched_map_keeps_the_cells_ids_made_before() -> None:
    """T_W's leaves (every real cell's node id) do not change with the values: made once
    (32 MiB at 2048^2, 7-30 ms), then shared by every version."""
    pmap = prepare_map(np.zeros((40, 24)))
    cells = pmap.finest_leaves
    patched = pmap.patched(3, 5, np.ones((2, 2)))
    assert patched.finest_leaves is cells
    np.testing.assert_array_equal(cells, prepare_map(np.ones((40, 24))).finest_leaves)


def test_a_run_without_trees_leaves_a_patched_map_s_thresholds_unmade() -> None:
    """A planner that begins from its incumbent makes no tree, so no threshold, nor does one
    whose T_W search ends first (an open map); the first tree makes them."""
    occ = np.zeros((64, 64))
    occ[10:50, 30] = 1.0
    problem = PlanningProblem(start=(32, 0), goal=(32, 63))
    before = plan(prepare_map(occ), problem)
    pmap = prepare_map(occ).patched(0, 0, np.full((4, 4), 0.2))
    seeded = AnytimePlanner(pmap, problem, incumbent=before.path.blocks[:, :2])
    refinements = list(seeded.refinements())
    assert [r.incumbent for r in refinements] == [True, False]
    assert pmap.thresholds_pending
    fresh = list(AnytimePlanner(pmap, problem).refinements())
    assert [r.tree.kind for r in fresh] == ["T_W"] and pmap.thresholds_pending
    assert pmap.leaves(1.0).size < pmap.real_cells
    assert not pmap.thresholds_pending


@settings(max_examples=40, deadline=None)
@given(blocky_grids(max_side=40), st.data())
def test_the_optimum_after_patches_is_the_reference_optimum_on_the_patched_grid(occ, data):
    pmap = prepare_map(occ)
    params = PARAMS[0]
    pmap.block_costs(params)  # with landmark bounds, which a patch keeps or drops
    grid = occ.copy()
    for _ in range(data.draw(st.integers(1, 3))):
        top, left, values = data.draw(patches(occ.shape))
        pmap = pmap.patched(top, left, values)
        grid[top : top + values.shape[0], left : left + values.shape[1]] = values
    height, width = occ.shape
    start = (data.draw(st.integers(0, height - 1)), data.draw(st.integers(0, width - 1)))
    goal = (data.draw(st.integers(0, height - 1)), data.draw(st.integers(0, width - 1)))
    found = plan(pmap, PlanningProblem(start, goal, params))
    c, _ = reference_cell_costs(grid, params.epsilon, params.lambda1, params.lambda2)
    assert found.path.cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)


def test_landmark_bounds_stay_when_costs_only_rise_and_go_when_one_falls() -> None:
    occ = np.zeros((64, 64))
    occ[10:50, 30] = 1.0
    pmap = prepare_map(occ)
    params = CostParameters()
    assert pmap.block_costs(params).landmarks is not None
    walled = pmap.patched(20, 10, np.ones((1, 20)))
    assert walled.block_costs(params).landmarks is pmap.block_costs(params).landmarks
    opened = walled.patched(20, 30, np.zeros((1, 1)))  # a door in the wall
    assert opened.block_costs(params).landmarks is None


def test_a_patch_in_place_writes_copy_on_write_mappings_and_not_their_files(tmp_path) -> None:
    """The planner processes' way: a prepared map mapped from files with ``mmap_mode="c"``
    is patched in place, equal to the map prepared afresh, and its files stay as they were;
    a read-only mapping is refused before anything is written."""
    occ = np.zeros((64, 64))
    occ[10:50, 30] = 1.0
    fresh = prepare_map(occ)
    params = CostParameters()
    arrays = {**fresh.to_arrays(), **fresh.block_costs(params).to_arrays()}
    for name, array in arrays.items():
        np.save(tmp_path / f"{name}.npy", array)

    def mapped(mode: str) -> tuple[PlanningMap, BlockCosts]:
        loaded = {p.stem: np.load(p, mmap_mode=mode) for p in tmp_path.glob("*.npy")}
        return PlanningMap.from_arrays(loaded, cost_cache_size=0), BlockCosts.from_arrays(loaded)

    with pytest.raises(ValueError, match="WRITEABLE"):
        mapped("r")[0].patched(20, 10, np.ones((1, 20)), in_place=True)
    pmap, costs = mapped("c")
    patched = pmap.patched(20, 10, np.ones((1, 20)), in_place=True)
    patched_table = patched_costs(costs, patched.grid, (20, 10, 21, 30), in_place=True)
    assert patched.grid.occupancy is pmap.grid.occupancy  # written, not copied
    assert patched_table.units is costs.units
    grid = occ.copy()
    grid[20, 10:30] = 1.0
    _assert_same_map(patched, prepare_map(grid))
    got, want = patched_table.to_arrays(), prepare_map(grid).block_costs(params).to_arrays()
    for name in ("infeasible", "units", "unit_floor", "pure", "pure_sides"):
        np.testing.assert_array_equal(got[name], want[name], err_msg=name)
    assert_same_components(
        got["components"], got["component_cells"], want["components"], want["component_cells"]
    )
    on_disk, on_disk_costs = mapped("r")
    np.testing.assert_array_equal(on_disk.grid.occupancy, occ)
    np.testing.assert_array_equal(on_disk_costs.units, fresh.block_costs(params).units)


def test_a_patch_copies_the_map_and_leaves_it_unchanged() -> None:
    occ = np.zeros((32, 32))
    pmap = prepare_map(occ)
    patched = pmap.patched(4, 4, np.ones((3, 3)))
    assert pmap.grid.occupancy.max() == 0.0
    assert patched.grid.occupancy[4:7, 4:7].min() == 1.0
    assert not patched.grid.occupancy.flags.writeable


@pytest.mark.parametrize(
    ("top", "left", "values", "field"),
    [
        (30, 0, np.zeros((3, 3)), "region"),
        (0, -1, np.zeros((1, 1)), "region"),
        (0, 0, np.zeros((0, 2)), "values"),
        (0, 0, np.zeros(3), "values"),
        (0, 0, np.array([[0.5, np.nan]]), "values"),
        (0, 0, np.array([[1.5]]), "values"),
    ],
)
def test_a_bad_patch_is_refused_naming_its_field(top, left, values, field) -> None:
    pmap = prepare_map(np.zeros((32, 32)))
    with pytest.raises(InvalidInputError) as refused:
        pmap.patched(top, left, values)
    assert refused.value.field == field


def _labelled(free: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """scipy's 4-connected labelling, an independent one, with cells per label."""
    labels, count = ndimage.label(free)
    return labels.astype(np.int32), np.bincount(labels.ravel(), minlength=count + 1)


def _pure_sides(free: np.ndarray, most: int) -> np.ndarray:
    """Log2 sides of aligned blocks of cells all free or all not, tiling the grid, each as
    large as it can be up to ``2^most``: the blocks the patch's search may take at once."""
    height, width = free.shape
    sides = np.full((height, width), 255, dtype=np.uint8)
    for log in range(most, -1, -1):
        size = 1 << log
        for top in range(0, height, size):
            for left in range(0, width, size):
                block = np.s_[top : top + size, left : left + size]
                if (sides[block] == 255).all() and (free[block].all() or not free[block].any()):
                    sides[block] = log
    return sides


@settings(max_examples=300, deadline=None)
@given(st.data())
def test_relabelling_a_patch_finds_the_components_of_a_fresh_labelling(data) -> None:
    """The patch's search (splits, joins, enclosed pieces, pure blocks taken whole) against
    scipy's labelling of the patched cells, from any labelling of the cells before (here
    scipy's too)."""
    height, width = data.draw(st.integers(1, 24)), data.draw(st.integers(1, 24))
    walls = data.draw(st.sampled_from([0.2, 0.5, 0.8]))
    free = data.draw(hnp.arrays(np.bool_, (height, width), elements=st.booleans()))
    free |= np.random.default_rng(data.draw(st.integers(0, 99))).random(free.shape) > walls
    top, left = data.draw(st.integers(0, height - 1)), data.draw(st.integers(0, width - 1))
    bottom = data.draw(st.integers(top + 1, height))
    right = data.draw(st.integers(left + 1, width))
    patched = free.copy()
    patched[top:bottom, left:right] = data.draw(
        hnp.arrays(np.bool_, (bottom - top, right - left), elements=st.booleans())
    )
    labels, counts = _labelled(free)
    obstacles = (~patched).astype(np.int32)  # what the kernel reads: obstacles per cell
    sides = _pure_sides(patched, data.draw(st.integers(0, 3)))
    got_labels = labels.copy()  # relabelled in place
    done, got_counts = _relabel_patch(
        got_labels, counts, obstacles, sides, top, left, bottom, right, patched.size
    )
    assert done
    want_labels, want_counts = _labelled(patched)
    assert_same_components(got_labels, got_counts, want_labels, want_counts)
    # Past its budget the search gives up, leaving the caller to label afresh.
    got_labels = labels.copy()
    done, got_counts = _relabel_patch(
        got_labels, counts, obstacles, sides, top, left, bottom, right, 1
    )
    if done:
        assert_same_components(got_labels, got_counts, want_labels, want_counts)
