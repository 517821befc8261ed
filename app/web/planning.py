"""The web process's side of planning: maps made ready in the workers, answers turned to HTTP.

A stored map is planned on once its prepared files exist
(:class:`app.prepared.PreparedFiles`). :meth:`Planning.ensure_prepared` makes
them when they are missing (a new upload, a restart on another disk, an
eviction): the grid is written where the workers read it and one worker
prepares it, once, however many requests ask at the same time. The prepared
maps on disk are kept within ``QTREE_MAX_PREPARED_BYTES``, the least
recently used dropped first (:class:`PreparedMaps`).
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import logging
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from typing import Any

import numpy as np
from cachetools import LRUCache
from fastapi.concurrency import run_in_threadpool

from app.errors import InputError, Location
from app.files import DiskFullError
from app.memory import release_memory
from app.prepared import PreparedFiles
from app.protocol import (
    Answer,
    Died,
    Failed,
    GridPatch,
    Invalid,
    Item,
    Job,
    MapVersion,
    OverTime,
    PrepareJob,
    TooManyLeaves,
    WriteVersionJob,
)
from app.schemas import MapInfo
from app.web.pool import PlannerPool, PlannersBusyError
from app.web.store import DELETED, MapRecord, MapStore, StoreUnavailableError
from planner_core.grid import tile_forest

log = logging.getLogger("qtree.planning")

__all__ = [
    "PlanTimeLimitError",
    "PlannerDiedError",
    "PlannerFailedError",
    "Planning",
    "PreparedMaps",
    "error_of",
]


class PlannerDiedError(Exception):
    """The planner process serving a request died (answered with 503 and Retry-After)."""

    def __init__(self, retry_after: int) -> None:
        super().__init__(f"the planner process serving this request died; retry in {retry_after} s")
        self.retry_after = retry_after


class PlanTimeLimitError(Exception):
    """A plan used the planner time a job may take (answered with 503, no Retry-After)."""

    def __init__(self, seconds: float) -> None:
        super().__init__(
            f"the plan used the {seconds:g} s of planner time a job may take "
            "(QTREE_MAX_JOB_SECONDS) before it found its path"
        )
        self.seconds = seconds


class PlannerFailedError(Exception):
    """A bug in a planner process (answered with 500; the process logged it)."""


def error_of(item: Item, location: Location, retry_after: int) -> Exception:
    """The error a job's failure item means to a request whose inputs came in ``location``."""
    match item:
        case Invalid(field, reason):
            return InputError.at(field, reason, location)
        case TooManyLeaves(leaves, limit):
            return InputError.at(
                "beta",
                f"the tree has {leaves} leaves and this service sends at most {limit}: ask for "
                "a smaller beta (fewer leaves), or for a region (region=top,left,bottom,right)",
                "query",
            )
        case OverTime(seconds):
            return PlanTimeLimitError(seconds)
        case Died():
            return PlannerDiedError(retry_after)
        case Failed(message):
            return PlannerFailedError(message)
    return PlannerFailedError(f"unexpected answer {item!r}")


class PreparedMaps(LRUCache[str, int]):
    """The maps prepared on disk and their bytes, within a byte budget, least recently used out
    (a voxel map counts its blocks on disk and the tables a planner process holds of it).

    A map that jobs are using (or waiting for) is refreshed before one is
    dropped, so one goes only when every other is gone; a job whose map was
    dropped anyway keeps its memory maps, and the next request prepares it
    again from the store. Used on the event loop only (it is not thread-safe).
    """

    def __init__(self, max_bytes: int, files: PreparedFiles, pool: PlannerPool) -> None:
        super().__init__(max_bytes, getsizeof=lambda nbytes: max(nbytes, 1))
        self.files = files
        self.pool = pool

    def add(self, key: str, nbytes: int) -> None:
        """Count a map of ``nbytes`` on disk prepared now."""
        for used in self.pool.keys_in_use() & self.keys():
            self.get(used)
        self[key] = min(nbytes, self.maxsize)

    def popitem(self) -> tuple[str, int]:
        key, nbytes = super().popitem()
        self.pool.forget(key)
        self.files.remove(key)
        return key, nbytes


KNOWN_RECORDS = 4096
"""Records of maps kept from the store's answers, to plan on while it is unreachable."""


WRITE_SHARE = 256
"""A patched map's latest version is written whole (:meth:`Planning.write_version`) once
its patches since the last one written changed 1/``WRITE_SHARE`` of its cells: about the
pages a process writes of its own for them, beside the map's."""

Region = tuple[int, int, int, int]
"""A rectangle of cells: ``(top, left, bottom, right)``, the last two exclusive."""


def _region_union(a: Region, b: Region) -> Region:
    """The smallest rectangle holding both."""
    return min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])


def patch_region(patches: list[GridPatch]) -> Region:
    """The smallest rectangle holding every patch's cells (at least one patch)."""
    return functools.reduce(_region_union, (patch.box for patch in patches))


@dataclass(eq=False)
class MapWatch:
    """What an open stream hears of its map's new versions.

    ``record`` is the map's latest record heard; ``region`` the cells changed
    since the stream last took a change (:meth:`take`); ``deleted`` whether
    the map was deleted (through this replica). On the first change not yet
    taken, and on the delete, ``wake()`` is called, so the stream's wait for
    its next item ends at once (it puts a marker on the queue the stream reads).
    """

    record: MapRecord
    wake: Callable[[], None]
    region: Region | None = None
    deleted: bool = False

    def gone(self) -> None:
        self.deleted = True
        self.wake()

    def heard(self, record: MapRecord, region: Region) -> None:
        if record.version <= self.record.version:
            return
        self.record = record
        if self.region is None:
            self.region = region
            self.wake()
        else:
            self.region = _region_union(self.region, region)

    def take(self) -> tuple[MapRecord, Region]:
        """The latest record and the cells changed since the last take; forgets them."""
        assert self.region is not None, "take() follows a wake()"
        region, self.region = self.region, None
        return self.record, region


class Planning:
    """The store, the prepared files and the pool, as the routes use them together.

    It also carries maps' new versions to the prepared files and planner
    processes of this replica, whether the patch came through this replica or,
    on a shared store, another (:meth:`on_version`), and then to the streams
    open on the map (:meth:`watch`).
    """

    def __init__(
        self,
        store: MapStore,
        files: PreparedFiles,
        pool: PlannerPool,
        max_prepared_bytes: int,
        write_after_seconds: float,
    ) -> None:
        self.store = store
        self.files = files
        self.pool = pool
        self.write_after_seconds = write_after_seconds
        self._unwritten_cells: dict[str, int] = {}
        self._write_timers: dict[str, asyncio.TimerHandle] = {}
        self._preparing: dict[str, asyncio.Future[None]] = {}
        self.prepared = PreparedMaps(max_prepared_bytes, files, pool)
        for key in files.prepared_keys():  # kept across restarts, oldest first
            self.prepared.add(key, files.nbytes(key))
        self._records: LRUCache[str, MapRecord] = LRUCache(KNOWN_RECORDS)
        self._watches: dict[str, set[MapWatch]] = {}

    # ------------------------------------------------------------------ records

    async def record(self, map_id: str) -> MapRecord:
        """A map's record; while the store is unreachable, the last one seen, if this
        process can plan on it from its prepared files.

        Raises
        ------
        MapNotFoundError
        StoreUnavailableError
            If the store cannot be reached and the map is not ready here.
        """
        try:
            if self.store.remote:
                record = await run_in_threadpool(self.store.get, map_id)
            else:
                record = self.store.get(map_id)
        except StoreUnavailableError:
            known = self._records.get(map_id)
            if known is None or not self._ready_here(known):
                raise
            return known
        self._records[map_id] = record
        return record

    def _ready_here(self, record: MapRecord) -> bool:
        """Whether this process's prepared files hold the map at the record's version."""
        return self.files.is_prepared(record.key) and (
            record.version == 1 or self.files.has_patch(record.key, record.id, record.version)
        )

    # ----------------------------------------------------------------- versions

    async def patch(
        self,
        record: MapRecord,
        top: int,
        left: int,
        values: np.ndarray,
        expected_version: int | None,
    ) -> MapRecord:
        """Store a map's next version and carry it to this replica's workers and streams.

        Raises
        ------
        VersionConflictError, StoreFullError, StoreUnavailableError, MapNotFoundError
        """
        stored, patch = await run_in_threadpool(
            self.store.patch, record.id, top, left, values, expected_version
        )
        self._records[stored.id] = stored
        await self._carry(stored, [patch])
        return stored

    async def _carry(self, record: MapRecord, patches: list[GridPatch]) -> None:
        """Write a map's new patches where its workers read them, tell the workers, then the
        streams open on the map.

        The version is stored already: a disk without room for its file is logged, not
        raised, and the next job on the map writes it again (or is answered 507).
        """
        if self.files.is_prepared(record.key):
            try:
                for patch in patches:
                    await run_in_threadpool(self.files.write_patch, record.key, record.id, patch)
            except DiskFullError as exc:
                fields = {"map": record.id, "version": record.version}
                log.error(f"{exc.strerror}: {exc.filename}", extra={"fields": fields})
            else:
                self.pool.patched(record.at)
                self._write_when_quiet(record, sum(patch.values.size for patch in patches))
        if patches:
            region = patch_region(patches)
            for watch in self._watches.get(record.id, ()):
                watch.heard(record, region)

    def _write_when_quiet(self, record: MapRecord, cells: int) -> None:
        """Count a map's newly patched cells; once they are a 1/:data:`WRITE_SHARE` share of
        the map, write its latest version when no patch has come for ``write_after_seconds``
        (each patch starts the wait again)."""
        cells += self._unwritten_cells.get(record.id, 0)
        self._unwritten_cells[record.id] = cells
        self._cancel_write(record.id)
        if cells * WRITE_SHARE >= record.height * record.width:
            self._write_timers[record.id] = asyncio.get_running_loop().call_later(
                self.write_after_seconds,
                lambda: asyncio.ensure_future(self.write_version(record)),
            )

    async def write_version(self, record: MapRecord) -> None:
        """Have a planner process write the map's latest version whole into the prepared
        files, then tell every process to map it from there (their own pages of it go
        back): :class:`app.protocol.WriteVersionJob`, in the background (it holds no
        planning slot). Planners not ready put it off by another quiet wait; a failure is
        logged (the map plans on as it did)."""
        self._write_timers.pop(record.id, None)
        fields = {"map": record.id}
        try:
            item = await self.pool.run(WriteVersionJob(record.at), background=True)
        except PlannersBusyError:
            self._write_when_quiet(record, 0)
            return
        if not isinstance(item, Answer):
            log.error(f"a version could not be written: {item}", extra={"fields": fields})
            return
        version = int(item.payload)
        if version == 0:  # overtaken by a patch, which waits to be written in turn
            log.debug("version write overtaken", extra={"fields": fields})
            return
        latest = self._records.get(record.id, record)
        if version >= latest.version:
            self._unwritten_cells.pop(record.id, None)
        self.pool.written(MapVersion(record.key, record.id, version))
        self.prepared.add(record.key, await run_in_threadpool(self.files.nbytes, record.key))
        log.info("version written", extra={"fields": {**fields, "version": version}})

    def _cancel_write(self, map_id: str) -> None:
        """Give up a map's version waiting to be written, if one waits."""
        timer = self._write_timers.pop(map_id, None)
        if timer is not None:
            timer.cancel()

    def close(self) -> None:
        """Give up the versions waiting to be written (the service stops)."""
        for map_id in list(self._write_timers):
            self._cancel_write(map_id)

    async def on_version(self, map_id: str, version: int) -> None:
        """A version published by the shared store (by any replica, this one too), or
        :data:`DELETED`."""
        if version == DELETED:
            await self._deleted_elsewhere(map_id)
            return
        known = self._records.get(map_id)
        if known is not None and known.version >= version:
            return  # this replica made it, or heard of it already
        watches = self._watches.get(map_id)
        if known is None and not watches:
            return  # nothing here depends on the map: its next request reads the store
        after = known.version if known is not None else min(w.record.version for w in watches)
        try:
            record = await self.record(map_id)
            patches = await run_in_threadpool(self.store.patches, map_id, after)
        except (LookupError, StoreUnavailableError):
            return  # deleted meanwhile, or unreachable: the next request reads the store
        await self._carry(record, patches)

    @contextmanager
    def watch(self, record: MapRecord, wake: Callable[[], None]) -> Iterator[MapWatch]:
        """Hear of the map's versions after ``record``'s while the block runs (a stream)."""
        watch = MapWatch(record, wake)
        self._watches.setdefault(record.id, set()).add(watch)
        try:
            yield watch
        finally:
            watches = self._watches[record.id]
            watches.discard(watch)
            if not watches:
                del self._watches[record.id]

    async def changes_since(self, record: MapRecord, version: int) -> Region:
        """The cells changed between ``version`` and the record's (the whole map when
        ``version`` is not one before it, e.g. of a map deleted and uploaded again)."""
        if not 1 <= version < record.version:
            return 0, 0, record.height, record.width
        patches = await run_in_threadpool(self.store.patches, record.id, version)
        return patch_region(patches)

    def describe(self, record: MapRecord) -> MapInfo:
        """A map's description, saying whether this process has it prepared."""
        forest = tile_forest(record.geometry.shape)
        return MapInfo(
            id=record.id,
            version=record.version,
            name=record.name,
            height=record.height,
            width=record.width,
            depth=record.depth,
            levels=forest.levels,
            tiles=forest.tiles,
            resolution=record.resolution,
            origin=record.origin,
            source_format=record.source_format,
            created_at=record.created_at,
            prepared=self.files.is_prepared(record.key),
        )

    async def ensure_prepared(self, record: MapRecord) -> None:
        """Make a stored map's prepared files if they are missing (read from the store): its
        grid as uploaded, prepared, and the patches that make its version."""
        if not self.files.is_prepared(record.key):
            uploaded = functools.partial(self.store.uploaded, record.id)
            await self.prepare(record.key, uploaded, record.depth is not None)
        else:
            self.prepared.get(record.key)
        if record.version > 1 and not self.files.has_patch(record.key, record.id, record.version):
            patches = await run_in_threadpool(self.store.patches, record.id, 1)
            for patch in patches:
                await run_in_threadpool(self.files.write_patch, record.key, record.id, patch)

    async def prepare(
        self, key: str, occupancy: np.ndarray | Callable[[], np.ndarray], volume: bool = False
    ) -> None:
        """Prepare a grid (or a grid read on demand; a voxel map's table, ``volume``) in a
        planner process, once per key however many ask at a time.

        Raises
        ------
        InputError
            If planner_core refuses the grid (422 naming ``occupancy``).
        """
        task = self._preparing.get(key)
        if task is None:
            task = asyncio.ensure_future(self._prepare(key, occupancy, volume))
            self._preparing[key] = task
            task.add_done_callback(lambda _: self._preparing.pop(key, None))
        # A client that goes away stops waiting, not the preparation others wait for.
        await asyncio.shield(task)

    async def _prepare(
        self, key: str, occupancy: np.ndarray | Callable[[], np.ndarray], volume: bool
    ) -> None:
        def write_grid() -> None:
            grid = occupancy() if callable(occupancy) else occupancy
            self.files.write_grid(key, grid, volume)

        await run_in_threadpool(write_grid)
        nbytes = await self.answer(PrepareJob(key, volume), "body")
        self.prepared.add(key, nbytes)

    async def delete(self, map_id: str) -> None:
        """Forget a map; drop its prepared files unless another stored map has its content."""
        record = await run_in_threadpool(self.store.delete, map_id)
        await self._forget(record)

    async def _deleted_elsewhere(self, map_id: str) -> None:
        """A map deleted through another replica: its streams here end, its files go."""
        known = self._records.get(map_id)
        watches = self._watches.get(map_id)
        if known is None and watches:
            known = next(iter(watches)).record
        if known is not None:
            with contextlib.suppress(StoreUnavailableError):  # the next delete here tidies up
                await self._forget(known)

    async def _forget(self, record: MapRecord) -> None:
        map_id = record.id
        self._records.pop(map_id, None)
        self._unwritten_cells.pop(map_id, None)
        self._cancel_write(map_id)
        for watch in self._watches.get(map_id, ()):
            watch.gone()
        self.pool.forget(record.key, map_id)
        await run_in_threadpool(self.files.remove_patches, record.key, map_id)
        if not await run_in_threadpool(self.store.holds_key, record.key):
            self.prepared.pop(record.key, None)
            self.pool.forget(record.key)
            await run_in_threadpool(self.files.remove, record.key)
        release_memory()

    async def answer(self, job: Job, location: Location) -> Any:
        """Run a one-step job; its answer, or the error its failure means (:func:`error_of`)."""
        item = await self.pool.run(job)
        if isinstance(item, Answer):
            return item.payload
        raise error_of(item, location, self.pool.retry_after)
