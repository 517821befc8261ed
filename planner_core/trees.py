"""What a refinement's tree is: T_beta, a refinement of T_beta chosen by a rule, or T_W.

Paper, Sec. ``sec:planningOnAbstractions``: the anytime loop plans on a
sequence of trees, each refining the last (leaves only split), so by Theorem
``thm:monotonicCost`` the abstract cost never rises. The trees are the
schedule's T_beta (Q-tree search, eqs. 12-13), trees the planner chooses
between them by a named rule (each still a refinement of the T_beta of its
label's beta), and T_W.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass

import numpy as np

__all__ = [
    "CORRIDOR",
    "JOINED",
    "MIXED_ON_PATH",
    "PATH_CELLS",
    "PREFIX",
    "RULES",
    "Tree",
    "TreeKind",
    "TreeLabel",
]

PREFIX = "prefix of the expansion order under a vertex budget"
"""Rule: the first nodes of the expansion order (:attr:`ExpansionThresholds.order`) that
keep the first tree within :func:`planner_core.rules.first_tree_budget` vertices."""

CORRIDOR = "a feasible corridor of epsilon-pure blocks made leaves"
"""Rule, while the path is infeasible: the tree split along a chain of free epsilon-pure
blocks from start to goal (:mod:`planner_core.corridor`), so its optimal path is feasible."""

JOINED = "T_beta joined with the earlier splits"
"""Rule: the smallest tree refining both T_beta (the label's beta) and the last tree,
when that tree has splits outside T_beta."""

PATH_CELLS = "path blocks to cells"
"""Rule: every coarse block on the current path is split down to its cells."""

MIXED_ON_PATH = "the path's mixed blocks split"
"""Rule of the loop in d dimensions, while the path is infeasible: each block on it holding
both epsilon-obstacle and feasible cells (:func:`planner_core.feasibility.mixed_blocks`) is
replaced by its children, so the next path may pass their free ones and not the rest."""

RULES = (PREFIX, CORRIDOR, JOINED, PATH_CELLS, MIXED_ON_PATH)
"""Every rule a ``refined`` tree may name: the 2-D planner's, in the order it tries them,
then the d-dimensional loop's."""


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
        For ``refined``, the rule that chose the leaves to split (one of :data:`RULES`).
    """

    kind: TreeKind
    beta: float | None = None
    rule: str | None = None


@dataclass(frozen=True, eq=False)
class Tree:
    """A tree to plan on: its label, its real leaves, and the leaves new since the last tree."""

    label: TreeLabel
    leaves: np.ndarray
    new: np.ndarray
