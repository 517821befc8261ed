"""The rules that choose the trees before T_W, tried in order, each refining the last tree.

Paper, Sec. ``sec:planningOnAbstractions`` and DISCUSSION: the anytime loop
plans on trees of growing resolution, and by Theorem ``thm:monotonicCost`` any
tree that refines the last (leaves only split) gives a path no dearer. The
rules, in the order the loop tries them (:mod:`planner_core.anytime`):

1. :func:`first_tree`: the schedule's largest T_beta within
   :func:`first_tree_budget` vertices, or, when even its first T_beta is
   larger (ties at the root's ``beta*`` expand many nodes at once), the
   prefix of Q-tree search's expansion order that fits (rule ``PREFIX``).
2. :func:`corridor_tree`, while the path is infeasible: the tree split along
   a chain of free epsilon-pure blocks from start to goal (rule
   ``CORRIDOR``), so its optimal path is feasible (Prop.
   ``prop:epsFeasibleAbsPath``; :mod:`planner_core.corridor` says why).
3. :func:`scheduled_tree`: the schedule's next T_beta, joined with the splits
   made so far (labelled T_beta when it holds them, else rule ``JOINED``).
4. :func:`path_cells_tree`: the path's coarse blocks split to cells.

A rule answers a :class:`Proposal`, the most leaves its tree will add, or
None when it has nothing to add; ``Proposal.make`` then makes the tree. The
loop makes it, and then searches it, only when the budget allows
(:mod:`planner_core.budget`). No rule makes T_W: that is the T_W search's.
Before the first feasible path, a tree whose start or goal leaf is an
epsilon-obstacle is not proposed: both leaves are on every path, so its
optimal path is infeasible.
"""

from __future__ import annotations

import itertools
import math
from collections.abc import Callable, Iterable
from dataclasses import dataclass

import numpy as np

from planner_core.grid import real_area, tile_roots
from planner_core.map import PlanningMap
from planner_core.paths import Path
from planner_core.problem import ResolvedProblem
from planner_core.qtree import NEVER, ancestors, split_leaves, split_marked
from planner_core.schedule import checked_betas
from planner_core.trees import CORRIDOR, JOINED, PATH_CELLS, PREFIX, Tree, TreeKind, TreeLabel

__all__ = [
    "Proposal",
    "TreeGrowth",
    "corridor_tree",
    "first_tree",
    "first_tree_budget",
    "path_cells_tree",
    "scheduled_tree",
]


def first_tree_budget(real_cells: int) -> int:
    """Vertices the first tree may have: the square root of the real cells, at least 256.

    About a map's side: a search on it costs a small part of one over the map.
    """
    return max(256, math.isqrt(real_cells))


@dataclass(frozen=True, eq=False)
class Proposal:
    """A tree a rule will make: at most ``new`` new leaves, made by ``make()``."""

    new: int
    make: Callable[[], Tree]


class TreeGrowth:
    """The current tree and where it stands in the schedule and the expansion order.

    Parameters
    ----------
    pmap : PlanningMap
    resolved : ResolvedProblem
        The problem the trees are for.
    schedule : iterable of float
        Increasing betas (checked here: each > 0).
    """

    def __init__(
        self, pmap: PlanningMap, resolved: ResolvedProblem, schedule: Iterable[float]
    ) -> None:
        self.pmap = pmap
        self.resolved = resolved
        self.schedule = iter(checked_betas(schedule))
        self.leaves = tile_roots(pmap.grid)
        self.count = 0
        """Nodes of the expansion order expanded."""
        self.beyond = -1
        """The largest rank of a node split outside that prefix."""
        self.beta = 1.0
        """The beta of the last T_beta the tree refines."""
        self._painted = False

    def grown(self, label: TreeLabel, stay: np.ndarray, new: np.ndarray) -> Tree:
        """Make ``stay`` and ``new`` the current tree."""
        leaves = np.concatenate([stay, new])
        # The first tree paints every leaf: tile roots that stay were never painted.
        fresh = new if self._painted else leaves
        self.leaves, self._painted = leaves, True
        leaves.setflags(write=False)
        return Tree(label, leaves, fresh)

    def next_beta(self) -> tuple[float, int] | None:
        """The schedule's next beta that expands more of the order, with its count; None at
        its end."""
        for beta in self.schedule:
            count = self.pmap.thresholds.expanded_count(beta)
            if count > self.count:
                return beta, count
        return None


def first_tree(growth: TreeGrowth) -> Proposal | None:
    """Rule 1: the schedule's largest T_beta within the budget, or the prefix that fits; None
    when an end's leaf in it is an epsilon-obstacle."""
    thresholds, grid = growth.pmap.thresholds, growth.pmap.grid
    fits = max(1, (first_tree_budget(grid.real_cells) - growth.leaves.size) // 3)
    # Each node expanded adds at most three vertices; the first beta past the budget is
    # kept for later.
    chosen = None
    for beta in growth.schedule:
        count = thresholds.expanded_count(beta)
        if count > fits:
            growth.schedule = itertools.chain([beta], growth.schedule)
            break
        if count > (0 if chosen is None else chosen[1]):
            chosen = beta, count
    if chosen is None and (first := next(growth.schedule, None)) is not None:
        # Ties at one beta* expand many nodes at once: the prefix that fits first.
        growth.schedule = itertools.chain([first], growth.schedule)
        label, count = TreeLabel(TreeKind.REFINED, 1.0, PREFIX), fits
    elif chosen is None:
        # No beta grows the tree: the tile roots, T_beta for every beta <= 1.
        label, count = TreeLabel(TreeKind.T_BETA, 1.0), 0
    else:
        label, count = TreeLabel(TreeKind.T_BETA, chosen[0]), chosen[1]
    resolved = growth.resolved
    for cell in (resolved.start, resolved.goal):
        if resolved.costs.infeasible[thresholds.leaf_holding(cell, count)]:
            return None

    def make() -> Tree:
        stay, new = thresholds.grow(growth.leaves, count, grid)
        growth.count = count
        if label.kind == TreeKind.T_BETA:
            growth.beta = label.beta
        return growth.grown(label, stay, new)

    return Proposal(growth.leaves.size + 3 * count, make)


def corridor_tree(growth: TreeGrowth, corridor: np.ndarray) -> Proposal:
    """Rule 2: the tree split so that the corridor's blocks (node ids) are leaves, or finer."""
    grid = growth.pmap.grid
    marked, ids = ancestors(corridor, grid)

    def make() -> Tree:
        ranks = growth.pmap.thresholds.rank[ids]
        growth.beyond = max(growth.beyond, int(ranks.max()) if ranks.size else -1)
        stay, new = split_marked(growth.leaves, marked, grid)
        return growth.grown(TreeLabel(TreeKind.REFINED, growth.beta, CORRIDOR), stay, new)

    return Proposal(3 * ids.size, make)


def scheduled_tree(growth: TreeGrowth) -> Proposal | None:
    """Rule 3: the schedule's next T_beta that grows the tree, joined with the tree; None at
    the schedule's end."""
    thresholds, grid = growth.pmap.thresholds, growth.pmap.grid
    step = growth.next_beta()
    if step is None:
        return None
    beta, count = step
    new = 3 * (count - growth.count)

    def make() -> Tree:
        stay, created = thresholds.grow(growth.leaves, count, grid)
        growth.count, growth.beta = count, beta
        kind = TreeKind.T_BETA if growth.beyond < count else TreeKind.REFINED
        label = TreeLabel(kind, beta, None if kind == TreeKind.T_BETA else JOINED)
        return growth.grown(label, stay, created)

    if growth.leaves.size + new >= grid.real_cells:
        return None  # T_W, or nearly: the T_W search's
    return Proposal(new, make)


def path_cells_tree(growth: TreeGrowth, path: Path) -> Proposal | None:
    """Rule 4: the path's coarse blocks split to cells; None when the path is all cells."""
    grid = growth.pmap.grid
    # Blocks holding one real cell (padding aside) are cells already.
    area = real_area(path.blocks, grid)
    coarse = path.nodes[area > 1]
    if not coarse.size:
        return None
    new = int(area[area > 1].sum())
    if growth.leaves.size + new - coarse.size >= grid.real_cells:
        return None

    def make() -> Tree:
        on_path = np.isin(growth.leaves, coarse)
        stay, created = split_leaves(growth.leaves, on_path, grid)
        growth.beyond = NEVER
        return growth.grown(TreeLabel(TreeKind.REFINED, growth.beta, PATH_CELLS), stay, created)

    return Proposal(new, make)
