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
from collections.abc import Callable, Iterator
from dataclasses import dataclass, replace
from datetime import UTC, datetime
from pathlib import Path
from urllib.parse import urlsplit

import numpy as np
from pydantic import TypeAdapter

from app.files import is_temporary, write_file, write_folder
from app.inputs import MapGeometry
from app.protocol import GridPatch, MapVersion
from mapio import VoxelFrame, WorldFrame, excerpt
from mapio.voxels import table_shape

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


class VersionConflictError(Exception):
    """A conditional patch (``If-Match``) of a map that has moved on (answered with 412)."""

    def __init__(self, map_id: str, expected: int, current: int) -> None:
        super().__init__(
            f"map {map_id!r} is at version {current}, not {expected}: get it again "
            "(GET /maps/{id}) and patch that version"
        )
        self.map_id = map_id
        self.expected = expected
        self.current = current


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
    """The content key (:func:`app.prepared.content_key`) of the grid as uploaded."""
    version: int = 1
    """1 as uploaded; each patch makes the next (:meth:`MapStore.patch`)."""
    depth: int | None = None
    """Voxels along z of a voxel map, whose stored array is its table
    (:meth:`mapio.VoxelMap.to_table`) and whose box is ``height x width x depth``; None for
    a grid."""

    @property
    def at(self) -> MapVersion:
        """The map at this version, as the planner processes name it."""
        return MapVersion(self.key, self.id, self.version, volume=self.depth is not None)

    @property
    def frame(self) -> WorldFrame | VoxelFrame | None:
        """The world frame the map's resolution and origin give, or None."""
        if self.resolution is None or self.origin is None:
            return None
        if self.depth is not None:
            return VoxelFrame(self.resolution, self.origin, (self.height, self.width, self.depth))
        return WorldFrame(self.resolution, self.origin, self.height, self.width)

    @property
    def geometry(self) -> MapGeometry:
        """What a request's points on this map are checked against."""
        return MapGeometry(
            self.id, self.source_format, self.height, self.width, self.frame, self.depth
        )

    def check_content(self, grid: np.ndarray) -> None:
        """Refuse (ValueError) a stored array that is not this map's: a float64 grid of its
        height and width, or a voxel table of its box."""
        if grid.dtype != np.float64:
            raise ValueError(f"its grid is {grid.dtype} {grid.shape}")
        if self.depth is None:
            if grid.shape != (self.height, self.width):
                raise ValueError(f"its grid is {grid.dtype} {grid.shape}")
        elif table_shape(grid) != (self.height, self.width, self.depth):
            raise ValueError(f"its voxel table's box is {table_shape(grid)}")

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
            known = {name: info[name] for name in fields if name in info}
            document = {**known, "key": document.get("key")}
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


def _patched(grid: np.ndarray, patches: list[GridPatch]) -> np.ndarray:
    """A grid with patches applied in order, read-only (``grid`` itself is not changed)."""
    grid = np.array(grid, dtype=np.float64)
    for patch in patches:
        patch.apply(grid)
    grid.setflags(write=False)
    return grid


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

    remote = False
    """Whether a call goes over the network (the web process then calls it off its loop)."""

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes

    def add(
        self,
        occupancy: np.ndarray,
        key: str,
        name: str | None,
        *,
        map_id: str | None = None,
        frame: WorldFrame | VoxelFrame | None = None,
        source_format: str = "json",
        volume: bool = False,
    ) -> MapRecord:
        """Store a grid (a voxel map's table, ``volume``) under ``map_id`` (a fresh random id
        when omitted).

        Raises
        ------
        StoreFullError
            If the grid would take the store past ``max_bytes``; nothing is stored.
        MapIdTakenError
            If ``map_id`` is given and another map has it; nothing is stored.
        """
        depth = None
        if volume:
            height, width, depth = table_shape(occupancy)
        else:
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
            depth=depth,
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
        """The grid at the map's version (as parsed at upload, then patched), float64,
        read-only."""

    @abstractmethod
    def uploaded(self, map_id: str) -> np.ndarray:
        """The grid as parsed at upload (version 1), float64, read-only."""

    def patch(
        self,
        map_id: str,
        top: int,
        left: int,
        values: np.ndarray,
        expected_version: int | None = None,
    ) -> tuple[MapRecord, GridPatch]:
        """Give a map a new version: its grid with ``values`` at ``(top, left)``, atomically.

        The region must lie inside the map (the caller checked it). Patches are
        kept (they count towards ``max_bytes``), so every version can be made
        again from the grid as uploaded.

        Raises
        ------
        MapNotFoundError
        VersionConflictError
            If ``expected_version`` is given and the map is at another version.
        StoreFullError
            If the patch would take the store past ``max_bytes``.
        """
        values = np.ascontiguousarray(values, dtype=np.float64)
        values.setflags(write=False)
        return self._patch(map_id, top, left, values, expected_version)

    @abstractmethod
    def _patch(
        self, map_id: str, top: int, left: int, values: np.ndarray, expected: int | None
    ) -> tuple[MapRecord, GridPatch]: ...

    @abstractmethod
    def patches(self, map_id: str, after: int) -> list[GridPatch]:
        """The patches of versions ``after + 1`` up to the map's version, in order."""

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

    def watch(self, notify: Callable[[str, int], None]) -> None:  # noqa: B027
        """Call ``notify(map_id, version)``, from a thread, for each version another process
        makes (a no-op for the stores only this process changes)."""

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

    def _next_version(
        self, map_id: str, top: int, left: int, values: np.ndarray, expected: int | None
    ) -> tuple[MapRecord, GridPatch]:
        """The record and patch of a map's next version, its bytes taken (the lock held)."""
        record = self._records.get(map_id)
        if record is None:
            raise MapNotFoundError(map_id)
        if expected is not None and expected != record.version:
            raise VersionConflictError(map_id, expected, record.version)
        patch = GridPatch(record.version + 1, top, left, values)
        held = sum(self._sizes.values())
        if held + patch.nbytes > self.max_bytes:
            raise StoreFullError(patch.nbytes, held, self.max_bytes)
        return replace(record, version=patch.version), patch

    def _commit(self, record: MapRecord, patch: GridPatch) -> None:
        """Count a new version stored (the lock held)."""
        self._records[record.id] = record
        self._sizes[record.id] += patch.nbytes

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
        self._uploaded: dict[str, np.ndarray] = {}
        self._grids: dict[str, np.ndarray] = {}  # at the map's version
        self._patches: dict[str, list[GridPatch]] = {}

    def _put(self, record: MapRecord, occupancy: np.ndarray, fresh_id: bool) -> MapRecord:
        grid = np.ascontiguousarray(occupancy, dtype=np.float64)
        grid.setflags(write=False)
        with self._lock:
            record = self._reserve(record, grid_bytes(grid), fresh_id)
            self._uploaded[record.id] = self._grids[record.id] = grid
            self._patches[record.id] = []
        return record

    def uploaded(self, map_id: str) -> np.ndarray:
        with self._lock:
            try:
                return self._uploaded[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def _patch(
        self, map_id: str, top: int, left: int, values: np.ndarray, expected: int | None
    ) -> tuple[MapRecord, GridPatch]:
        with self._lock:
            record, patch = self._next_version(map_id, top, left, values, expected)
            grid = self._grids[map_id].copy()  # readers keep the version they were given
            patch.apply(grid)
            grid.setflags(write=False)
            self._grids[map_id] = grid
            self._patches[map_id].append(patch)
            self._commit(record, patch)
        return record, patch

    def patches(self, map_id: str, after: int) -> list[GridPatch]:
        with self._lock:
            if map_id not in self._patches:
                raise MapNotFoundError(map_id)
            return [patch for patch in self._patches[map_id] if patch.version > after]

    def occupancy(self, map_id: str) -> np.ndarray:
        with self._lock:
            try:
                return self._grids[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def delete(self, map_id: str) -> MapRecord:
        with self._lock:
            record = self._release(map_id)
            del self._uploaded[map_id], self._grids[map_id], self._patches[map_id]
            return record


# ------------------------------------------------------------------------- directory

_RECORD_FILE = "info.json"
_GRID_FILE = "grid.npy"
_PATCHES_DIR = "patches"


class DirectoryStore(_ProcessStore):
    """Maps in a folder each under ``root/maps``, kept across restarts.

    A map's folder holds ``info.json`` (its record) and ``grid.npy`` (as
    uploaded). It is written atomically (:func:`app.files.write_folder`), so a
    process killed in the middle of an upload leaves the whole map or nothing;
    deletion renames it away first. A patch is written to
    ``patches/<version>.npz``, then the record with its version (both atomic):
    the record is what commits it, so a process killed in between leaves the
    version before, and the orphaned patch file is dropped at the next start.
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
                record.check_content(grid)
                patch_bytes = self._load_patches(folder, record.version)
            except (OSError, ValueError) as exc:  # a ValidationError is a ValueError
                log.error(
                    "a stored map could not be loaded; skipped",
                    extra={"fields": {"map": folder.name, "error": excerpt(str(exc), 200)}},
                )
                continue
            self._records[record.id] = record
            self._sizes[record.id] = grid_bytes(grid) + patch_bytes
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

    @staticmethod
    def _load_patches(folder: Path, version: int) -> int:
        """Check a map's patch files (dropping any past its version: an interrupted patch);
        their values' bytes, as the byte limit counts them."""
        patches = folder / _PATCHES_DIR
        found = {}
        for path in patches.glob("*.npz") if patches.is_dir() else ():
            if not path.stem.isdigit() or int(path.stem) > version:
                path.unlink()
                continue
            found[int(path.stem)] = GridPatch.from_bytes(path.read_bytes()).nbytes
        if sorted(found) != list(range(2, version + 1)):
            missing = sorted(set(range(2, version + 1)) - set(found))
            raise ValueError(f"it is at version {version} but lacks the patches of {missing}")
        return sum(found.values())

    def _patch(
        self, map_id: str, top: int, left: int, values: np.ndarray, expected: int | None
    ) -> tuple[MapRecord, GridPatch]:
        with self._lock:
            record, patch = self._next_version(map_id, top, left, values, expected)
            folder = self.root / map_id
            write_file(folder / _PATCHES_DIR / f"{patch.version}.npz", patch.to_bytes())
            write_file(folder / _RECORD_FILE, record.to_json())  # the commit
            self._commit(record, patch)
        return record, patch

    def patches(self, map_id: str, after: int) -> list[GridPatch]:
        record = self.get(map_id)
        folder = self.root / map_id / _PATCHES_DIR
        return [
            GridPatch.from_bytes((folder / f"{version}.npz").read_bytes())
            for version in range(after + 1, record.version + 1)
        ]

    def uploaded(self, map_id: str) -> np.ndarray:
        self.get(map_id)
        return np.load(self.root / map_id / _GRID_FILE, mmap_mode="r", allow_pickle=False)

    def occupancy(self, map_id: str) -> np.ndarray:
        record = self.get(map_id)
        grid = self.uploaded(map_id)
        if record.version == 1:
            return grid
        return _patched(grid, self.patches(map_id, 1))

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


def _patches_key(map_id: str) -> str:
    return f"{_PREFIX}:map:{map_id}:patches"


VERSIONS_CHANNEL = f"{_PREFIX}:versions"
"""The channel every new version is published on, as ``<map id> <version>``; version
:data:`DELETED` says the map was deleted."""

DELETED = 0
"""The version published for a deleted map."""

# KEYS: index, bytes, content keys, the map's hash. ARGV: id, record, grid, content key,
# bytes, limit, created (seconds). 0: stored; 1: the id is taken; 2: the store is full.
_ADD = """
if redis.call('EXISTS', KEYS[4]) == 1 then return {1, 0} end
local held = tonumber(redis.call('GET', KEYS[2]) or '0')
if held + tonumber(ARGV[5]) > tonumber(ARGV[6]) then return {2, held} end
redis.call('HSET', KEYS[4], 'record', ARGV[2], 'grid', ARGV[3], 'key', ARGV[4], 'bytes', ARGV[5],
           'version', 1)
redis.call('ZADD', KEYS[1], ARGV[7], ARGV[1])
redis.call('INCRBY', KEYS[2], ARGV[5])
redis.call('HINCRBY', KEYS[3], ARGV[4], 1)
return {0, held}
"""

# KEYS: bytes, the map's hash, its patches. ARGV: id, expected version (0: any), the
# patch's .npz (its version is its place in the list), its bytes, the limit, the channel.
# {0, version}: stored; {1, 0}: no such map; {2, current}: another version; {3, held}: full.
_PATCH = """
local current = tonumber(redis.call('HGET', KEYS[2], 'version') or '0')
if current == 0 then return {1, 0} end
local expected = tonumber(ARGV[2])
if expected > 0 and current ~= expected then return {2, current} end
local held = tonumber(redis.call('GET', KEYS[1]) or '0')
if held + tonumber(ARGV[4]) > tonumber(ARGV[5]) then return {3, held} end
redis.call('RPUSH', KEYS[3], ARGV[3])
redis.call('HSET', KEYS[2], 'version', current + 1)
redis.call('HINCRBY', KEYS[2], 'bytes', ARGV[4])
redis.call('INCRBY', KEYS[1], ARGV[4])
redis.call('PUBLISH', ARGV[6], ARGV[1] .. ' ' .. (current + 1))
return {0, current + 1}
"""

# KEYS: index, bytes, content keys, the map's hash, its patches. ARGV: id, the channel.
# {record, version}, or false.
_DELETE = """
local found = redis.call('HMGET', KEYS[4], 'record', 'key', 'bytes', 'version')
if not found[1] then return false end
redis.call('DEL', KEYS[4], KEYS[5])
redis.call('ZREM', KEYS[1], ARGV[1])
redis.call('DECRBY', KEYS[2], found[3])
if redis.call('HINCRBY', KEYS[3], found[2], -1) <= 0 then redis.call('HDEL', KEYS[3], found[2]) end
redis.call('PUBLISH', ARGV[2], ARGV[1] .. ' 0')
return {found[1], found[4]}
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


LISTEN_POLL_S = 1.0
"""How often the version listener looks up from its channel (to see the store closed)."""

LISTEN_RETRY_S = 1.0
"""How long the version listener waits before it subscribes again after losing Redis."""


def _versioned(record: bytes, version: bytes | int | None) -> MapRecord:
    """A record read from Redis at the version its hash holds (the record is written once)."""
    return replace(MapRecord.from_json(record), version=int(version or 1))


class RedisStore(MapStore):
    """Maps in one Redis server, shared by every replica of the service.

    A map is one hash (``qtree:map:<id>``: its record as uploaded, its grid as
    ``.npy`` bytes, its content key, size and version), its patches (a list,
    ``qtree:map:<id>:patches``, version 2 first) and its place in the index
    (a sorted set by creation time). Adding, patching and deleting are Lua
    scripts, so replicas never see half a map or half a version, and the byte
    limit holds across replicas; a patch publishes the new version on
    :data:`VERSIONS_CHANNEL`. Every request reads the store, so a map deleted
    or patched through one replica is so for all of them at once.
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
        self._unreachable = (redis.ConnectionError, redis.TimeoutError, redis.BusyLoadingError)
        self._closed = threading.Event()
        self.redis.ping()
        self._add = self.redis.register_script(_ADD)
        self._patch_script = self.redis.register_script(_PATCH)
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
        return [_INDEX, _BYTES, _KEYS, _map_key(map_id), _patches_key(map_id)]

    def _put(self, record: MapRecord, occupancy: np.ndarray, fresh_id: bool) -> MapRecord:
        with self._reachable():
            grid = _npy(occupancy)
            needed = grid_bytes(occupancy)
            while True:
                map_id = record.id
                created = record.created_at.timestamp()
                args = [map_id, record.to_json(), grid, record.key, needed, self.max_bytes, created]
                outcome, held = self._add(keys=self._keys(map_id)[:4], args=args)
                if outcome == 0:
                    return record
                if outcome == 2:
                    raise StoreFullError(needed, int(held), self.max_bytes)
                if not fresh_id:
                    raise MapIdTakenError(map_id)
                record = _with_id(record, secrets.token_hex(MAP_ID_BYTES))

    def get(self, map_id: str) -> MapRecord:
        with self._reachable():
            record, version = self.redis.hmget(_map_key(map_id), "record", "version")
            if record is None:
                raise MapNotFoundError(map_id)
            return _versioned(record, version)

    def _patch(
        self, map_id: str, top: int, left: int, values: np.ndarray, expected: int | None
    ) -> tuple[MapRecord, GridPatch]:
        with self._reachable():
            # The patch's bytes name no version: its place in the list gives it.
            data = GridPatch(0, top, left, values).to_bytes()
            keys = [_BYTES, _map_key(map_id), _patches_key(map_id)]
            args = [map_id, expected or 0, data, values.nbytes, self.max_bytes, VERSIONS_CHANNEL]
            outcome, number = self._patch_script(keys=keys, args=args)
            if outcome == 1:
                raise MapNotFoundError(map_id)
            if outcome == 2:
                raise VersionConflictError(map_id, int(expected or 0), int(number))
            if outcome == 3:
                raise StoreFullError(values.nbytes, int(number), self.max_bytes)
            record = replace(self.get(map_id), version=int(number))
            return record, GridPatch(int(number), top, left, values)

    def patches(self, map_id: str, after: int) -> list[GridPatch]:
        with self._reachable():
            blobs = self.redis.lrange(_patches_key(map_id), max(after - 1, 0), -1)
            patches = []
            for version, blob in enumerate(blobs, start=max(after, 1) + 1):
                patch = GridPatch.from_bytes(blob)
                patches.append(GridPatch(version, patch.top, patch.left, patch.values))
            return patches

    def uploaded(self, map_id: str) -> np.ndarray:
        with self._reachable():
            data = self.redis.hget(_map_key(map_id), "grid")
            if data is None:
                raise MapNotFoundError(map_id)
            grid = np.load(io.BytesIO(data), allow_pickle=False)
            grid.setflags(write=False)
            return grid

    def occupancy(self, map_id: str) -> np.ndarray:
        with self._reachable():
            with self.redis.pipeline(transaction=True) as pipe:  # one version: grid and patches
                pipe.hget(_map_key(map_id), "grid")
                pipe.lrange(_patches_key(map_id), 0, -1)
                data, blobs = pipe.execute()
            if data is None:
                raise MapNotFoundError(map_id)
            grid = np.load(io.BytesIO(data), allow_pickle=False)
            return _patched(grid, [GridPatch.from_bytes(blob) for blob in blobs])

    def list(self) -> list[MapRecord]:
        with self._reachable():
            ids = [raw.decode() for raw in self.redis.zrange(_INDEX, 0, -1)]
            with self.redis.pipeline(transaction=False) as pipe:
                for map_id in ids:
                    pipe.hmget(_map_key(map_id), "record", "version")
                found = pipe.execute()
            # A map deleted between the two reads has no record any more: it is gone.
            return [_versioned(record, version) for record, version in found if record is not None]

    def delete(self, map_id: str) -> MapRecord:
        with self._reachable():
            found = self._delete(keys=self._keys(map_id), args=[map_id, VERSIONS_CHANNEL])
            if not found:
                raise MapNotFoundError(map_id)
            return _versioned(*found)

    def holds_key(self, key: str) -> bool:
        with self._reachable():
            return self.redis.hexists(_KEYS, key)

    def held_bytes(self) -> int:
        with self._reachable():
            return int(self.redis.get(_BYTES) or 0)

    def __len__(self) -> int:
        with self._reachable():
            return int(self.redis.zcard(_INDEX))

    def watch(self, notify: Callable[[str, int], None]) -> None:
        threading.Thread(target=self._listen, args=(notify,), daemon=True).start()

    def _listen(self, notify: Callable[[str, int], None]) -> None:
        """Subscribe to :data:`VERSIONS_CHANNEL`; while Redis is away, try again each second."""
        while not self._closed.is_set():
            try:
                with self.redis.pubsub(ignore_subscribe_messages=True) as channel:
                    channel.subscribe(VERSIONS_CHANNEL)
                    while not self._closed.is_set():
                        message = channel.get_message(timeout=LISTEN_POLL_S)
                        if message is not None:
                            map_id, version = message["data"].decode().split()
                            notify(map_id, int(version))
            except self._unreachable:
                self._closed.wait(LISTEN_RETRY_S)

    def close(self) -> None:
        self._closed.set()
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
