"""The anytime loop: abstract paths that improve until they are optimal.

Paper, Sec. ``sec:planningOnAbstractions`` and DISCUSSION: for increasing
beta, plan on T_beta (eq. 16, ``eq:abstractPathProblem``, with the cost of
eq. 15, ``eq:abstractObjectiveFunction``); by Theorem
``thm:monotonicCost`` the abstract cost never rises from a tree to any tree
that refines it (leaves only split), and by Prop. ``prop:epsFeasibleAbsPath``
a path with ``J < M`` is epsilon-feasible, so once feasible, every later path
is too. Both hold on a forest of tiles (:mod:`planner_core.numbering`), the
paper's tree with the levels above the tile roots expanded.

Shaped after OMPL's anytime planners: a problem definition
(:class:`PlanningProblem`), a planner that yields the best solution so far
until a termination condition holds (:class:`Termination`, composable like
``ompl::base::PlannerTerminationCondition``), why it stopped
(:class:`StopReason`), and solutions marked optimal (exact, on T_W) or not.

The trees (:class:`TreeSequence`), each refining the last (leaves only
split), so Theorem 1 bounds every search by the previous cost: a first tree
within a vertex budget (the schedule's first T_beta, or a prefix of Q-tree
search's expansion order when that T_beta is large), path-guided splits of
epsilon-obstacle blocks until the path is feasible (the rule issue 12
measured), the schedule's T_beta joined with those splits, the path's
coarse blocks split to cells, and T_W, whose path is the optimal
finest-resolution path (eq. 1, ``eq:FRPpathProblem``). Every refinement says
which it is (:class:`TreeLabel`). Once the path is feasible, the trees before
T_W share a budget (:data:`SEARCH_LIMIT`) of the final search's size. Between
steps the tree, its leaf raster and the search scratch space are reused.
"""

from __future__ import annotations

import enum
import itertools
import math
import time
from collections.abc import Callable, Iterable, Iterator
from dataclasses import dataclass, field

import numba
import numpy as np

from planner_core.costs import BlockCosts, CostParameters
from planner_core.errors import InvalidInputError
from planner_core.graph import LeafRaster, paint_leaves
from planner_core.grid import real_area, tile_roots
from planner_core.map import PlanningMap
from planner_core.qtree import NEVER, split_leaves, split_once
from planner_core.schedule import default_schedule
from planner_core.search import Path, SearchWorkspace, finest_path, shortest_path

__all__ = [
    "JOINED",
    "PATH_CELLS",
    "PATH_OBSTACLES",
    "PREFIX",
    "AnytimePlanner",
    "PlanningProblem",
    "Progress",
    "Refinement",
    "StopReason",
    "Termination",
    "TreeKind",
    "TreeLabel",
    "TreeSequence",
    "first_tree_budget",
    "plan",
]

ANY_FEASIBLE = 2**62 - 1
"""A bound in quanta above every feasible path's cost (:func:`planner_core.costs.cost_quantum`)."""

SEARCH_LIMIT = 0.01
"""Once the path is feasible, the trees before T_W are searched only while their
vertices add up to at most this fraction of the vertices of the final search on
T_W (:attr:`planner_core.graph.UniformBlocks.rim_cells`); past it the planner
goes to T_W. A search costs about its graph's size, an abstract search about
eight times more per vertex than the T_W search per rim cell (measured on the
1024^2 smooth field), so the refinements between the first feasible path and
the optimum cost at most about 8 % of the final search."""

PATH_CELLS = "path blocks to cells"
"""Rule: every coarse block on the current path is split down to its cells."""

PREFIX = "prefix of the expansion order under a vertex budget"
"""Rule: the first nodes of the expansion order (:attr:`ExpansionThresholds.order`) that
keep the first tree within :func:`first_tree_budget` vertices."""

PATH_OBSTACLES = "epsilon-obstacle blocks on or beside the path split by one level"
"""Rule, before the first feasible path: the path's multi-cell epsilon-obstacle blocks and
those touching its blocks split into their children, or, when its only infeasible blocks
are cells, the multi-cell epsilon-obstacle blocks within a reach of the path's blocks: one
cell, doubled at each such step that leaves the path's infeasible cells as many as before."""

JOINED = "T_beta joined with the earlier splits"
"""Rule: the smallest tree refining both T_beta (the label's beta) and the last tree,
when that tree has splits outside T_beta."""

_NO_LEAVES = np.empty(0, dtype=np.int64)


def first_tree_budget(real_cells: int) -> int:
    """Vertices the first tree may have: the square root of the real cells, at least 256.

    About a map's side: a search on it costs a small part of one over the map.
    """
    return max(256, math.isqrt(real_cells))


@dataclass(frozen=True)
class PlanningProblem:
    """Start and goal cells ``(row, col)`` and the cost parameters."""

    start: tuple[int, int]
    goal: tuple[int, int]
    params: CostParameters = field(default_factory=CostParameters)


class StopReason(enum.StrEnum):
    """Why a planner's refinements ended."""

    OPTIMAL = "optimal"
    """The last refinement was on T_W: its path is the optimum."""
    FIRST_FEASIBLE = "first_feasible"
    """A refinement was epsilon-feasible and the termination asked for no more."""
    DEADLINE = "deadline"
    CANCELLED = "cancelled"
    MAX_REFINEMENTS = "max_refinements"


class TreeKind(enum.StrEnum):
    """What a refinement's tree is."""

    T_BETA = "T_beta"
    """A tree of the schedule: Q-tree search at the label's beta."""
    REFINED = "refined"
    """A refinement of T_beta (the label's beta) that the planner chose by the label's rule."""
    T_W = "T_W"
    """The finest tree: every real cell a leaf."""


@dataclass(frozen=True)
class TreeLabel:
    """What a refinement's tree is: its kind, its beta and, for chosen refinements, the rule.

    Attributes
    ----------
    kind : TreeKind
    beta : float or None
        For ``T_beta``, its beta; for ``refined``, the beta of the T_beta it
        refines; None for ``T_W``.
    rule : str or None
        For ``refined``, the rule that chose the leaves to split.
    """

    kind: TreeKind
    beta: float | None = None
    rule: str | None = None


@dataclass(frozen=True, eq=False)
class Refinement:
    """One abstract path and the tree it was planned on.

    Attributes
    ----------
    tree : TreeLabel
        What the tree is.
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
    leaves : ndarray of int64
        Node ids of the tree's real leaves; read-only, shared with the planner.
    """

    tree: TreeLabel
    vertices: int
    compression: float
    path: Path
    epsilon_obstacles: int
    elapsed: float
    optimal: bool
    leaves: np.ndarray


@dataclass(frozen=True)
class Progress:
    """What a termination condition sees before each refinement."""

    refinements: int
    """Refinements yielded so far."""
    best: Refinement | None
    """The last refinement yielded (the best path so far), or None."""


_Check = Callable[[Progress], StopReason | None]


class Termination:
    """When the anytime loop stops early; checked before each refinement.

    The keywords build the condition "any of these holds"; conditions compose
    with ``|`` (any holds) and ``&`` (all hold), or :meth:`any_of` and
    :meth:`all_of`, as OMPL's ``PlannerTerminationCondition`` does. With no
    condition the loop runs to the optimum.

    Parameters
    ----------
    deadline : float, optional
        A ``time.monotonic()`` instant.
    cancelled : callable, optional
        Returns True once the caller has lost interest.
    max_refinements : int, optional
        Stop after this many refinements.
    first_feasible : bool, optional
        Stop once a refinement is epsilon-feasible.
    """

    def __init__(
        self,
        *,
        deadline: float | None = None,
        cancelled: Callable[[], bool] | None = None,
        max_refinements: int | None = None,
        first_feasible: bool = False,
    ) -> None:
        checks: list[_Check] = []
        if cancelled is not None:
            checks.append(lambda _: StopReason.CANCELLED if cancelled() else None)
        if max_refinements is not None:
            checks.append(
                lambda p: StopReason.MAX_REFINEMENTS if p.refinements >= max_refinements else None
            )
        if first_feasible:
            checks.append(
                lambda p: (
                    StopReason.FIRST_FEASIBLE
                    if p.best is not None and p.best.path.feasible
                    else None
                )
            )
        if deadline is not None:
            checks.append(lambda _: StopReason.DEADLINE if time.monotonic() >= deadline else None)
        self._checks = tuple(checks)
        self._every = False

    @classmethod
    def any_of(cls, *conditions: Termination) -> Termination:
        """Stop when any of the conditions holds (its reason)."""
        combined = cls()
        combined._checks = tuple(c.reason for c in conditions)
        return combined

    @classmethod
    def all_of(cls, *conditions: Termination) -> Termination:
        """Stop when all the conditions hold (the first one's reason)."""
        combined = cls.any_of(*conditions)
        combined._every = True
        return combined

    def __or__(self, other: Termination) -> Termination:
        return Termination.any_of(self, other)

    def __and__(self, other: Termination) -> Termination:
        return Termination.all_of(self, other)

    def reason(self, progress: Progress) -> StopReason | None:
        """Why to stop now, or None to go on."""
        if self._every:
            reasons = [check(progress) for check in self._checks]
            return reasons[0] if reasons and all(reasons) else None
        for check in self._checks:
            reason = check(progress)
            if reason is not None:
                return reason
        return None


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


@dataclass(frozen=True, eq=False)
class _Tree:
    """A tree to plan on: its label, its real leaves, and the leaves new since the last tree."""

    label: TreeLabel
    leaves: np.ndarray
    new: np.ndarray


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

    def refine(self, tree: _Tree, bound: tuple[int, int] | None) -> Refinement:
        """Paint the tree's new leaves and plan on it, within ``bound``."""
        grid = self.pmap.grid
        leaves = tree.leaves
        optimal = leaves.size == grid.real_cells
        path = None
        # Theorem thm:monotonicCost puts the optimum at or below the last cost.
        if optimal:
            # The lexicographic optimum is the feasible one whenever a feasible
            # path exists (M exceeds them all); only when none does is the
            # search over infeasible cells below needed.
            feasible_bound = bound is not None and bound[0] == 0
            path = finest_path(
                self.costs,
                self.pmap.uniform.sides,
                self.start,
                self.goal,
                bound[1] if feasible_bound else ANY_FEASIBLE,
                self.workspace,
            )
        if path is not None:
            # On T_W every infeasible cell is an obstacle leaf: the tile roots' count.
            obstacles = int(self.costs.infeasible[tile_roots(grid)].sum())
        else:
            paint_leaves(self.raster, tree.new, grid.layout)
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
        leaves.setflags(write=False)
        return Refinement(
            tree=tree.label,
            vertices=int(leaves.size),
            compression=leaves.size / grid.real_cells,
            path=path,
            epsilon_obstacles=obstacles,
            elapsed=time.monotonic() - self.began,
            optimal=optimal,
            leaves=leaves,
        )


@numba.njit(cache=True, nogil=True)
def _near_kernel(a, b, gap, side):
    """``_near`` with b's blocks (grown by the gap) filed in square buckets of ``side`` cells."""
    grow = gap + 1  # blocks that touch are 0 apart: a grown block must reach them
    top = b[:, 0].min() - grow
    left = b[:, 1].min() - grow
    rows = (b[:, 2].max() + grow - top) // side + 1
    cols = (b[:, 3].max() + grow - left) // side + 1
    # Counting sort of b's blocks into the buckets they overlap (CSR: start, items).
    start = np.zeros(rows * cols + 1, dtype=np.int64)
    for pass_ in range(2):
        if pass_ == 1:
            for k in range(rows * cols):
                start[k + 1] += start[k]
            items = np.empty(start[rows * cols], dtype=np.int64)
            fill = start[:-1].copy()
        for i in range(b.shape[0]):
            r0 = (b[i, 0] - grow - top) // side
            r1 = (b[i, 2] + grow - 1 - top) // side
            c0 = (b[i, 1] - grow - left) // side
            c1 = (b[i, 3] + grow - 1 - left) // side
            for r in range(r0, r1 + 1):
                for c in range(c0, c1 + 1):
                    if pass_ == 0:
                        start[r * cols + c + 1] += 1
                    else:
                        items[fill[r * cols + c]] = i
                        fill[r * cols + c] += 1
    near = np.zeros(a.shape[0], dtype=np.bool_)
    for j in range(a.shape[0]):
        r0 = max((a[j, 0] - top) // side, 0)
        r1 = min((a[j, 2] - 1 - top) // side, rows - 1)
        c0 = max((a[j, 1] - left) // side, 0)
        c1 = min((a[j, 3] - 1 - left) // side, cols - 1)
        for r in range(r0, r1 + 1):
            for c in range(c0, c1 + 1):
                for k in range(start[r * cols + c], start[r * cols + c + 1]):
                    i = items[k]
                    row_gap = max(b[i, 0] - a[j, 2], a[j, 0] - b[i, 2])
                    col_gap = max(b[i, 1] - a[j, 3], a[j, 1] - b[i, 3])
                    if max(row_gap, col_gap) <= gap:
                        near[j] = True
                        break
                if near[j]:
                    break
            if near[j]:
                break
    return near


def _near(a: np.ndarray, b: np.ndarray, gap: int = 1) -> np.ndarray:
    """Which blocks of ``a`` (n, 4) lie within ``gap`` cells of some block of ``b`` (m, 4).

    Blocks are real parts ``(top, left, bottom, right)``, half-open; the gap
    is the larger of the row and column gaps (0 when they touch or overlap).
    b's blocks are filed in buckets about the size of its largest block, so a
    block of a is compared only with the few nearby.
    """
    if not (a.shape[0] and b.shape[0]):
        return np.zeros(a.shape[0], dtype=bool)
    side = int(max((b[:, 2] - b[:, 0]).max(), (b[:, 3] - b[:, 1]).max(), gap, 8))
    return _near_kernel(a.astype(np.int64), b.astype(np.int64), int(gap), side)


def _real_rects(pmap: PlanningMap, nodes: np.ndarray) -> np.ndarray:
    rows, cols, sizes = pmap.blocks(nodes)
    bottom = np.minimum(rows + sizes, pmap.height)
    right = np.minimum(cols + sizes, pmap.width)
    return np.stack([rows, cols, bottom, right], axis=1)


class TreeSequence:
    """The trees of one run, each refining the last, the next chosen from the last path.

    Before the first epsilon-feasible path:

    1. The first tree is the schedule's largest T_beta within
       :func:`first_tree_budget` vertices, or, when even its first T_beta is
       larger (ties at the root's ``beta*`` expand many nodes at once), the
       prefix of the expansion order that fits the budget (rule
       :data:`PREFIX`, a refinement of the tile roots, which are T_beta for
       every beta <= 1).
    2. While the path is infeasible: its multi-cell epsilon-obstacle blocks
       and those touching it split by one level or, when its only infeasible
       blocks are cells, the multi-cell epsilon-obstacle blocks within a
       reach of its blocks (rule :data:`PATH_OBSTACLES`); when there are
       none, the schedule's next tree.

    Then the schedule's trees, each joined with the splits made so far
    (labelled T_beta when the splits lie inside it, else rule
    :data:`JOINED`), then the path's coarse blocks split to cells
    (:data:`PATH_CELLS`), then T_W. After the first feasible path the trees
    before T_W are searched only while their vertices add up to at most
    :data:`SEARCH_LIMIT` of the final search's size.

    Parameters
    ----------
    pmap : PlanningMap
    costs : BlockCosts
        The problem's block costs, for which blocks are epsilon-obstacles.
    schedule : iterable of float
        Increasing betas.
    """

    def __init__(self, pmap: PlanningMap, costs: BlockCosts, schedule: Iterable[float]) -> None:
        self.pmap = pmap
        self.costs = costs
        self.schedule = iter(schedule)
        self.budget = SEARCH_LIMIT * pmap.uniform.rim_cells
        self.leaves = tile_roots(pmap.grid)
        self.count = 0  # nodes of the expansion order expanded
        self.beyond = -1  # the largest rank of a node split outside that prefix
        self.beta = 1.0  # of the last T_beta the tree refines
        self.painted = False
        self.in_schedule = True
        self.done = False
        self.searched_after_feasible = 0
        self.reach = 1  # cells beside the path whose obstacle blocks split
        self.infeasible_before = np.iinfo(np.int64).max

    def _tree(self, label: TreeLabel, stay: np.ndarray, new: np.ndarray) -> _Tree:
        leaves = np.concatenate([stay, new])
        # The first tree paints every leaf: tile roots that stay were never painted.
        fresh = new if self.painted else leaves
        self.leaves, self.painted = leaves, True
        if leaves.size == self.pmap.grid.real_cells:
            label = TreeLabel(TreeKind.T_W)
            self.done = True
        return _Tree(label, leaves, fresh)

    def _final(self) -> _Tree:
        cells = self.pmap.finest_leaves
        self.done = True
        self.leaves = cells
        return _Tree(TreeLabel(TreeKind.T_W), cells, cells)

    def _scheduled(
        self, limit: float = math.inf
    ) -> tuple[TreeLabel, np.ndarray, np.ndarray] | None:
        """The schedule's next tree that grows the current one, joined with it; None at its end.

        Betas that expand no more of the order, or only nodes already split,
        are skipped. A tree that may have more than ``limit`` vertices (each
        node expanded adds at most three) is not made: None, and the schedule
        ends.
        """
        thresholds, grid = self.pmap.thresholds, self.pmap.grid
        while self.in_schedule:
            beta = next(self.schedule, None)
            if beta is None:
                self.in_schedule = False
                break
            if not beta > 0.0:
                raise InvalidInputError("schedule", f"schedule betas must be > 0, got {beta!r}")
            count = thresholds.expanded_count(beta)
            if count <= self.count:
                continue
            if self.leaves.size + 3 * (count - self.count) > limit:
                self.in_schedule = False
                break
            stay, new = thresholds.grow(self.leaves, count, grid)
            self.count, self.beta = count, beta
            if not new.size:
                continue
            if self.beyond < count:
                return TreeLabel(TreeKind.T_BETA, beta), stay, new
            return TreeLabel(TreeKind.REFINED, beta, JOINED), stay, new
        return None

    def _split_once(self, chosen: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        self.beyond = max(self.beyond, int(self.pmap.thresholds.rank[self.leaves[chosen]].max()))
        return split_once(self.leaves, chosen, self.pmap.grid)

    def next_tree(self, last: Refinement | None) -> _Tree | None:
        """The tree after the one ``last`` was planned on (the first for None); None at the end."""
        if self.done:
            return None
        if last is None:
            return self._first()
        if not last.path.feasible:
            return self._towards_feasible(last)
        return self._improving(last)

    def _first(self) -> _Tree:
        thresholds, grid = self.pmap.thresholds, self.pmap.grid
        fits = max(1, (first_tree_budget(grid.real_cells) - self.leaves.size) // 3)
        # The largest tree of the schedule within the budget (each node expanded
        # adds at most three vertices); the next beta is kept for later.
        chosen = None
        for beta in self.schedule:
            if not beta > 0.0:
                raise InvalidInputError("schedule", f"schedule betas must be > 0, got {beta!r}")
            count = thresholds.expanded_count(beta)
            if count > fits:
                self.schedule = itertools.chain([beta], self.schedule)
                break
            if count > (0 if chosen is None else chosen[1]):
                chosen = beta, count
        if chosen is None:
            first = next(self.schedule, None)
            if first is not None:
                self.schedule = itertools.chain([first], self.schedule)
                # Ties at one beta* expand many nodes at once: the prefix that fits first.
                self.count = fits
                stay, new = thresholds.grow(self.leaves, fits, grid)
                return self._tree(TreeLabel(TreeKind.REFINED, 1.0, PREFIX), stay, new)
        if chosen is None:
            # No beta grows the tree: the tile roots, T_beta for every beta <= 1.
            return self._tree(TreeLabel(TreeKind.T_BETA, 1.0), self.leaves, _NO_LEAVES)
        beta, count = chosen
        stay, new = thresholds.grow(self.leaves, count, grid)
        self.count, self.beta = count, beta
        return self._tree(TreeLabel(TreeKind.T_BETA, beta), stay, new)

    def _towards_feasible(self, last: Refinement) -> _Tree:
        pmap = self.pmap
        leaves = self.leaves
        multi = real_area(np.stack(pmap.blocks(leaves), axis=1), pmap.grid) > 1
        candidates = self.costs.obstacle(leaves) & multi
        chosen = candidates & np.isin(leaves, last.path.nodes)
        if chosen.any():
            # With them, the obstacle blocks touching the path: its way round.
            chosen[candidates] |= _near(
                _real_rects(pmap, leaves[candidates]), _real_rects(pmap, last.path.nodes), 0
            )
        elif candidates.any():
            # Beside the path: a wider reach while its infeasible cells do not fall
            # (the way round is further off).
            infeasible = last.path.exact_cost[0]
            self.reach = self.reach * 2 if infeasible >= self.infeasible_before else 1
            self.infeasible_before = infeasible
            chosen = candidates.copy()
            chosen[candidates] = _near(
                _real_rects(pmap, leaves[candidates]),
                _real_rects(pmap, last.path.nodes),
                self.reach,
            )
        if chosen.any():
            stay, new = self._split_once(chosen)
            return self._tree(TreeLabel(TreeKind.REFINED, self.beta, PATH_OBSTACLES), stay, new)
        scheduled = self._scheduled()
        if scheduled is not None:
            return self._tree(*scheduled)
        return self._improving(last)

    def _improving(self, last: Refinement) -> _Tree:
        grid = self.pmap.grid
        feasible = last.path.feasible

        # A search costs about its graph's size; until a path is feasible the
        # trees short of T_W are the cheap way to one, so they are kept. Trees
        # past the budget are not even made.
        left = self.budget - self.searched_after_feasible if feasible else math.inf
        scheduled = self._scheduled(left)
        if scheduled is not None:
            label, stay, new = scheduled
            if stay.size + new.size > left:
                return self._final()
            self.searched_after_feasible += stay.size + new.size if feasible else 0
            return self._tree(label, stay, new)
        # Blocks holding one real cell (padding aside) are cells already.
        area = real_area(last.path.blocks, grid)
        coarse = last.path.nodes[area > 1]
        on_path = np.isin(self.leaves, coarse)
        size = self.leaves.size + int(area[area > 1].sum()) - coarse.size
        if on_path.any() and size <= left:
            stay, new = split_leaves(self.leaves, on_path, grid)
            self.searched_after_feasible += stay.size + new.size if feasible else 0
            self.beyond = NEVER
            return self._tree(TreeLabel(TreeKind.REFINED, self.beta, PATH_CELLS), stay, new)
        return self._final()


class AnytimePlanner:
    """Plans on a growing sequence of trees, yielding each improved path.

    A planner runs once: a second call to :meth:`refinements` raises. Planning
    is deterministic, so a new planner on the same problem yields the same
    refinements.

    Parameters
    ----------
    pmap : PlanningMap
    problem : PlanningProblem
    costs : BlockCosts, optional
        Block costs for ``problem.params``; the map's cached table
        (:meth:`PlanningMap.block_costs`) when omitted.
    schedule : iterable of float, optional
        Increasing betas; :func:`planner_core.schedule.default_schedule` when
        omitted. Betas that do not grow the tree are skipped.

    Attributes
    ----------
    stop_reason : StopReason or None
        After iteration: why it ended.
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
        self.stop_reason: StopReason | None = None
        self._started = False

    def refinements(self, termination: Termination | None = None) -> Iterator[Refinement]:
        """Yield refinements until T_W is reached or ``termination`` holds.

        Raises
        ------
        RuntimeError
            If the planner has run before.
        """
        if self._started:
            raise RuntimeError("an AnytimePlanner runs once: make a new one to plan again")
        self._started = True
        return self._run(termination or Termination())

    def _run(self, termination: Termination) -> Iterator[Refinement]:
        planning = _Planning(self.pmap, self.start, self.goal, self.costs)
        trees = TreeSequence(self.pmap, self.costs, self.schedule)
        best: Refinement | None = None
        count = 0
        while True:
            reason = termination.reason(Progress(count, best))
            if reason is not None:
                self.stop_reason = reason
                return
            tree = trees.next_tree(best)
            if tree is None:
                self.stop_reason = StopReason.OPTIMAL
                return
            best = planning.refine(tree, None if best is None else best.path.exact_cost)
            count += 1
            yield best
            if best.optimal:
                self.stop_reason = StopReason.OPTIMAL
                return


def plan(
    pmap: PlanningMap,
    problem: PlanningProblem,
    beta: float | None = None,
    costs: BlockCosts | None = None,
) -> Refinement:
    """Plan once, on T_beta, or on T_W (the optimal path) when ``beta`` is None."""
    planning = _Planning(pmap, *_validated(pmap, problem, costs))
    leaves = pmap.leaves(beta)
    if leaves.size == pmap.grid.real_cells:
        label = TreeLabel(TreeKind.T_W)
    else:
        label = TreeLabel(TreeKind.T_BETA, beta)
    return planning.refine(_Tree(label, leaves, leaves), None)
