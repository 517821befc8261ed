"""Planner processes: where every plan, stream, preparation and abstraction is computed.

A worker is a process of its own (started by :class:`app.pool.PlannerPool`),
so planning never holds the web process's GIL. It reads jobs from its pipe,
keeps several running at once, and advances them a slice of planner work
at a time. Jobs that have not answered yet run first, in arrival order, for
up to :data:`FRESH_CPU_S` of CPU: a burst of streams gets its first
refinements one after the other (the k-th after k first refinements' work),
not all together at the end, as sharing the CPU among them would. Then it
always steps the job that has used the least CPU so far (least attained
service), so a stream's later, larger refinements never hold up another's
first one, and short jobs finish first. Between steps it reads the pipe, so a
cancellation or a new job waits at most one step.

Prepared maps and cost tables come from :class:`app.prepared.PreparedFiles`
as read-only memory maps, so workers share them through the page cache.
Answers are made here, JSON already (the web process only forwards them).
"""

from __future__ import annotations

import contextlib
import ctypes
import gc
import itertools
import json
import logging
import os
import signal
import sys
import time
from collections import OrderedDict
from collections.abc import Iterator
from dataclasses import dataclass, field, replace
from multiprocessing.connection import Connection
from pathlib import Path
from typing import Any

import numpy as np

from app.demo import demo_occupancy
from app.logs import configure_logging
from app.memory import freeze_startup_objects, keep_memory_returnable, release_memory
from app.prepared import PreparedFiles, content_key, read_arrays, write_arrays, write_file
from app.schemas import PathShape, Plan, StreamRefinement, clean_cost
from mapio import InvalidValueError, WorldFrame
from mapio.render import occupancy_png
from planner_core import (
    AnytimePlanner,
    BlockCosts,
    CostParameters,
    InvalidInputError,
    PlanningMap,
    PlanningProblem,
    Termination,
    plan_steps,
    prepare_map,
)
from planner_core.scratch import release_scratch

log = logging.getLogger("qtree.worker")

WORKER_NICENESS = 5
"""How much nicer than the web process a worker runs: under load the kernel lets the
web process (which answers /healthz and forwards events) run first."""

PR_SET_PDEATHSIG = 1
"""prctl(2)'s option: the signal a process gets when its parent dies."""

LOADED_MAPS = 8
"""Prepared maps a worker keeps mapped; the least recently used are unmapped past it."""

LOADED_COST_TABLES = 16
"""Cost tables a worker keeps mapped, across its maps."""

FRESH_CPU_S = 0.02
"""CPU a job may use before its first answer and still run ahead of the answered ones: a
stream's first refinement takes 1-3 ms on the maps of ``bench/service_load.py``; a job
past it (a long plan) is stepped by its attained CPU like the others."""

MAX_TREE_CHANGES = 32768
"""Leaves (new and removed) a refinement's `tree_changes` carries at most: about 0.7 MB of
JSON, under an event's 1 MB. Past it the change is left out (`omitted`)."""


# ------------------------------------------------------------------------- the jobs


@dataclass(frozen=True)
class PrepareJob:
    """Prepare a map from its grid file: tables, thresholds, and the default cost table."""

    key: str


@dataclass(frozen=True)
class PlanJob:
    """One plan on T_beta (T_W for ``beta=None``); the answer is a Plan's JSON, its path
    in ``shape``."""

    key: str
    problem: PlanningProblem
    beta: float | None
    frame: WorldFrame | None
    shape: PathShape = field(default_factory=PathShape)


@dataclass(frozen=True)
class StreamJob:
    """The anytime stream: a StreamRefinement's JSON per refinement, then how it ended.

    ``began`` is the stream's ``time.monotonic()`` start in the web process
    (the clock is the system's, shared by processes), ``deadline`` an instant
    on the same clock, ``resume_after`` the refinements not to send again;
    with ``tree_changes`` each refinement says how its tree's leaves changed;
    ``shape`` is how its paths are sent.
    """

    key: str
    problem: PlanningProblem
    frame: WorldFrame | None
    began: float
    deadline: float | None
    resume_after: int
    tree_changes: bool = False
    shape: PathShape = field(default_factory=PathShape)


@dataclass(frozen=True)
class ImageJob:
    """The map's grid as a grey PNG, written once next to its prepared files."""

    key: str


@dataclass(frozen=True)
class AbstractionJob:
    """The leaves of T_beta with their costs, as JSON (objects or columns)."""

    key: str
    beta: float | None
    params: CostParameters
    max_leaves: int
    region: tuple[int, int, int, int] | None = None
    columns: bool = False


Job = PrepareJob | PlanJob | StreamJob | AbstractionJob | ImageJob

# What a worker sends back: ("ready",) once warm, ("item", job_id, kind, *payload),
# with kind one of:
REFINEMENT = "refinement"  # seq, JSON bytes: a stream's refinement
END = "end"  # reason, last seq: a stream ended
RESULT = "result"  # payload: a one-step job's answer
INVALID = "invalid"  # field, reason: an input planner_core or mapio refused
TOO_LARGE = "too_large"  # leaves, limit: an abstraction over the leaf limit
FAILED = "failed"  # a message: a bug, logged by the worker
TIME_LIMIT = "time_limit"  # seconds: a plan job used its planner time


class TooManyLeavesError(Exception):
    """An abstraction with more leaves than the service sends."""

    def __init__(self, leaves: int, limit: int) -> None:
        super().__init__(f"{leaves} leaves, over {limit}")
        self.leaves = leaves
        self.limit = limit


# ------------------------------------------------------------- maps in a worker


def cost_table(pmap: PlanningMap, params: CostParameters) -> BlockCosts:
    """The service's cost table for ``params``: with landmark bounds for the defaults only.

    The default table, made at upload, serves most searches, so its landmark
    floods pay back; they cost about four T_W searches, more than a stream
    with other parameters usually needs.
    """
    return pmap.block_costs(params, landmarks=params == CostParameters())


class LoadedMaps:
    """The prepared maps and cost tables a worker has mapped, least recently used out."""

    def __init__(self, files: PreparedFiles) -> None:
        self.files = files
        self._maps: OrderedDict[str, PlanningMap] = OrderedDict()
        self._costs: OrderedDict[tuple[str, CostParameters], BlockCosts] = OrderedDict()

    def prepare(self, key: str) -> int:
        """Prepare a map from its grid file (unless prepared already); return its bytes."""
        if not self.files.is_prepared(key):
            pmap = prepare_map(np.load(self.files.grid_path(key), mmap_mode="r"))
            write_arrays(self.files.map_folder(key), pmap.to_arrays())
            del pmap
        self.costs(key, CostParameters())
        return self.files.nbytes(key)

    def map(self, key: str) -> PlanningMap:
        pmap = self._maps.get(key)
        if pmap is None:
            if not self.files.is_prepared(key):
                self.prepare(key)
            # Cost tables live on disk and in self._costs, not in the map too.
            arrays = read_arrays(self.files.map_folder(key))
            pmap = PlanningMap.from_arrays(arrays, cost_cache_size=0)
            self._maps[key] = pmap
            while len(self._maps) > LOADED_MAPS:
                self._maps.popitem(last=False)
        self._maps.move_to_end(key)
        return pmap

    def costs(self, key: str, params: CostParameters) -> BlockCosts:
        """The cost table of ``params``: mapped from disk, or computed once and written."""
        table = self._costs.get((key, params))
        if table is None:
            folder = self.files.costs_folder(key, params)
            if not folder.is_dir():
                write_arrays(folder, cost_table(self.map(key), params).to_arrays())
            table = BlockCosts.from_arrays(read_arrays(folder))
            self._costs[(key, params)] = table
            while len(self._costs) > LOADED_COST_TABLES:
                self._costs.popitem(last=False)
        self._costs.move_to_end((key, params))
        return table

    def forget(self, key: str) -> None:
        """Unmap a map and its cost tables (it was deleted or evicted)."""
        self._maps.pop(key, None)
        for cached in [k for k in self._costs if k[0] == key]:
            del self._costs[cached]
        gc.collect()  # a finished job's frames may hold the maps in a cycle
        release_memory()


# ---------------------------------------------------------------- job steps


def _ms(seconds: float) -> float:
    return round(seconds * 1000.0, 3)


@dataclass
class _Control:
    """What the worker loop tells a running job between its steps."""

    cancelled: bool = False
    """The client left: stop."""
    over_time: bool = False
    """The job used its planner time (``max_job_seconds``): stop, saying so."""

    def stopped(self) -> bool:
        return self.cancelled or self.over_time


class PlanOverTimeError(Exception):
    """A plan job used its planner time before it found its path."""


def _stream_steps(job: StreamJob, maps: LoadedMaps, control: _Control) -> Iterator[tuple | None]:
    """A stream, a slice of planner work per step: None, or a refinement to send, then the end."""
    pmap = maps.map(job.key)
    costs = maps.costs(job.key, job.problem.params)
    planner = AnytimePlanner(pmap, job.problem, costs=costs)
    termination = Termination(deadline=job.deadline, cancelled=control.stopped)
    seq = 0
    sent_leaves = np.empty(0, dtype=np.int64)  # the leaves of the last tree sent
    for ref in planner.steps(termination):
        if ref is None:
            yield None  # a slice of work: other jobs may run now
            continue
        seq += 1
        if seq <= job.resume_after:
            continue
        changes = None
        if job.tree_changes and ref.tree.kind != "T_W":
            changes = _tree_changes(pmap, costs, sent_leaves, ref.leaves)
            sent_leaves = np.empty(0, dtype=np.int64) if changes["omitted"] else ref.leaves
        event = StreamRefinement(
            **Plan.fields_from(ref, job.frame),
            tree_changes=changes,
            seq=seq,
            elapsed_ms=_ms(time.monotonic() - job.began),
        )
        event = job.shape.apply(event)
        yield (REFINEMENT, seq, event.model_dump_json().encode())
    reason = "time_limit" if control.over_time else str(planner.stop_reason)
    yield (END, reason, seq)


def _tree_changes(
    pmap: PlanningMap, costs: BlockCosts, before: np.ndarray, after: np.ndarray
) -> dict[str, Any]:
    """The leaves new in ``after`` and gone from ``before`` (leaf ids), as block columns; left
    out past :data:`MAX_TREE_CHANGES` leaves."""
    new = np.setdiff1d(after, before, assume_unique=True)
    removed = np.setdiff1d(before, after, assume_unique=True)
    if new.size + removed.size > MAX_TREE_CHANGES:
        empty = {"row": [], "col": [], "size": []}
        return {
            "complete": False,
            "omitted": True,
            "new": {**empty, "obstacle": []},
            "removed": empty,
        }
    new_rows, new_cols, new_sizes = pmap.blocks(new)
    gone_rows, gone_cols, gone_sizes = pmap.blocks(removed)
    return {
        "complete": before.size == 0,
        "omitted": False,
        "new": {
            "row": new_rows.tolist(),
            "col": new_cols.tolist(),
            "size": new_sizes.tolist(),
            "obstacle": costs.obstacle(new).tolist(),
        },
        "removed": {
            "row": gone_rows.tolist(),
            "col": gone_cols.tolist(),
            "size": gone_sizes.tolist(),
        },
    }


def _plan_step(job: PlanJob, maps: LoadedMaps, control: _Control) -> Iterator[tuple | None]:
    costs = maps.costs(job.key, job.problem.params)
    for refinement in plan_steps(maps.map(job.key), job.problem, beta=job.beta, costs=costs):
        if refinement is None:
            if control.over_time:
                raise PlanOverTimeError
            yield None
            continue
        answer = job.shape.apply(Plan.from_refinement(refinement, job.frame))
        yield (RESULT, answer.model_dump_json().encode())


def _abstraction_step(job: AbstractionJob, maps: LoadedMaps) -> Iterator[tuple]:
    pmap = maps.map(job.key)
    leaves = pmap.leaves(job.beta)
    rows, cols, sizes = pmap.blocks(leaves)
    if job.region is not None:
        top, left, bottom, right = job.region
        inside = (rows <= bottom) & (rows + sizes > top) & (cols <= right) & (cols + sizes > left)
        leaves, rows, cols, sizes = leaves[inside], rows[inside], cols[inside], sizes[inside]
    if leaves.size > job.max_leaves:
        raise TooManyLeavesError(int(leaves.size), job.max_leaves)
    costs = maps.costs(job.key, job.params)
    values = [clean_cost(c) for c in costs.cost(leaves).tolist()]
    obstacles = costs.obstacle(leaves).tolist()
    document: dict[str, Any] = {
        "beta": job.beta,
        "vertices": int(pmap.leaves(job.beta).size) if job.region is not None else int(leaves.size),
        "compression": 0.0,
    }
    document["compression"] = document["vertices"] / pmap.real_cells
    if job.columns:
        document["columns"] = {
            "row": rows.tolist(),
            "col": cols.tolist(),
            "size": sizes.tolist(),
            "cost": values,
            "obstacle": obstacles,
        }
    else:
        document["leaves"] = [
            {"row": r, "col": c, "size": s, "cost": v, "obstacle": o}
            for r, c, s, v, o in zip(
                rows.tolist(), cols.tolist(), sizes.tolist(), values, obstacles, strict=True
            )
        ]
    yield (RESULT, json.dumps(document, allow_nan=False, separators=(",", ":")).encode())


def _steps(job: Job, maps: LoadedMaps, control: _Control) -> Iterator[tuple | None]:
    if isinstance(job, StreamJob):
        return _stream_steps(job, maps, control)
    if isinstance(job, PlanJob):
        return _plan_step(job, maps, control)
    if isinstance(job, AbstractionJob):
        return _abstraction_step(job, maps)
    if isinstance(job, ImageJob):
        return _image_step(job, maps)
    return _prepare_step(job, maps)


def _prepare_step(job: PrepareJob, maps: LoadedMaps) -> Iterator[tuple]:
    yield (RESULT, maps.prepare(job.key))


def _image_step(job: ImageJob, maps: LoadedMaps) -> Iterator[tuple]:
    path = maps.files.image_path(job.key)
    if not path.exists():
        occupancy = np.load(maps.files.grid_path(job.key), mmap_mode="r")
        write_file(path, occupancy_png(occupancy))
    yield (RESULT, str(path))


# ------------------------------------------------------------- the worker loop


def warm_up(files: PreparedFiles) -> None:
    """Run every kind of job once on the demo map, so numba compiles what clients' jobs use.

    The jobs go through the same steps as clients' (prepared files written,
    then memory-mapped read-only: numba compiles read-only arrays apart), so
    what they compile is what the service runs. The demo map's prepared files
    are left in ``files``.
    """
    occupancy = demo_occupancy()
    key = content_key(occupancy)
    files.write_grid(key, occupancy)
    maps = LoadedMaps(files)
    maps.prepare(key)
    pmap = maps.map(key)
    problem = PlanningProblem((0, 0), (pmap.height - 1, pmap.width - 1))
    # Other parameters get a table without landmark bounds: other kernel types.
    other = replace(problem, params=CostParameters(epsilon=0.3))
    beta = float(pmap.thresholds.sorted_finite[0])
    jobs: list[Job] = [
        StreamJob(key, problem, None, time.monotonic(), None, 0),
        StreamJob(key, other, None, time.monotonic(), None, 0),
        PlanJob(key, problem, None, None),
        PlanJob(key, problem, beta, None),
        AbstractionJob(key, beta, CostParameters(), max_leaves=pmap.real_cells),
        ImageJob(key),
    ]
    for job in jobs:
        for _ in _steps(job, maps, _Control()):
            pass


@dataclass
class _Running:
    job_id: int
    steps: Iterator[tuple | None]
    control: _Control
    arrived: int
    cpu: float = 0.0
    answered: bool = False

    def priority(self) -> tuple[int, float]:
        """The loop steps the job with the smallest: fresh jobs by arrival, then by CPU."""
        if not self.answered and self.cpu < FRESH_CPU_S:
            return (0, self.arrived)
        return (1, self.cpu)


def _die_with_the_parent() -> None:
    """Ask Linux to kill this process when the web process dies, however it dies (kill -9)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() == 1:  # the parent died before the request took effect
        os._exit(0)


def serve(conn: Connection, prepared_root: str, log_level: str, max_job_seconds: float) -> None:
    """A worker's life: warm up, then run jobs until told to stop or the pipe closes.

    The entry point of a worker process (``multiprocessing`` with ``spawn``).
    Its logs are JSON lines on the inherited stderr, like the web process's,
    and a failure of the worker itself is logged, not printed.
    """
    configure_logging(log_level)
    try:
        _serve(conn, prepared_root, max_job_seconds)
    except Exception:
        log.critical("planner worker failed", exc_info=True)
        sys.exit(1)


def _serve(conn: Connection, prepared_root: str, max_job_seconds: float) -> None:
    _die_with_the_parent()
    keep_memory_returnable()
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICENESS)
    files = PreparedFiles(Path(prepared_root))
    warm_up(files)
    freeze_startup_objects()
    maps = LoadedMaps(files)
    conn.send(("ready",))
    running: dict[int, _Running] = {}
    arrivals = itertools.count()
    while True:
        # Block for a message when idle; otherwise only drain what is there.
        while not running or conn.poll():
            try:
                message = conn.recv()
            except (EOFError, OSError):
                return
            kind = message[0]
            if kind == "start":
                _, job_id, job = message
                control = _Control()
                running[job_id] = _Running(
                    job_id, _steps(job, maps, control), control, next(arrivals)
                )
            elif kind == "cancel":
                job = running.pop(message[1], None)
                if job is not None:
                    job.control.cancelled = True
                    job.steps.close()
                    release_memory()
            elif kind == "forget":
                maps.forget(message[1])
            elif kind == "stop":
                return
        job = min(running.values(), key=_Running.priority)
        began = time.thread_time()
        finished = False
        try:
            item = next(job.steps)
        except StopIteration:
            finished = True
            item = None
        except (InvalidInputError, InvalidValueError) as exc:
            finished = True
            item = (INVALID, exc.field, exc.reason)
        except TooManyLeavesError as exc:
            finished = True
            item = (TOO_LARGE, exc.leaves, exc.limit)
        except PlanOverTimeError:
            finished = True
            item = (TIME_LIMIT, max_job_seconds)
        except Exception as exc:
            log.exception("job failed", extra={"fields": {"job": job.job_id}})
            finished = True
            item = (FAILED, f"{type(exc).__name__}: {exc}"[:300])
        job.cpu += time.thread_time() - began
        job.control.over_time = job.cpu > max_job_seconds
        if item is not None:
            conn.send(("item", job.job_id, *item))
            job.answered = True
            finished = finished or item[0] in (RESULT, END)
        if finished:
            # A stream's steps end suspended at their last yield, holding the map:
            # close them, so a forgotten map is unmapped.
            job.steps.close()
            del running[job.job_id]
            del job
            if not running:
                release_scratch()  # idle: the searches' scratch goes back too
            release_memory()
