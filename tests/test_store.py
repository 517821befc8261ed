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
from faults import full_disk
from redis_server import redis_server
from test_mapfiles import DATA

from app.files import DiskFullError
from app.prepared import content_key
from app.web.store import (
    DirectoryStore,
    MapIdTakenError,
    MapNotFoundError,
    MapStore,
    MemoryStore,
    RedisStore,
    StoreFullError,
    VersionConflictError,
    open_store,
)
from mapio import VoxelMap, WorldFrame, read_voxel_map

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


def test_a_voxel_map_is_stored_as_its_table_in_every_backend(store: MapStore) -> None:
    voxels = read_voxel_map((DATA / "small.3dmap").read_bytes(), max_voxels=None, max_blocks=None)
    table = voxels.to_table()
    key = content_key(table, volume=True)
    assert key != content_key(table)  # never a grid's key
    entry = store.add(table, key, "small", source_format="movingai3d", volume=True)
    assert (entry.height, entry.width, entry.depth) == (6, 5, 4) and entry.at.volume
    assert store.get(entry.id) == entry
    np.testing.assert_array_equal(store.occupancy(entry.id), table)
    assert store.held_bytes() == table.nbytes


def test_a_map_is_stored_bit_for_bit_and_listed_oldest_first(store: MapStore) -> None:
    frame = WorldFrame(0.05, (-1.0, 2.5, 0.0), 6, 9)
    first = store.add(grid(1), content_key(grid(1)), "one", frame=frame, source_format="npy")
    second = store.add(grid(2), content_key(grid(2)), None)
    assert store.get(first.id) == first
    assert store.get(first.id).frame == frame and store.get(second.id).frame is None
    assert (first.height, first.width, first.source_format) == (6, 9, "npy")
    np.testing.assert_array_equal(store.occupancy(first.id), grid(1))
    assert store.occupancy(first.id).dtype == np.float64
    assert [e.id for e in store.list()] == [first.id, second.id]
    assert len(store) == 2
    assert store.held_bytes() == 2 * 6 * 9 * 8


def test_delete_forgets_the_map_and_its_bytes(store: MapStore) -> None:
    entry = store.add(grid(3), content_key(grid(3)), "gone")
    assert store.holds_key(entry.key)
    assert store.delete(entry.id) == entry
    for call in (store.get, store.occupancy, store.delete):
        with pytest.raises(MapNotFoundError):
            call(entry.id)
    assert not store.holds_key(entry.key)
    assert store.held_bytes() == 0 and len(store) == 0


def test_two_maps_with_one_content_share_a_key_until_both_are_deleted(store: MapStore) -> None:
    a = store.add(grid(4), content_key(grid(4)), "a")
    b = store.add(grid(4), content_key(grid(4)), "b")
    assert a.key == b.key and a.id != b.id
    store.delete(a.id)
    assert store.holds_key(a.key)
    store.delete(b.id)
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
    with pytest.raises(MapIdTakenError, match="taken"):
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
    stored.delete(entries[1].id)
    again = DirectoryStore(tmp_path, LIMIT)
    assert again.list() == [entries[0], entries[2]]
    for entry in (entries[0], entries[2]):
        np.testing.assert_array_equal(again.occupancy(entry.id), stored.occupancy(entry.id))
        assert again.get(entry.id).key == entry.key
    assert again.held_bytes() == stored.held_bytes()


def test_a_full_disk_stores_nothing_and_leaves_nothing(tmp_path: Path) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    kept = stored.add(np.zeros((4, 4)), "k1", "kept")
    with full_disk(), pytest.raises(DiskFullError):
        stored.add(np.ones((4, 4)), "k2", "lost")
    assert stored.list() == [kept] and stored.held_bytes() == 4 * 4 * 8
    assert sorted(p.name for p in (tmp_path / "maps").iterdir()) == [kept.id]


def test_a_corrupted_map_is_logged_and_skipped_not_fatal(
    tmp_path: Path, caplog: pytest.LogCaptureFixture
) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    good, broken_info, broken_grid = (stored.add(grid(i), f"k{i}", str(i)) for i in range(3))
    (tmp_path / "maps" / broken_info.id / "info.json").write_text('{"info": {"id": ')
    grid_file = tmp_path / "maps" / broken_grid.id / "grid.npy"
    grid_file.write_bytes(grid_file.read_bytes()[:100])
    with caplog.at_level(logging.ERROR, logger="qtree.store"):
        again = DirectoryStore(tmp_path, LIMIT)
    assert [e.id for e in again.list()] == [good.id]
    skipped = {r.fields["map"] for r in caplog.records if r.msg.startswith("a stored map")}
    assert skipped == {broken_info.id, broken_grid.id}


def test_leftovers_of_an_interrupted_write_are_cleared_at_start(tmp_path: Path) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    kept = stored.add(grid(1), "k", "kept")
    half = tmp_path / "maps" / ".abcdef012345.0f0f0f0f.tmp"
    half.mkdir()
    (half / "grid.npy").write_bytes(b"\x93NUMPY")
    again = DirectoryStore(tmp_path, LIMIT)
    assert [e.id for e in again.list()] == [kept.id]
    assert not half.exists()


def test_the_stored_record_is_the_stores_own_plain_json(tmp_path: Path) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    frame = WorldFrame(0.05, (-1.0, 2.5, 0.0), 6, 9)
    entry = stored.add(grid(1), "key-1", "n", frame=frame, source_format="ros_map_server")
    record = json.loads((tmp_path / "maps" / entry.id / "info.json").read_text())
    # The map's own fields, not the API's description (levels, tiles, prepared).
    assert record == {
        "id": entry.id,
        "name": "n",
        "height": 6,
        "width": 9,
        "resolution": 0.05,
        "origin": [-1.0, 2.5, 0.0],
        "source_format": "ros_map_server",
        "created_at": entry.created_at.isoformat().replace("+00:00", "Z"),
        "key": "key-1",
        "version": 1,
        "depth": None,
    }


def test_a_voxel_map_is_kept_as_its_table_and_comes_back_after_a_restart(tmp_path: Path) -> None:
    voxels = read_voxel_map((DATA / "room.ot").read_bytes(), max_voxels=None, max_blocks=None)
    table = voxels.to_table()
    stored = DirectoryStore(tmp_path, table.nbytes)
    entry = stored.add(
        table, "key-v", "room", frame=voxels.frame, source_format="octomap_ot", volume=True
    )
    assert (entry.height, entry.width, entry.depth) == voxels.shape
    assert entry.frame == voxels.frame and entry.at.volume
    reopened = DirectoryStore(tmp_path, table.nbytes)
    assert reopened.get(entry.id) == entry
    again = VoxelMap.from_table(reopened.occupancy(entry.id), entry.frame, entry.source_format)
    assert np.array_equal(again.blocks, voxels.blocks)
    assert np.array_equal(again.probabilities, voxels.probabilities)
    assert (again.shape, again.default, again.frame) == (voxels.shape, voxels.default, voxels.frame)


def test_a_record_stored_before_the_store_had_its_own_still_loads(tmp_path: Path) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    entry = stored.add(grid(1), "key-1", "n", source_format="npy")
    # The layout of earlier versions: the API's MapInfo and the content key.
    info = {
        "id": entry.id,
        "name": "n",
        "height": 6,
        "width": 9,
        "levels": 2,
        "tiles": [2, 3],
        "resolution": None,
        "origin": None,
        "source_format": "npy",
        "created_at": entry.created_at.isoformat(),
    }
    (tmp_path / "maps" / entry.id / "info.json").write_text(
        json.dumps({"info": info, "key": "key-1"})
    )
    assert DirectoryStore(tmp_path, LIMIT).get(entry.id) == entry


# ---------------------------------------------------------------------------- patches


def test_patches_make_versions_that_every_backend_keeps_in_order(store: MapStore) -> None:
    entry = store.add(grid(1), "key-1", "n")
    assert entry.version == 1
    first, patch = store.patch(entry.id, 1, 2, np.ones((2, 3)))
    assert (first.version, patch.version, patch.box) == (2, 2, (1, 2, 3, 5))
    second, _ = store.patch(entry.id, 0, 0, np.zeros((1, 1)), expected_version=2)
    assert second.version == 3 and store.get(entry.id).version == 3
    want = grid(1).copy()
    want[1:3, 2:5] = 1.0
    want[0, 0] = 0.0
    np.testing.assert_array_equal(store.occupancy(entry.id), want)
    np.testing.assert_array_equal(store.uploaded(entry.id), grid(1))
    assert [p.version for p in store.patches(entry.id, 1)] == [2, 3]
    assert [p.version for p in store.patches(entry.id, 2)] == [3]
    assert store.held_bytes() == grid(1).nbytes + 6 * 8 + 1 * 8


def test_a_conditional_patch_of_a_moved_map_is_refused_and_changes_nothing(
    store: MapStore,
) -> None:
    entry = store.add(grid(1), "key-1", "n")
    store.patch(entry.id, 0, 0, np.ones((1, 1)))
    with pytest.raises(VersionConflictError) as conflict:
        store.patch(entry.id, 0, 0, np.zeros((1, 1)), expected_version=1)
    assert (conflict.value.expected, conflict.value.current) == (1, 2)
    assert store.get(entry.id).version == 2
    assert store.occupancy(entry.id)[0, 0] == 1.0


def test_a_patch_past_the_byte_limit_is_refused_and_the_version_stays(store: MapStore) -> None:
    entry = store.add(grid(1, (30, 40)), "key-1", "n")  # 9600 of the 10000 bytes
    store.patch(entry.id, 0, 0, np.ones((5, 5)))  # 200 more
    with pytest.raises(StoreFullError):
        store.patch(entry.id, 0, 0, np.ones((6, 9)))  # 432 more
    assert store.get(entry.id).version == 2
    assert store.held_bytes() == 9600 + 200


def test_the_directory_store_reads_its_versions_back(tmp_path: Path) -> None:
    stored = DirectoryStore(tmp_path, LIMIT)
    entry = stored.add(grid(1), "key-1", "n")
    stored.patch(entry.id, 2, 2, np.full((2, 2), 0.25))
    again = DirectoryStore(tmp_path, LIMIT)
    assert again.get(entry.id).version == 2
    np.testing.assert_array_equal(again.occupancy(entry.id), stored.occupancy(entry.id))
    assert again.held_bytes() == stored.held_bytes()


_PATCHING = """
import sys
import numpy as np
from app.web.store import DirectoryStore
store = DirectoryStore(__import__("pathlib").Path(sys.argv[1]), 1 << 30)
rng = np.random.default_rng(int(sys.argv[3]))
while True:
    version = store.get(sys.argv[2]).version + 1
    top, left = (int(v) for v in rng.integers(0, 40, 2))
    store.patch(sys.argv[2], top, left, np.full((24, 24), version / 1000.0))
    print(version, flush=True)
"""


@pytest.mark.slow
def test_a_kill_mid_patch_leaves_a_whole_version_of_the_directory_store(tmp_path: Path) -> None:
    """A process patching a map as fast as it can is SIGKILLed at random moments: the store
    read back is at the last version committed or the one after, whole: every patch it
    holds carries its own version's values, and the grid is the upload with them applied."""
    import signal
    import subprocess
    import sys
    import time

    stored = DirectoryStore(tmp_path, 1 << 30)
    entry = stored.add(np.zeros((64, 64)), "key-1", "n")
    rng = np.random.default_rng(5)
    for round_ in range(6):
        patching = subprocess.Popen(
            [sys.executable, "-c", _PATCHING, str(tmp_path), entry.id, str(round_)],
            stdout=subprocess.PIPE,
            text=True,
        )
        assert patching.stdout is not None
        first = patching.stdout.readline()  # it patches: kill it a moment later
        assert first.strip().isdigit(), first
        time.sleep(float(rng.uniform(0.0, 0.2)))
        patching.send_signal(signal.SIGKILL)
        printed = [int(line) for line in [first, *patching.stdout] if line.strip()]
        patching.wait()
        again = DirectoryStore(tmp_path, 1 << 30)
        version = again.get(entry.id).version
        assert printed[-1] <= version <= printed[-1] + 1
        patches = again.patches(entry.id, 1)
        assert [p.version for p in patches] == list(range(2, version + 1))
        want = np.zeros((64, 64))
        for patch in patches:
            assert np.all(patch.values == patch.version / 1000.0)
            patch.apply(want)
        np.testing.assert_array_equal(again.occupancy(entry.id), want)
