"""The map store: each map's grid as uploaded, its description and its world frame.

The store holds what a map is; what is derived from it (the prepared tables,
the cost tables) lives in :class:`app.prepared.PreparedFiles` and in the
planner processes, keyed by the grid's content (:func:`app.prepared.content_key`),
and can always be made again from the store. Every method is thread-safe.
"""

from __future__ import annotations

import secrets
import threading
from dataclasses import dataclass
from datetime import UTC, datetime

import numpy as np

from app.schemas import MapInfo, SourceFormat
from mapio import WorldFrame, excerpt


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


class MapStore:
    """Maps by id, in memory (``memory://``): gone when the process ends.

    Parameters
    ----------
    max_bytes : int
        The grids' bytes the store may hold; past it :meth:`add` refuses.
    """

    def __init__(self, max_bytes: int) -> None:
        self.max_bytes = max_bytes
        self._entries: dict[str, MapEntry] = {}
        self._grids: dict[str, np.ndarray] = {}
        self._lock = threading.Lock()

    def add(
        self,
        occupancy: np.ndarray,
        key: str,
        name: str | None,
        *,
        map_id: str | None = None,
        frame: WorldFrame | None = None,
        source_format: SourceFormat = "json",
        levels: int,
    ) -> MapEntry:
        """Store a grid under ``map_id`` (a fresh random id when omitted).

        Raises
        ------
        StoreFullError
            If the grid would take the store past ``max_bytes``; nothing is stored.
        """
        occupancy = np.ascontiguousarray(occupancy, dtype=np.float64)
        occupancy.setflags(write=False)
        needed = grid_bytes(occupancy)
        with self._lock:
            held = sum(grid_bytes(grid) for grid in self._grids.values())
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
                height=int(occupancy.shape[0]),
                width=int(occupancy.shape[1]),
                levels=levels,
                resolution=None if frame is None else frame.resolution,
                origin=None if frame is None else frame.origin,
                source_format=source_format,
                created_at=datetime.now(UTC),
            )
            entry = MapEntry(info=info, frame=frame, key=key)
            self._entries[map_id] = entry
            self._grids[map_id] = occupancy
        return entry

    def check_room(self, needed: int) -> None:
        """Refuse early (:class:`StoreFullError`) a grid of ``needed`` bytes that cannot fit."""
        with self._lock:
            held = sum(grid_bytes(grid) for grid in self._grids.values())
        if held + needed > self.max_bytes:
            raise StoreFullError(needed, held, self.max_bytes)

    def get(self, map_id: str) -> MapEntry:
        with self._lock:
            try:
                return self._entries[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def occupancy(self, map_id: str) -> np.ndarray:
        """The grid as uploaded (read-only)."""
        with self._lock:
            try:
                return self._grids[map_id]
            except KeyError:
                raise MapNotFoundError(map_id) from None

    def list(self) -> list[MapEntry]:
        """Every entry, oldest first."""
        with self._lock:
            return list(self._entries.values())

    def delete(self, map_id: str) -> MapEntry:
        """Forget a map; returns what it was."""
        with self._lock:
            entry = self._entries.pop(map_id, None)
            if entry is None:
                raise MapNotFoundError(map_id)
            del self._grids[map_id]
            return entry

    def holds_key(self, key: str) -> bool:
        """Whether some stored map has this content."""
        with self._lock:
            return any(entry.key == key for entry in self._entries.values())

    def __len__(self) -> int:
        with self._lock:
            return len(self._entries)
