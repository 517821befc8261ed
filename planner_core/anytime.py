"""The anytime loop: abstract paths that improve until they are optimal.

Paper, Sec. ``sec:planningOnAbstractions`` and DISCUSSION: for growing
resolution, plan on a tree (eq. 16, ``eq:abstractPathProblem``, with the cost
of eq. 15, ``eq:abstractObjectiveFunction``); by Theorem ``thm:monotonicCost``
the abstract cost never rises from a tree to any tree that refines it, and by
Prop. ``prop:epsFeasibleAbsPath`` a path with ``J < M`` is epsilon-feasible,
so once feasible, every later path is too. The last refinement is on T_W: the
optimal finest-resolution path (eq. 1, ``eq:FRPpathProblem``).

Shaped after OMPL's anytime planners: a problem definition
(:class:`~planner_core.problem.PlanningProblem`), a planner that yields the
best solution so far until a termination condition holds
(:class:`~planner_core.termination.Termination`), why it stopped
(:class:`~planner_core.termination.StopReason`), and solutions marked optimal
(exact, on T_W) or not.

The loop races two searches (:mod:`planner_core.budget`): the exact T_W
search (:class:`~planner_core.finest.FinestSearch`), from the start, in
slices; and the trees the rules choose (:mod:`planner_core.rules`, tried in
order), each searched with the last cost as its bound, which may spend only
a share of the T_W search's work so far. Whichever ends it, the T_W search's
path is the last refinement. A problem with no feasible path
(:func:`~planner_core.problem.resolve`) gets one refinement instead: the
least-obstacle optimum on T_W.

A planner may be given an incumbent: a path known before it starts (a
follow-mode stream's optimum on the map's previous version). When it is
feasible on this map, it is the first refinement, at its cost here, and the
T_W search alone follows, bounded by that cost: the trees' paths, whose
blocks cost all their cells, are there to find a first feasible path, which
is known already (:func:`planner_core.replanning.kept_path`).

In d dimensions (:func:`volume_refinements`, a
:class:`~planner_core.grid.VolumeGrid`) the loop is, for now, the schedule's
trees one after the other, each grown from the last, with one rule while the
path is infeasible (:data:`~planner_core.trees.MIXED_ON_PATH`), then the T_W
search: no race or incumbent yet.

Example
-------
>>> import numpy as np
>>> from planner_core import AnytimePlanner, PlanningProblem, Termination, prepare_map
>>> occupancy = np.zeros((64, 64))
>>> occupancy[20:24, :48] = 1.0  # a wall with a gap on the right
>>> planner = AnytimePlanner(prepare_map(occupancy), PlanningProblem((2, 3), (60, 5)))
>>> for refinement in planner.refinements(Termination(deadline=None)):
...     print(refinement.tree.kind, refinement.path.feasible, refinement.optimal)
T_W True True
>>> planner.stop_reason
<StopReason.OPTIMAL: 'optimal'>
"""

from __future__ import annotations

import dataclasses
import itertools
import time
from collections.abc import Generator, Iterable, Iterator
from dataclasses import dataclass

import numpy as np

from planner_core.budget import (
    CORRIDOR_SLICE,
    CORRIDOR_WEIGHT,
    FINEST_SLICE,
    PAINT_WEIGHT,
    SEARCH_WEIGHT,
    STEP_WEIGHT,
    Budget,
    Work,
    corridor_pays,
    head_start,
)
from planner_core.corridor import CorridorSearch
from planner_core.costs import BlockCosts
from planner_core.errors import InvalidInputError
from planner_core.feasibility import mixed_blocks
from planner_core.finest import (
    FOUND,
    NO_BOUND,
    RUNNING,
    FinestSearch,
    LeastObstacleSearch,
    SparseFinestSearch,
    volume_finest_path,
)
from planner_core.graph import LeafRaster, paint_leaves
from planner_core.grid import VolumeGrid, finest_leaves, real_child_nodes, tile_roots
from planner_core.map import PlanningMap
from planner_core.paths import Path
from planner_core.problem import (
    Infeasibility,
    PlanningProblem,
    ResolvedProblem,
    ends_infeasibility,
    resolve,
)
from planner_core.qtree import ExpansionThresholds
from planner_core.replanning import kept_path
from planner_core.rules import (
    Proposal,
    TreeGrowth,
    corridor_tree,
    first_tree,
    path_cells_tree,
    scheduled_tree,
)
from planner_core.schedule import checked_beta, checked_betas, default_schedule
from planner_core.search import SearchWorkspace, shortest_path, volume_shortest_path
from planner_core.sparse import SparseCosts, SparseForest
from planner_core.termination import Progress, StopReason, Termination
from planner_core.trees import MIXED_ON_PATH, Tree, TreeKind, TreeLabel

__all__ = [
    "AnytimePlanner",
    "Refinement",
    "VolumePlanner",
    "plan",
    "plan_steps",
    "volume_refinements",
    "volume_steps",
    "volume_tree_refinement",
]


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
        True only on T_W, where the path is the optimal finest-resolution path
        (unless it is the incumbent).
    leaves : ndarray of int64
        Node ids of the tree's real leaves; read-only, shared with the planner.
    infeasibility : Infeasibility or None
        When no feasible path exists, which end rules it out and why (the path
        is then the least-obstacle optimum, ``J >= M``).
    incumbent : bool
        The path is the planner's incumbent, not searched here: a path on T_W at
        its cost on this map, not known to be optimal.
    """

    tree: TreeLabel
    vertices: int
    compression: float
    path: Path
    epsilon_obstacles: int
    elapsed: float
    optimal: bool
    leaves: np.ndarray
    infeasibility: Infeasibility | None = None
    incumbent: bool = False


class _Searcher:
    """What the abstract searches of one problem share: the leaf raster and scratch space."""

    def __init__(self, pmap: PlanningMap, resolved: ResolvedProblem, began: float) -> None:
        self.pmap = pmap
        self.resolved = resolved
        self.began = began
        grid = pmap.grid
        self.raster = LeafRaster(grid.height, grid.width, marked=(resolved.start, resolved.goal))
        self.workspace = SearchWorkspace.take(grid.layout)

    def close(self) -> None:
        self.workspace.give_back()

    def paint(self, tree: Tree) -> None:
        """Paint the tree's new leaves (a tree is painted before it is searched)."""
        paint_leaves(self.raster, tree.new, self.pmap.grid.layout)

    def search(self, tree: Tree, bound: tuple[int, int] | None) -> tuple[Refinement, int]:
        """Plan on the painted tree within ``bound``; the refinement and the vertices settled."""
        resolved = self.resolved
        path, settled = shortest_path(
            self.raster,
            resolved.costs,
            resolved.start,
            resolved.goal,
            bound=bound,
            workspace=self.workspace,
        )
        if path is None:
            raise RuntimeError("no path within the bound: Theorem 1 violated")
        obstacles = int(np.count_nonzero(resolved.costs.obstacle(tree.leaves)))
        return _refinement(self.pmap, tree.label, tree.leaves, path, obstacles, self.began), settled


def _refinement(
    pmap: PlanningMap,
    label: TreeLabel,
    leaves: np.ndarray,
    path: Path,
    obstacles: int,
    began: float,
    infeasibility: Infeasibility | None = None,
    incumbent: bool = False,
) -> Refinement:
    optimal = label.kind == TreeKind.T_W and not incumbent
    return Refinement(
        tree=label,
        vertices=int(leaves.size),
        compression=leaves.size / pmap.real_cells,
        path=path,
        epsilon_obstacles=obstacles,
        elapsed=time.monotonic() - began,
        optimal=optimal,
        leaves=leaves,
        infeasibility=infeasibility,
        incumbent=incumbent,
    )


def _finest_refinement(
    pmap: PlanningMap, resolved: ResolvedProblem, path: Path, began: float, incumbent: bool = False
) -> Refinement:
    """A path on T_W: the T_W search's optimum, or the incumbent."""
    # On T_W every epsilon-obstacle cell is an obstacle leaf.
    obstacles = int(resolved.costs.feasibility.component_cells[0])
    label = TreeLabel(TreeKind.T_W)
    return _refinement(
        pmap, label, pmap.finest_leaves, path, obstacles, began, resolved.infeasibility, incumbent
    )


def _finest_search(
    pmap: PlanningMap, resolved: ResolvedProblem
) -> FinestSearch | LeastObstacleSearch:
    kind = FinestSearch if resolved.infeasibility is None else LeastObstacleSearch
    return kind(resolved.costs, pmap.uniform.sides, resolved.start, resolved.goal)


def _default_schedule(pmap: PlanningMap) -> Iterator[float]:
    """:func:`~planner_core.schedule.default_schedule`, made when the first tree asks: a run
    that makes no tree (its T_W search ended first, or it began from an incumbent) needs
    no thresholds, which a patched map makes on first use."""
    yield from default_schedule(pmap.thresholds)


class AnytimePlanner:
    """Plans on a growing sequence of trees, yielding each improved path.

    A planner runs once: a second call to :meth:`refinements` or
    :meth:`steps` raises. Planning is deterministic (its budgets count work,
    not seconds), so a new planner on the same problem yields the same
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
    incumbent : ndarray of int, shape (n, 2), optional
        ``(row, col)`` of a path's cells from the start to the goal, known before
        planning (:func:`planner_core.replanning.kept_path`). When it is
        feasible on this map it is the first refinement, and only the T_W
        search runs after it; otherwise it is not used.

    Attributes
    ----------
    infeasibility : Infeasibility or None
        Known at once: whether the problem has no epsilon-feasible path, and why.
    incumbent : Path or None
        The incumbent given, as a path on this map, when it is feasible here.
    stop_reason : StopReason or None
        After iteration: why it ended.
    work : Budget
        The work counted so far: the trees' and the T_W search's.
    """

    def __init__(
        self,
        pmap: PlanningMap,
        problem: PlanningProblem,
        costs: BlockCosts | None = None,
        schedule: Iterable[float] | None = None,
        incumbent: np.ndarray | None = None,
    ) -> None:
        self.pmap = pmap
        self.resolved = resolve(pmap, problem, costs)
        self.infeasibility = self.resolved.infeasibility
        self.incumbent = None
        if incumbent is not None:
            path = kept_path(incumbent, self.resolved.costs, problem.start, problem.goal)
            self.incumbent = path if path.feasible else None
        self.schedule = _default_schedule(pmap) if schedule is None else schedule
        self.stop_reason: StopReason | None = None
        self.work = Budget()
        self._started = False

    def refinements(self, termination: Termination | None = None) -> Iterator[Refinement]:
        """Yield refinements until the optimum, or until ``termination`` holds.

        Raises
        ------
        RuntimeError
            If the planner has run before.
        """
        return (step for step in self.steps(termination) if step is not None)

    def steps(self, termination: Termination | None = None) -> Iterator[Refinement | None]:
        """Yield each slice of the work: a refinement when the slice made one, else None.

        For cooperative schedulers (the service's planner processes): each
        item costs at most a few milliseconds, so other work can run between
        them. ``termination`` is checked before every slice.

        Raises
        ------
        RuntimeError
            If the planner has run before.
        """
        if self._started:
            raise RuntimeError("an AnytimePlanner runs once: make a new one to plan again")
        self._started = True
        termination = termination or Termination()
        if self.infeasibility is not None:
            return self._least_obstacle(termination)
        if self.incumbent is not None:
            return self._improve(termination, self.incumbent)
        return self._race(termination)

    def _improve(self, termination: Termination, incumbent: Path) -> Iterator[Refinement | None]:
        """The incumbent, then the T_W search within its cost."""
        began = time.monotonic()
        best = _finest_refinement(self.pmap, self.resolved, incumbent, began, incumbent=True)
        yield best
        bound = incumbent.exact_cost[1]
        path = yield from self._search_alone(termination, Progress(1, best), bound)
        if self.stop_reason is not None:
            return
        if path is None:
            raise RuntimeError("no T_W path within the incumbent's cost: its bound is wrong")
        yield _finest_refinement(self.pmap, self.resolved, path, began)
        self.stop_reason = StopReason.OPTIMAL

    def _least_obstacle(self, termination: Termination) -> Iterator[Refinement | None]:
        """No feasible path: one search, the least-obstacle optimum on T_W."""
        began = time.monotonic()
        path = yield from self._search_alone(termination, Progress(0, None))
        if self.stop_reason is not None:
            return
        yield _finest_refinement(self.pmap, self.resolved, path, began)
        self.stop_reason = StopReason.INFEASIBLE

    def _search_alone(
        self, termination: Termination, progress: Progress, bound: int | None = None
    ) -> Generator[None, None, Path | None]:
        """The T_W search with no tree beside it, a slice per step (within ``bound`` quanta,
        when given); its path, or None. When ``termination`` holds first, it stops there
        and sets :attr:`stop_reason`."""
        search = _finest_search(self.pmap, self.resolved)
        try:
            while search.state == RUNNING:
                reason = termination.reason(progress)
                if reason is not None:
                    self.stop_reason = reason
                    return None
                before = search.settled
                if bound is None:
                    search.advance(FINEST_SLICE)
                else:
                    search.advance(FINEST_SLICE, bound)
                self.work.finest += search.settled - before
                if search.state == RUNNING:
                    yield None
        finally:
            search.close()
        return search.path()

    def _race(self, termination: Termination) -> Iterator[Refinement | None]:
        """The T_W search and the trees before it, sharing the work (:mod:`planner_core.budget`)."""
        began = time.monotonic()
        budget = self.work
        resolved = self.resolved
        distance = abs(resolved.start[0] - resolved.goal[0]) + abs(
            resolved.start[1] - resolved.goal[1]
        )
        budget.head_start = head_start(resolved.costs.search_costs, distance)
        finest = _finest_search(self.pmap, resolved)
        trees = self._trees(TreeGrowth(self.pmap, self.resolved, self.schedule), budget, began)
        request: Work | Refinement | None = next(trees)
        best: Refinement | None = None
        count = 0
        try:
            while True:
                reason = termination.reason(Progress(count, best))
                if reason is not None:
                    self.stop_reason = reason
                    return
                if finest.state != RUNNING:
                    yield _finest_refinement(self.pmap, self.resolved, finest.path(), began)
                    self.stop_reason = StopReason.OPTIMAL
                    return
                if isinstance(request, Refinement):
                    best, count = request, count + 1
                    request = next(trees, None)
                    yield best
                    continue
                feasible = best is not None and best.path.feasible
                owed = FINEST_SLICE if request is None else budget.owed(request.units, feasible)
                if owed > 0:
                    settled = finest.settled
                    bound = best.path.exact_cost[1] if feasible else NO_BOUND
                    finest.advance(min(owed, FINEST_SLICE), bound)
                    budget.finest += finest.settled - settled
                    if finest.state == RUNNING:
                        yield None
                    continue
                request = next(trees, None)  # the trees' side does the work granted
        finally:
            trees.close()
            finest.close()

    def _trees(
        self, growth: TreeGrowth, budget: Budget, began: float
    ) -> Iterator[Work | Refinement]:
        """The trees before T_W, rule by rule: each request for work, then each refinement."""
        # Nothing is made before the first grant: a run the T_W search ends in its head
        # start pays for no tree.
        yield Work(STEP_WEIGHT)
        side = _Trees(self.pmap, self.resolved, budget, began)
        try:
            yield from side.run(growth)
        finally:
            side.close()


class _Trees:
    """The trees before T_W: made by the rules in order, painted, searched within the last cost.

    A tree that adds no leaf is not searched; one that has every cell is T_W,
    which the T_W search gives, so the trees end there. A tree is made only
    when the budget grants its making, and searched only when it grants its
    search, each asked for by its most: the leaves it may add, the leaves the
    search may settle (under a feasible bound, only feasible ones).
    """

    def __init__(
        self, pmap: PlanningMap, resolved: ResolvedProblem, budget: Budget, began: float
    ) -> None:
        self.pmap = pmap
        self.resolved = resolved
        self.budget = budget
        self.searcher = _Searcher(pmap, resolved, began)

    def close(self) -> None:
        self.searcher.close()

    def made(self, proposal: Proposal):
        """Ask for the work of making a tree, make and paint it; None if it is no new tree."""
        yield Work(STEP_WEIGHT + PAINT_WEIGHT * proposal.new)
        tree = proposal.make()
        self.budget.spend(STEP_WEIGHT + PAINT_WEIGHT * tree.new.size)
        if not tree.new.size or tree.leaves.size == self.pmap.real_cells:
            return None
        self.searcher.paint(tree)
        return tree

    def searched(self, tree: Tree, bound: tuple[int, int] | None):
        """Ask for the work of searching a tree (every leaf it may settle), search it."""
        costs = self.resolved.costs
        if bound is not None and bound[0] == 0:  # only feasible leaves are entered
            candidates = tree.leaves.size - int(np.count_nonzero(costs.infeasible[tree.leaves]))
        else:
            candidates = tree.leaves.size
        yield Work(SEARCH_WEIGHT * candidates)
        refinement, settled = self.searcher.search(tree, bound)
        self.budget.spend(SEARCH_WEIGHT * settled)
        yield refinement
        return refinement

    def corridor(self):
        """Run the corridor search in slices of granted work; its blocks' node ids."""
        resolved = self.resolved
        yield Work(STEP_WEIGHT)
        self.budget.spend(STEP_WEIGHT)
        corridor = CorridorSearch(resolved.costs, resolved.start, resolved.goal)
        slice_ = CORRIDOR_SLICE
        try:
            while corridor.state == RUNNING:
                # Slices double: a short corridor asks for little, a long one for few slices.
                yield Work(CORRIDOR_WEIGHT * slice_)
                visited = corridor.visited
                corridor.advance(slice_)
                self.budget.spend(CORRIDOR_WEIGHT * (corridor.visited - visited))
                slice_ = min(2 * slice_, FINEST_SLICE)
        finally:
            corridor.close()
        return corridor.nodes()

    def run(self, growth: TreeGrowth) -> Iterator[Work | Refinement]:
        real_cells = self.pmap.real_cells
        best = None
        proposal = first_tree(growth)
        if proposal is not None:
            tree = yield from self.made(proposal)
            if tree is None:
                return
            best = yield from self.searched(tree, None)
        if best is None or not best.path.feasible:
            if not corridor_pays(self.resolved.costs.search_costs):
                return  # only the T_W search finds a feasible path cheaply here
            nodes = yield from self.corridor()
            tree = yield from self.made(corridor_tree(growth, nodes))
            if tree is None:
                return
            bound = (0, int(self.resolved.costs.units[nodes].sum()))
            best = yield from self.searched(tree, bound)
        while growth.leaves.size < real_cells:
            proposal = scheduled_tree(growth) or path_cells_tree(growth, best.path)
            if proposal is None:
                return
            tree = yield from self.made(proposal)
            if tree is not None:
                best = yield from self.searched(tree, best.path.exact_cost)


def plan_steps(
    pmap: PlanningMap,
    problem: PlanningProblem,
    beta: float | None = None,
    costs: BlockCosts | None = None,
) -> Iterator[Refinement | None]:
    """:func:`plan` in slices of work, for cooperative schedulers: None after each slice but
    the last, which is the refinement."""
    began = time.monotonic()
    resolved = resolve(pmap, problem, costs)
    leaves = pmap.leaves(beta)
    if leaves.size < pmap.real_cells:
        tree = Tree(TreeLabel(TreeKind.T_BETA, beta), leaves, leaves)
        searcher = _Searcher(pmap, resolved, began)
        try:
            searcher.paint(tree)
            refinement, _ = searcher.search(tree, None)
        finally:
            searcher.close()
        if resolved.infeasibility is None:
            yield refinement
            return
        yield _refinement(
            pmap,
            refinement.tree,
            leaves,
            refinement.path,
            refinement.epsilon_obstacles,
            began,
            resolved.infeasibility,
        )
        return
    search = _finest_search(pmap, resolved)
    try:
        while search.advance(FINEST_SLICE) == RUNNING:
            yield None
    finally:
        search.close()
    yield _finest_refinement(pmap, resolved, search.path(), began)


def plan(
    pmap: PlanningMap,
    problem: PlanningProblem,
    beta: float | None = None,
    costs: BlockCosts | None = None,
) -> Refinement:
    """Plan once, on T_beta, or on T_W (the optimal path) when ``beta`` is None.

    The path is the optimum of that tree; for a problem with no feasible path
    (:attr:`Refinement.infeasibility`), the least-obstacle one.
    """
    *_, last = plan_steps(pmap, problem, beta, costs)
    return last


def volume_refinements(
    grid: VolumeGrid | SparseForest,
    thresholds: ExpansionThresholds,
    costs: BlockCosts | SparseCosts,
    start: tuple[int, ...],
    goal: tuple[int, ...],
    schedule: Iterable[float] | None = None,
) -> Iterator[Refinement]:
    """The refinements of :func:`volume_steps`, without its slices; the same parameters."""
    for step in volume_steps(grid, thresholds, costs, start, goal, schedule):
        if step is not None:
            yield step


def volume_steps(
    grid: VolumeGrid | SparseForest,
    thresholds: ExpansionThresholds,
    costs: BlockCosts | SparseCosts,
    start: tuple[int, ...],
    goal: tuple[int, ...],
    schedule: Iterable[float] | None = None,
) -> Iterator[Refinement | None]:
    """The anytime loop in d dimensions: the schedule's trees T_beta, then T_W.

    Each tree is grown from the last: T_beta joined with the splits before it
    (:meth:`ExpansionThresholds.grow`), and, while its path is infeasible, the mixed
    blocks on that path split into their children (:data:`MIXED_ON_PATH`) until it is
    feasible or runs through epsilon-pure blocks only. The first tree is T_1, the tile
    roots: the rule then splits only the blocks the paths meet. Every tree refines the
    last, so by Theorem ``thm:monotonicCost`` J never rises; a tree's path is yielded
    when it is cheaper than the last one yielded. The last refinement is T_W's optimum
    (:func:`planner_core.finest.volume_finest_path`), marked optimal.

    Parameters
    ----------
    grid : VolumeGrid or SparseForest
    thresholds : ExpansionThresholds
        Of the grid's tables (:func:`planner_core.information.volume_information_tables`,
        :func:`planner_core.sparse.sparse_thresholds`).
    costs : BlockCosts or SparseCosts
        Of the grid (:func:`planner_core.costs.volume_block_costs`,
        :func:`planner_core.sparse.sparse_costs`). On a sparse map the T_W refinement lists
        no leaves (they are its cells); its ``vertices`` counts them.
    start, goal : tuple of int
        Real cells.
    schedule : iterable of float, optional
        Increasing betas; :func:`~planner_core.schedule.default_schedule` when omitted.

    Yields
    ------
    Refinement or None
        None after each slice of the sparse T_W search (:data:`FINEST_SLICE` cells), so a
        caller can check its termination condition between them.

    Raises
    ------
    InvalidInputError
        ``field="start"`` or ``"goal"`` for a point that is not a cell of the map;
        ``field="schedule"`` for a beta that is not > 0.
    """
    _check_volume_ends(grid, start, goal)
    began = time.monotonic()
    betas = default_schedule(thresholds) if schedule is None else checked_betas(schedule)
    leaves = tile_roots(grid)
    best = None
    finest = SparseFinestSearch(costs, start, goal) if isinstance(grid, SparseForest) else None
    for beta in itertools.chain([1.0], betas):  # T_1: the tile roots
        kept, created = thresholds.grow(leaves, thresholds.expanded_count(beta), grid)
        leaves = np.sort(np.concatenate([kept, created]))
        label = TreeLabel(TreeKind.T_BETA, beta)
        while True:
            # The T_W search first, as much work (cells settled) as the tree's search will
            # do (about its leaves), after a head start of FINEST_SLICE cells: where it is
            # quick, its optimum is the first answer.
            budget = leaves.size + (FINEST_SLICE if best is None else 0)
            if finest is not None and (yield from _in_slices(finest, budget)) == FOUND:
                yield _finest_volume_refinement(finest.path(), costs, grid, began)
                return
            path, _ = volume_shortest_path(leaves, costs, grid, start, goal)
            if best is None or path.exact_cost < best:
                best = path.exact_cost
                yield _volume_refinement(label, leaves, path, costs, grid, began)
            if path.feasible:
                break
            mixed = path.nodes[mixed_blocks(path.nodes, costs.of(path.nodes)[0], grid)]
            if not mixed.size:
                break  # every block on the path is pure: no feasible way through this tree
            split = real_child_nodes(mixed, grid)
            leaves = np.sort(np.concatenate([np.setdiff1d(leaves, mixed), split]))
            label = TreeLabel(TreeKind.REFINED, beta, MIXED_ON_PATH)
    if finest is not None:
        yield from _in_slices(finest, NO_BOUND)
        path = finest.path()
    else:
        path, _ = volume_finest_path(costs, grid, start, goal)
    yield _finest_volume_refinement(path, costs, grid, began)


def _check_volume_ends(
    grid: VolumeGrid | SparseForest, start: tuple[int, ...], goal: tuple[int, ...]
) -> None:
    for field, cell in (("start", start), ("goal", goal)):
        if not grid.contains(tuple(cell)):
            shape = " x ".join(map(str, grid.shape))
            raise InvalidInputError(
                field, f"{field} {tuple(cell)} is not a cell of the {shape} map"
            )


def volume_tree_refinement(
    grid: VolumeGrid | SparseForest,
    thresholds: ExpansionThresholds,
    costs: BlockCosts | SparseCosts,
    start: tuple[int, ...],
    goal: tuple[int, ...],
    beta: float,
) -> Refinement:
    """The optimal path on T_beta alone (eq. 16), in d dimensions: one plan, no refinement.

    Parameters are those of :func:`volume_steps`, and ``beta`` > 0.

    Raises
    ------
    InvalidInputError
        As :func:`volume_steps`; ``field="beta"`` for a beta that is not > 0.
    """
    _check_volume_ends(grid, start, goal)
    beta = checked_beta(beta)
    began = time.monotonic()
    kept, created = thresholds.grow(tile_roots(grid), thresholds.expanded_count(beta), grid)
    leaves = np.sort(np.concatenate([kept, created]))
    path, _ = volume_shortest_path(leaves, costs, grid, start, goal)
    return _volume_refinement(TreeLabel(TreeKind.T_BETA, beta), leaves, path, costs, grid, began)


class VolumePlanner:
    """The anytime planner in d dimensions, under a termination condition (as OMPL's).

    :func:`volume_steps` for one problem; :meth:`steps` checks ``termination``
    between its steps (after each refinement, and each slice of the T_W search) and
    says in :attr:`stop_reason` why it ended: ``optimal`` or ``infeasible`` (the last
    refinement is T_W's optimum, feasible or not), or the condition's reason.

    Parameters
    ----------
    grid, thresholds, costs, start, goal
        As for :func:`volume_steps`.
    """

    def __init__(
        self,
        grid: VolumeGrid | SparseForest,
        thresholds: ExpansionThresholds,
        costs: BlockCosts | SparseCosts,
        start: tuple[int, ...],
        goal: tuple[int, ...],
    ) -> None:
        self._steps = volume_steps(grid, thresholds, costs, start, goal)
        self.stop_reason: StopReason | None = None

    def steps(self, termination: Termination | None = None) -> Iterator[Refinement | None]:
        """The refinements, a None after each slice of work, until the optimum or
        ``termination``."""
        progress = Progress(0, None)
        for step in self._steps:
            if step is not None:
                progress = Progress(progress.refinements + 1, step)
                yield step
                if step.optimal:
                    feasible = step.path.feasible
                    self.stop_reason = StopReason.OPTIMAL if feasible else StopReason.INFEASIBLE
                    return
            else:
                yield None
            reason = None if termination is None else termination.reason(progress)
            if reason is not None:
                self.stop_reason = reason
                self._steps.close()
                return


def _in_slices(finest: SparseFinestSearch, budget: int) -> Generator[None, None, int]:
    """Advance a sparse T_W search by ``budget`` cells, a None after each slice; its state."""
    while finest.advance(min(budget, FINEST_SLICE)) == RUNNING and budget > FINEST_SLICE:
        budget -= FINEST_SLICE
        yield None
    return finest.state


def _finest_volume_refinement(
    path: Path, costs: BlockCosts | SparseCosts, grid: VolumeGrid | SparseForest, began: float
) -> Refinement:
    """T_W's optimum; a sparse map's T_W lists no leaves (they are its cells), and says why
    no feasible path exists when none does."""
    if not isinstance(grid, SparseForest):
        return _volume_refinement(
            TreeLabel(TreeKind.T_W), finest_leaves(grid), path, costs, grid, began
        )
    refinement = _volume_refinement(
        TreeLabel(TreeKind.T_W), np.empty(0, dtype=np.int64), path, costs, grid, began
    )
    if path.feasible:
        return refinement
    ends = (tuple(int(v) for v in path.blocks[0, :-1]), tuple(int(v) for v in path.blocks[-1, :-1]))
    why = ends_infeasibility(
        *ends,
        tuple(costs.feasibility.component_of(cell, grid) for cell in ends),
        tuple(float(p) for p in grid.occupancy_at(np.array(ends))),
        costs.params.epsilon,
    )
    return dataclasses.replace(refinement, infeasibility=why)


def _obstacle_leaves(
    label: TreeLabel,
    leaves: np.ndarray,
    costs: BlockCosts | SparseCosts,
    grid: VolumeGrid | SparseForest,
) -> int:
    """Vertices that are epsilon-obstacles; on T_W, the obstacle cells."""
    if label.kind == TreeKind.T_W:
        root_infeasible, _ = costs.of(tile_roots(grid))
        return int(root_infeasible.sum())
    return int(np.count_nonzero(costs.of(leaves)[0]))


def _volume_refinement(
    label: TreeLabel,
    leaves: np.ndarray,
    path: Path,
    costs: BlockCosts | SparseCosts,
    grid: VolumeGrid | SparseForest,
    began: float,
) -> Refinement:
    return Refinement(
        tree=label,
        vertices=grid.real_cells if label.kind == TreeKind.T_W else int(leaves.size),
        compression=1.0 if label.kind == TreeKind.T_W else leaves.size / grid.real_cells,
        path=path,
        epsilon_obstacles=_obstacle_leaves(label, leaves, costs, grid),
        elapsed=time.monotonic() - began,
        optimal=label.kind == TreeKind.T_W,
        leaves=leaves,
    )
