"""The anytime loop: abstract paths that improve until they are optimal.

Paper, Sec. ``sec:planningOnAbstractions`` and DISCUSSION: for increasing
beta, plan on T_beta; by Theorem ``thm:monotonicCost`` the abstract cost never
rises, and by Prop. ``prop:epsFeasibleAbsPath`` a path with ``J < M`` is
epsilon-feasible, so once feasible, every later path is too.

Shaped after OMPL's anytime planners: a problem definition
(:class:`PlanningProblem`), a planner that yields the best solution so far
until a termination condition holds (:class:`Termination`), and solutions
marked optimal (exact, on T_W) or not.

Q-tree search never expands a node whose subtree carries no relevant
information (uniform space), so the schedule's trees can stop short of T_W.
From there the planner keeps expanding: the current path's blocks down to
cells, as long as the path has coarse blocks, and then every remaining
block, so the last refinement is always T_W and its path the optimal
finest-resolution path (eq. ``eq:FRPpathProblem``). Each expansion only
splits leaves, so Theorem ``thm:monotonicCost`` still applies. Once the path
is feasible, a tree whose search would cost a good part of the final one
(:data:`SEARCH_LIMIT`) is not searched: the planner goes to T_W instead.
Between steps the tree, its leaf raster and the search scratch space are
reused, and the previous cost bounds the next search.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np

from planner_core.costs import BlockCosts, CostParameters
from planner_core.errors import InvalidInputError
from planner_core.graph import LeafRaster, paint_leaves
from planner_core.grid import finest_leaves, real_area, tile_roots
from planner_core.map import PlanningMap
from planner_core.qtree import split_leaves
from planner_core.schedule import default_schedule
from planner_core.search import Path, SearchWorkspace, finest_path, shortest_path

__all__ = ["AnytimePlanner", "PlanningProblem", "Refinement", "Termination", "plan"]

ANY_FEASIBLE = 2**62 - 1
"""A bound in quanta above every feasible path's cost (:func:`planner_core.costs.cost_quantum`)."""

SEARCH_LIMIT = 0.25
"""Once the path is feasible, a tree is searched only while it has at most this
fraction of the vertices of the final search on T_W
(:attr:`planner_core.graph.UniformBlocks.rim_cells`); past it the planner goes
to T_W. Trees roughly double per step and a search costs about its graph's
size, so the refinements after the first feasible one cost at most about
twice this fraction of the final search: the optimum comes within about 1.5 x
the final search's time."""


@dataclass(frozen=True)
class PlanningProblem:
    """Start and goal cells ``(row, col)`` and the cost parameters."""

    start: tuple[int, int]
    goal: tuple[int, int]
    params: CostParameters = field(default_factory=CostParameters)


@dataclass(frozen=True)
class Termination:
    """When the anytime loop stops early.

    Attributes
    ----------
    deadline : float, optional
        A ``time.monotonic()`` instant; checked before each refinement.
    cancelled : callable, optional
        Returns True once the caller has lost interest.
    max_refinements : int, optional
        Stop after this many refinements.
    """

    deadline: float | None = None
    cancelled: Callable[[], bool] | None = None
    max_refinements: int | None = None

    def reason(self, refinements: int) -> str | None:
        """Why to stop now ("cancelled", "max_refinements", "deadline"), or None."""
        if self.cancelled is not None and self.cancelled():
            return "cancelled"
        if self.max_refinements is not None and refinements >= self.max_refinements:
            return "max_refinements"
        if self.deadline is not None and time.monotonic() >= self.deadline:
            return "deadline"
        return None


@dataclass(frozen=True, eq=False)
class Refinement:
    """One abstract path and the tree it was planned on.

    Attributes
    ----------
    beta : float or None
        The trade-off whose tree T_beta this refinement grew from; None for
        T_W reached directly.
    vertices : int
        Vertices of G(T): leaves holding a real cell.
    compression : float
        ``vertices / real cells``.
    path : Path
        The optimal path on G(T): blocks, cost J, feasibility.
    epsilon_obstacles : int
        Vertices that are epsilon-obstacles (Prop. ``prop:vEpsAndObs``).
    elapsed : float
        Seconds since the planner started.
    optimal : bool
        True only on T_W, where the path is the optimal finest-resolution path.
    """

    beta: float | None
    vertices: int
    compression: float
    path: Path
    epsilon_obstacles: int
    elapsed: float
    optimal: bool


def _check_cell(pmap: PlanningMap, name: str, cell: tuple[int, int]) -> tuple[int, int]:
    row, col = (int(v) for v in cell)
    if not pmap.grid.contains((row, col)):
        raise InvalidInputError(
            name,
            f"{name} {(row, col)} is outside the map of {pmap.grid.height} x {pmap.grid.width} "
            "cells",
        )
    return row, col


def _validated(
    pmap: PlanningMap, problem: PlanningProblem, costs: BlockCosts | None
) -> tuple[tuple[int, int], tuple[int, int], BlockCosts]:
    """Start, goal and block costs of a problem, checked against the map."""
    start = _check_cell(pmap, "start", problem.start)
    goal = _check_cell(pmap, "goal", problem.goal)
    if costs is None:
        costs = pmap.block_costs(problem.params)
    elif costs.params != problem.params or costs.layout != pmap.grid.layout:
        raise InvalidInputError("costs", "costs were computed for other parameters or another map")
    return start, goal, costs


class _Planning:
    """What one start/goal pair needs on one map: raster, scratch space, search."""

    def __init__(
        self,
        pmap: PlanningMap,
        start: tuple[int, int],
        goal: tuple[int, int],
        costs: BlockCosts,
    ) -> None:
        self.pmap = pmap
        self.start = start
        self.goal = goal
        self.costs = costs
        self.began = time.monotonic()
        grid = pmap.grid
        self.raster = LeafRaster(grid.height, grid.width, marked=(self.start, self.goal))
        self.workspace = SearchWorkspace(grid.layout)

    def refine(
        self,
        beta: float | None,
        leaves: np.ndarray,
        new: np.ndarray,
        bound: tuple[int, int] | None,
    ) -> Refinement:
        """Paint the new leaves and plan on the tree whose leaves are ``leaves``."""
        grid = self.pmap.grid
        optimal = leaves.size == grid.real_cells
        path = None
        # Theorem thm:monotonicCost puts the optimum at or below the last cost.
        if optimal and (bound is None or bound[0] == 0):
            # The lexicographic optimum is the feasible one whenever a
            # feasible path exists, and a feasible bound says one does.
            path = finest_path(
                self.costs,
                self.pmap.uniform.sides,
                self.start,
                self.goal,
                ANY_FEASIBLE if bound is None else bound[1],
                self.workspace,
            )
        if path is not None:
            # On T_W every infeasible cell is an obstacle leaf: the tile roots' count.
            obstacles = int(self.costs.infeasible[tile_roots(grid)].sum())
        else:
            paint_leaves(self.raster, new, grid.layout)
            path = shortest_path(
                self.raster,
                self.costs,
                self.start,
                self.goal,
                bound=bound,
                workspace=self.workspace,
            )
            obstacles = int(np.count_nonzero(self.costs.obstacle(leaves)))
        if path is None:
            raise RuntimeError("no path within the previous cost: Theorem 1 violated")
        return Refinement(
            beta=beta,
            vertices=int(leaves.size),
            compression=leaves.size / grid.real_cells,
            path=path,
            epsilon_obstacles=obstacles,
            elapsed=time.monotonic() - self.began,
            optimal=optimal,
        )


class AnytimePlanner:
    """Plans on a growing sequence of trees, yielding each improved path.

    Parameters
    ----------
    pmap : PlanningMap
    problem : PlanningProblem
    costs : BlockCosts, optional
        Block costs for ``problem.params``; computed when omitted.
    schedule : iterable of float, optional
        Increasing betas; :func:`planner_core.schedule.default_schedule` when
        omitted. Betas that do not grow the tree are skipped.

    Attributes
    ----------
    stop_reason : str or None
        After iteration: "optimal", or why the termination condition stopped
        it.
    best : Refinement or None
        The last refinement yielded.
    """

    def __init__(
        self,
        pmap: PlanningMap,
        problem: PlanningProblem,
        costs: BlockCosts | None = None,
        schedule: Iterable[float] | None = None,
    ) -> None:
        self.pmap = pmap
        self.start, self.goal, self.costs = _validated(pmap, problem, costs)
        self.schedule = default_schedule(pmap.thresholds) if schedule is None else schedule
        self.stop_reason: str | None = None
        self.best: Refinement | None = None

    def refinements(self, termination: Termination | None = None) -> Iterator[Refinement]:
        """Yield refinements until T_W is reached or ``termination`` holds."""
        termination = termination or Termination()
        planning = _Planning(self.pmap, self.start, self.goal, self.costs)
        for count, (beta, leaves, new) in enumerate(self._trees()):
            reason = termination.reason(count)
            if reason is not None:
                self.stop_reason = reason
                return
            bound = None if self.best is None else self.best.path.exact_cost
            self.best = planning.refine(beta, leaves, new, bound)
            yield self.best
        self.stop_reason = "optimal"

    def _trees(self) -> Iterator[tuple[float | None, np.ndarray, np.ndarray]]:
        """The sequence of trees: (beta, all leaves, leaves new since the last)."""
        grid = self.pmap.grid
        limit = SEARCH_LIMIT * self.pmap.uniform.rim_cells

        def costs_like_the_end(size: int) -> bool:
            # A search costs about its graph's size. Until a path is feasible
            # the trees short of T_W are the cheap way to one (T_W would be
            # searched without the feasible shortcut), so they are kept.
            return self.best is not None and self.best.path.feasible and size > limit

        leaves = tile_roots(grid)
        beta: float | None = None
        too_big = False
        for candidate in self.schedule:
            if not candidate > 0.0:
                raise InvalidInputError(
                    "schedule", f"schedule betas must be > 0, got {candidate!r}"
                )
            stay, new = self.pmap.thresholds.grow(leaves, candidate, grid)
            if not new.size:
                continue
            if costs_like_the_end(stay.size + new.size):
                too_big = True
                break
            # The first tree paints every leaf: tile roots that stay were never painted.
            fresh = new if beta is not None else np.concatenate([stay, new])
            beta = candidate
            leaves = np.concatenate([stay, new])
            yield beta, leaves, fresh
        if self.best is None:
            yield None, leaves, leaves
        while not too_big and leaves.size < grid.real_cells:
            path_blocks = self.best.path.blocks
            # Blocks holding one real cell (padding aside) are cells already.
            coarse = self.best.path.nodes[real_area(path_blocks, grid) > 1]
            on_path = np.isin(leaves, coarse)
            if not on_path.any():
                break
            stay, new = split_leaves(leaves, on_path, grid)
            if costs_like_the_end(stay.size + new.size):
                break
            leaves = np.concatenate([stay, new])
            yield beta, leaves, new
        if leaves.size < grid.real_cells:
            cells = finest_leaves(grid)
            yield beta, cells, cells


def plan(
    pmap: PlanningMap,
    problem: PlanningProblem,
    beta: float | None = None,
    costs: BlockCosts | None = None,
) -> Refinement:
    """Plan once, on T_beta, or on T_W (the optimal path) when ``beta`` is None."""
    planning = _Planning(pmap, *_validated(pmap, problem, costs))
    leaves = pmap.leaves(beta)
    return planning.refine(beta, leaves, leaves, None)
