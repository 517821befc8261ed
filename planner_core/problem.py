"""A planning problem: start, goal and cost parameters, checked once against a map.

Paper, Problem ``prob:frp_approx``: a start and a goal cell, epsilon and
lambda. :func:`resolve` checks a problem against a prepared map in one place
(the cells are real, the cost table fits) and says whether it has an
epsilon-feasible path at all: it does exactly when both ends are feasible
and one free component holds them (:mod:`planner_core.feasibility`, from
Prop. ``prop:epsFeasibleAbsPath``); two lookups. Otherwise the optimum costs
at least M on every tree, so refining cannot help, and the planner goes
straight to the least-obstacle path (:class:`Infeasibility` says why).
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field
from typing import TYPE_CHECKING

from planner_core.costs import BlockCosts, CostParameters
from planner_core.errors import InvalidInputError

if TYPE_CHECKING:
    from planner_core.map import PlanningMap

__all__ = ["Infeasibility", "InfeasibleReason", "PlanningProblem", "ResolvedProblem", "resolve"]


@dataclass(frozen=True)
class PlanningProblem:
    """Start and goal cells ``(row, col)`` and the cost parameters."""

    start: tuple[int, int]
    goal: tuple[int, int]
    params: CostParameters = field(default_factory=CostParameters)


class InfeasibleReason(enum.StrEnum):
    """Why a problem has no epsilon-feasible path (Nav2's planner errors, OMPL's statuses)."""

    START_OCCUPIED = "start_occupied"
    """The start is an epsilon-obstacle cell (p > epsilon): Nav2's START_OCCUPIED."""
    GOAL_OCCUPIED = "goal_occupied"
    """The goal is an epsilon-obstacle cell: Nav2's GOAL_OCCUPIED."""
    UNREACHABLE = "goal_unreachable"
    """Both are feasible, but no feasible path joins them: Nav2's NO_VALID_PATH."""


@dataclass(frozen=True)
class Infeasibility:
    """Which end of a problem rules out a feasible path, and why.

    Attributes
    ----------
    end : str
        ``"start"`` or ``"goal"``: the end at fault (for an unreachable goal, the goal).
    reason : InfeasibleReason
    detail : str
        The same, for people.
    """

    end: str
    reason: InfeasibleReason
    detail: str


@dataclass(frozen=True)
class ResolvedProblem:
    """A problem checked against a map: its cells, its cost table and whether it is feasible."""

    start: tuple[int, int]
    goal: tuple[int, int]
    costs: BlockCosts
    infeasibility: Infeasibility | None


def _check_cell(pmap: PlanningMap, name: str, cell: tuple[int, int]) -> tuple[int, int]:
    row, col = (int(v) for v in cell)
    if not pmap.grid.contains((row, col)):
        raise InvalidInputError(
            name,
            f"{name} {(row, col)} is outside the map of {pmap.grid.height} x {pmap.grid.width} "
            "cells",
        )
    return row, col


def _infeasibility(
    pmap: PlanningMap, costs: BlockCosts, start: tuple[int, int], goal: tuple[int, int]
) -> Infeasibility | None:
    components = costs.feasibility.components
    occupancy = pmap.grid.occupancy
    return ends_infeasibility(
        start,
        goal,
        (int(components[start]), int(components[goal])),
        (float(occupancy[start]), float(occupancy[goal])),
        costs.params.epsilon,
    )


def ends_infeasibility(
    start: tuple[int, ...],
    goal: tuple[int, ...],
    components: tuple[int, int],
    occupancy: tuple[float, float],
    epsilon: float,
) -> Infeasibility | None:
    """Why no epsilon-feasible path joins two cells, in any dimension (Cor.
    ``cor:epsFeasibleFRP``), from their free components (0 for an epsilon-obstacle) and
    p(occupied); None when one does (both in one free component)."""
    for end, cell, component, p, reason in (
        ("start", start, components[0], occupancy[0], InfeasibleReason.START_OCCUPIED),
        ("goal", goal, components[1], occupancy[1], InfeasibleReason.GOAL_OCCUPIED),
    ):
        if not component:
            return Infeasibility(
                end, reason, f"the {end} {cell} is an obstacle: p = {p:g} > epsilon = {epsilon:g}"
            )
    if components[0] != components[1]:
        return Infeasibility(
            "goal",
            InfeasibleReason.UNREACHABLE,
            f"no path from the start {start} to the goal {goal} avoids every cell with "
            f"p > epsilon = {epsilon:g}: the goal lies outside the start's free component",
        )
    return None


def resolve(
    pmap: PlanningMap, problem: PlanningProblem, costs: BlockCosts | None = None
) -> ResolvedProblem:
    """Check a problem against a map; its cost table (the map's cached one when omitted).

    Raises
    ------
    InvalidInputError
        ``field`` ``start`` or ``goal`` for a cell outside the map, ``costs``
        for a cost table of other parameters or another map.
    """
    start = _check_cell(pmap, "start", problem.start)
    goal = _check_cell(pmap, "goal", problem.goal)
    if costs is None:
        costs = pmap.block_costs(problem.params)
    elif (
        costs.params != problem.params
        or costs.layout != pmap.grid.layout
        or costs.shape != (pmap.height, pmap.width)
    ):
        raise InvalidInputError("costs", "costs were computed for other parameters or another map")
    return ResolvedProblem(start, goal, costs, _infeasibility(pmap, costs, start, goal))
