"""Readiness: what the service still waits for before it serves plans at full speed."""

from __future__ import annotations

import time
from collections.abc import Callable

Condition = Callable[[], str | None]
"""Says what is still awaited (for people), or None once it is not."""


class Readiness:
    """The things start-up waits for; ready once no condition awaits anything.

    Liveness (``/healthz``) answers from the first moment; readiness
    (``/readyz``) only once every condition holds, so a load balancer sends no
    client to a process whose first plan would wait for a compile.
    """

    def __init__(self, *conditions: Condition) -> None:
        self._conditions = conditions
        self.began = time.monotonic()

    @property
    def waiting_for(self) -> list[str]:
        """What is still awaited, in the order the conditions were given; empty once ready."""
        return [awaited for condition in self._conditions if (awaited := condition())]

    @property
    def ready(self) -> bool:
        return not self.waiting_for
