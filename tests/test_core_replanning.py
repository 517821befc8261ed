"""A T_W optimum kept through patches (planner_core.replanning, issue 22): when every patch
only raised p and none met the path, the optimum's cost is still the patched grid's
optimum, by the reference Dijkstra; a patch that meets it or lowers a cell keeps nothing.
Otherwise its path, still feasible, is the planner's incumbent on the patched grid."""

from __future__ import annotations

import numpy as np
import pytest
from reference import reference_cell_costs, reference_finest_cost

from planner_core import AnytimePlanner, PlanningProblem, plan, prepare_map
from planner_core.errors import InvalidInputError
from planner_core.replanning import GridChange, optimum_holds


def _optimum(grid: np.ndarray, start: tuple[int, int], goal: tuple[int, int]) -> float:
    costs, _ = reference_cell_costs(grid, 0.5, 0.001, 1.0)
    return reference_finest_cost(costs, start, goal)


def test_an_optimum_kept_through_raising_patches_off_its_path_is_the_optimum() -> None:
    rng = np.random.default_rng(7)
    kept = 0
    for _ in range(60):
        grid = rng.uniform(0.0, 0.4, (20, 20)) * (rng.random((20, 20)) < 0.5)
        start, goal = (0, 0), (19, 19)
        optimum = plan(prepare_map(grid), PlanningProblem(start=start, goal=goal))
        assert optimum.optimal and optimum.path.feasible
        top, left = (int(v) for v in rng.integers(0, 16, 2))
        height, width = (int(v) for v in rng.integers(1, 5, 2))
        patched = grid.copy()
        block = np.s_[top : top + height, left : left + width]
        patched[block] = np.maximum(grid[block], rng.uniform(0.0, 1.0, (height, width)))
        change = GridChange(2, (top, left, top + height, left + width), raised=True)
        if optimum_holds(optimum.path.blocks, [change]):
            kept += 1
            assert optimum.path.cost == pytest.approx(_optimum(patched, start, goal), rel=1e-9)
    assert 10 < kept < 60  # both kinds of patch were drawn


def test_a_patch_on_the_path_or_lowering_a_cell_keeps_nothing() -> None:
    blocks = np.array([[0, 0, 1], [0, 1, 1], [0, 2, 2]])  # the last block spans rows 0-1
    off = GridChange(2, (5, 5, 6, 6), raised=True)
    assert optimum_holds(blocks, [off])
    assert optimum_holds(blocks, [])
    assert not optimum_holds(blocks, [off, GridChange(3, (1, 3, 2, 4), raised=True)])
    assert not optimum_holds(blocks, [GridChange(2, (5, 5, 6, 6), raised=False)])


def _patched_pair(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """A random grid and the same grid after a random patch that may raise or lower p."""
    grid = rng.uniform(0.0, 0.4, (24, 24)) * (rng.random((24, 24)) < 0.5)
    grid[rng.random((24, 24)) < 0.1] = 1.0
    grid[0, 0] = grid[23, 23] = 0.0
    top, left = (int(v) for v in rng.integers(0, 20, 2))
    patched = grid.copy()
    patched[top : top + 5, left : left + 5] = rng.choice([0.0, 0.2, 1.0], (5, 5))
    return grid, patched


def test_the_last_optimum_is_the_first_refinement_on_the_patched_map_then_its_optimum() -> None:
    """The incumbent (the optimum before the patch, its cells' costs summed on the patched
    grid) comes first when it is feasible there; the T_W optimum follows, never dearer, equal
    to the reference Dijkstra's; when it is not feasible, the run is a fresh planner's."""
    rng = np.random.default_rng(11)
    start, goal = (0, 0), (23, 23)
    problem = PlanningProblem(start=start, goal=goal)
    seeded = fresh = 0
    for _ in range(40):
        grid, patched = _patched_pair(rng)
        before = plan(prepare_map(grid), problem)
        if not before.path.feasible:
            continue
        cells = before.path.blocks[:, :2]
        pmap = prepare_map(patched)
        runs = [
            list(AnytimePlanner(pmap, problem, incumbent=cells).refinements()),
            list(AnytimePlanner(pmap, problem).refinements()),
        ]
        with_incumbent, without = runs
        costs, big_m = reference_cell_costs(patched, 0.5, 0.001, 1.0)
        cost_here = costs[cells[:, 0], cells[:, 1]].sum()
        if cost_here < big_m:
            seeded += 1
            first, last = with_incumbent
            assert first.incumbent and not first.optimal and first.tree.kind == "T_W"
            np.testing.assert_array_equal(first.path.blocks[:, :2], cells)
            assert first.path.cost == pytest.approx(cost_here, rel=1e-12)
            assert last.optimal and not last.incumbent
            assert last.path.exact_cost <= first.path.exact_cost
            assert last.path.cost == pytest.approx(_optimum(patched, start, goal), rel=1e-9)
            assert last.path.exact_cost == without[-1].path.exact_cost
        else:
            fresh += 1
            assert [r.path.exact_cost for r in with_incumbent] == [
                r.path.exact_cost for r in without
            ]
            assert not any(r.incumbent for r in with_incumbent)
    assert seeded > 5 and fresh > 5  # both kinds of patch were drawn


@pytest.mark.parametrize(
    ("cells", "reason"),
    [
        (np.zeros((3, 3), dtype=np.int64), "must be (n, 2) cells"),
        (np.array([[0, 0], [0, 1], [0, 2]]), "must run from (0, 0) to (3, 3)"),
        (np.array([[0, 0], [1, 1], [2, 2], [3, 3]]), "must step from each cell"),
        (np.array([[0, 0], [-1, 0], [3, 3]]), "has cells outside the 4 x 4 map"),
    ],
)
def test_an_incumbent_that_is_not_a_path_from_start_to_goal_is_refused(
    cells: np.ndarray, reason: str
) -> None:
    pmap = prepare_map(np.zeros((4, 4)))
    with pytest.raises(InvalidInputError) as caught:
        AnytimePlanner(pmap, PlanningProblem(start=(0, 0), goal=(3, 3)), incumbent=cells)
    assert caught.value.field == "incumbent"
    assert caught.value.reason.startswith(reason)
