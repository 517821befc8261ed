"""Compile the planner's kernels into numba's cache: ``python -m app.worker.warmup``.

numba compiles on first call and keeps the machine code in
``NUMBA_CACHE_DIR``. Every planner process warms up before it takes jobs
(:func:`warm_up`); the container image runs this module at build time, so a
container on a CPU like the builder's starts warm. On a cold cache a service's
planner processes warm up one at a time: the first compiles, and the others load
what it compiled instead of compiling the same kernels beside it.
"""

from __future__ import annotations

import contextlib
import fcntl
import logging
import multiprocessing
import tempfile
import time
from collections.abc import Callable
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path

import numpy as np
from numba.core import event

from app.demo import demo_occupancy
from app.prepared import PreparedFiles, content_key
from app.protocol import (
    AbstractionJob,
    GridPatch,
    ImageJob,
    Job,
    MapVersion,
    PlanJob,
    StreamJob,
    WriteVersionJob,
)
from app.worker.jobs import JobState, steps
from app.worker.maps import LoadedMaps
from mapio import VoxelMap
from mapio.voxels import disjoint_blocks
from planner_core import CostParameters, PlanningProblem

log = logging.getLogger("qtree.warmup")

LOCK_FILE = "warm-up.lock"
"""In the prepared files' folder, which a service's planner processes share."""


def warm_up(files: PreparedFiles) -> int:
    """Run every kind of job once on the demo map, and patch it, so numba compiles what
    clients' jobs use; return how many kernels it compiled (0 on a warm cache).

    One process at a time per folder of prepared files (a lock held meanwhile).

    The jobs go through the same steps as clients' (prepared files written,
    then memory-mapped read-only: numba compiles read-only arrays apart), so
    what they compile is what the service runs. The demo map's prepared files
    are left in ``files``.
    """
    with open(files.root / LOCK_FILE, "a") as lock:
        # Released when the file closes, or the process dies; a folder that takes no locks
        # (some network filesystems) has its processes warm up side by side.
        with contextlib.suppress(OSError):
            fcntl.flock(lock, fcntl.LOCK_EX)
        return _compiles(_prepare_demo, *STAGES, files=files)


def _compiles(*runs: Callable[[PreparedFiles], None], files: PreparedFiles) -> int:
    """Run each of ``runs`` on ``files``; how many kernels numba compiled meanwhile."""
    with event.install_recorder("numba:compile") as compiles:
        for run in runs:
            run(files)
    return sum(recorded.is_start for _, recorded in compiles.buffer)


def _prepare_demo(files: PreparedFiles) -> None:
    """The demo map prepared, with its default cost table (the landmark floods' T_W
    searches, which a stream's runs too)."""
    occupancy = demo_occupancy()
    key = content_key(occupancy)
    files.write_grid(key, occupancy)
    LoadedMaps(files).prepare(key)


def _demo(files: PreparedFiles) -> tuple[LoadedMaps, MapVersion, PlanningProblem]:
    """The prepared demo map, mapped; its version 1; a problem from corner to corner."""
    maps = LoadedMaps(files)
    demo = MapVersion(content_key(demo_occupancy()), "warm-up")
    pmap = maps.map(demo.key)
    return maps, demo, PlanningProblem((0, 0), (pmap.height - 1, pmap.width - 1))


def _run_every_kind_of_job(files: PreparedFiles) -> None:
    maps, demo, problem = _demo(files)
    pmap = maps.map(demo.key)
    occupancy = pmap.grid.occupancy
    # Other parameters get a table without landmark bounds: other kernel types.
    other = replace(problem, params=CostParameters(epsilon=0.3))
    # A goal on an obstacle: no feasible path, the least-obstacle search and its goal depths.
    walled = np.unravel_index(np.argmax(occupancy), occupancy.shape)
    infeasible = replace(problem, goal=(int(walled[0]), int(walled[1])))
    beta = float(pmap.thresholds.sorted_finite[0])
    jobs: list[Job] = [
        StreamJob(demo, problem, None, time.monotonic(), None, 0),
        StreamJob(demo, other, None, time.monotonic(), None, 0),
        StreamJob(demo, infeasible, None, time.monotonic(), None, 0),
        PlanJob(demo, problem, None, None),
        PlanJob(demo, problem, beta, None),
        AbstractionJob(demo, beta, CostParameters(), max_leaves=pmap.real_cells),
        ImageJob(demo),
    ]
    for job in jobs:
        for _ in steps(job, maps, JobState()):
            pass


def _patch_and_stream(files: PreparedFiles) -> None:
    """A wall over the cheapest cells (the landmark bounds stay; the cheapest cost is looked
    for again), then a clearing (the bounds go), a stream on the result and its version
    written whole (the bounds' floods made afresh), so a client's first patch compiles
    nothing either."""
    maps, demo, problem = _demo(files)
    occupancy = maps.map(demo.key).grid.occupancy
    height, width = occupancy.shape
    row, col = np.unravel_index(np.argmin(occupancy), occupancy.shape)
    corner = (int(min(row, height - 4)), int(min(col, width - 4)))
    for version, value in ((2, 1.0), (3, 0.0)):
        files.write_patch(
            demo.key, demo.map_id, GridPatch(version, *corner, np.full((4, 4), value))
        )
    patched = MapVersion(demo.key, demo.map_id, 3)
    for job in (
        StreamJob(patched, problem, None, time.monotonic(), None, 0),
        WriteVersionJob(patched),
    ):
        for _ in steps(job, maps, JobState()):
            pass
    files.remove_patches(demo.key, demo.map_id)


def _warm_up_voxels() -> VoxelMap:
    """A 64 x 64 x 32 voxel map walled at x = 32 but for a gap at its far corner: its T_W
    search outlasts its head start, so the trees' searches run too."""
    y, z = np.meshgrid(np.arange(64), np.arange(32), indexing="ij")
    wall = ~((y >= 56) & (z >= 24))
    blocks = np.column_stack(
        [np.full(wall.sum(), 32), y[wall], z[wall], np.zeros(wall.sum(), dtype=np.int64)]
    ).astype(np.int64)
    blocks, probabilities = disjoint_blocks(blocks, np.ones(len(blocks)), (64, 64, 32))
    return VoxelMap((64, 64, 32), blocks, probabilities, 0.0, None, "movingai3d")


def _voxel_jobs(files: PreparedFiles) -> None:
    """Every kind of job a voxel map takes: preparing, streams (feasible; a goal in the
    wall), plans on T_beta and T_W."""
    table = _warm_up_voxels().to_table()
    key = content_key(table, volume=True)
    files.write_grid(key, table, volume=True)
    maps = LoadedMaps(files)
    maps.prepare(key, volume=True)
    voxels = MapVersion(key, "warm-up-voxels", volume=True)
    problem = PlanningProblem((0, 0, 0), (63, 0, 0))
    infeasible = replace(problem, goal=(32, 0, 0))
    jobs: list[Job] = [
        PlanJob(voxels, problem, None, None),
        PlanJob(voxels, problem, 1.0, None),
        StreamJob(voxels, problem, None, time.monotonic(), None, 0),
        StreamJob(voxels, infeasible, None, time.monotonic(), None, 0),
    ]
    for job in jobs:
        for _ in steps(job, maps, JobState()):
            pass


STAGES = (_run_every_kind_of_job, _patch_and_stream, _voxel_jobs)
"""What the warm-up runs once the demo map is prepared: mostly kernels of their own (a cold
cache compiles the first two in 15 and 13 s here; 31 kernels compile in both), so
:func:`main` runs them side by side: 45 s for the whole warm-up on 2 cores, against 55 s one
after the other."""


def _stage(index: int, root: str) -> int:
    """One of :data:`STAGES` in a process of its own; how many kernels it compiled."""
    return _compiles(STAGES[index], files=PreparedFiles(Path(root)))


def main() -> None:
    """Compile every kernel the planner processes' warm-up does, in a scratch folder: the
    preparation's first, then the stages after it side by side, a process each."""
    logging.basicConfig(level=logging.INFO, format="%(message)s")
    began = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="qtree-warmup-") as scratch:
        compiled = _compiles(_prepare_demo, files=PreparedFiles(Path(scratch)))
        spawn = multiprocessing.get_context("spawn")
        with ProcessPoolExecutor(len(STAGES), mp_context=spawn) as pool:
            compiled += sum(pool.map(_stage, range(len(STAGES)), [scratch] * len(STAGES)))
    log.info("%d planner kernels compiled in %.1f s", compiled, time.monotonic() - began)


if __name__ == "__main__":
    main()
