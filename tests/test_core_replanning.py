"""A T_W optimum kept through patches (planner_core.replanning, issue 22): when every patch
only raised p and none met the path, the optimum's cost is still the patched grid's
optimum, by the reference Dijkstra; a patch that meets it or lowers a cell keeps nothing."""

from __future__ import annotations

import numpy as np
import pytest
from reference import reference_cell_costs, reference_finest_cost

from planner_core import PlanningProblem, plan, prepare_map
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
