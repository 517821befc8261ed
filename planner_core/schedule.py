"""The schedule beta(t): which trade-offs the anytime loop visits, in order.

Paper, Sec. DISCUSSION: a strictly increasing map Gamma(t) = beta turns the
sequence of trees T_beta into an anytime algorithm. Since ``beta*`` sorts the
interior nodes in the order Q-tree search expands them, the default schedule
is chosen on that order: it starts where the root first splits and then
advances beta so that the number of expanded nodes, and so the number of
vertices, grows by a steady factor per step, ending with every node Q-tree
search ever expands (the steps are counted back from that end, so the last
step is a full factor too, not a sliver). Each beta it yields is the largest
that gives its tree, so the tree changes at every step.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator

import numpy as np

from planner_core.errors import InvalidInputError
from planner_core.qtree import ExpansionThresholds

__all__ = ["DEFAULT_GROWTH", "checked_beta", "checked_betas", "default_schedule"]

DEFAULT_GROWTH = 2.0
"""Factor by which each step multiplies the expanded nodes."""


def default_schedule(
    thresholds: ExpansionThresholds, growth: float = DEFAULT_GROWTH
) -> Iterator[float]:
    """Increasing betas whose trees grow by ``growth`` per step.

    Parameters
    ----------
    thresholds : ExpansionThresholds
        The map's expansion thresholds.
    growth : float, optional
        Factor > 1 by which each tree's expanded-node count exceeds the last.

    Yields
    ------
    float
        beta values; the first expands the root, the last expands every node
        that Q-tree search ever expands.

    Raises
    ------
    InvalidInputError
        ``field="growth"``, if ``growth <= 1``.
    """
    if growth <= 1.0:
        raise InvalidInputError("growth", f"growth must be > 1, got {growth!r}")
    ordered = thresholds.sorted_finite
    if ordered.size == 0:
        return
    # Node counts anchored at both ends: every node, and down from it by the
    # growth factor to the root alone, so no step is a sliver of the last.
    counts = [int(ordered.size)]
    while counts[-1] >= growth:
        counts.append(int(counts[-1] // growth))
    if len(counts) == 1:
        counts.append(1)
    counts[-1] = 1
    expanded = 0
    for count in reversed(counts):
        if count < min(ordered.size, np.ceil(growth * expanded)):
            continue  # ties at the last beta already expanded this many
        expanded = int(np.searchsorted(ordered, ordered[count - 1], side="right"))
        if expanded == ordered.size:
            yield 2.0 * float(ordered[-1])
            return
        yield float(ordered[expanded])


def checked_beta(beta: float) -> float:
    """A tree's beta as a float, checked to be > 0 (``field="beta"`` otherwise)."""
    if not beta > 0.0:
        raise InvalidInputError("beta", f"beta must be > 0, got {beta!r}")
    return float(beta)


def checked_betas(betas: Iterable[float]) -> Iterator[float]:
    """A schedule's betas as floats, each checked to be > 0 as it is reached.

    Raises
    ------
    InvalidInputError
        ``field="schedule"``, at the first beta that is not > 0 (or not a number).
    """
    for beta in betas:
        if not beta > 0.0:
            raise InvalidInputError("schedule", f"schedule betas must be > 0, got {beta!r}")
        yield float(beta)
