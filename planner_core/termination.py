"""When the anytime loop stops: OMPL-style termination conditions and stop reasons.

Shaped after ``ompl::base::PlannerTerminationCondition``: a condition is
checked before each slice of the planner's work, conditions compose with
``|`` and ``&``, and the loop ends with a :class:`StopReason`.
"""

from __future__ import annotations

import enum
import time
from collections.abc import Callable
from dataclasses import dataclass
from typing import TYPE_CHECKING

if TYPE_CHECKING:
    from planner_core.anytime import Refinement

__all__ = ["Progress", "StopReason", "Termination"]


class StopReason(enum.StrEnum):
    """Why a planner's refinements ended."""

    OPTIMAL = "optimal"
    """The last refinement was on T_W: its path is the optimum."""
    INFEASIBLE = "infeasible"
    """No epsilon-feasible path exists; the one refinement is the least-obstacle optimum
    (J >= M) on T_W, and its :attr:`~planner_core.anytime.Refinement.infeasibility` says why."""
    FIRST_FEASIBLE = "first_feasible"
    """A refinement was epsilon-feasible and the termination asked for no more."""
    DEADLINE = "deadline"
    CANCELLED = "cancelled"
    MAX_REFINEMENTS = "max_refinements"


@dataclass(frozen=True)
class Progress:
    """What a termination condition sees before each slice of work."""

    refinements: int
    """Refinements yielded so far."""
    best: Refinement | None
    """The last refinement yielded (the best path so far), or None."""


_Check = Callable[[Progress], StopReason | None]


class Termination:
    """When the anytime loop stops early; checked before each slice of work.

    The loop works in slices of bounded size (a few milliseconds), so a
    deadline or a cancellation is seen soon even while a long search runs.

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
