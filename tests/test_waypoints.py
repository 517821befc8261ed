"""Waypoints against the full paths: the same blocks come back, so the same cells and cost.

The paths are the planner's own, on T_W and on every abstraction of the anytime
loop; the path is rebuilt from its waypoints here by the rule the docstring
states, and its cost summed with ``tests/reference.py``, which shares no code
with planner_core.
"""

from __future__ import annotations

import doctest
import itertools

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from reference import reference_block_cost, reference_cell_costs
from strategies import blocky_grids, cells, grids

import planner_core.paths
from planner_core import AnytimePlanner, CostParameters, PlanningProblem, prepare_map
from planner_core.paths import waypoint_indices

Block = tuple[int, int, int]


def rebuilt(waypoints: list[Block]) -> list[Block]:
    """The path between consecutive waypoints: a straight run of one block size along a row
    or a column, or nothing between two neighbours."""
    path = [waypoints[0]]
    for (r1, c1, s1), (r2, c2, s2) in itertools.pairwise(waypoints):
        if s1 == s2 and (r1 == r2 or c1 == c2):
            dr, dc = np.sign(r2 - r1) * s1, np.sign(c2 - c1) * s1
            steps = max(abs(r2 - r1), abs(c2 - c1)) // s1
            path += [(r1 + k * dr, c1 + k * dc, s1) for k in range(1, steps + 1)]
        else:
            path.append((r2, c2, s2))
    return [tuple(int(v) for v in block) for block in path]


def path_cost(c: np.ndarray, blocks: list[Block]) -> float:
    return sum(reference_block_cost(c, r, col, s) for r, col, s in blocks)


def check_waypoints(blocks: np.ndarray, c: np.ndarray, cost: float) -> list[Block]:
    """Every property of a path's waypoints; returns them."""
    full = [tuple(int(v) for v in block) for block in blocks]
    kept = waypoint_indices(blocks)
    assert kept.dtype == np.int64
    assert kept[0] == 0 and kept[-1] == len(full) - 1
    assert np.all(np.diff(kept) > 0)
    waypoints = [full[i] for i in kept]
    assert rebuilt(waypoints) == full
    assert path_cost(c, rebuilt(waypoints)) == pytest.approx(cost, rel=1e-9)
    # Each waypoint between the ends is a turn: the path does not go straight through it.
    for i in kept[1:-1].tolist():
        (r0, c0, s0), (r1, c1, s1), (r2, c2, s2) = full[i - 1 : i + 2]
        straight = s0 == s1 == s2 and (r1 - r0, c1 - c0) == (r2 - r1, c2 - c1)
        assert not straight, (i, full[i - 1 : i + 2])
    return waypoints


@settings(max_examples=60, deadline=None)
@given(data=st.data(), occupancy=st.one_of(grids(), blocky_grids()))
def test_waypoints_rebuild_every_anytime_path_with_its_cost(
    data: st.DataObject, occupancy: np.ndarray
) -> None:
    start, goal = data.draw(cells(occupancy)), data.draw(cells(occupancy))
    params = CostParameters(epsilon=data.draw(st.sampled_from([0.25, 0.5, 1.0])))
    c, _ = reference_cell_costs(occupancy, params.epsilon, params.lambda1, params.lambda2)
    planner = AnytimePlanner(prepare_map(occupancy), PlanningProblem(start, goal, params))
    for refinement in planner.refinements():
        check_waypoints(refinement.path.blocks, c, refinement.path.cost)


@settings(max_examples=60, deadline=None)
@given(data=st.data(), occupancy=grids(max_side=24))
def test_on_t_w_the_waypoints_are_the_ends_and_the_cells_where_the_path_turns(
    data: st.DataObject, occupancy: np.ndarray
) -> None:
    start, goal = data.draw(cells(occupancy)), data.draw(cells(occupancy))
    c, _ = reference_cell_costs(occupancy, 0.5, 0.001, 1.0)
    planner = AnytimePlanner(prepare_map(occupancy), PlanningProblem(start, goal))
    *_, optimum = planner.refinements()
    assert optimum.optimal
    blocks = optimum.path.blocks
    waypoints = check_waypoints(blocks, c, optimum.path.cost)
    steps = [tuple(step) for step in np.diff(blocks[:, :2], axis=0).tolist()]
    assert {abs(dr) + abs(dc) for dr, dc in steps} <= {1}
    turns = sum(a != b for a, b in itertools.pairwise(steps))
    assert len(waypoints) == min(len(blocks), turns + 2)


def test_a_straight_path_keeps_its_ends_and_a_one_cell_path_its_cell() -> None:
    row = np.array([[3, col, 1] for col in range(2, 9)])
    assert waypoint_indices(row).tolist() == [0, 6]
    column = np.array([[r, 4, 2] for r in range(0, 12, 2)])
    assert waypoint_indices(column).tolist() == [0, 5]
    assert waypoint_indices(np.array([[5, 5, 1]])).tolist() == [0]
    assert waypoint_indices(np.array([[5, 5, 1], [5, 6, 1]])).tolist() == [0, 1]


def test_a_staircase_turns_at_every_cell() -> None:
    stairs = np.array([[0, 0, 1], [0, 1, 1], [1, 1, 1], [1, 2, 1], [2, 2, 1]])
    assert waypoint_indices(stairs).tolist() == [0, 1, 2, 3, 4]


@pytest.mark.parametrize("shape", [(0, 3), (4,), (2, 2), (1, 3, 1)])
def test_blocks_must_be_a_non_empty_n_by_d_plus_1_array(shape: tuple[int, ...]) -> None:
    with pytest.raises(ValueError, match=r"non-empty \(n, d \+ 1\) array, d >= 2"):
        waypoint_indices(np.zeros(shape, dtype=np.int64))


def test_voxel_paths_turn_where_their_step_changes_axis() -> None:
    """In 3-D as in 2-D: along x, then z, then y; the middle of each straight run goes."""
    voxels = np.array(
        [[0, 0, 0, 1], [1, 0, 0, 1], [2, 0, 0, 1], [2, 0, 1, 1], [2, 0, 2, 1], [2, 1, 2, 1]]
    )
    assert waypoint_indices(voxels).tolist() == [0, 2, 4, 5]
    octants = np.array([[0, 0, 0, 2], [2, 0, 0, 2], [4, 0, 0, 2], [6, 0, 0, 1]])
    assert waypoint_indices(octants).tolist() == [0, 2, 3]


def test_the_docstring_examples_run() -> None:
    result = doctest.testmod(planner_core.paths, raise_on_error=False)
    assert result.attempted == 4
    assert result.failed == 0
