"""The map store: each map's grid as parsed, its description and its world frame.

The store holds what a map is; what is derived from it (the prepared tables,
the cost tables, the picture) lives in :class:`app.prepared.PreparedFiles`,
keyed by the grid's content (:func:`app.prepared.content_key`), and can always
be made again from the store. Three backends, chosen by ``QTREE_STORE_URL``
(:func:`open_store`):

- :class:`DirectoryStore` (the default): a folder per map under the data
  directory, written atomically, read back at start (a map that fails to load
  is logged and skipped);
- :class:`MemoryStore` (``memory://``): in this process only;
- :class:`RedisStore` (``redis://host:port/db``): one Redis shared by every
  replica, changed only by atomic scripts.

Every method is thread-safe. A map's world frame is not stored apart: it is
the map's resolution, origin and size (:func:`frame_of`).
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import os
import secrets
import shutil
import threading
from abc import ABC, abstractmethod
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from pydantic import ValidationError

from app.schemas import MapInfo, SourceFormat
from mapio import WorldFrame, excerpt
from planner_core.grid import tile_layout

log = logging.getLogger("qtree.store")

MAP_ID_BYTES = 6
"""Random bytes of a new map's id (12 hex digits)."""


class MapNotFoundError(LookupError):
    """No stored map has this id (answered with 404)."""

    def __init__(self, map_id: str) -> None:
        super().__init__(f"no map with id {excerpt(map_id)}")
        self.map_id = map_id


class StoreFullError(Exception):
    """A map that would take the store past its byte limit (answered with 507)."""

    def __init__(self, needed: int, held: int, limit: int) -> None:
        super().__init__(
            f"the map needs {needed} bytes and the store holds {held} of its {limit}; "
            "delete maps (DELETE /maps/{id}) or upload a smaller one"
        )


@dataclass(frozen=True, eq=False)
class MapEntry:
    """A stored map as the web process knows it: its description, frame and content key."""

    info: MapInfo
    frame: WorldFrame | None
    key: str


def grid_bytes(occupancy: np.ndarray) -> int:
    """What a grid takes in a store: float64 cells."""
    return int(occupancy.size) * 8


def frame_of(info: MapInfo) -> WorldFrame | None:
    """The world frame a map's description gives, or None."""
    if info.resolution is None or info.origin is None:
        return None
    return WorldFrame(info.resolution, info.origin, info.height, info.width)


def _record(entry: MapEntry) -> bytes:
    """A map's description as it is stored: the MapInfo and the content key, as JSON."""
    info = entry.info.model_dump(mode="json", exclude={"prepared"})
    return json.dumps({"info": info, "key": entry.key}).encode()


def _entry(record: bytes) -> MapEntry:
    document = json.loads(record)
    info = MapInfo.model_validate(document["info"])
    key = document["key"]
    if not isinstance(key, str):
        raise ValueError("the content key is not a string")
    return MapEntry(info=info, frame=frame_of(info), key=key)


def _with_id(entry: MapEntry, map_id: str) -> MapEntry:
    if map_id == entry.info.id:
        return entry
    return replace(entry, info=entry.info.model_copy(update={"id": map_id}))


def _npy(occupancy: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(occupancy, dtype=np.float64), allow_pickle=False)
    return buffer.getvalue()


def _free_id(map_id: str, taken: dict[str, MapEntry], fresh: bool) -> str:
    """``map_id``, or for a fresh id that is taken, another random one."""
    while map_id in taken:
        if not fresh:
            raise ValueError(f"map id {map_id!r} is taken")
        map_id = secrets.token_hex(MAP_ID_BYTES)
    return map_id


class MapStore(ABC):
    """Maps by id: what every backend does.

    Parameters
    ----------
    max_bytes : int
        The grids' bytes the store may hold; past it :meth:`add` refuses.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes

    def add(
        self,
        occupancy: np.ndarray,
        key: str,
        name: str | None,
        *,
        map_id: str | None = None,
        frame: WorldFrame | None = None,
        source_format: SourceFormat = "json",
    ) -> MapEntry:
        """Store a grid under ``map_id`` (a fresh random id when omitted).

        Raises
        ------
        StoreFullError
            If the grid would take the store past ``max_bytes``; nothing is stored.
        """
        height, width = (int(n) for n in occupancy.shape)
        layout = tile_layout(height, width)
        info = MapInfo(
            id=map_id or secrets.token_hex(MAP_ID_BYTES),
            name=name,
            height=height,
            width=width,
            levels=layout.levels,
            tiles=(layout.tile_rows, layout.tile_cols),
            resolution=None if frame is None else frame.resolution,
            origin=None if frame is None else frame.origin,
            source_format=source_format,
            created_at=datetime.now(UTC),
        )
        return self._put(MapEntry(info=info, frame=frame, key=key), occupancy, map_id is None)

    def check_room(self, needed: int) -> None:
        """Refuse early (:class:`StoreFullError`) a grid of ``needed`` bytes that cannot fit."""
        held = self.held_bytes()
        if held + needed > self.max_bytes:
            raise StoreFullError(needed, held, self.max_bytes)

    @abstractmethod
    def _put(self, entry: MapEntry, occupancy: np.ndarray, fresh_id: bool) -> MapEntry:
        """Store atomically; a fresh id that is taken is drawn again. Returns what was stored."""

    @abstractmethod
    def get(self, map_id: str) -> MapEntry: ...

    @abstractmethod
    def occupancy(self, map_id: str) -> np.ndarray:
        """The grid as parsed at upload, float64, read-only."""

    @abstractmethod
    def list(self) -> list[MapEntry]:
        """Every entry, oldest first."""

    @abstractmethod
    def delete(self, map_id: str) -> MapEntry:
        """Forget a map; returns what it was."""

    @abstractmethod
    def holds_key(self, key: str) -> bool:
        """Whether some stored map has this content."""

    @abstractmethod
    def held_bytes(self) -> int:
        """Bytes of the stored grids."""

    def __len__(self) -> int:
        return len(self.list())

    def close(self) -> None:  # noqa: B027 (only the Redis store has something to release)
        """Release connections (a no-op for the stores that have none)."""


# ---------------------------------------------------------------------------- memory


class MemoryStore(MapStore):
    """Maps in this process's memory (``memory://``): gone when the process ends."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(max_bytes)
        self._entries: dict[str, MapEntry] = {}
        self._grids: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()

    def _put(self, entry: MapEntry, occupancy: np.ndarray, fresh_id: bool) -> MapEntry:
        grid = np.ascontiguousarray(occupancy, dtype=np.float64)
        grid.setflags(write=False)
        with self._lock:
            held = sum(grid_bytes(g) for g in self._grids.values())
            if held + grid_bytes(grid) > self.max_bytes:
                raise StoreFullError(grid_bytes(grid), held, self.max_bytes)
            entry = _with_id(entry, _free_id(entry.info.id, self._entries, fresh_id))
            self._entries[entry.info.id] = entry
            self._grids[entry.info.id] = grid
        return entry

    def get(self, map_id: str) -> MapEntry:
        with self._lock:
            try:
                return self._entries[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def occupancy(self, map_id: str) -> np.ndarray:
        with self._lock:
            try:
                return self._grids[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def list(self) -> list[MapEntry]:
        with self._lock:
            return list(self._entries.values())

    def delete(self, map_id: str) -> MapEntry:
        with self._lock:
            entry = self._entries.pop(map_id, None)
            if entry is None:
                raise MapNotFoundError(map_id)
            del self._grids[map_id]
            return entry

    def holds_key(self, key: str) -> bool:
        with self._lock:
            return any(entry.key == key for entry in self._entries.values())

    def held_bytes(self) -> int:
        with self._lock:
            return sum(grid_bytes(grid) for grid in self._grids.values())


# ------------------------------------------------------------------------- directory

_INFO_FILE = "info.json"
_GRID_FILE = "grid.npy"


def _fsync_dir(path: Path) -> None:
    fd = os.open(path, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


class DirectoryStore(MapStore):
    """Maps in a folder each under ``root/maps``, kept across restarts.

    A map's folder holds ``info.json`` (its description and content key) and
    ``grid.npy``. It is written whole in a hidden temporary folder, both files
    fsynced, then renamed into place, so a process killed in the middle of an
    upload leaves the whole map or nothing; deletion renames it away first.
    At start, leftovers of interrupted writes are removed, and a map that
    fails to load (a corrupted file) is logged and skipped. One service
    process owns a directory; replicas share a Redis store instead.
    """

    def __init__(self, root: Path, max_bytes: int) -> None:
        super().__init__(max_bytes)
        self.root = root / "maps"
        self.root.mkdir(parents=True, exist_ok=True)
        self._entries: dict[str, MapEntry] = {}
        self._sizes: dict[str, int] = {}
        self._lock = threading.Lock()
        self._load()

    def _load(self) -> None:
        for folder in sorted(self.root.iterdir()):
            if folder.name.startswith("."):
                shutil.rmtree(folder, ignore_errors=True)  # an interrupted write or delete
                continue
            try:
                entry = _entry((folder / _INFO_FILE).read_bytes())
                if entry.info.id != folder.name:
                    raise ValueError(f"it describes map {entry.info.id!r}")
                grid = np.load(folder / _GRID_FILE, mmap_mode="r", allow_pickle=False)
                if grid.shape != (entry.info.height, entry.info.width) or grid.dtype != np.float64:
                    raise ValueError(f"its grid is {grid.dtype} {grid.shape}")
            except (OSError, ValueError, KeyError, ValidationError) as exc:
                log.error(
                    "a stored map could not be loaded; skipped",
                    extra={"fields": {"map": folder.name, "error": excerpt(str(exc), 200)}},
                )
                continue
            self._entries[entry.info.id] = entry
            self._sizes[entry.info.id] = grid_bytes(grid)
        self._entries = dict(sorted(self._entries.items(), key=lambda e: e[1].info.created_at))
        log.info(
            "maps loaded", extra={"fields": {"maps": len(self._entries), "root": str(self.root)}}
        )

    def _put(self, entry: MapEntry, occupancy: np.ndarray, fresh_id: bool) -> MapEntry:
        needed = grid_bytes(occupancy)
        with self._lock:
            held = sum(self._sizes.values())
            if held + needed > self.max_bytes:
                raise StoreFullError(needed, held, self.max_bytes)
            entry = _with_id(entry, _free_id(entry.info.id, self._entries, fresh_id))
            # Reserve the id and the bytes while the files are written outside the lock.
            self._entries[entry.info.id] = entry
            self._sizes[entry.info.id] = needed
        try:
            self._write(entry, occupancy)
        except BaseException:
            with self._lock:
                del self._entries[entry.info.id]
                del self._sizes[entry.info.id]
            raise
        return entry

    def _write(self, entry: MapEntry, occupancy: np.ndarray) -> None:
        temporary = self.root / f".{entry.info.id}.{secrets.token_hex(4)}.tmp"
        temporary.mkdir()
        try:
            for name, data in ((_GRID_FILE, _npy(occupancy)), (_INFO_FILE, _record(entry))):
                with open(temporary / name, "wb") as file:
                    file.write(data)
                    file.flush()
                    os.fsync(file.fileno())
            _fsync_dir(temporary)
            temporary.rename(self.root / entry.info.id)
            _fsync_dir(self.root)
        except BaseException:
            shutil.rmtree(temporary, ignore_errors=True)
            raise

    def get(self, map_id: str) -> MapEntry:
        with self._lock:
            try:
                return self._entries[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def occupancy(self, map_id: str) -> np.ndarray:
        self.get(map_id)
        return np.load(self.root / map_id / _GRID_FILE, mmap_mode="r", allow_pickle=False)

    def list(self) -> list[MapEntry]:
        with self._lock:
            return list(self._entries.values())

    def delete(self, map_id: str) -> MapEntry:
        with self._lock:
            entry = self._entries.pop(map_id, None)
            if entry is None:
                raise MapNotFoundError(map_id)
            self._sizes.pop(map_id)
            doomed = self.root / f".{map_id}.{secrets.token_hex(4)}.deleted"
            (self.root / map_id).rename(doomed)
        _fsync_dir(self.root)
        shutil.rmtree(doomed, ignore_errors=True)
        return entry

    def holds_key(self, key: str) -> bool:
        with self._lock:
            return any(entry.key == key for entry in self._entries.values())

    def held_bytes(self) -> int:
        with self._lock:
            return sum(self._sizes.values())


# ----------------------------------------------------------------------------- redis

_PREFIX = "qtree"
_INDEX = f"{_PREFIX}:maps"  # sorted set: map ids by creation time
_BYTES = f"{_PREFIX}:bytes"  # the stored grids' bytes
_KEYS = f"{_PREFIX}:keys"  # hash: content key -> maps holding it


def _map_key(map_id: str) -> str:
    return f"{_PREFIX}:map:{map_id}"


# KEYS: index, bytes, content keys, the map's hash. ARGV: id, record, grid, content key,
# bytes, limit, created (seconds). 0: stored; 1: the id is taken; 2: the store is full.
_ADD = """
if redis.call('EXISTS', KEYS[4]) == 1 then return {1, 0} end
local held = tonumber(redis.call('GET', KEYS[2]) or '0')
if held + tonumber(ARGV[5]) > tonumber(ARGV[6]) then return {2, held} end
redis.call('HSET', KEYS[4], 'record', ARGV[2], 'grid', ARGV[3], 'key', ARGV[4], 'bytes', ARGV[5])
redis.call('ZADD', KEYS[1], ARGV[7], ARGV[1])
redis.call('INCRBY', KEYS[2], ARGV[5])
redis.call('HINCRBY', KEYS[3], ARGV[4], 1)
return {0, held}
"""

# KEYS: index, bytes, content keys, the map's hash. ARGV: id. The record, or false.
_DELETE = """
local found = redis.call('HMGET', KEYS[4], 'record', 'key', 'bytes')
if not found[1] then return false end
redis.call('DEL', KEYS[4])
redis.call('ZREM', KEYS[1], ARGV[1])
redis.call('DECRBY', KEYS[2], found[3])
if redis.call('HINCRBY', KEYS[3], found[2], -1) <= 0 then redis.call('HDEL', KEYS[3], found[2]) end
return found[1]
"""


class RedisStore(MapStore):
    """Maps in one Redis server, shared by every replica of the service.

    A map is one hash (``qtree:map:<id>``: its record, its grid as ``.npy``
    bytes, its content key and size) plus its place in the index (a sorted
    set by creation time); adding and deleting are Lua scripts, so replicas
    never see half a map, and the byte limit holds across replicas. Every
    request reads the store, so a map deleted through one replica is gone for
    all of them at once.
    """

    def __init__(self, url: str, max_bytes: int) -> None:
        import redis  # only services that use a Redis store need the client

        super().__init__(max_bytes)
        self.redis = redis.Redis.from_url(url)
        self.redis.ping()
        self._add = self.redis.register_script(_ADD)
        self._delete = self.redis.register_script(_DELETE)

    def _keys(self, map_id: str) -> list[str]:
        return [_INDEX, _BYTES, _KEYS, _map_key(map_id)]

    def _put(self, entry: MapEntry, occupancy: np.ndarray, fresh_id: bool) -> MapEntry:
        grid = _npy(occupancy)
        needed = grid_bytes(occupancy)
        while True:
            map_id = entry.info.id
            created = entry.info.created_at.timestamp()
            args = [map_id, _record(entry), grid, entry.key, needed, self.max_bytes, created]
            outcome, held = self._add(keys=self._keys(map_id), args=args)
            if outcome == 0:
                return entry
            if outcome == 2:
                raise StoreFullError(needed, int(held), self.max_bytes)
            if not fresh_id:
                raise ValueError(f"map id {map_id!r} is taken")
            entry = _with_id(entry, secrets.token_hex(MAP_ID_BYTES))

    def get(self, map_id: str) -> MapEntry:
        record = self.redis.hget(_map_key(map_id), "record")
        if record is None:
            raise MapNotFoundError(map_id)
        return _entry(record)

    def occupancy(self, map_id: str) -> np.ndarray:
        data = self.redis.hget(_map_key(map_id), "grid")
        if data is None:
            raise MapNotFoundError(map_id)
        grid = np.load(io.BytesIO(data), allow_pickle=False)
        grid.setflags(write=False)
        return grid

    def list(self) -> list[MapEntry]:
        ids = [raw.decode() for raw in self.redis.zrange(_INDEX, 0, -1)]
        with self.redis.pipeline(transaction=False) as pipe:
            for map_id in ids:
                pipe.hget(_map_key(map_id), "record")
            records = pipe.execute()
        # A map deleted between the two reads has no record any more: it is gone.
        return [_entry(record) for record in records if record is not None]

    def delete(self, map_id: str) -> MapEntry:
        record = self._delete(keys=self._keys(map_id), args=[map_id])
        if not record:
            raise MapNotFoundError(map_id)
        return _entry(record)

    def holds_key(self, key: str) -> bool:
        return self.redis.hexists(_KEYS, key)

    def held_bytes(self) -> int:
        return int(self.redis.get(_BYTES) or 0)

    def __len__(self) -> int:
        return int(self.redis.zcard(_INDEX))

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.redis.close()


def open_store(url: str | None, data_dir: Path, max_bytes: int) -> MapStore:
    """The store ``QTREE_STORE_URL`` names: a directory (unset), ``memory://`` or ``redis://``."""
    if url is None:
        return DirectoryStore(data_dir, max_bytes)
    scheme = urlsplit(url).scheme
    if scheme == "memory":
        return MemoryStore(max_bytes)
    if scheme in ("redis", "rediss", "unix"):
        return RedisStore(url, max_bytes)
    raise ValueError(f"QTREE_STORE_URL {url!r}: expected memory:// or redis://host:port/db")
