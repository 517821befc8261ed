"""The web process's side of planning: maps made ready in the workers, answers turned to HTTP.

A stored map is planned on once its prepared files exist
(:class:`app.prepared.PreparedFiles`). :meth:`Planning.ensure_prepared` makes
them when they are missing (a new upload, a restart on another disk, an
eviction): the grid is written where the workers read it and one worker
prepares it, once, however many requests ask at the same time.
"""

from __future__ import annotations

import asyncio
from collections import OrderedDict
from collections.abc import Callable
from typing import Any

import numpy as np
from fastapi.concurrency import run_in_threadpool

from app.memory import release_memory
from app.pool import DIED, PlannerPool
from app.prepared import PreparedFiles
from app.problems import InputError, Location, PlannersBusyError, PlanTimeLimitError
from app.schemas import MapInfo
from app.store import MapEntry, MapStore
from app.workers import FAILED, INVALID, RESULT, TIME_LIMIT, TOO_LARGE, Job, PrepareJob


class PlannerDiedError(PlannersBusyError):
    """The planner process serving a request died (answered with 503 and Retry-After)."""

    def __init__(self, retry_after: int) -> None:
        Exception.__init__(
            self, f"the planner process serving this request died; retry in {retry_after} s"
        )
        self.retry_after = retry_after


class Planning:
    """The store, the prepared files and the pool, as the routes use them together."""

    def __init__(
        self, store: MapStore, files: PreparedFiles, pool: PlannerPool, max_prepared_bytes: int
    ) -> None:
        self.store = store
        self.files = files
        self.pool = pool
        self.max_prepared_bytes = max_prepared_bytes
        self._preparing: dict[str, asyncio.Future[None]] = {}
        # The maps prepared on disk (kept across restarts), least recently used first.
        self._prepared: OrderedDict[str, None] = OrderedDict.fromkeys(files.prepared_keys())

    def _used(self, key: str) -> None:
        self._prepared[key] = None
        self._prepared.move_to_end(key)

    def _evict(self) -> None:
        """Drop the least recently used prepared maps past the byte budget.

        A map a job is using or waiting for is kept: its worker reads its files.
        Evicted maps are prepared again from the store when asked for.
        """
        sizes = {key: self.files.nbytes(key) for key in self._prepared}
        held = sum(sizes.values())
        in_use = self.pool.keys_in_use()
        for key in list(self._prepared):
            if held <= self.max_prepared_bytes:
                return
            if key in in_use:
                continue
            del self._prepared[key]
            self.pool.forget(key)
            self.files.remove(key)
            held -= sizes[key]

    def describe(self, entry: MapEntry) -> MapInfo:
        """A map's description, saying whether this process has it prepared."""
        return entry.info.model_copy(update={"prepared": self.files.is_prepared(entry.key)})

    async def ensure_prepared(self, entry: MapEntry) -> None:
        """Make a stored map's prepared files if they are missing (read from the store)."""
        if not self.files.is_prepared(entry.key):
            await self.prepare(entry.key, lambda: self.store.occupancy(entry.info.id))
        self._used(entry.key)

    async def prepare(self, key: str, occupancy: np.ndarray | Callable[[], np.ndarray]) -> None:
        """Prepare a grid (or a grid read on demand) in a planner process, once per key
        however many ask at a time.

        Raises
        ------
        InputError
            If planner_core refuses the grid (422 naming ``occupancy``).
        """
        task = self._preparing.get(key)
        if task is None:
            task = asyncio.ensure_future(self._prepare(key, occupancy))
            self._preparing[key] = task
            task.add_done_callback(lambda _: self._preparing.pop(key, None))
        # A client that goes away stops waiting, not the preparation others wait for.
        await asyncio.shield(task)

    async def _prepare(self, key: str, occupancy: np.ndarray | Callable[[], np.ndarray]) -> None:
        def write_grid() -> None:
            self.files.write_grid(key, occupancy() if callable(occupancy) else occupancy)

        await run_in_threadpool(write_grid)
        await self.answer(PrepareJob(key), "body")
        self._used(key)
        await run_in_threadpool(self._evict)

    async def delete(self, map_id: str) -> None:
        """Forget a map; drop its prepared files unless another stored map has its content."""
        entry = await run_in_threadpool(self.store.delete, map_id)
        if not await run_in_threadpool(self.store.holds_key, entry.key):
            self._prepared.pop(entry.key, None)
            self.pool.forget(entry.key)
            await run_in_threadpool(self.files.remove, entry.key)
        release_memory()

    async def answer(self, job: Job, location: Location) -> Any:
        """Run a one-step job; its answer, or the HTTP error its failure means.

        Raises
        ------
        InputError
            An input the planner refused (422 naming it), or an abstraction
            over the leaf limit.
        PlannersBusyError
            No slot (503), or the planner process died (503: retry).
        RuntimeError
            A bug in the planner (500, logged by the worker).
        """
        kind, *payload = await self.pool.run(job)
        if kind == RESULT:
            return payload[0]
        if kind == INVALID:
            field, reason = payload
            raise InputError.at(field, reason, location)
        if kind == TOO_LARGE:
            leaves, limit = payload
            raise InputError.at(
                "beta",
                f"the tree has {leaves} leaves and this service sends at most {limit}: ask for "
                "a smaller beta (fewer leaves), or for a region (region=top,left,bottom,right)",
                "query",
            )
        if kind == TIME_LIMIT:
            raise PlanTimeLimitError(payload[0])
        if kind == DIED:
            raise PlannerDiedError(self.pool.retry_after)
        assert kind == FAILED, kind
        raise RuntimeError(f"the planner failed: {payload[0]}")
