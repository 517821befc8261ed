"""A planner process's versions of a patched map (:mod:`app.worker.maps`): patches write
the arrays in place, never the prepared files, and never a version a job still reads."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from app.prepared import PreparedFiles, content_key
from app.protocol import GridPatch, MapVersion
from app.worker.loop import _Running
from app.worker.maps import LoadedMaps
from planner_core import CostParameters, prepare_map
from planner_core.landmarks import landmark_distances


def _maps_with_patches(tmp_path: Path, grid: np.ndarray, patches: list[GridPatch]):
    files = PreparedFiles(tmp_path)
    key = content_key(grid)
    files.folder(key).mkdir()
    np.save(files.grid_path(key), grid)
    maps = LoadedMaps(files)
    maps.prepare(key)
    for patch in patches:
        files.write_patch(key, "m", patch)
    return maps, key


def _wall(version: int, row: int) -> GridPatch:
    return GridPatch(version, row, 4, np.ones((1, 20)))


def _same_tables(pmap, grid: np.ndarray) -> None:
    fresh = prepare_map(grid)
    for name, array in fresh.to_arrays().items():
        if name not in {"beta_star", "node_beta", "sorted_finite", "order", "rank"}:
            np.testing.assert_array_equal(pmap.to_arrays()[name], array, err_msg=name)


def test_patches_write_their_version_in_place_and_copy_one_a_job_reads(tmp_path: Path) -> None:
    grid = np.zeros((64, 64))
    grid[40:44, :] = 0.8
    maps, key = _maps_with_patches(tmp_path, grid, [_wall(v, 2 * v) for v in (2, 3, 4)])
    params = CostParameters()
    first = maps.at(MapVersion(key, "m", 1))
    second = maps.at(MapVersion(key, "m", 2))
    # Version 1 is mapped again, copy-on-write: its pages, not the shared mapping's.
    assert second.pmap.grid.occupancy is not first.pmap.grid.occupancy
    assert first.pmap.grid.occupancy.max() == 0.8
    third = maps.at(MapVersion(key, "m", 3))
    assert third.pmap.grid.occupancy is second.pmap.grid.occupancy  # in place
    assert third.costs[params].units is second.costs[params].units
    assert not maps.being_read("m")
    with maps.reading(MapVersion(key, "m", 3), params) as (read, _):
        assert read is third and maps.being_read("m")
        fourth = maps.at(MapVersion(key, "m", 4))
        assert fourth.pmap.grid.occupancy is not third.pmap.grid.occupancy  # a copy
        assert third.pmap.grid.occupancy[8, 4:24].max() == 0.0  # the job's version stands
    assert not maps.being_read("m")  # the reader is done
    patched = grid.copy()
    for version in (2, 3, 4):
        patched[2 * version, 4:24] = 1.0
    _same_tables(fourth.pmap, patched)
    np.testing.assert_array_equal(
        fourth.costs[params].units, prepare_map(patched).block_costs(params).units
    )
    # The prepared files are version 1's still.
    np.testing.assert_array_equal(np.load(maps.files.map_folder(key) / "occupancy.npy"), grid)
    again = LoadedMaps(maps.files).at(MapVersion(key, "m", 1))
    np.testing.assert_array_equal(again.pmap.grid.occupancy, grid)


def _patched_through(grid: np.ndarray, patches: list[GridPatch]) -> np.ndarray:
    patched = grid.copy()
    for patch in patches:
        patch.apply(patched)
    return patched


def _write_counted(maps: LoadedMaps, ref: MapVersion) -> tuple[int | None, int]:
    """Run a version's write (:meth:`LoadedMaps.write_version`) to its end: its answer, and
    the steps it took."""
    writing, steps = maps.write_version(ref), 0
    while True:
        try:
            next(writing)
        except StopIteration as done:
            return done.value, steps
        steps += 1


def _written(maps: LoadedMaps, ref: MapVersion) -> int | None:
    """Run a version's write to its end; its answer."""
    return _write_counted(maps, ref)[0]


def _file_of(array: np.ndarray) -> Path | None:
    """The file an array maps (through the views on it), if it maps one."""
    while array is not None and not isinstance(array, np.memmap):
        array = array.base
    return None if array is None else Path(array.filename)


def test_a_version_written_whole_is_mapped_from_its_files_and_later_processes_start_there(
    tmp_path: Path,
) -> None:
    grid = np.zeros((64, 64))
    patches = [_wall(v, 2 * v) for v in (2, 3, 4, 5)]
    maps, key = _maps_with_patches(tmp_path, grid, patches)
    params = CostParameters()
    other = LoadedMaps(maps.files)  # a second process, at version 3 on its own pages
    other_held = other.at(MapVersion(key, "m", 3))
    assert _written(maps, MapVersion(key, "m", 2)) == 2
    assert _written(maps, MapVersion(key, "m", 3)) == 3
    held = maps.at(MapVersion(key, "m", 3))
    assert held.as_written
    written = maps.files.map_folder(key, "m", 3)
    assert _file_of(held.pmap.grid.occupancy) == written / "occupancy.npy"
    _same_tables(held.pmap, _patched_through(grid, patches[:2]))
    # The other process maps the version from the files too, in place of its own pages.
    other.map_written(MapVersion(key, "m", 3))
    assert _file_of(other.at(MapVersion(key, "m", 3)).pmap.grid.occupancy) == (
        written / "occupancy.npy"
    )
    assert other.at(MapVersion(key, "m", 3)) is not other_held
    # A patch after it writes the process's pages, not the files.
    fourth = maps.at(MapVersion(key, "m", 4))
    assert fourth.pmap.grid.occupancy is held.pmap.grid.occupancy and not fourth.as_written
    np.testing.assert_array_equal(
        np.load(written / "occupancy.npy"), _patched_through(grid, patches[:2])
    )
    # A process meeting the map now starts at version 3: the patches before are not read.
    for version in (2, 3):
        (maps.files.folder(key) / "patches" / "m" / f"{version}.npz").unlink()
    fifth = LoadedMaps(maps.files).at(MapVersion(key, "m", 5))
    patched = _patched_through(grid, patches)
    _same_tables(fifth.pmap, patched)
    np.testing.assert_array_equal(
        fifth.costs[params].units, prepare_map(patched).block_costs(params).units
    )
    # Two written versions are kept: the newest, and the one before.
    assert _written(maps, MapVersion(key, "m", 5)) == 5
    assert maps.files.written_version(key, "m", 4) == 3
    assert maps.files.written_version(key, "m", 2) == 1
    assert _written(maps, MapVersion(key, "m", 1)) == 5  # the latest, written already


def test_a_patch_between_the_steps_of_a_write_gives_it_up_and_leaves_nothing(
    tmp_path: Path,
) -> None:
    grid = np.zeros((64, 64))
    patches = [_wall(v, 2 * v) for v in (2, 3, 4)]
    maps, key = _maps_with_patches(tmp_path, grid, patches)
    maps.at(MapVersion(key, "m", 3))
    writing = maps.write_version(MapVersion(key, "m", 3))
    arrays = len(maps.at(MapVersion(key, "m", 3)).pmap.to_arrays())
    next(writing)  # one array written
    fourth = maps.at(MapVersion(key, "m", 4))  # a patch in place, between two steps
    assert not fourth.as_written
    with pytest.raises(StopIteration) as done:  # the write is given up at once
        next(writing)
    assert done.value.value is None
    version_folders = list((maps.files.folder(key) / "patches" / "m").glob("version-*"))
    assert version_folders == [] and maps.files.written_version(key, "m", 4) == 1
    # The next write makes version 4 whole: a step per array (the default cost table's and
    # the map's), then the answer.
    costs = len(fourth.costs[CostParameters()].to_arrays())
    assert _write_counted(maps, MapVersion(key, "m", 4)) == (4, arrays + costs)
    assert maps.at(MapVersion(key, "m", 4)).as_written
    _same_tables(maps.at(MapVersion(key, "m", 4)).pmap, _patched_through(grid, patches))


def test_a_version_written_after_a_clearing_gets_its_landmarks_made_afresh(
    tmp_path: Path,
) -> None:
    """A clearing drops the default table's landmarks (a cost fell); the version's write
    makes them again, a flood's slice a step, equal to those of the map prepared afresh,
    and every process mapping the written version has them. A patch between the floods'
    steps gives the write up, as it does between the arrays'."""
    grid = np.zeros((64, 64))
    grid[40:44, :] = 0.8
    patches = [_wall(2, 10), GridPatch(3, 40, 0, np.zeros((4, 64))), _wall(4, 20)]
    maps, key = _maps_with_patches(tmp_path, grid, patches)
    params = CostParameters()
    assert maps.at(MapVersion(key, "m", 2)).costs[params].landmarks is not None  # a wall
    assert maps.at(MapVersion(key, "m", 3)).costs[params].landmarks is None  # a clearing
    writing = maps.write_version(MapVersion(key, "m", 3))
    next(writing)  # the first flood's first step
    held = maps.at(MapVersion(key, "m", 4))  # a patch in place, between two steps
    with pytest.raises(StopIteration) as done:  # the write is given up at once
        next(writing)
    assert done.value.value is None
    assert maps.files.written_version(key, "m", 4) == 1
    assert held.costs[params].landmarks is None  # costs only rose since: still dropped
    arrays = len(held.pmap.to_arrays()) + len(held.costs[params].to_arrays())
    version, steps = _write_counted(maps, MapVersion(key, "m", 4))
    assert version == 4
    fresh = prepare_map(_patched_through(grid, patches))
    expected = landmark_distances(fresh.block_costs(params, landmarks=False), fresh.uniform)
    for process in (maps, LoadedMaps(maps.files)):
        landmarks = process.at(MapVersion(key, "m", 4)).costs[params].landmarks
        np.testing.assert_array_equal(landmarks.cells, expected.cells)
        np.testing.assert_array_equal(landmarks.distances, expected.distances)
        assert landmarks.shift == expected.shift
    # One step per flood (64^2 cells settle within LANDMARK_POPS), then an array a step,
    # the landmarks' three arrays (cells, distances, shift) among them.
    assert steps == expected.cells.size + arrays + 3


def test_a_version_write_is_stepped_only_when_no_other_job_waits() -> None:
    write = _Running(1, iter(()), arrived=0, background=True)
    fresh = _Running(2, iter(()), arrived=1)
    answered = _Running(3, iter(()), arrived=2, cpu=5.0, answered=True)
    order = sorted([write, fresh, answered], key=_Running.priority)
    assert [job.job_id for job in order] == [2, 3, 1]


def test_every_job_s_first_step_comes_before_any_job_s_second() -> None:
    """A fresh job already stepped (a search with no answer yet) waits for one that arrived
    after it and was never stepped; among each kind, arrival order; then the answered."""
    searching = _Running(1, iter(()), arrived=0, cpu=0.004, stepped=True)
    new = _Running(2, iter(()), arrived=1)
    newer = _Running(3, iter(()), arrived=2)
    searching_too = _Running(4, iter(()), arrived=3, cpu=0.001, stepped=True)
    answered = _Running(5, iter(()), arrived=4, cpu=0.0001, stepped=True, answered=True)
    jobs = [answered, searching_too, newer, new, searching]
    assert [job.job_id for job in sorted(jobs, key=_Running.priority)] == [2, 3, 1, 4, 5]
