"""The map stores, each backend against the same contract; the directory store's durability.

The Redis store runs against a real redis-server (``tests/redis_server.py``).
"""

from __future__ import annotations

import json
import logging
from collections.abc import Iterator
from pathlib import Path

import numpy as np
import pytest
import redis
from redis_server import redis_server

from app.prepared import content_key
from app.store import (
    DirectoryStore,
    MapNotFoundError,
    MapStore,
    MemoryStore,
    RedisStore,
    StoreFullError,
    open_store,
)
from mapio import WorldFrame

LIMIT = 10_000


@pytest.fixture(scope="module")
def redis_url() -> Iterator[str]:
    with redis_server() as url:
        yield url


@pytest.fixture(params=["memory", "directory", "redis"])
def store(request: pytest.FixtureRequest, tmp_path: Path) -> Iterator[MapStore]:
    if request.param == "memory":
        made: MapStore = MemoryStore(LIMIT)
    elif request.param == "directory":
        made = DirectoryStore(tmp_path, LIMIT)
    else:
        url = request.getfixturevalue("redis_url")
        redis.Redis.from_url(url).flushdb()
        made = RedisStore(url, LIMIT)
    yield made
    made.close()


def grid(seed: int, shape: tuple[int, int] = (6, 9)) -> np.ndarray:
    return np.random.default_rng(seed).random(shape)


def test_a_map_is_stored_bit_for_bit_and_listed_oldest_first(store: MapStore) -> None:
    frame = WorldFrame(0.05, (-1.0, 2.5, 0.0), 6, 9)
    first = store.add(grid(1), content_key(grid(1)), "one", frame=frame, source_format="npy")
    second = store.add(grid(2), content_key(grid(2)), None)
    assert store.get(first.info.id).info == first.info
    assert store.get(first.info.id).frame == frame and store.get(second.info.id).frame is None
    assert first.info.tiles == (2, 3) and first.info.levels == 2  # tiles of 4 x 4 cells
    np.testing.assert_array_equal(store.occupancy(first.info.id), grid(1))
    assert store.occupancy(first.info.id).dtype == np.float64
    assert [e.info.id for e in store.list()] == [first.info.id, second.info.id]
    assert len(store) == 2
    assert store.held_bytes() == 2 * 6 * 9 * 8


def test_delete_forgets_the_map_and_its_bytes(store: MapStore) -> None:
    entry = store.add(grid(3), content_key(grid(3)), "gone")
    assert store.holds_key(entry.key)
    assert store.delete(entry.info.id).info == entry.info
    for call in (store.get, store.occupancy, store.delete):
        with pytest.raises(MapNotFoundError):
            call(entry.info.id)
    assert not store.holds_key(entry.key)
    assert store.held_bytes() == 0 and len(store) == 0


def test_two_maps_with_one_content_share_a_key_until_both_are_deleted(store: MapStore) -> None:
    a = store.add(grid(4), content_key(grid(4)), "a")
    b = store.add(grid(4), content_key(grid(4)), "b")
    assert a.key == b.key and a.info.id != b.info.id
    store.delete(a.info.id)
    assert store.holds_key(a.key)
    store.delete(b.info.id)
    assert not store.holds_key(a.key)


def test_a_map_past_the_byte_limit_is_refused_and_nothing_is_stored(store: MapStore) -> None:
    store.add(grid(5, (10, 100)), "k", "big")  # 8000 of 10000 bytes
    with pytest.raises(StoreFullError):
        store.check_room(8 * 300)
    with pytest.raises(StoreFullError):
        store.add(grid(6, (10, 30)), "k2", "too much")
    assert len(store) == 1 and store.held_bytes() == 8000


def test_a_chosen_id_that_is_taken_is_refused(store: MapStore) -> None:
    store.add(grid(7), "k", "demo", map_id="demo")
    with pytest.raises(ValueError, match="taken"):
        store.add(grid(8), "k", "again", map_id="demo")
    np.testing.assert_array_equal(store.occupancy("demo"), grid(7))


def test_open_store_picks_the_backend_from_the_url(tmp_path: Path, redis_url: str) -> None:
    assert isinstance(open_store(None, tmp_path, LIMIT), DirectoryStore)
    assert isinstance(open_store("memory://", tmp_path, LIMIT), MemoryStore)
    assert isinstance(open_store(redis_url, tmp_path, LIMIT), RedisStore)
    with pytest.raises(ValueError, match="QTREE_STORE_URL"):
        open_store("ftp://elsewhere", tmp_path, LIMIT)


# ------------------------------------------------------------------------- directory


def test_the_directory_store_reads_its_maps_back(tmp_path: Path) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    entries = [stored.add(grid(i), content_key(grid(i)), f"map {i}") for i in range(3)]
    stored.delete(entries[1].info.id)
    again = DirectoryStore(tmp_path, LIMIT)
    assert [e.info for e in again.list()] == [entries[0].info, entries[2].info]
    for entry in (entries[0], entries[2]):
        np.testing.assert_array_equal(
            again.occupancy(entry.info.id), stored.occupancy(entry.info.id)
        )
        assert again.get(entry.info.id).key == entry.key
    assert again.held_bytes() == stored.held_bytes()


def test_a_corrupted_map_is_logged_and_skipped_not_fatal(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    good, broken_info, broken_grid = (stored.add(grid(i), f"k{i}", str(i)) for i in range(3))
    (tmp_path / "maps" / broken_info.info.id / "info.json").write_text('{"info": {"id": ')
    grid_file = tmp_path / "maps" / broken_grid.info.id / "grid.npy"
    grid_file.write_bytes(grid_file.read_bytes()[:100])
    with caplog.at_level(logging.ERROR, logger="qtree.store"):
        again = DirectoryStore(tmp_path, LIMIT)
    assert [e.info.id for e in again.list()] == [good.info.id]
    skipped = {r.fields["map"] for r in caplog.records if r.msg.startswith("a stored map")}
    assert skipped == {broken_info.info.id, broken_grid.info.id}


def test_leftovers_of_an_interrupted_write_are_cleared_at_start(tmp_path: Path) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    kept = stored.add(grid(1), "k", "kept")
    half = tmp_path / "maps" / ".abcdef012345.0f0f0f0f.tmp"
    half.mkdir()
    (half / "grid.npy").write_bytes(b"\x93NUMPY")
    again = DirectoryStore(tmp_path, LIMIT)
    assert [e.info.id for e in again.list()] == [kept.info.id]
    assert not half.exists()


def test_the_stored_record_is_plain_json_without_process_state(tmp_path: Path) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    entry = stored.add(grid(1), "key-1", "n")
    record = json.loads((tmp_path / "maps" / entry.info.id / "info.json").read_text())
    assert record["key"] == "key-1"
    assert "prepared" not in record["info"]  # per process, not a property of the map
