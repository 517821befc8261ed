"""A planner process's life: warm up, then run the jobs its pipe brings, a slice at a time.

A worker is a process of its own (started by :class:`app.web.pool.PlannerPool`),
so planning never holds the web process's GIL. It reads messages
(:mod:`app.protocol`) from its pipe, keeps several jobs running at once, and
advances them a slice of planner work at a time (:mod:`app.worker.jobs`).
Jobs that have not answered yet run first, in arrival order, for up to
:data:`FRESH_CPU_S` of CPU: a burst of streams gets its first refinements
one after the other (the k-th after k first refinements' work), not all
together at the end, as sharing the CPU among them would. A job's first
step goes before any other's second: many answer in it (a follow-mode
stream whose optimum holds, or whose last path comes first on the new
version), and a job whose first answer is a whole search (a problem with no
feasible path) does not hold them up. Then it always
steps the job that has used the least CPU so far (least attained service),
so a stream's later, larger refinements never hold up another's first one,
and short jobs finish first. A map's version written whole waits until no
other job runs, and goes a file at a time; so does what a patch leaves to
first use (its expansion thresholds), made once the process is idle.
Between steps it reads the pipe, so a cancellation or a new job waits at
most one step.
"""

from __future__ import annotations

import contextlib
import ctypes
import itertools
import logging
import os
import signal
import sys
import time
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from pathlib import Path

from app.logs import configure_logging
from app.memory import freeze_startup_objects, keep_memory_returnable, release_memory
from app.prepared import PreparedFiles
from app.protocol import (
    Cancel,
    Failed,
    Forget,
    Invalid,
    Item,
    MapVersion,
    OverTime,
    Patched,
    PrepareJob,
    Ready,
    Reply,
    Start,
    TooManyLeaves,
    WriteVersionJob,
    Written,
    is_final,
)
from app.worker.jobs import JobState, PlanOverTimeError, Steps, TooManyLeavesError, steps
from app.worker.maps import LoadedMaps
from app.worker.warmup import warm_up
from mapio import InvalidValueError
from planner_core import InvalidInputError
from planner_core.scratch import release_scratch

__all__ = ["FRESH_CPU_S", "serve"]

log = logging.getLogger("qtree.worker")

WORKER_NICENESS = 5
"""How much nicer than the web process a worker runs: under load the kernel lets the
web process (which answers /healthz and forwards events) run first."""

PR_SET_PDEATHSIG = 1
"""prctl(2)'s option: the signal a process gets when its parent dies."""

FRESH_CPU_S = 0.02
"""CPU a job may use before its first answer and still run ahead of the answered ones: a
stream's first refinement takes 1-3 ms on the maps of ``bench/service_load.py``; a job
past it (a long plan) is stepped by its attained CPU like the others."""


@dataclass
class _Running:
    job_id: int
    steps: Steps
    arrived: int
    state: JobState = field(default_factory=JobState)
    cpu: float = 0.0
    stepped: bool = False
    answered: bool = False
    background: bool = False
    """Whether no client waits for it (a version written whole): it runs only when no
    other job does."""

    def priority(self) -> tuple[int, float]:
        """The loop steps the job with the smallest: jobs never stepped by arrival, then
        the other fresh jobs by arrival, then by CPU, then the background ones."""
        if self.background:
            return (3, self.arrived)
        if not self.answered and self.cpu < FRESH_CPU_S:
            return (1 if self.stepped else 0, self.arrived)
        return (2, self.cpu)


def _die_with_the_parent() -> None:
    """Ask Linux to kill this process when the web process dies, however it dies (kill -9)."""
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL(None).prctl(PR_SET_PDEATHSIG, signal.SIGKILL)
    if os.getppid() == 1:  # the parent died before the request took effect
        os._exit(0)


def serve(conn: Connection, prepared_root: str, log_level: str, max_job_seconds: float) -> None:
    """A worker's life: warm up, then run jobs until the pipe closes.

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


def _step(job: _Running, max_job_seconds: float) -> Item | None:
    """One step of a job: what it yields (None: a slice of work), or the item its failure
    means."""
    try:
        return next(job.steps)
    except StopIteration:  # every job's last item is final, and the loop stops there
        return Failed("the job ended without its answer")
    except (InvalidInputError, InvalidValueError) as exc:
        return Invalid(exc.field, exc.reason)
    except TooManyLeavesError as exc:
        return TooManyLeaves(exc.leaves, exc.limit)
    except PlanOverTimeError:
        return OverTime(max_job_seconds)
    except Exception as exc:
        log.exception("job failed", extra={"fields": {"job": job.job_id}})
        return Failed(f"{type(exc).__name__}: {exc}"[:300])


def _apply(maps: LoadedMaps, ref: MapVersion) -> None:
    """Make a map's new version now, so the jobs that ask for it do not wait for it; unless
    a job still reads the version before (most often a stream that the new version
    cancels: its cancellation follows on the pipe). Then the first job that asks makes it,
    in place if the reader has gone by then, rather than into a copy now."""
    if maps.being_read(ref.map_id):
        return
    try:
        maps.at(ref)
    except Exception:  # the job that asks for it meets the failure again, and reports it
        log.exception("a patch could not be applied", extra={"fields": {"map": ref.map_id}})


def _serve(conn: Connection, prepared_root: str, max_job_seconds: float) -> None:
    _die_with_the_parent()
    keep_memory_returnable()
    with contextlib.suppress(OSError):
        os.nice(WORKER_NICENESS)
    files = PreparedFiles(Path(prepared_root))
    compiled = warm_up(files)
    freeze_startup_objects()
    maps = LoadedMaps(files)
    conn.send(Ready(compiled))
    running: dict[int, _Running] = {}
    arrivals = itertools.count()
    while True:
        # Block for a message when idle; otherwise only drain what is there.
        while not running or conn.poll():
            if not running and not conn.poll():
                maps.finish_patches()  # idle: what the last patches left for first use
            try:
                message = conn.recv()
            except (EOFError, OSError):
                return
            match message:
                case Start(job_id, job):
                    fields = {"job": job_id, "kind": type(job).__name__}
                    if not isinstance(job, PrepareJob):
                        fields["map_version"] = job.map.version
                    log.debug("job started", extra={"fields": fields})
                    state = JobState()
                    running[job_id] = _Running(
                        job_id,
                        steps(job, maps, state),
                        next(arrivals),
                        state,
                        background=isinstance(job, WriteVersionJob),
                    )
                case Cancel(job_id):
                    log.debug("job cancelled", extra={"fields": {"job": job_id}})
                    cancelled = running.pop(job_id, None)
                    if cancelled is not None:
                        cancelled.steps.close()
                        release_memory()
                case Forget(key, map_id):
                    maps.forget(key, map_id)
                case Patched(ref):
                    _apply(maps, ref)
                case Written(ref):
                    maps.map_written(ref)
        job = min(running.values(), key=_Running.priority)
        began = time.thread_time()
        item = _step(job, max_job_seconds)
        job.cpu += time.thread_time() - began
        job.stepped = True
        job.state.over_time = job.cpu > max_job_seconds
        if item is None:
            continue
        conn.send(Reply(job.job_id, item))
        job.answered = True
        if is_final(item):
            # A stream's steps end suspended at their last yield, holding the map:
            # close them, so a forgotten map is unmapped.
            job.steps.close()
            del running[job.job_id]
            del job
            if not running:
                release_scratch()  # idle: the searches' scratch goes back too
            release_memory()
