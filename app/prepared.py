"""Prepared maps on disk: written once per map, memory-mapped by every planner process.

A prepared map (:meth:`planner_core.PlanningMap.to_arrays`: the grid, its
information tables, thresholds and uniform blocks) and its cost tables
(:meth:`planner_core.BlockCosts.to_arrays`) are folders of ``.npy`` files
under one directory, named by the map's content key (:func:`content_key`).
Planner processes open them copy-on-write (``mmap_mode="c"``): the page cache
holds one copy however many processes plan on the map, a process that patches
its map in place (:mod:`app.worker.maps`) gets private copies of the pages it
writes and never writes the files, and a process that dies or forgets a map
leaves nothing to free but its mappings.

Every folder is written atomically (:mod:`app.files`), so a reader never
sees half a map, and two processes preparing the same map at once both
succeed (the second finds the first's folder and drops its own). Keys are
content hashes, so a folder never changes once written.
"""

from __future__ import annotations

import contextlib
import hashlib
import os
import shutil
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np

from app.files import Writer, is_temporary, write_file, writing_folder
from app.protocol import GridPatch
from planner_core import CostParameters

__all__ = [
    "GRID_FILE",
    "PreparedFiles",
    "content_key",
    "read_arrays",
    "write_arrays",
]

GRID_FILE = "grid.npy"
"""The occupancy grid as uploaded, which a planner process prepares from."""

VOXELS_FILE = "voxels.npy"
"""A voxel map's blocks as uploaded (:meth:`mapio.VoxelMap.to_table`), in place of the grid,
which a planner process prepares from."""

_VOLUME_DIR = "volume-1"
"""A voxel map's prepared tables (:meth:`planner_core.sparse.SparseMap.to_arrays`); its cost
tables (:meth:`planner_core.sparse.SparseCosts.to_arrays`) sit beside them, named as a
grid's are."""

IMAGE_FILE = "image.png"
"""The grid as a grey picture (:func:`mapio.render.occupancy_png`), made on first request."""

_MAP_DIR = "map-2"
"""The prepared map's folder, named by the arrays' format: ``map-2`` added the kept sums
and ``beta_n`` that patches need, so a data directory of an older release prepares its
maps again instead of failing to read them."""
_COSTS_PREFIX = "costs-2-"
"""Cost tables' folders, named by their format too: ``costs-2-`` added the pure flags that
patches need."""
_PATCHES_DIR = "patches"
_VERSION_PREFIX = "version-"
"""A later version written whole (:meth:`PreparedFiles.write_version`): ``version-<n>/``, laid
out as the map's folder (its ``map-2/`` written last, so a version whose ``map-2/`` is there
is whole)."""
KEPT_VERSIONS = 2
"""Written versions kept per map: the newest, and the one before for a process that is
mapping it while the newest is written."""


def content_key(occupancy: np.ndarray, volume: bool = False) -> str:
    """A name for a grid's content: the same grid, the same key, on every replica.

    SHA-256 over the shape and the float64 values; 32 hex digits. A voxel map's table
    (``volume``) is hashed after a tag, so it never shares a key with a grid of the same
    numbers.
    """
    digest = hashlib.sha256(b"voxels" if volume else b"")
    digest.update(np.asarray(occupancy.shape, dtype=np.int64).tobytes())
    digest.update(np.ascontiguousarray(occupancy, dtype=np.float64))  # its buffer, no copy
    return digest.hexdigest()[:32]


def write_arrays(folder: Path, arrays: Mapping[str, np.ndarray]) -> int:
    """Write named arrays as ``.npy`` files into ``folder``, atomically; return their bytes.

    If ``folder`` exists already (another process wrote the same content
    first), it is kept (:func:`app.files.write_folder`).
    """
    for _ in _writing_arrays(folder, arrays):
        pass
    return sum(np.asarray(array).nbytes for array in arrays.values())


def _writing_arrays(folder: Path, arrays: Mapping[str, np.ndarray]) -> Iterator[None]:
    """:func:`write_arrays` an array at a time (:func:`app.files.writing_folder`)."""

    def npy(array: np.ndarray) -> Writer:
        return lambda file: np.save(file, np.asarray(array), allow_pickle=False)

    contents = {f"{name}.npy": npy(array) for name, array in arrays.items()}
    yield from writing_folder(folder, contents, exist_ok=True)


def read_arrays(folder: Path) -> dict[str, np.ndarray]:
    """The arrays of a folder written by :func:`write_arrays`, as copy-on-write memory maps
    (read-only until a patch in place makes them writable: the file is never written)."""
    return {
        path.stem: np.load(path, mmap_mode="c", allow_pickle=False)
        for path in sorted(folder.glob("*.npy"))
    }


def _costs_name(params: CostParameters) -> str:
    # repr of a float is exact and round-trips: one folder per parameter set.
    return f"{_COSTS_PREFIX}{params.epsilon!r}-{params.lambda1!r}-{params.lambda2!r}"


class PreparedFiles:
    """Where the prepared maps of one service live: ``root/<key>/...``.

    Layout of a map's folder: ``grid.npy`` (the grid to prepare from), ``map-2/``
    (the prepared map's arrays), ``costs-2-<epsilon>-<lambda1>-<lambda2>/`` (one
    cost table each), ``image.png``, and for a map that was patched,
    ``patches/<map id>/<version>.npz`` (each version's :class:`~app.protocol.GridPatch`)
    and ``patches/<map id>/image-<version>.png``; once its patches have gone quiet,
    ``patches/<map id>/version-<n>/`` too (:meth:`write_version`). A worker makes
    version n of a map from the newest version written at or before it (version 1, the
    prepared map, where none is) and the patches after it.
    """

    def __init__(self, root: Path) -> None:
        self.root = root
        root.mkdir(parents=True, exist_ok=True)

    def folder(self, key: str) -> Path:
        return self.root / key

    def grid_path(self, key: str) -> Path:
        return self.folder(key) / GRID_FILE

    def voxels_path(self, key: str) -> Path:
        return self.folder(key) / VOXELS_FILE

    def volume_folder(self, key: str) -> Path:
        """A voxel map's prepared tables (voxel maps have version 1 only)."""
        return self.folder(key) / _VOLUME_DIR

    def map_folder(self, key: str, map_id: str = "", version: int = 1) -> Path:
        """The prepared map's arrays at a version (1, or one :meth:`written_version` lists)."""
        return self._version_folder(key, map_id, version) / _MAP_DIR

    def costs_folder(
        self, key: str, params: CostParameters, map_id: str = "", version: int = 1
    ) -> Path:
        """A cost table's arrays at a version (1, or one :meth:`written_version` lists)."""
        return self._version_folder(key, map_id, version) / _costs_name(params)

    def _version_folder(self, key: str, map_id: str, version: int) -> Path:
        if version == 1:
            return self.folder(key)
        return self._patches_folder(key, map_id) / f"{_VERSION_PREFIX}{version}"

    def write_version(
        self,
        key: str,
        map_id: str,
        version: int,
        map_arrays: Mapping[str, np.ndarray],
        costs: Mapping[CostParameters, Mapping[str, np.ndarray]],
    ) -> Iterator[None]:
        """Write a later version of a map whole, an array at a time (a step after each): its
        cost tables and prepared arrays, each folder atomically, the map's last; then drop
        the map's written versions past the newest :data:`KEPT_VERSIONS`. Closed before its
        end, or failing, it removes what it wrote of the version (a version without its
        map's folder is not written: no process maps it)."""
        try:
            for params, arrays in costs.items():
                yield from _writing_arrays(self.costs_folder(key, params, map_id, version), arrays)
            yield from _writing_arrays(self.map_folder(key, map_id, version), map_arrays)
        except BaseException:  # closed, or a full disk: nothing of the version stays
            shutil.rmtree(self._version_folder(key, map_id, version), ignore_errors=True)
            raise
        for older in self._written_versions(key, map_id)[:-KEPT_VERSIONS]:
            shutil.rmtree(self._version_folder(key, map_id, older), ignore_errors=True)

    def written_version(self, key: str, map_id: str, through: int) -> int:
        """The newest version of a map written whole at or before ``through`` (1: none)."""
        versions = [v for v in self._written_versions(key, map_id) if v <= through]
        return versions[-1] if versions else 1

    def _written_versions(self, key: str, map_id: str) -> list[int]:
        folder = self._patches_folder(key, map_id)
        if not folder.is_dir():
            return []
        return sorted(
            int(path.name.removeprefix(_VERSION_PREFIX))
            for path in folder.glob(f"{_VERSION_PREFIX}*")
            if (path / _MAP_DIR).is_dir()
        )

    def is_prepared(self, key: str) -> bool:
        """Whether a map's (or a voxel map's) prepared arrays are here."""
        return self.map_folder(key).is_dir() or self.volume_folder(key).is_dir()

    def image_path(self, key: str, map_id: str, version: int, z: int | None = None) -> Path:
        """A version's picture; a voxel map's slice at ``z`` (voxel maps have version 1)."""
        if z is not None:
            return self.folder(key) / f"image-z{z}.png"
        if version == 1:
            return self.folder(key) / IMAGE_FILE
        return self._patches_folder(key, map_id) / f"image-{version}.png"

    def _patches_folder(self, key: str, map_id: str) -> Path:
        return self.folder(key) / _PATCHES_DIR / map_id

    def write_patch(self, key: str, map_id: str, patch: GridPatch) -> None:
        """Keep a map's patch where its workers read it (atomic; rewriting one is harmless)."""
        write_file(self._patches_folder(key, map_id) / f"{patch.version}.npz", patch.to_bytes())

    def has_patch(self, key: str, map_id: str, version: int) -> bool:
        return (self._patches_folder(key, map_id) / f"{version}.npz").is_file()

    def patches(self, key: str, map_id: str, after: int, through: int) -> list[GridPatch]:
        """The patches making versions ``after + 1`` to ``through`` of a map, in order.

        Raises
        ------
        FileNotFoundError
            If one of them is missing (the web process writes each before it is asked for).
        """
        folder = self._patches_folder(key, map_id)
        return [
            GridPatch.from_bytes((folder / f"{version}.npz").read_bytes())
            for version in range(after + 1, through + 1)
        ]

    def remove_patches(self, key: str, map_id: str) -> None:
        """Drop a map's patches (it was deleted)."""
        shutil.rmtree(self._patches_folder(key, map_id), ignore_errors=True)

    def write_grid(self, key: str, occupancy: np.ndarray, volume: bool = False) -> None:
        """Put a grid (a voxel map's table, ``volume``) where a planner process prepares it
        from (atomic, once per key)."""
        path = self.voxels_path(key) if volume else self.grid_path(key)
        if not path.exists():
            grid = np.ascontiguousarray(occupancy, dtype=np.float64)
            write_file(path, lambda file: np.save(file, grid, allow_pickle=False))

    def nbytes(self, key: str) -> int:
        """Bytes of a map's files on disk (0 when it has none)."""
        total = 0
        for directory, folders, names in os.walk(self.folder(key)):
            # Temporary entries are another process's write in progress (a duplicate
            # write_arrays drops its own): not this map's, and they vanish mid-count.
            folders[:] = [name for name in folders if not is_temporary(name)]
            for name in names:
                if not is_temporary(name):
                    with contextlib.suppress(FileNotFoundError):  # removed meanwhile
                        total += os.stat(os.path.join(directory, name)).st_size
        return total

    def remove(self, key: str) -> None:
        """Drop a map's files; processes that have them mapped keep their mappings."""
        shutil.rmtree(self.folder(key), ignore_errors=True)

    def prepared_keys(self) -> list[str]:
        """The keys of the maps prepared here, oldest preparation first."""
        folders = [p for p in self.root.iterdir() if not is_temporary(p.name) and p.is_dir()]
        prepared = [p for p in folders if self.is_prepared(p.name)]

        def prepared_at(folder: Path) -> float:
            marks = (folder / _MAP_DIR, folder / _VOLUME_DIR)
            return next(mark for mark in marks if mark.exists()).stat().st_mtime

        return [p.name for p in sorted(prepared, key=prepared_at)]
