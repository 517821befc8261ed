"""Reading voxel maps: time and memory of :func:`mapio.read_voxel_map`, per file.

Run from the repository root::

    python bench/voxel_read.py [FILE ...] [--runs 5]

By default it reads ``../shared/maps/movingai3d/A1.3dmap`` (896 x 390 x 255 voxels,
123 k blocked; see ``../shared/maps/SOURCES.md``); any ``.3dmap``, ``.ot`` or ``.bt``
can be given. Each file is read with the default limits (``DEFAULT_MAX_VOXELS``,
``DEFAULT_MAX_BLOCKS``) and printed:

- time: the best and the median wall-clock time of ``--runs`` reads (the file's
  bytes already in memory);
- peak memory: the most bytes Python's allocator held during one read
  (``tracemalloc``, numpy's arrays included), and the growth of the process's
  peak resident set over the first read (``resource.getrusage``, kilobytes as
  Linux reports them; 0 when an earlier peak was higher);
- blocks: how many the reader gives, and how many :meth:`VoxelMap.merged` leaves;
- bytes per blocked voxel and per box voxel: of the map as read (its arrays'
  ``nbytes``) and of the read's peak, so that the box's size can be seen not to
  matter.
"""

from __future__ import annotations

import argparse
import platform
import resource
import statistics
import sys
import time
import tracemalloc
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from mapio import DEFAULT_MAX_BLOCKS, DEFAULT_MAX_VOXELS, read_voxel_map  # noqa: E402

A1 = ROOT.parent / "shared" / "maps" / "movingai3d" / "A1.3dmap"


def read(data: bytes):
    return read_voxel_map(data, max_voxels=DEFAULT_MAX_VOXELS, max_blocks=DEFAULT_MAX_BLOCKS)


def report(path: Path, runs: int) -> None:
    data = path.read_bytes()
    rss_before = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    voxel_map = read(data)
    rss_growth = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss - rss_before
    seconds = []
    for _ in range(runs):
        began = time.perf_counter()
        read(data)
        seconds.append(time.perf_counter() - began)
    tracemalloc.start()
    try:
        read(data)
        _, peak = tracemalloc.get_traced_memory()
    finally:
        tracemalloc.stop()

    counts = voxel_map.count_voxels()
    held = voxel_map.blocks.nbytes + voxel_map.probabilities.nbytes
    X, Y, Z = voxel_map.shape
    print(f"{path.name} ({voxel_map.source_format}, {len(data):,} bytes)")
    print(f"  box           {X} x {Y} x {Z} = {counts.total:,} voxels")
    print(f"  blocks        {len(voxel_map.blocks):,} ({len(voxel_map.merged().blocks):,} merged)")
    print(f"  voxels        {counts.blocked:,} blocked (p > 0.5), {counts.in_blocks:,} in blocks")
    print(
        f"  time          best {min(seconds):.4f} s, median {statistics.median(seconds):.4f} s"
        f" of {runs}"
    )
    print(
        f"  peak memory   {peak / 1e6:.1f} MB (tracemalloc), "
        f"+{rss_growth:,} kB peak RSS over the first read"
    )
    print(f"  map held      {held / 1e6:.2f} MB ({held / len(voxel_map.blocks):.0f} bytes a block)")
    if counts.blocked:
        print(
            f"  per blocked voxel   {held / counts.blocked:.1f} bytes held, "
            f"{peak / counts.blocked:.1f} bytes peak"
        )
    print(
        f"  per box voxel       {held / counts.total:.4f} bytes held, "
        f"{peak / counts.total:.4f} bytes peak"
    )


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("files", nargs="*", type=Path, default=[A1])
    parser.add_argument("--runs", type=int, default=5)
    args = parser.parse_args()
    print(f"python {platform.python_version()}, {platform.machine()}, {platform.processor() or ''}")
    for path in args.files:
        report(path, args.runs)


if __name__ == "__main__":
    main()
