"""Prepared files: what a map holds on disk while other processes write beside it."""

from __future__ import annotations

import threading
from pathlib import Path

import numpy as np

from app.prepared import PreparedFiles, write_arrays

ARRAYS = {f"a{i}": np.arange(1000, dtype=np.float64) for i in range(8)}
BYTES = sum(array.nbytes for array in ARRAYS.values())


def test_a_duplicate_write_in_progress_is_not_counted_and_never_breaks_the_count(
    tmp_path: Path,
) -> None:
    # Every planner process warms up on the demo map and writes its folders; the
    # later writers drop their temporary copies while another process counts.
    files = PreparedFiles(tmp_path)
    folder = files.map_folder("key")
    write_arrays(folder, ARRAYS)
    on_disk = files.nbytes("key")
    assert on_disk > BYTES  # the arrays and their .npy headers
    stop = threading.Event()

    def write_duplicates() -> None:
        while not stop.is_set():
            write_arrays(folder, ARRAYS)

    writer = threading.Thread(target=write_duplicates)
    writer.start()
    try:
        counts = {files.nbytes("key") for _ in range(3000)}
    finally:
        stop.set()
        writer.join()
    assert counts == {on_disk}


def test_a_removed_map_holds_no_bytes(tmp_path: Path) -> None:
    files = PreparedFiles(tmp_path)
    write_arrays(files.map_folder("key"), ARRAYS)
    files.remove("key")
    assert files.nbytes("key") == 0
