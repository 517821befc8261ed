"""The map store: each map's grid as parsed, and its record (description, frame, content key).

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

A map's record (:class:`MapRecord`) is the store's own, not an API model: the
API may change without migrating stored maps. Every method is thread-safe. A
store that can be out of reach (Redis) raises :class:`StoreUnavailableError`
while it is, from every method; the next call after it returns succeeds.
"""

from __future__ import annotations

import contextlib
import dataclasses
import io
import json
import logging
import secrets
import shutil
import threading
from abc import ABC, abstractmethod
from collections.abc import Iterator
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from pydantic import TypeAdapter

from app.files import is_temporary, write_folder
from app.inputs import MapGeometry
from mapio import WorldFrame, excerpt

log = logging.getLogger("qtree.store")

MAP_ID_BYTES = 6
"""Random bytes of a new map's id (12 hex digits)."""


class MapNotFoundError(LookupError):
    """No stored map has this id (answered with 404)."""

    def __init__(self, map_id: str) -> None:
        super().__init__(f"no map with id {excerpt(map_id)}")
        self.map_id = map_id


class MapIdTakenError(Exception):
    """A map is stored under an id another map has (the demo map, stored by two replicas
    at once)."""

    def __init__(self, map_id: str) -> None:
        super().__init__(f"map id {map_id!r} is taken")
        self.map_id = map_id


class StoreFullError(Exception):
    """A map that would take the store past its byte limit (answered with 507)."""

    def __init__(self, needed: int, held: int, limit: int) -> None:
        super().__init__(
            f"the map needs {needed} bytes and the store holds {held} of its {limit}; "
            "delete maps (DELETE /maps/{id}) or upload a smaller one"
        )
        self.needed = needed
        self.held = held
        self.limit = limit


class StoreUnavailableError(Exception):
    """The map store cannot be reached now: its Redis server is down or out of reach."""

    def __init__(self, store: str, reason: str) -> None:
        super().__init__(f"the map store ({store}) is unreachable: {reason}; try again shortly")
        self.store = store
        self.reason = reason


@dataclass(frozen=True)
class MapRecord:
    """What the store keeps of a map besides its grid."""

    id: str
    name: str | None
    height: int
    width: int
    resolution: float | None
    origin: tuple[float, float, float] | None
    source_format: str
    created_at: datetime
    key: str
    """The grid's content key (:func:`app.prepared.content_key`)."""

    @property
    def frame(self) -> WorldFrame | None:
        """The world frame the map's resolution and origin give, or None."""
        if self.resolution is None or self.origin is None:
            return None
        return WorldFrame(self.resolution, self.origin, self.height, self.width)

    @property
    def geometry(self) -> MapGeometry:
        """What a request's points on this map are checked against."""
        return MapGeometry(self.id, self.source_format, self.height, self.width, self.frame)

    def to_json(self) -> bytes:
        return _RECORD.dump_json(self)

    @staticmethod
    def from_json(data: bytes) -> MapRecord:
        """A record as :meth:`to_json` wrote it (or as the store wrote it before it had a record
        of its own: ``{"info": <MapInfo>, "key": ...}``).

        Raises
        ------
        ValueError
            If ``data`` is not such a record (a pydantic ``ValidationError`` too).
        """
        document = json.loads(data)
        if isinstance(document, dict) and "info" in document and isinstance(document["info"], dict):
            info = document["info"]
            fields = [f.name for f in dataclasses.fields(MapRecord) if f.name != "key"]
            document = {**{name: info.get(name) for name in fields}, "key": document.get("key")}
        return _RECORD.validate_python(document)


_RECORD = TypeAdapter(MapRecord)


def grid_bytes(occupancy: np.ndarray) -> int:
    """What a grid takes in a store: float64 cells."""
    return int(occupancy.size) * 8


def _with_id(record: MapRecord, map_id: str) -> MapRecord:
    return record if map_id == record.id else replace(record, id=map_id)


def _npy(occupancy: np.ndarray) -> bytes:
    buffer = io.BytesIO()
    np.save(buffer, np.ascontiguousarray(occupancy, dtype=np.float64), allow_pickle=False)
    return buffer.getvalue()


def _free_id(map_id: str, taken: dict[str, MapRecord], fresh: bool) -> str:
    """``map_id``, or for a fresh id that is taken, another random one."""
    while map_id in taken:
        if not fresh:
            raise MapIdTakenError(map_id)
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
        source_format: str = "json",
    ) -> MapRecord:
        """Store a grid under ``map_id`` (a fresh random id when omitted).

        Raises
        ------
        StoreFullError
            If the grid would take the store past ``max_bytes``; nothing is stored.
        MapIdTakenError
            If ``map_id`` is given and another map has it; nothing is stored.
        """
        height, width = (int(n) for n in occupancy.shape)
        record = MapRecord(
            id=map_id or secrets.token_hex(MAP_ID_BYTES),
            name=name,
            height=height,
            width=width,
            resolution=None if frame is None else frame.resolution,
            origin=None if frame is None else frame.origin,
            source_format=source_format,
            created_at=datetime.now(UTC),
            key=key,
        )
        return self._put(record, occupancy, map_id is None)

    def check_room(self, needed: int) -> None:
        """Refuse early (:class:`StoreFullError`) a grid of ``needed`` bytes that cannot fit."""
        held = self.held_bytes()
        if held + needed > self.max_bytes:
            raise StoreFullError(needed, held, self.max_bytes)

    @abstractmethod
    def _put(self, record: MapRecord, occupancy: np.ndarray, fresh_id: bool) -> MapRecord:
        """Store atomically; a fresh id that is taken is drawn again. Returns what was stored."""

    @abstractmethod
    def get(self, map_id: str) -> MapRecord: ...

    @abstractmethod
    def occupancy(self, map_id: str) -> np.ndarray:
        """The grid as parsed at upload, float64, read-only."""

    @abstractmethod
    def list(self) -> list[MapRecord]:
        """Every record, oldest first."""

    @abstractmethod
    def delete(self, map_id: str) -> MapRecord:
        """Forget a map; returns what it was."""

    @abstractmethod
    def holds_key(self, key: str) -> bool:
        """Whether some stored map has this content."""

    @abstractmethod
    def held_bytes(self) -> int:
        """Bytes of the stored grids."""

    def __len__(self) -> int:
        return len(self.list())

    remote = False
    """Whether the store lives in another process that can be out of reach (Redis)."""

    def check(self) -> None:  # noqa: B027 (only the Redis store can be out of reach)
        """Raise :class:`StoreUnavailableError` if the store cannot be reached now."""

    def close(self) -> None:  # noqa: B027 (only the Redis store has something to release)
        """Release connections (a no-op for the stores that have none)."""


# ------------------------------------------------------------------- in this process


class _ProcessStore(MapStore):
    """What the stores this process holds alone share: the records and sizes in memory,
    under one lock."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(max_bytes)
        self._records: dict[str, MapRecord] = {}
        self._sizes: dict[str, int] = {}
        self._lock = threading.Lock()

    def _reserve(self, record: MapRecord, needed: int, fresh_id: bool) -> MapRecord:
        """Take a map's id and bytes (the lock held); a fresh id that is taken is drawn again."""
        held = sum(self._sizes.values())
        if held + needed > self.max_bytes:
            raise StoreFullError(needed, held, self.max_bytes)
        record = _with_id(record, _free_id(record.id, self._records, fresh_id))
        self._records[record.id] = record
        self._sizes[record.id] = needed
        return record

    def _release(self, map_id: str) -> MapRecord:
        """Give a map's id and bytes back (the lock held)."""
        record = self._records.pop(map_id, None)
        if record is None:
            raise MapNotFoundError(map_id)
        del self._sizes[map_id]
        return record

    def get(self, map_id: str) -> MapRecord:
        with self._lock:
            try:
                return self._records[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def list(self) -> list[MapRecord]:
        with self._lock:
            return list(self._records.values())

    def holds_key(self, key: str) -> bool:
        with self._lock:
            return any(record.key == key for record in self._records.values())

    def held_bytes(self) -> int:
        with self._lock:
            return sum(self._sizes.values())


class MemoryStore(_ProcessStore):
    """Maps in this process's memory (``memory://``): gone when the process ends."""

    def __init__(self, max_bytes: int) -> None:
        super().__init__(max_bytes)
        self._grids: dict[str, np.ndarray] = {}

    def _put(self, record: MapRecord, occupancy: np.ndarray, fresh_id: bool) -> MapRecord:
        grid = np.ascontiguousarray(occupancy, dtype=np.float64)
        grid.setflags(write=False)
        with self._lock:
            record = self._reserve(record, grid_bytes(grid), fresh_id)
            self._grids[record.id] = grid
        return record

    def occupancy(self, map_id: str) -> np.ndarray:
        with self._lock:
            try:
                return self._grids[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def delete(self, map_id: str) -> MapRecord:
        with self._lock:
            record = self._release(map_id)
            del self._grids[map_id]
            return record


# ------------------------------------------------------------------------- directory

_RECORD_FILE = "info.json"
_GRID_FILE = "grid.npy"


class DirectoryStore(_ProcessStore):
    """Maps in a folder each under ``root/maps``, kept across restarts.

    A map's folder holds ``info.json`` (its record) and ``grid.npy``. It is
    written atomically (:func:`app.files.write_folder`), so a process killed
    in the middle of an upload leaves the whole map or nothing; deletion
    renames it away first.
    At start, leftovers of interrupted writes are removed, and a map that
    fails to load (a corrupted file) is logged and skipped. One service
    process owns a directory; replicas share a Redis store instead.
    """

    def __init__(self, root: Path, max_bytes: int) -> None:
        super().__init__(max_bytes)
        self.root = root / "maps"
        self.root.mkdir(parents=True, exist_ok=True)
        self._load()

    def _load(self) -> None:
        for folder in sorted(self.root.iterdir()):
            if is_temporary(folder.name):
                shutil.rmtree(folder, ignore_errors=True)  # an interrupted write or delete
                continue
            try:
                record = MapRecord.from_json((folder / _RECORD_FILE).read_bytes())
                if record.id != folder.name:
                    raise ValueError(f"it describes map {record.id!r}")
                grid = np.load(folder / _GRID_FILE, mmap_mode="r", allow_pickle=False)
                if grid.shape != (record.height, record.width) or grid.dtype != np.float64:
                    raise ValueError(f"its grid is {grid.dtype} {grid.shape}")
            except (OSError, ValueError) as exc:  # a ValidationError is a ValueError
                log.error(
                    "a stored map could not be loaded; skipped",
                    extra={"fields": {"map": folder.name, "error": excerpt(str(exc), 200)}},
                )
                continue
            self._records[record.id] = record
            self._sizes[record.id] = grid_bytes(grid)
        self._records = dict(sorted(self._records.items(), key=lambda e: e[1].created_at))
        log.info(
            "maps loaded", extra={"fields": {"maps": len(self._records), "root": str(self.root)}}
        )

    def _put(self, record: MapRecord, occupancy: np.ndarray, fresh_id: bool) -> MapRecord:
        with self._lock:
            # The id and the bytes are held while the files are written outside the lock.
            record = self._reserve(record, grid_bytes(occupancy), fresh_id)
        try:
            grid = _npy(occupancy)
            write_folder(self.root / record.id, {_GRID_FILE: grid, _RECORD_FILE: record.to_json()})
        except BaseException:
            with self._lock:
                self._release(record.id)
            raise
        return record

    def occupancy(self, map_id: str) -> np.ndarray:
        self.get(map_id)
        return np.load(self.root / map_id / _GRID_FILE, mmap_mode="r", allow_pickle=False)

    def delete(self, map_id: str) -> MapRecord:
        with self._lock:
            record = self._release(map_id)
            doomed = self.root / f".{map_id}.{secrets.token_hex(4)}.deleted"
            (self.root / map_id).rename(doomed)
        shutil.rmtree(doomed, ignore_errors=True)
        return record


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


CONNECT_TIMEOUT_S = 1.0
"""How long a request waits to connect to the Redis store before it is 503."""
COMMAND_TIMEOUT_S = 10.0
"""How long one Redis command may take (a 2048^2 grid is 32 MiB) before it is 503."""


def shown_url(url: str) -> str:
    """The store's URL as logs and problems show it: without a password."""
    parts = urlsplit(url)
    if parts.password is None:
        return url
    host = parts.hostname or ""
    netloc = f"{parts.username or ''}:***@{host}" + (f":{parts.port}" if parts.port else "")
    return parts._replace(netloc=netloc).geturl()


class RedisStore(MapStore):
    """Maps in one Redis server, shared by every replica of the service.

    A map is one hash (``qtree:map:<id>``: its record, its grid as ``.npy``
    bytes, its content key and size) plus its place in the index (a sorted
    set by creation time); adding and deleting are Lua scripts, so replicas
    never see half a map, and the byte limit holds across replicas. Every
    request reads the store, so a map deleted through one replica is gone for
    all of them at once.
    """

    remote = True

    def __init__(self, url: str, max_bytes: int) -> None:
        import redis  # only services that use a Redis store need the client

        super().__init__(max_bytes)
        self.shown = shown_url(url)
        # Bounded waits: a request for an unreachable store fails (503), it does not hang.
        self.redis = redis.Redis.from_url(
            url, socket_connect_timeout=CONNECT_TIMEOUT_S, socket_timeout=COMMAND_TIMEOUT_S
        )
        self._unreachable = (redis.ConnectionError, redis.TimeoutError)
        self.redis.ping()
        self._add = self.redis.register_script(_ADD)
        self._delete = self.redis.register_script(_DELETE)

    @contextlib.contextmanager
    def _reachable(self) -> Iterator[None]:
        """The client's connection failures as :class:`StoreUnavailableError`."""
        try:
            yield
        except self._unreachable as exc:
            raise StoreUnavailableError(self.shown, str(exc) or type(exc).__name__) from None

    def check(self) -> None:
        with self._reachable():
            self.redis.ping()

    def _keys(self, map_id: str) -> list[str]:
        return [_INDEX, _BYTES, _KEYS, _map_key(map_id)]

    def _put(self, record: MapRecord, occupancy: np.ndarray, fresh_id: bool) -> MapRecord:
        grid = _npy(occupancy)
        needed = grid_bytes(occupancy)
        while True:
            map_id = record.id
            created = record.created_at.timestamp()
            args = [map_id, record.to_json(), grid, record.key, needed, self.max_bytes, created]
            with self._reachable():
                outcome, held = self._add(keys=self._keys(map_id), args=args)
            if outcome == 0:
                return record
            if outcome == 2:
                raise StoreFullError(needed, int(held), self.max_bytes)
            if not fresh_id:
                raise MapIdTakenError(map_id)
            record = _with_id(record, secrets.token_hex(MAP_ID_BYTES))

    def get(self, map_id: str) -> MapRecord:
        with self._reachable():
            record = self.redis.hget(_map_key(map_id), "record")
        if record is None:
            raise MapNotFoundError(map_id)
        return MapRecord.from_json(record)

    def occupancy(self, map_id: str) -> np.ndarray:
        with self._reachable():
            data = self.redis.hget(_map_key(map_id), "grid")
        if data is None:
            raise MapNotFoundError(map_id)
        grid = np.load(io.BytesIO(data), allow_pickle=False)
        grid.setflags(write=False)
        return grid

    def list(self) -> list[MapRecord]:
        with self._reachable(), self.redis.pipeline(transaction=False) as pipe:
            ids = [raw.decode() for raw in self.redis.zrange(_INDEX, 0, -1)]
            for map_id in ids:
                pipe.hget(_map_key(map_id), "record")
            records = pipe.execute()
        # A map deleted between the two reads has no record any more: it is gone.
        return [MapRecord.from_json(record) for record in records if record is not None]

    def delete(self, map_id: str) -> MapRecord:
        with self._reachable():
            record = self._delete(keys=self._keys(map_id), args=[map_id])
        if not record:
            raise MapNotFoundError(map_id)
        return MapRecord.from_json(record)

    def holds_key(self, key: str) -> bool:
        with self._reachable():
            return self.redis.hexists(_KEYS, key)

    def held_bytes(self) -> int:
        with self._reachable():
            return int(self.redis.get(_BYTES) or 0)

    def __len__(self) -> int:
        with self._reachable():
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
