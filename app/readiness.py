"""Readiness: what the service still waits for before it serves plans at full speed."""

from __future__ import annotations

import threading
import time


class Readiness:
    """The things start-up still waits for; ready once there are none.

    Liveness (``/healthz``) answers from the first moment; readiness
    (``/readyz``) only once every awaited thing is done, so a load balancer
    sends no client to a process whose first plan would wait for a compile.
    """

    def __init__(self, *awaited: str) -> None:
        self._awaited = list(awaited)
        self._lock = threading.Lock()
        self.began = time.monotonic()

    def done(self, thing: str) -> None:
        """Mark one awaited thing as done."""
        with self._lock:
            self._awaited.remove(thing)

    @property
    def waiting_for(self) -> list[str]:
        """What is still awaited, in the order it was named; empty once ready."""
        with self._lock:
            return list(self._awaited)

    @property
    def ready(self) -> bool:
        return not self.waiting_for
