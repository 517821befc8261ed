"""The maps a planner process has mapped: prepared maps and cost tables, least recently used out.

Prepared maps and cost tables come from :class:`app.prepared.PreparedFiles`
as read-only memory maps, so processes share them through the page cache.
A cost table is cached here only (the maps are opened without planner_core's
own table cache) and on disk, where it is written once. A voxel map
(:meth:`LoadedMaps.volume`) is the same: its sparse tables and cost tables
written once from its blocks, then mapped by every process.

A patched map (version 2 and later, :class:`app.protocol.MapVersion`) lives
in this process only: version 1 mapped from disk once more, copy-on-write and
its own, then each patch applied in turn, with the cost tables it has
(:meth:`planner_core.PlanningMap.patched`, which recomputes only what a patch
changes). Patches write the arrays in place, so a version costs the pages it
wrote, not a copy of the map, unless a job still reads the version before
(:meth:`LoadedMaps.reading`): then the patch writes a copy, and the job plans
on. The process keeps each map's latest version; a job for an older one plans
on the latest, and says which.

Those written pages are each process's own. Once a map's patches go quiet, one
process writes its latest version whole into the prepared files
(:meth:`LoadedMaps.write_version`) and every process at that version maps it
from there instead (:meth:`LoadedMaps.map_written`): the page cache holds one
copy again, and a process that meets the map later (a restart, an evicted map)
starts from that version rather than replaying every patch since version 1.
"""

from __future__ import annotations

import contextlib
import gc
import logging
from collections.abc import Generator, Iterable, Iterator
from dataclasses import dataclass, field

import numpy as np
from cachetools import LRUCache

from app.memory import release_memory
from app.prepared import PreparedFiles, read_arrays, write_arrays
from app.protocol import MapVersion
from mapio.voxels import table_blocks
from planner_core import BlockCosts, CostParameters, PlanningMap, prepare_map
from planner_core.costs import patched_costs
from planner_core.replanning import GridChange
from planner_core.sparse import SparseCosts, SparseMap, prepare_sparse, sparse_costs

__all__ = [
    "LOADED_COST_TABLES",
    "LOADED_MAPS",
    "LoadedMaps",
    "Versioned",
    "cost_table",
]

log = logging.getLogger("qtree.worker")

LOADED_MAPS = 8
"""Prepared maps a process keeps mapped; the least recently used are unmapped past it."""

LOADED_COST_TABLES = 16
"""Cost tables a process keeps mapped, across its maps."""

KEPT_CHANGES = 64
"""Patches a process remembers of each map it patched (:attr:`Versioned.changes`): a stream
that settled more versions back than these plans again."""


LANDMARK_POPS = 8192
"""Vertices a landmark flood settles in one step of a version's write (a few ms): the
default cost table's landmarks, made afresh where a patch dropped them."""


class _OvertakenError(Exception):
    """A version's write met a later version (or the map forgotten) between its steps."""


def cost_table(pmap: PlanningMap, params: CostParameters) -> BlockCosts:
    """The service's cost table for ``params``: with landmark bounds for the defaults only.

    The default table, made at upload, serves most searches, so its landmark
    floods pay back; they cost about four T_W searches, more than a stream
    with other parameters usually needs.
    """
    return pmap.block_costs(params, landmarks=params == CostParameters())


@dataclass
class Versioned:
    """A map at a version, with the cost tables this process has made for it."""

    version: int
    pmap: PlanningMap
    costs: dict[CostParameters, BlockCosts] = field(default_factory=dict)
    readers: int = 0
    """Jobs reading this version now (:meth:`LoadedMaps.reading`): a patch writes a copy."""
    own: bool = True
    """Whether its arrays are this version's alone (version 1's are shared by the maps of
    its content, and by other processes' through the page cache)."""
    as_written: bool = False
    """Whether its arrays are still its files' pages: a version on disk, mapped, that no
    patch has written yet."""
    changes: tuple[GridChange, ...] = ()
    """The patches this process applied to make it, the last :data:`KEPT_CHANGES`."""

    def changes_since(self, version: int) -> list[GridChange] | None:
        """The patches after ``version`` up to this one; None when this process did not
        apply them all (it met the map at a later version)."""
        since = [change for change in self.changes if change.version > version]
        if len(since) != self.version - version:
            return None
        return since


class LoadedMaps:
    """The prepared maps and cost tables a process has mapped, its patched maps, and the
    voxel maps it has prepared."""

    def __init__(self, files: PreparedFiles) -> None:
        self.files = files
        self._maps: LRUCache[str, PlanningMap] = LRUCache(LOADED_MAPS)
        self._costs: LRUCache[tuple[str, CostParameters], BlockCosts] = LRUCache(LOADED_COST_TABLES)
        self._patched: LRUCache[str, Versioned] = LRUCache(LOADED_MAPS)
        self._volumes: LRUCache[str, SparseMap] = LRUCache(LOADED_MAPS)
        self._volume_costs: LRUCache[tuple[str, CostParameters], SparseCosts] = LRUCache(
            LOADED_COST_TABLES
        )

    def volume(self, key: str) -> SparseMap:
        """A voxel map's prepared tables, mapped from the prepared files (made from its
        blocks and written there first, when no process has yet)."""
        held = self._volumes.get(key)
        if held is None:
            folder = self.files.volume_folder(key)
            if not folder.is_dir():
                table = np.load(self.files.voxels_path(key))
                shape, blocks, values, default = table_blocks(table)
                write_arrays(folder, prepare_sparse(blocks, values, default, shape).to_arrays())
            held = self._volumes[key] = SparseMap.from_arrays(read_arrays(folder))
        return held

    def volume_costs(self, key: str, params: CostParameters) -> SparseCosts:
        """A voxel map's cost table of ``params``: mapped from disk, or made once and written."""
        table = self._volume_costs.get((key, params))
        if table is None:
            forest = self.volume(key).forest
            folder = self.files.costs_folder(key, params)
            if not folder.is_dir():
                write_arrays(folder, sparse_costs(forest, params).to_arrays())
            table = SparseCosts.from_arrays(read_arrays(folder), forest)
            self._volume_costs[(key, params)] = table
        return table

    def at(self, ref: MapVersion) -> Versioned:
        """The map at ``ref.version`` or later (this process's latest), patches applied."""
        held = self._patched.get(ref.map_id)
        if held is not None and held.version >= ref.version:
            return held
        if held is None:
            written = self.files.written_version(ref.key, ref.map_id, ref.version)
            if written > 1:
                held = self._mapped(MapVersion(ref.key, ref.map_id, written), [CostParameters()])
            else:
                base = self.map(ref.key)
                held = Versioned(
                    1, base, {CostParameters(): self.costs(ref.key, CostParameters())}, own=False
                )
            if held.version == ref.version:
                return held
        first = held.version == 1
        for patch in self.files.patches(ref.key, ref.map_id, held.version, ref.version):
            if not held.own:
                held = self._mapped(MapVersion(ref.key, ref.map_id, 1), held.costs)
            in_place = held.readers == 0
            before = held.pmap.grid.occupancy
            values = patch.values_over(before)
            top, left, bottom, right = patch.box
            change = GridChange(
                patch.version, patch.box, bool(np.all(values >= before[top:bottom, left:right]))
            )
            pmap = held.pmap.patched(patch.top, patch.left, values, in_place)
            costs = {
                params: patched_costs(table, pmap.grid, patch.box, in_place)
                for params, table in held.costs.items()
            }
            changes = (*held.changes, change)[-KEPT_CHANGES:]
            held = Versioned(patch.version, pmap, costs, changes=changes)
            fields = {"map": ref.map_id, "version": patch.version, "in_place": in_place}
            log.debug("patch applied", extra={"fields": fields})
        self._patched[ref.map_id] = held
        if first:
            # Version 1 is mapped again on demand (another map of its content, a restart of
            # this one); held meanwhile, its pages would double what the map costs here.
            self._unmap(ref.key)
        return held

    def finish_patches(self) -> None:
        """Make what the patches left to first use (:attr:`PlanningMap.thresholds_pending`)
        in every latest version held: the next patch would otherwise make it first, and
        the jobs on its version wait for that."""
        for held in list(self._patched.values()):
            held.pmap.finish_patch()

    def _mapped(self, ref: MapVersion, params: Iterable[CostParameters]) -> Versioned:
        """A version on disk (1, or one written whole) mapped from its files as this map's
        own, with those of its cost tables of ``params`` that it has (the default one
        always): the page cache's pages until a patch writes them."""
        key, map_id, version = ref.key, ref.map_id, ref.version
        folder = self.files.map_folder(key, map_id, version)
        pmap = PlanningMap.from_arrays(read_arrays(folder), cost_cache_size=0)
        folders = {p: self.files.costs_folder(key, p, map_id, version) for p in params}
        costs = {
            p: BlockCosts.from_arrays(read_arrays(folder))
            for p, folder in folders.items()
            if folder.is_dir()
        }
        return Versioned(version, pmap, costs, as_written=True)

    def write_version(self, ref: MapVersion) -> Generator[None, None, int | None]:
        """Write the map's latest version (``ref.version`` or later) whole into the prepared
        files, unless it is version 1 or written already, and map it from there
        (:meth:`map_written`); return the version.

        A step after each array, so the process's other jobs run between them; before them,
        where a patch dropped the default cost table's landmarks (a cost fell), the
        landmarks are made afresh for the version, a step per :data:`LANDMARK_POPS`
        vertices. Between steps a patch may write the version's arrays in place: then the
        write is given up (and what it wrote removed), and the answer is None.
        """
        held = self.at(ref)
        if held.version == 1:
            return 1
        written = MapVersion(ref.key, ref.map_id, held.version)
        if self.files.written_version(ref.key, ref.map_id, held.version) < held.version:
            try:
                default = CostParameters()
                table = held.costs.get(default)
                if table is not None and table.landmarks is None:
                    flooding = held.pmap.with_landmarks(table, LANDMARK_POPS)
                    held.costs[default] = yield from self._while_latest(flooding, held, ref)
                costs = {params: table.to_arrays() for params, table in held.costs.items()}
                writing = self.files.write_version(
                    ref.key, ref.map_id, held.version, held.pmap.to_arrays(), costs
                )
                yield from self._while_latest(writing, held, ref)
            except _OvertakenError:
                log.debug("version write overtaken", extra={"fields": {"map": ref.map_id}})
                return None
        self.map_written(written)
        return held.version

    def _while_latest(self, steps: Generator, held: Versioned, ref: MapVersion) -> Generator:
        """Run ``steps``, yielding after each, while ``held`` is the map's latest version;
        their result. Raises :class:`_OvertakenError` (``steps`` closed) once a patch or a
        forget has made it no longer so."""
        with contextlib.closing(steps):
            while True:
                try:
                    next(steps)
                except StopIteration as done:
                    return done.value
                yield
                if self._patched.get(ref.map_id) is not held:
                    raise _OvertakenError

    def map_written(self, ref: MapVersion) -> None:
        """Map a version written whole from its files in place of this process's own pages
        of it, if this process is at that version (jobs reading it keep theirs until they
        end)."""
        held = self._patched.get(ref.map_id)
        if held is None or held.version != ref.version or held.as_written:
            return
        mapped = self._mapped(ref, held.costs)
        mapped.changes = held.changes  # the same version, as this process made it
        self._patched[ref.map_id] = mapped
        del held
        gc.collect()  # a finished job's frames may hold the old pages in a cycle
        release_memory()
        log.debug("version mapped", extra={"fields": {"map": ref.map_id, "version": ref.version}})

    def being_read(self, map_id: str) -> bool:
        """Whether a job reads this process's latest version of a map (made by a patch)."""
        held = self._patched.get(map_id)
        return held is not None and held.readers > 0

    @contextlib.contextmanager
    def reading(
        self, ref: MapVersion, params: CostParameters
    ) -> Iterator[tuple[Versioned, BlockCosts]]:
        """The map at ``ref.version`` or later and its cost table of ``params``
        (:meth:`costs_at`), kept from patches in place while the block runs."""
        held, costs = self.costs_at(ref, params)
        held.readers += 1
        try:
            yield held, costs
        finally:
            held.readers -= 1

    def costs_at(self, ref: MapVersion, params: CostParameters) -> tuple[Versioned, BlockCosts]:
        """The map at ``ref.version`` or later, and its cost table of ``params``."""
        held = self.at(ref)
        if held.version == 1:
            return held, self.costs(ref.key, params)
        table = held.costs.get(params)
        if table is None:
            table = held.costs[params] = cost_table(held.pmap, params)
        return held, table

    def prepare(self, key: str, volume: bool = False) -> int:
        """Prepare a map from its grid file (unless prepared already), or a voxel map from its
        blocks (``volume``); return its bytes on disk."""
        if volume:
            self.volume_costs(key, CostParameters())
            return self.files.nbytes(key)
        if not self.files.is_prepared(key):
            pmap = prepare_map(np.load(self.files.grid_path(key), mmap_mode="r"))
            write_arrays(self.files.map_folder(key), pmap.to_arrays())
            del pmap
        self.costs(key, CostParameters())
        return self.files.nbytes(key)

    def map(self, key: str) -> PlanningMap:
        pmap = self._maps.get(key)
        if pmap is None:
            if not self.files.is_prepared(key):
                self.prepare(key)
            arrays = read_arrays(self.files.map_folder(key))
            pmap = PlanningMap.from_arrays(arrays, cost_cache_size=0)
            self._maps[key] = pmap
        return pmap

    def costs(self, key: str, params: CostParameters) -> BlockCosts:
        """The cost table of ``params``: mapped from disk, or computed once and written."""
        table = self._costs.get((key, params))
        if table is None:
            folder = self.files.costs_folder(key, params)
            if not folder.is_dir():
                write_arrays(folder, cost_table(self.map(key), params).to_arrays())
            table = BlockCosts.from_arrays(read_arrays(folder))
            self._costs[(key, params)] = table
        return table

    def forget(self, key: str, map_id: str | None = None) -> None:
        """Unmap the maps of a content key and their cost tables (deleted or evicted), or one
        map's later versions (deleted)."""
        if map_id is not None:
            self._patched.pop(map_id, None)
        else:
            self._unmap(key)
        gc.collect()  # a finished job's frames may hold the maps in a cycle
        release_memory()

    def _unmap(self, key: str) -> None:
        """Drop a content key's prepared map and cost tables (jobs using them keep them)."""
        self._maps.pop(key, None)
        self._volumes.pop(key, None)
        for tables in (self._costs, self._volume_costs):
            for cached in [k for k in tables if k[0] == key]:
                del tables[cached]
