"""The in-memory map store: prepared maps with their cached cost tables.

An entry is immutable: its grid, information tables and expansion thresholds
are fixed at upload. Cost tables (:class:`planner_core.BlockCosts`) depend on
(epsilon, lambda1, lambda2) and are derived on demand, kept per map in a small
LRU. Every method is thread-safe; the slow parts (computing a cost table) run
outside the locks, so a worker thread never blocks another on them.
"""

from __future__ import annotations

import dataclasses
import secrets
import threading
from collections import OrderedDict
from collections.abc import Callable
from dataclasses import dataclass, field
from datetime import UTC, datetime

import numpy as np

from app.schemas import MapInfo, SourceFormat
from mapio import WorldFrame, excerpt
from planner_core import BlockCosts, CostParameters, PlanningMap


class StoreFullError(Exception):
    """A map that would take the store past its byte limit (answered with 507)."""

    def __init__(self, needed: int, held: int, limit: int) -> None:
        super().__init__(
            f"the map needs {needed} bytes and the store holds {held} of its {limit}; "
            "delete maps (DELETE /maps/{id}) or upload a smaller one"
        )


class MapNotFoundError(LookupError):
    """No stored map has this id (answered with 404)."""

    def __init__(self, map_id: str) -> None:
        super().__init__(f"no map with id {excerpt(map_id)}")
        self.map_id = map_id


def _arrays_nbytes(table: BlockCosts) -> int:
    """Memory of the arrays a cost table holds."""
    values = (getattr(table, f.name) for f in dataclasses.fields(table))
    return sum(v.nbytes for v in values if isinstance(v, np.ndarray))


class CostCache:
    """An LRU of cost tables for one map, keyed by the cost parameters."""

    def __init__(self, capacity: int) -> None:
        self.capacity = capacity
        self._tables: OrderedDict[CostParameters, BlockCosts] = OrderedDict()
        self._lock = threading.Lock()

    def get(
        self, params: CostParameters, compute: Callable[[CostParameters], BlockCosts]
    ) -> BlockCosts:
        """The table for ``params``: cached, or computed (outside the lock) and cached."""
        with self._lock:
            table = self._tables.get(params)
            if table is not None:
                self._tables.move_to_end(params)
                return table
        table = compute(params)
        with self._lock:
            # Another thread may have computed it meanwhile: keep the first one.
            table = self._tables.setdefault(params, table)
            self._tables.move_to_end(params)
            while len(self._tables) > self.capacity:
                self._tables.popitem(last=False)
        return table

    def cached(self) -> list[CostParameters]:
        """Cached parameters, least recently used first."""
        with self._lock:
            return list(self._tables)

    @property
    def nbytes(self) -> int:
        with self._lock:
            tables = list(self._tables.values())
        return sum(_arrays_nbytes(table) for table in tables)


@dataclass(frozen=True, eq=False)
class MapEntry:
    """A stored map: its description, the prepared map and its cost tables."""

    info: MapInfo
    pmap: PlanningMap
    frame: WorldFrame | None
    cost_cache: CostCache = field(repr=False)

    def costs(self, params: CostParameters) -> BlockCosts:
        """Cost tables for ``params``, from the map's LRU."""
        return self.cost_cache.get(params, self.pmap.block_costs)

    @property
    def nbytes(self) -> int:
        """Memory held by the prepared map and its cached cost tables."""
        return self.pmap.nbytes + self.cost_cache.nbytes


class MapStore:
    """Maps by id, in memory. Deleting a map drops the store's references to it."""

    def __init__(self, cost_cache_size: int, max_bytes: int) -> None:
        self.cost_cache_size = cost_cache_size
        self.max_bytes = max_bytes
        self._entries: dict[str, MapEntry] = {}
        self._lock = threading.Lock()

    def add(
        self,
        pmap: PlanningMap,
        name: str | None,
        map_id: str | None = None,
        *,
        frame: WorldFrame | None = None,
        source_format: SourceFormat = "json",
    ) -> MapEntry:
        """Store a prepared map under ``map_id`` (a fresh random id when omitted).

        ``frame`` is the map's world frame (ROS map_server's), when its file
        had one. The default cost table (the paper's parameters) is computed
        here, so the first plan with the defaults finds it cached.

        Raises
        ------
        StoreFullError
            If the map would take the store past ``max_bytes``; nothing is stored.
        """
        grid = pmap.grid
        cache = CostCache(self.cost_cache_size)
        cache.get(CostParameters(), pmap.block_costs)
        needed = pmap.nbytes + cache.nbytes
        with self._lock:
            held = sum(entry.nbytes for entry in self._entries.values())
            if held + needed > self.max_bytes:
                raise StoreFullError(needed, held, self.max_bytes)
            if map_id is None:
                map_id = secrets.token_hex(6)
                while map_id in self._entries:
                    map_id = secrets.token_hex(6)
            elif map_id in self._entries:
                raise ValueError(f"map id {map_id!r} is taken")
            info = MapInfo(
                id=map_id,
                name=name,
                height=grid.height,
                width=grid.width,
                levels=grid.levels,
                resolution=None if frame is None else frame.resolution,
                origin=None if frame is None else frame.origin,
                source_format=source_format,
                created_at=datetime.now(UTC),
            )
            entry = MapEntry(info=info, pmap=pmap, frame=frame, cost_cache=cache)
            self._entries[map_id] = entry
        return entry

    def get(self, map_id: str) -> MapEntry:
        with self._lock:
            try:
                return self._entries[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def list(self) -> list[MapEntry]:
        """Every entry, oldest first."""
        with self._lock:
            return list(self._entries.values())

    def delete(self, map_id: str) -> None:
        with self._lock:
            if self._entries.pop(map_id, None) is None:
                raise MapNotFoundError(map_id)

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)

    @property
    def nbytes(self) -> int:
        """Memory held by every stored map and its cost tables."""
        return sum(entry.nbytes for entry in self.list())
