"""Leaf graphs, abstract paths and the anytime loop against the paper's results.

Cross-checks use ``tests/reference.py`` (brute-force graphs and
scipy.sparse.csgraph.dijkstra), which shares no code with planner_core.
"""

from __future__ import annotations

import contextlib
import itertools
import time
from unittest import mock

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import (
    reference_abstract_cost,
    reference_cell_costs,
    reference_finest_cost,
    reference_is_eps_feasible,
    reference_leaf_edges,
)
from strategies import betas, blocky_grids, cells, grids

from planner_core import (
    AnytimePlanner,
    CostParameters,
    InvalidInputError,
    PlanningProblem,
    StopReason,
    Termination,
    TreeKind,
    TreeLabel,
    plan,
    prepare_map,
)
from planner_core.budget import SHARE_BEFORE, TREES_AHEAD
from planner_core.finest import finest_path
from planner_core.graph import LeafRaster, leaf_edges, paint_leaves
from planner_core.landmarks import end_distances, landmark_bound
from planner_core.numbering import Layout, block_of, level_offsets, node_blocks
from planner_core.rules import first_tree_budget
from planner_core.schedule import default_schedule
from planner_core.trees import CORRIDOR, JOINED, PATH_CELLS, PREFIX, RULES

PARAMS = st.builds(
    CostParameters,
    epsilon=st.sampled_from([0.0, 0.25, 0.5, 1.0]),
    lambda1=st.sampled_from([0.001, 0.1, 1.0]),
    lambda2=st.sampled_from([0.0, 1.0]),
)


def _as_tuples(blocks: np.ndarray) -> list[tuple[int, int, int]]:
    return [tuple(int(v) for v in block) for block in blocks]


def _shares_side(a: tuple[int, int, int], b: tuple[int, int, int], shape) -> bool:
    height, width = shape
    (r1, c1, s1), (r2, c2, s2) = a, b
    top1, bottom1, left1, right1 = r1, min(r1 + s1, height), c1, min(c1 + s1, width)
    top2, bottom2, left2, right2 = r2, min(r2 + s2, height), c2, min(c2 + s2, width)
    rows = min(bottom1, bottom2) - max(top1, top2)
    cols = min(right1, right2) - max(left1, left2)
    vertical = (right1 == left2 or right2 == left1) and rows > 0
    horizontal = (bottom1 == top2 or bottom2 == top1) and cols > 0
    return vertical or horizontal


def _check_path(occ, costs_c, path, start, goal) -> None:
    """Blocks are distinct consecutive neighbours from start to goal, costs re-sum to J."""
    blocks = _as_tuples(path.blocks)
    height, width = occ.shape
    assert len(set(blocks)) == len(blocks)
    for row, col, _ in blocks:
        assert row < height and col < width  # padding is never a vertex
    r, c, s = blocks[0]
    assert r <= start[0] < r + s and c <= start[1] < c + s
    r, c, s = blocks[-1]
    assert r <= goal[0] < r + s and c <= goal[1] < c + s
    for a, b in itertools.pairwise(blocks):
        assert _shares_side(a, b, occ.shape)
    total = 0.0
    for r, c, s in blocks:
        total += costs_c[r : r + s, c : c + s].sum()
    assert total == pytest.approx(path.cost, rel=1e-12)


@settings(max_examples=80, deadline=None)
@given(grids(), betas)
def test_leaf_graph_edges_are_exactly_the_nodal_neighbours(occ: np.ndarray, beta: float) -> None:
    pmap = prepare_map(occ)
    ids = pmap.leaves(beta)
    raster = LeafRaster(*occ.shape)
    paint_leaves(raster, ids, pmap.grid.layout)
    rows, cols, sizes = node_blocks(ids, pmap.grid.layout)
    block = {
        int(i): (int(r), int(c), int(s)) for i, r, c, s in zip(ids, rows, cols, sizes, strict=False)
    }
    pairs = leaf_edges(raster, ids, pmap.grid.layout)
    edges = {frozenset((block[a], block[b])) for a, b in pairs}
    assert edges == reference_leaf_edges(list(block.values()), *occ.shape)


@settings(max_examples=120, deadline=None)
@given(grids(), betas | st.none(), PARAMS, st.data())
def test_abstract_paths_are_optimal_valid_and_flag_feasibility(occ, beta, params, data) -> None:
    pmap = prepare_map(occ)
    start, goal = data.draw(cells(occ)), data.draw(cells(occ))
    result = plan(pmap, PlanningProblem(start, goal, params), beta)
    c, big_m = reference_cell_costs(occ, params.epsilon, params.lambda1, params.lambda2)
    leaves = _as_tuples(np.stack(node_blocks(pmap.leaves(beta), pmap.grid.layout), axis=1))
    expected = reference_abstract_cost(leaves, c, start, goal)
    assert result.path.cost == pytest.approx(expected, rel=1e-9)
    _check_path(occ, c, result.path, start, goal)
    # Prop. prop:epsFeasibleAbsPath: J < M exactly when the path is epsilon-feasible.
    blocks = _as_tuples(result.path.blocks)
    assert result.path.feasible == (result.path.cost < big_m)
    assert result.path.feasible == reference_is_eps_feasible(occ, params.epsilon, blocks)
    assert result.vertices == len(leaves)
    assert result.optimal == (len(leaves) == occ.size)


@settings(max_examples=60, deadline=None)
@given(grids(max_side=16), PARAMS, st.data())
def test_finest_path_matches_scipy_dijkstra(occ, params, data) -> None:
    pmap = prepare_map(occ)
    start, goal = data.draw(cells(occ)), data.draw(cells(occ))
    result = plan(pmap, PlanningProblem(start, goal, params))
    c, _ = reference_cell_costs(occ, params.epsilon, params.lambda1, params.lambda2)
    assert result.optimal
    assert result.path.cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    assert np.all(result.path.blocks[:, 2] == 1)


@settings(max_examples=100, deadline=None)
@given(grids(max_side=16) | blocky_grids())
def test_uniform_sides_are_the_largest_uniform_blocks(occ) -> None:
    pmap = prepare_map(occ)
    height, width = occ.shape
    expected = np.zeros(occ.shape, dtype=np.uint8)
    for log_size in range(pmap.grid.levels + 1):
        size = 1 << log_size
        for row in range(0, height, size):
            for col in range(0, width, size):
                block = occ[row : row + size, col : col + size]
                if np.all(block == block[0, 0]):
                    expected[row : row + size, col : col + size] = log_size
    np.testing.assert_array_equal(pmap.uniform.sides, expected)
    rows, cols = np.indices(occ.shape)
    mask = ~((1 << expected.astype(np.int64)) - 1)
    top, left = rows & mask, cols & mask
    bottom = np.minimum(top + (1 << expected), height) - 1
    right = np.minimum(left + (1 << expected), width) - 1
    on_rim = (rows == top) | (rows == bottom) | (cols == left) | (cols == right)
    np.testing.assert_array_equal(pmap.uniform.rim_mask(), on_rim)
    assert pmap.uniform.rim_cells == np.count_nonzero(on_rim)


@settings(max_examples=150, deadline=None)
@given(grids(max_side=16) | blocky_grids(), PARAMS, st.data())
def test_finest_path_under_a_feasible_bound_is_the_optimum_or_none(occ, params, data) -> None:
    """The T_W search through uniform blocks against scipy on the whole grid."""
    pmap = prepare_map(occ)
    costs = pmap.block_costs(params)
    start, goal = data.draw(cells(occ)), data.draw(cells(occ))
    exact = plan(pmap, PlanningProblem(start, goal, params), costs=costs).path
    if not exact.feasible:
        assert finest_path(costs, pmap.uniform.sides, start, goal, 2**62) is None
        return
    units = exact.exact_cost[1]
    path = finest_path(costs, pmap.uniform.sides, start, goal, units)
    c, _ = reference_cell_costs(occ, params.epsilon, params.lambda1, params.lambda2)
    assert path.exact_cost == exact.exact_cost
    assert path.cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    _check_path(occ, c, path, start, goal)
    assert finest_path(costs, pmap.uniform.sides, start, goal, units - 1) is None


@settings(max_examples=80, deadline=None)
@given(grids(max_side=16) | blocky_grids(), PARAMS, st.data())
def test_anytime_costs_never_rise_and_end_at_the_finest_optimum(occ, params, data) -> None:
    """Theorem thm:monotonicCost over the whole anytime run, and convergence."""
    pmap = prepare_map(occ)
    start, goal = data.draw(cells(occ)), data.draw(cells(occ))
    planner = AnytimePlanner(pmap, PlanningProblem(start, goal, params))
    runs = list(planner.refinements())
    # A problem with no feasible path gets its least-obstacle optimum at once.
    assert planner.stop_reason == ("optimal" if planner.infeasibility is None else "infeasible")
    assert (planner.infeasibility is None) == runs[-1].path.feasible
    c, _ = reference_cell_costs(occ, params.epsilon, params.lambda1, params.lambda2)
    costs = [r.path.cost for r in runs]
    assert all(later <= earlier for earlier, later in itertools.pairwise(costs))
    vertices = [r.vertices for r in runs]
    assert all(later > earlier for earlier, later in itertools.pairwise(vertices))
    # The trees before T_W never spend more than their share of the T_W search's work.
    assert planner.work.trees <= SHARE_BEFORE * planner.work.finest + TREES_AHEAD
    assert [r.optimal for r in runs] == [False] * (len(runs) - 1) + [True]
    assert runs[-1].path.cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    assert runs[-1].epsilon_obstacles == np.count_nonzero(occ > params.epsilon)
    # Once feasible, always feasible.
    feasible = [r.path.feasible for r in runs]
    assert feasible == sorted(feasible)
    for r in runs:
        _check_path(occ, c, r.path, start, goal)
        assert r.compression == r.vertices / occ.size
    _check_trees(pmap, runs, c, start, goal)


def _leaf_blocks(pmap, leaves: np.ndarray) -> list[tuple[int, int, int]]:
    return _as_tuples(np.stack(pmap.blocks(leaves), axis=1))


def _inside(inner: list[tuple[int, int, int]], outer: list[tuple[int, int, int]]) -> bool:
    """Every block of ``inner`` lies inside a block of ``outer``: the tree refines the other."""
    return all(
        any(
            a <= row and b <= col and row + size <= a + s and col + size <= b + s
            for a, b, s in outer
        )
        for row, col, size in inner
    )


def _check_trees(pmap, runs, c, start, goal) -> None:
    """Every refinement is the optimum of its tree, each tree refines the last, labels say what.

    The optimum is the brute-force reference's on the refinement's own leaves,
    whatever kind of tree they make.
    """
    previous = None
    last_beta = 1.0  # the tile roots are T_beta for beta <= 1
    for r in runs:
        leaves = _leaf_blocks(pmap, r.leaves)
        assert not r.leaves.flags.writeable
        assert len(leaves) == r.vertices
        expected = reference_abstract_cost(leaves, c, start, goal)
        assert r.path.cost == pytest.approx(expected, rel=1e-9)
        if previous is not None:  # leaves only split
            assert _inside(leaves, previous)
        previous = leaves
        if r.tree.kind == TreeKind.T_W:
            assert r.tree == TreeLabel(TreeKind.T_W) and r.optimal
            continue
        t_beta = _leaf_blocks(pmap, pmap.leaves(r.tree.beta))
        if r.tree.kind == TreeKind.T_BETA:
            assert sorted(leaves) == sorted(t_beta)
        else:  # a refinement of T_beta, by a named rule
            assert r.tree.rule in RULES
            assert _inside(leaves, t_beta) and sorted(leaves) != sorted(t_beta)
            if r.tree.rule != JOINED:  # refines the last T_beta, or a larger one it holds
                assert r.tree.beta >= last_beta
        last_beta = r.tree.beta
    assert runs[-1].tree.kind == TreeKind.T_W


def trees_first(first_budget: int | None = None):
    """The budget patched so that every tree is granted at once (and, optionally, a small
    first tree): every rule appears on small maps, where the T_W search alone would win."""
    patches = [
        mock.patch.multiple(
            "planner_core.budget",
            SHARE_BEFORE=1e12,
            SHARE_AFTER=1e12,
            HEAD_MIN=0,
            HEAD_START=0,
            CORRIDOR_GAIN=0.0,
        )
    ]
    if first_budget is not None:
        patches.append(
            mock.patch("planner_core.rules.first_tree_budget", return_value=first_budget)
        )
    stack = contextlib.ExitStack()
    for patch in patches:
        stack.enter_context(patch)
    return stack


@settings(max_examples=80, deadline=None)
@given(grids(max_side=12) | blocky_grids(max_side=16), PARAMS, st.integers(1, 40), st.data())
def test_small_first_trees_and_path_splits_keep_theorem_1(occ, params, budget, data) -> None:
    """With a small first-tree budget, every kind of tree appears; each is checked as above."""
    pmap = prepare_map(occ)
    start, goal = data.draw(cells(occ)), data.draw(cells(occ))
    with trees_first(budget):
        runs = list(AnytimePlanner(pmap, PlanningProblem(start, goal, params)).refinements())
    c, _ = reference_cell_costs(occ, params.epsilon, params.lambda1, params.lambda2)
    costs = [r.path.cost for r in runs]
    assert all(later <= earlier for earlier, later in itertools.pairwise(costs))
    assert [r.path.feasible for r in runs] == sorted(r.path.feasible for r in runs)
    assert runs[-1].path.cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    for r in runs:
        _check_path(occ, c, r.path, start, goal)
    _check_trees(pmap, runs, c, start, goal)


def test_every_rule_labels_a_tree_on_a_cluttered_map() -> None:
    """A wall with a gap between two open ends, every tree granted: every rule appears.

    The first tree (a prefix: its ends' leaves are free) has its path through
    the wall, so the corridor comes next; then the schedule and the path's
    cells, then T_W.
    """
    rng = np.random.default_rng(11)
    occ = rng.random((64, 64)) * 0.3
    occ[33, :] = 1.0
    occ[33, 41:43] = 0.0  # a door inside a coarse block: no coarse path avoids the wall
    occ[40:50, 20] = 0.8
    pmap = prepare_map(occ)
    problem = PlanningProblem((2, 2), (61, 2))
    with trees_first(40):
        runs = list(AnytimePlanner(pmap, problem).refinements())
    assert {r.tree.rule for r in runs} >= {PREFIX, CORRIDOR, JOINED, PATH_CELLS}
    assert runs[0].tree == TreeLabel(TreeKind.REFINED, 1.0, PREFIX)
    assert runs[0].vertices <= 40 and not runs[0].path.feasible
    assert runs[1].tree.rule == CORRIDOR and runs[1].path.feasible
    assert runs[-1].tree.kind == TreeKind.T_W


@settings(max_examples=60, deadline=None)
@given(grids(max_side=16), st.lists(betas, min_size=2, max_size=8), st.data())
def test_abstract_cost_never_rises_with_beta(occ, beta_list, data) -> None:
    pmap = prepare_map(occ)
    problem = PlanningProblem(data.draw(cells(occ)), data.draw(cells(occ)))
    costs = pmap.block_costs(problem.params)
    values = [plan(pmap, problem, beta, costs).path.cost for beta in sorted(beta_list)]
    assert all(later <= earlier for earlier, later in itertools.pairwise(values))


def _ridge_map(side: int = 32) -> np.ndarray:
    rng = np.random.default_rng(7)
    occ = rng.random((side, side)) * 0.4
    occ[side // 2, 2:] = 1.0
    return occ


@settings(max_examples=60, deadline=None)
@given(grids(), betas, st.sampled_from([0.0, 0.25, 0.5]))
def test_epsilon_obstacles_counts_the_obstacle_vertices(occ, beta, epsilon) -> None:
    pmap = prepare_map(occ)
    problem = PlanningProblem((0, 0), (occ.shape[0] - 1, occ.shape[1] - 1), CostParameters(epsilon))
    result = plan(pmap, problem, beta)
    rows, cols, sizes = node_blocks(pmap.leaves(beta), pmap.grid.layout)
    expected = sum(
        bool((occ[a : a + s, b : b + s] > epsilon).any())
        for a, b, s in zip(rows, cols, sizes, strict=True)
    )
    assert result.epsilon_obstacles == expected


def test_default_schedule_starts_where_the_root_splits() -> None:
    pmap = prepare_map(_ridge_map())
    root = float(pmap.thresholds.beta_star[0])
    first_beta = next(default_schedule(pmap.thresholds))
    assert pmap.leaves(root).tolist() == [0]
    assert first_beta > root
    assert pmap.leaves(first_beta).size == pmap.leaves(np.nextafter(root, np.inf)).size > 1


def test_the_first_tree_is_the_largest_schedule_tree_within_the_budget() -> None:
    pmap = prepare_map(_ridge_map())
    budget = first_tree_budget(pmap.real_cells)
    with trees_first():
        first = next(AnytimePlanner(pmap, PlanningProblem((0, 0), (31, 31))).refinements())
    sizes = [pmap.leaves(b).size for b in default_schedule(pmap.thresholds)]
    counts = [pmap.thresholds.expanded_count(b) for b in default_schedule(pmap.thresholds)]
    fitting = [v for v, n in zip(sizes, counts, strict=True) if 1 + 3 * n <= budget]
    assert first.tree.kind == TreeKind.T_BETA
    assert first.vertices == max(fitting) <= budget


def test_custom_schedule_skips_betas_that_do_not_grow_the_tree() -> None:
    pmap = prepare_map(_ridge_map())
    root_split = float(pmap.thresholds.beta_star[0])
    schedule = [0.5, 1.0, root_split * 1.0001, root_split * 1.0002, 1e12]
    with trees_first():
        planner = AnytimePlanner(pmap, PlanningProblem((0, 0), (31, 31)), schedule=schedule)
        runs = list(planner.refinements())
    assert runs[0].tree == TreeLabel(TreeKind.T_BETA, root_split * 1.0001)
    assert runs[-1].optimal


def test_termination_conditions_stop_the_loop() -> None:
    with trees_first():
        _termination_conditions_stop_the_loop()


def _termination_conditions_stop_the_loop() -> None:
    pmap = prepare_map(_ridge_map())
    problem = PlanningProblem((0, 0), (31, 31))

    planner = AnytimePlanner(pmap, problem)
    assert len(list(planner.refinements(Termination(max_refinements=1)))) == 1
    assert planner.stop_reason == "max_refinements"

    count = len(list(AnytimePlanner(pmap, problem).refinements()))
    planner = AnytimePlanner(pmap, problem)
    assert len(list(planner.refinements(Termination(max_refinements=count)))) == count
    assert planner.stop_reason == "optimal"

    planner = AnytimePlanner(pmap, problem)
    assert list(planner.refinements(Termination(cancelled=lambda: True))) == []
    assert planner.stop_reason == "cancelled"

    planner = AnytimePlanner(pmap, problem)
    assert list(planner.refinements(Termination(deadline=time.monotonic() - 1.0))) == []
    assert planner.stop_reason == StopReason.DEADLINE

    runs = list(AnytimePlanner(pmap, problem).refinements())
    first_feasible = next(i for i, r in enumerate(runs) if r.path.feasible)
    planner = AnytimePlanner(pmap, problem)
    got = list(planner.refinements(Termination(first_feasible=True)))
    assert [r.path.cost for r in got] == [r.path.cost for r in runs[: first_feasible + 1]]
    assert planner.stop_reason == StopReason.FIRST_FEASIBLE

    either = Termination(max_refinements=1) | Termination(first_feasible=True)
    planner = AnytimePlanner(pmap, problem)
    assert len(list(planner.refinements(either))) == 1
    assert planner.stop_reason == StopReason.MAX_REFINEMENTS

    both = Termination(max_refinements=1) & Termination(first_feasible=True)
    planner = AnytimePlanner(pmap, problem)
    assert len(list(planner.refinements(both))) == max(1, first_feasible + 1)
    assert planner.stop_reason == StopReason.MAX_REFINEMENTS
    never = Termination.all_of()
    assert len(list(AnytimePlanner(pmap, problem).refinements(never))) == len(runs)


def test_a_planner_runs_once_and_a_new_one_repeats_it() -> None:
    pmap = prepare_map(_ridge_map())
    problem = PlanningProblem((0, 0), (31, 31))
    planner = AnytimePlanner(pmap, problem)
    first = [(r.tree, r.path.exact_cost, r.leaves.tolist()) for r in planner.refinements()]
    with pytest.raises(RuntimeError, match="runs once"):
        planner.refinements()
    again = [
        (r.tree, r.path.exact_cost, r.leaves.tolist())
        for r in AnytimePlanner(pmap, problem).refinements()
    ]
    assert again == first


def test_start_or_goal_outside_the_map_or_in_padding_is_refused() -> None:
    pmap = prepare_map(np.zeros((3, 5)))  # padded to 8 x 8
    with pytest.raises(ValueError, match=r"^start \(3, 0\) is outside"):
        plan(pmap, PlanningProblem((3, 0), (0, 0)))
    with pytest.raises(ValueError, match=r"^goal \(0, 5\) is outside"):
        AnytimePlanner(pmap, PlanningProblem((0, 0), (0, 5)))
    with pytest.raises(ValueError, match="beta must be > 0"):
        plan(pmap, PlanningProblem((0, 0), (0, 1)), beta=0.0)


@pytest.mark.parametrize("layout", [Layout(15, 1, 1), Layout(9, 3, 5), Layout(0, 1, 7)])
def test_block_decoding_matches_the_numbering_at_every_depth_boundary(layout: Layout) -> None:
    offsets = level_offsets(layout)
    ids = np.unique(np.concatenate([offsets[:-1], offsets[1:] - 1, offsets[:-1] + 1]))
    ids = ids[ids < offsets[-1]]
    rows, cols, sizes = node_blocks(ids, layout)
    for node, row, col, size in zip(ids, rows, cols, sizes, strict=True):
        assert block_of(int(node), layout) == (row, col, size)


@settings(max_examples=60, deadline=None)
@given(grids(max_side=16), st.sampled_from([1.5, 2.0, 4.0, 100.0]))
def test_default_schedule_grows_steadily_and_ends_with_every_q_tree_expansion(occ, growth):
    pmap = prepare_map(occ)
    betas_ = list(default_schedule(pmap.thresholds, growth))
    finite = pmap.thresholds.sorted_finite
    if finite.size == 0:
        assert betas_ == []
        return
    counts = [pmap.thresholds.expanded_count(beta) for beta in betas_]
    assert counts[0] >= 1 and counts[-1] == finite.size
    assert all(later > earlier for earlier, later in itertools.pairwise(counts))
    # Each step asks for at least `growth` times the last count (ties may add more).
    assert all(
        later >= min(finite.size, np.ceil(growth * earlier))
        for earlier, later in itertools.pairwise(counts)
    )


@pytest.mark.parametrize("growth", [1.0, 0.5, -2.0])
def test_a_schedule_that_does_not_grow_is_an_input_error_naming_growth(growth: float) -> None:
    pmap = prepare_map(np.zeros((4, 4)))
    with pytest.raises(InvalidInputError) as caught:
        next(default_schedule(pmap.thresholds, growth))
    assert (caught.value.field, caught.value.reason) == (
        "growth",
        f"growth must be > 1, got {growth!r}",
    )


def _grid_distances(c: np.ndarray, feasible: np.ndarray, source: int) -> np.ndarray:
    """Cost from ``source`` to every cell over feasible cells (cells entered), by scipy."""
    from scipy.sparse import csr_matrix
    from scipy.sparse.csgraph import dijkstra

    height, width = c.shape
    index = np.arange(height * width).reshape(height, width)
    pairs = [(index[:, :-1], index[:, 1:]), (index[:-1, :], index[1:, :])]
    tails = np.concatenate([a.ravel() for a, b in pairs] + [b.ravel() for a, b in pairs])
    heads = np.concatenate([b.ravel() for a, b in pairs] + [a.ravel() for a, b in pairs])
    keep = feasible.ravel()[tails] & feasible.ravel()[heads]
    graph = csr_matrix(
        (c.ravel()[heads[keep]] + 1e-300, (tails[keep], heads[keep])), shape=(c.size, c.size)
    )
    return dijkstra(graph, directed=True, indices=source)


@settings(max_examples=60, deadline=None)
@given(grids(max_side=16) | blocky_grids(), PARAMS, st.data())
def test_landmark_distances_are_exact_and_their_bounds_admissible(occ, params, data) -> None:
    pmap = prepare_map(occ)
    costs = pmap.block_costs(params)
    marks = costs.landmarks
    feasible = occ <= params.epsilon
    if not feasible.any():
        assert marks.cells.size == 0
        return
    units = costs.units[pmap.leaves(None)].reshape(occ.shape)  # the cells' quanta
    unit = float(1 << marks.shift)
    for k, source in enumerate(marks.cells):
        # scipy sums in float64: exact to far below one storage unit.
        exact = _grid_distances(units.astype(np.float64), feasible, int(source)) / unit
        stored = marks.distances[..., k]
        vertex = stored >= 0
        assert np.all(np.abs(stored[vertex] - exact.reshape(occ.shape)[vertex]) <= 1.0 + 1e-5)
        assert np.all(np.isfinite(exact.reshape(occ.shape)[vertex]))
    width = occ.shape[1]
    goal = data.draw(cells(occ))
    here = data.draw(cells(occ))
    if not (feasible[goal] and feasible[here]):
        return
    to_goal = _grid_distances(units.astype(np.float64), feasible, goal[0] * width + goal[1])
    # d(here -> goal) in the search's convention: the cells after here, goal included.
    exact = _grid_distances(units.astype(np.float64), feasible, here[0] * width + here[1])
    truth = exact[goal[0] * width + goal[1]]
    if not np.isfinite(truth):
        return
    ends = [
        end_distances(
            marks.distances, marks.shift, pmap.uniform.sides, costs.cell_units, r * width + q
        )
        for r, q in (here, goal)
    ]
    bound = landmark_bound(ends[0], ends[1], marks.shift, int(units[here]), int(units[goal]), 0)
    assert bound <= truth * (1 + 1e-12)
    assert np.isfinite(to_goal[here[0] * width + here[1]])
