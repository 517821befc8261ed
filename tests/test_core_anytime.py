"""The anytime loop's parts against independent solvers: feasibility, the T_W searches in
slices, the corridor, the budget, and problems with no feasible path.

Cross-checks use ``tests/reference.py`` (brute force and scipy.sparse.csgraph),
scipy.ndimage for components, and Moving AI's own map in ``tests/data``; nothing
here shares code with planner_core.
"""

from __future__ import annotations

import contextlib
import dataclasses
import doctest
import itertools
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import reference_cell_costs, reference_finest_cost, reference_leaf_edges
from scipy import ndimage
from strategies import blocky_grids, cells, grids
from test_core_paths import PARAMS, _check_path, _check_trees, trees_first

import planner_core.anytime
from mapio import read_map
from planner_core import (
    AnytimePlanner,
    CostParameters,
    InfeasibleReason,
    PlanningProblem,
    StopReason,
    Termination,
    TreeKind,
    plan,
    prepare_map,
)
from planner_core import budget as work
from planner_core.corridor import CorridorSearch
from planner_core.costs import patched_costs
from planner_core.finest import EXHAUSTED, FOUND, NO_BOUND, FinestSearch, LeastObstacleSearch
from planner_core.numbering import node_blocks
from planner_core.scratch import release_scratch

DATA = Path(__file__).parent / "data"


# ------------------------------------------------------------------ feasibility


@settings(max_examples=100, deadline=None)
@given(grids(max_side=16) | blocky_grids(), st.sampled_from([0.0, 0.25, 0.5, 1.0]))
def test_free_components_are_scipys_four_connected_labels(occ, epsilon) -> None:
    costs = prepare_map(occ).block_costs(CostParameters(epsilon))
    labels = costs.feasibility.components
    expected, count = ndimage.label(occ <= epsilon)
    # The same partition: each of one labelling's components is one of the other's.
    assert np.array_equal(labels == 0, expected == 0)
    pairs = set(zip(labels[expected > 0].tolist(), expected[expected > 0].tolist(), strict=True))
    assert len(pairs) == count == len({a for a, _ in pairs})
    sizes = costs.feasibility.component_cells
    assert sizes.sum() == occ.size and sizes[0] == np.count_nonzero(occ > epsilon)
    for label in range(1, count + 1):
        assert sizes[label] == np.count_nonzero(labels == label)


@settings(max_examples=100, deadline=None)
@given(grids(max_side=16) | blocky_grids(), st.sampled_from([0.0, 0.5, 1.0]))
def test_pure_sides_are_the_largest_epsilon_pure_blocks(occ, epsilon) -> None:
    pmap = prepare_map(occ)
    costs = pmap.block_costs(CostParameters(epsilon))
    height, width = occ.shape
    expected = np.zeros(occ.shape, dtype=np.uint8)
    free = occ <= epsilon
    for log_size in range(pmap.grid.levels + 1):
        size = 1 << log_size
        for row in range(0, height, size):
            for col in range(0, width, size):
                block = free[row : row + size, col : col + size]
                if block.all() or not block.any():
                    expected[row : row + size, col : col + size] = log_size
    np.testing.assert_array_equal(costs.feasibility.pure_sides, expected)


# ------------------------------------------------------------ T_W in slices


def _solve(search, pops: int, bound: int | None = None) -> int:
    while True:
        state = search.advance(pops) if bound is None else search.advance(pops, bound)
        if state != 0:
            return state


@settings(max_examples=100, deadline=None)
@given(grids(max_side=16) | blocky_grids(), PARAMS, st.integers(1, 7), st.data())
def test_the_t_w_search_in_slices_is_the_search_in_one_go(occ, params, pops, data) -> None:
    pmap = prepare_map(occ)
    costs = pmap.block_costs(params)
    start, goal = data.draw(cells(occ)), data.draw(cells(occ))
    components = costs.feasibility.components
    if not components[start] or components[start] != components[goal]:
        return
    whole = FinestSearch(costs, pmap.uniform.sides, start, goal)
    assert whole.advance(NO_BOUND) == FOUND
    sliced = FinestSearch(costs, pmap.uniform.sides, start, goal)
    assert _solve(sliced, pops) == FOUND
    assert sliced.settled == whole.settled
    assert sliced.path().exact_cost == whole.path().exact_cost
    assert np.array_equal(sliced.path().nodes, whole.path().nodes)
    c, _ = reference_cell_costs(occ, params.epsilon, params.lambda1, params.lambda2)
    assert whole.path().cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    _check_path(occ, c, whole.path(), start, goal)
    # A bound that tightens between slices to the optimum keeps it; one below it finds none.
    units = whole.path().exact_cost[1]
    tightened = FinestSearch(costs, pmap.uniform.sides, start, goal)
    tightened.advance(pops)
    assert _solve(tightened, pops, units) == FOUND
    assert tightened.path().exact_cost == (0, units)
    below = FinestSearch(costs, pmap.uniform.sides, start, goal)
    assert _solve(below, pops, units - 1) == EXHAUSTED and below.path() is None


def test_kept_workspaces_give_the_same_paths_as_fresh_ones() -> None:
    """Searches leave their scratch to the next (planner_core.scratch): reset exactly."""
    rng = np.random.default_rng(5)
    occ = (rng.random((48, 40)) < 0.3).astype(float) * rng.random((48, 40))
    pmap = prepare_map(occ)
    costs = pmap.block_costs(CostParameters())
    free = np.argwhere(costs.feasibility.components == costs.feasibility.components.max())
    pairs = [(tuple(free[i]), tuple(free[j])) for i, j in rng.integers(0, len(free), (40, 2))]

    def optimum(start, goal) -> tuple[int, int]:
        search = FinestSearch(costs, pmap.uniform.sides, start, goal)
        search.advance(NO_BOUND)
        return search.path().exact_cost

    release_scratch()
    kept = [optimum(*pair) for pair in pairs]
    fresh = []
    for pair in pairs:
        release_scratch()
        fresh.append(optimum(*pair))
    assert kept == fresh


# ---------------------------------------------------------------- the corridor


@settings(max_examples=100, deadline=None)
@given(grids(max_side=16) | blocky_grids(), PARAMS, st.data())
def test_the_corridor_is_a_chain_of_free_pure_blocks_from_start_to_goal(occ, params, data):
    pmap = prepare_map(occ)
    costs = pmap.block_costs(params)
    start, goal = data.draw(cells(occ)), data.draw(cells(occ))
    components = costs.feasibility.components
    if not components[start] or components[start] != components[goal]:
        return
    corridor = CorridorSearch(costs, start, goal)
    assert _solve(corridor, 3) == FOUND
    rows, cols, sizes = node_blocks(corridor.nodes(), costs.layout)
    blocks = [tuple(int(v) for v in b) for b in zip(rows, cols, sizes, strict=True)]
    assert len(set(blocks)) == len(blocks)
    free = occ <= params.epsilon
    for row, col, size in blocks:
        assert free[row : row + size, col : col + size].all()
    r, c, s = blocks[0]
    assert r <= start[0] < r + s and c <= start[1] < c + s
    r, c, s = blocks[-1]
    assert r <= goal[0] < r + s and c <= goal[1] < c + s
    edges = reference_leaf_edges(blocks, *occ.shape)
    for a, b in itertools.pairwise(blocks):
        assert frozenset((a, b)) in edges


# ------------------------------------------------------------------ the budget


@settings(max_examples=60, deadline=None)
@given(grids(max_side=16) | blocky_grids(max_side=40), PARAMS, st.data())
def test_the_trees_never_spend_more_than_their_share_of_the_t_w_search(occ, params, data):
    """Counted work, not seconds: at every refinement, and at the end."""
    pmap = prepare_map(occ)
    problem = PlanningProblem(data.draw(cells(occ)), data.draw(cells(occ)), params)
    planner = AnytimePlanner(pmap, problem)
    for step in planner.steps():
        feasible = step is not None and step.path.feasible
        share = work.SHARE_AFTER if feasible else work.SHARE_BEFORE
        ahead = 0.0 if feasible else work.TREES_AHEAD
        assert planner.work.trees <= max(share, work.SHARE_BEFORE) * planner.work.finest + ahead
    assert planner.work.trees <= work.SHARE_BEFORE * planner.work.finest + work.TREES_AHEAD
    if planner.stop_reason == StopReason.OPTIMAL and planner.infeasibility is None:
        search = FinestSearch(
            pmap.block_costs(params), pmap.uniform.sides, problem.start, problem.goal
        )
        search.advance(NO_BOUND)
        assert planner.work.finest <= search.settled  # the bound only prunes


# --------------------------------------------------------- infeasible problems


def _walled() -> np.ndarray:
    occ = np.zeros((40, 40))
    occ[:, 20] = 1.0  # a wall from top to bottom: two free components
    occ[5, 5] = 0.9
    return occ


@pytest.mark.parametrize(
    ("start", "goal", "end", "reason"),
    [
        ((5, 5), (30, 30), "start", InfeasibleReason.START_OCCUPIED),
        ((0, 0), (10, 20), "goal", InfeasibleReason.GOAL_OCCUPIED),
        ((0, 0), (30, 30), "goal", InfeasibleReason.UNREACHABLE),
    ],
)
def test_a_problem_with_no_feasible_path_ends_infeasible_after_one_search(
    start, goal, end, reason
) -> None:
    occ = _walled()
    pmap = prepare_map(occ)
    planner = AnytimePlanner(pmap, PlanningProblem(start, goal))
    assert planner.infeasibility is not None
    assert (planner.infeasibility.end, planner.infeasibility.reason) == (end, reason)
    runs = list(planner.refinements())
    assert planner.stop_reason == StopReason.INFEASIBLE
    assert len(runs) == 1 and runs[0].optimal and not runs[0].path.feasible
    assert runs[0].tree.kind == TreeKind.T_W and runs[0].infeasibility == planner.infeasibility
    assert planner.work.trees == 0  # no tree before T_W: refining cannot help
    c, big_m = reference_cell_costs(occ, 0.5, 0.001, 1.0)
    # The least-obstacle path: the optimum of eq. 1, through the fewest obstacle cells.
    assert runs[0].path.cost >= big_m
    assert runs[0].path.cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    _check_path(occ, c, runs[0].path, start, goal)
    once = plan(pmap, PlanningProblem(start, goal))
    assert once.infeasibility == planner.infeasibility
    assert once.path.exact_cost == runs[0].path.exact_cost


@settings(max_examples=100, deadline=None)
@given(grids(max_side=16) | blocky_grids(), PARAMS, st.integers(1, 9), st.data())
def test_the_least_obstacle_search_is_the_reference_optimum(occ, params, pops, data) -> None:
    pmap = prepare_map(occ)
    costs = pmap.block_costs(params)
    start, goal = data.draw(cells(occ)), data.draw(cells(occ))
    search = LeastObstacleSearch(costs, pmap.uniform.sides, start, goal)
    assert _solve(search, pops) == FOUND
    c, _ = reference_cell_costs(occ, params.epsilon, params.lambda1, params.lambda2)
    assert search.path().cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    _check_path(occ, c, search.path(), start, goal)


def test_the_least_obstacle_searchs_units_bound_counts_only_free_cells() -> None:
    """Hypothesis's find: between two obstacle cells of one obstacle, the straight way
    through it (18 obstacle cells, no free one) beats a way as obstructed that passes two
    free cells. The units bound charged every cell ahead the cheapest free cost, so it
    overestimated the straight way and the search settled on the other."""
    occ = np.full((4, 41), 0.25)
    occ[1, 0] = occ[1, 1] = occ[2, 24] = 0.0
    params = CostParameters(epsilon=0.0, lambda1=0.001, lambda2=0.0)
    pmap = prepare_map(occ)
    search = LeastObstacleSearch(pmap.block_costs(params), pmap.uniform.sides, (0, 0), (0, 17))
    assert _solve(search, 1) == FOUND
    c, big_m = reference_cell_costs(occ, params.epsilon, params.lambda1, params.lambda2)
    assert search.path().cost == pytest.approx(reference_finest_cost(c, (0, 0), (0, 17)))
    assert search.path().cost == pytest.approx(18 * big_m)
    _check_path(occ, c, search.path(), (0, 0), (0, 17))


def _raised(occ: np.ndarray, top: int, left: int, rows: int, cols: int, amount: float):
    """``occ``'s rectangle with every value raised by ``amount`` (capped at 1): no cell cheaper."""
    return np.minimum(occ[top : top + rows, left : left + cols] + amount, 1.0)


@settings(max_examples=100, deadline=None)
@given(grids(max_side=16) | blocky_grids(), st.integers(1, 9), st.data())
def test_the_least_obstacle_search_after_walls_is_the_reference_optimum(occ, pops, data) -> None:
    """Patches that make no cell cheaper keep the landmarks, which bound the least-obstacle
    search where its way on is free: still the optimum of the patched grid."""
    pmap = prepare_map(occ)
    costs = pmap.block_costs(CostParameters())
    height, width = occ.shape
    for _ in range(data.draw(st.integers(1, 3))):
        top, left = data.draw(st.integers(0, height - 1)), data.draw(st.integers(0, width - 1))
        rows = data.draw(st.integers(1, height - top))
        cols = data.draw(st.integers(1, width - left))
        values = _raised(pmap.grid.occupancy, top, left, rows, cols, data.draw(st.floats(0, 1)))
        pmap = pmap.patched(top, left, values)
        costs = patched_costs(costs, pmap.grid, (top, left, top + rows, left + cols))
    assert costs.landmarks is not None or not np.any(costs.cell_units)
    patched = np.array(pmap.grid.occupancy[:height, :width])
    start, goal = data.draw(cells(patched)), data.draw(cells(patched))
    search = LeastObstacleSearch(costs, pmap.uniform.sides, start, goal)
    assert _solve(search, pops) == FOUND
    c, _ = reference_cell_costs(patched, 0.5, 0.001, 1.0)
    assert search.path().cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    _check_path(patched, c, search.path(), start, goal)


def test_the_landmarks_narrow_the_least_obstacle_search() -> None:
    """A start walled in on a smooth map: once out of the wall the way on is free, and the
    landmarks' bound leaves far fewer vertices to settle than the L1 bound (counted)."""
    occ = np.random.default_rng(5).random((128, 128)) * 0.45
    occ[60:70, 10:20] = 1.0
    start, goal = (65, 15), (120, 120)
    pmap = prepare_map(occ)
    costs = pmap.block_costs(CostParameters())
    assert costs.landmarks is not None
    settled, cost = [], []
    for table in (costs, dataclasses.replace(costs, landmarks=None)):
        search = LeastObstacleSearch(table, pmap.uniform.sides, start, goal)
        assert _solve(search, 1 << 20) == FOUND
        settled.append(search.settled)
        cost.append(search.path().exact_cost)
    c, _ = reference_cell_costs(occ, 0.5, 0.001, 1.0)
    assert cost[0] == cost[1]
    assert search.path().cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    print(f"settled: {settled[0]} with the landmarks, {settled[1]} without")
    assert 4 * settled[0] < settled[1]


def test_a_walled_in_goal_is_searched_for_through_its_thinnest_wall_only() -> None:
    """A goal inside a thick obstacle: every way in crosses as many obstacle cells as its
    nearest free cell is deep, so the search does not settle the free space first (counted:
    under half the free cells), and its path is the reference optimum."""
    occ = np.random.default_rng(6).random((128, 128)) * 0.45
    occ[40:80, 50:90] = 1.0
    occ[60, 70] = 0.0  # a free cell inside the obstacle, not the goal's way in
    start, goal = (5, 5), (70, 52)  # two cells deep from the obstacle's left side
    pmap = prepare_map(occ)
    costs = pmap.block_costs(CostParameters())
    search = LeastObstacleSearch(costs, pmap.uniform.sides, start, goal)
    assert _solve(search, 1 << 20) == FOUND
    c, big_m = reference_cell_costs(occ, 0.5, 0.001, 1.0)
    assert search.path().cost == pytest.approx(reference_finest_cost(c, start, goal), rel=1e-9)
    assert 3 * big_m <= search.path().cost < 4 * big_m  # the goal and two cells of its wall
    free = int(np.count_nonzero(occ <= 0.5))
    print(f"settled {search.settled} of {free} free cells")
    assert 2 * search.settled < free


def test_a_deadline_ends_a_long_least_obstacle_search_between_slices() -> None:
    occ = np.random.default_rng(3).random((256, 256)) * 0.5  # no uniform blocks: many slices
    occ[:, 128] = 1.0
    pmap = prepare_map(occ)
    planner = AnytimePlanner(pmap, PlanningProblem((0, 0), (255, 255)))
    calls = []

    def cancelled() -> bool:
        calls.append(planner.work.finest)
        return len(calls) > 2

    assert list(planner.refinements(Termination(cancelled=cancelled))) == []
    assert planner.stop_reason == StopReason.CANCELLED
    assert calls[1] > calls[0]  # it had started, and was stopped between slices


# --------------------------------------------------- the Moving AI map in data


@pytest.mark.slow
def test_on_the_moving_ai_map_every_run_ends_at_scipys_optimum() -> None:
    """random-32-32-10 at x1 and x4, 6 pairs from its .scen file, every rule granted or as
    the budget has it; at x1 every tree is checked against the brute-force reference too."""
    occ0 = read_map((DATA / "random-32-32-10.map").read_bytes()).occupancy
    lines = (DATA / "random-32-32-10-random-1.scen").read_text().splitlines()[1:7]
    for factor in (1, 4):
        occ = np.repeat(np.repeat(occ0, factor, axis=0), factor, axis=1)
        pmap = prepare_map(occ)
        c, _ = reference_cell_costs(occ, 0.5, 0.001, 1.0)
        for line in lines:
            # .scen columns: bucket, map, width, height, start x, y, goal x, y, length
            fields = line.split()
            start = (int(fields[5]) * factor, int(fields[4]) * factor)
            goal = (int(fields[7]) * factor, int(fields[6]) * factor)
            for patch in (trees_first, contextlib.nullcontext):
                with patch():
                    runs = list(AnytimePlanner(pmap, PlanningProblem(start, goal)).refinements())
                expected = reference_finest_cost(c, start, goal)
                assert runs[-1].optimal
                assert runs[-1].path.cost == pytest.approx(expected, rel=1e-9)
                if factor == 1:
                    _check_trees(pmap, runs, c, start, goal)


def test_the_anytime_planners_example_runs() -> None:
    failures, tried = doctest.testmod(planner_core.anytime, raise_on_error=False)
    assert tried > 0 and failures == 0
