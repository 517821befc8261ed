"""The pool of planner processes, seen from the web process: admission, dispatch, crashes.

The web process parses, validates, admits and forwards; every job runs in a
worker process (:mod:`app.worker`), spoken to in the messages of
:mod:`app.protocol`. Admission is one limit for all planning
work: up to ``max_running`` jobs run in the workers (each worker interleaves
its jobs, least attained CPU first), up to ``max_queued`` more wait here, and
past that :class:`PlannersBusyError` (503 with Retry-After).
Nothing grows with the number of clients beyond those bounds.

Each worker has a pipe; a thread per worker reads it (the read blocks outside
the GIL) and hands each message to the event loop, and a thread per worker
writes it, so the event loop never blocks on a pipe. A worker that dies (kill
-9, a segfault, out of memory) ends only its own jobs, each with a
:class:`~app.protocol.Died` item, and a replacement is started; the other
workers' jobs go on.
"""

from __future__ import annotations

import asyncio
import contextlib
import importlib
import itertools
import logging
import multiprocessing
import queue
import threading
from collections import deque
from dataclasses import dataclass, field
from multiprocessing.connection import Connection
from multiprocessing.process import BaseProcess
from pathlib import Path
from typing import Any

from app.protocol import (
    Cancel,
    Died,
    Forget,
    Item,
    Job,
    MapVersion,
    Patched,
    Ready,
    Reply,
    Start,
    Written,
    is_final,
)

log = logging.getLogger("qtree.pool")

STOP_TIMEOUT_S = 5.0

WORKER_ENTRY = "app.worker.loop:serve"
"""The function a planner process runs (imported there by name: this process never imports
the worker's modules)."""


class PlannersBusyError(Exception):
    """Every planning slot (streams and plans) is taken (answered with 503 and Retry-After)."""

    def __init__(self, capacity: int, retry_after: int) -> None:
        super().__init__(
            f"all {capacity} planning slots (running and queued streams and plans) are busy; "
            f"retry in {retry_after} s"
        )
        self.retry_after = retry_after


def _run_worker(entry: str, *args: Any) -> None:
    """A planner process's target: import its entry point there, then run it."""
    module, name = entry.split(":")
    getattr(importlib.import_module(module), name)(*args)


@dataclass(eq=False)
class JobHandle:
    """A submitted job: its items arrive on ``items`` (an asyncio queue), in order."""

    id: int
    job: Job
    items: asyncio.Queue[Item] = field(default_factory=asyncio.Queue)
    worker: _Worker | None = None
    finished: bool = False
    holds_slot: bool = True
    """False for a background job (:meth:`PlannerPool.submit_background`)."""


@dataclass(eq=False)
class _Worker:
    number: int
    process: BaseProcess
    conn: Connection
    outbox: queue.SimpleQueue[Start | Cancel | Forget | Patched | None] = field(
        default_factory=queue.SimpleQueue
    )
    ready: bool = False
    jobs: dict[int, JobHandle] = field(default_factory=dict)

    def send(self, message: Start | Cancel | Forget | Patched) -> None:
        self.outbox.put(message)


class PlannerPool:
    """Planner processes and the admission of planning work.

    Parameters
    ----------
    workers : int
        Planner processes.
    prepared_root : Path
        Where prepared maps live (:class:`app.prepared.PreparedFiles`).
    max_running : int
        Jobs that may run in the workers at once.
    max_queued : int
        Jobs that may wait for a slot; past it, submissions are refused.
    retry_after : int
        Seconds a refused client is told to wait.
    log_level : str
        The workers' log level.
    max_job_seconds : float
        Planner seconds a job may take (:attr:`app.settings.Settings.max_job_seconds`).
    """

    def __init__(
        self,
        workers: int,
        prepared_root: Path,
        max_running: int,
        max_queued: int,
        retry_after: int,
        log_level: str,
        max_job_seconds: float,
    ) -> None:
        self.size = workers
        self.log_level = log_level
        self.prepared_root = prepared_root
        self.max_running = max_running
        self.max_queued = max_queued
        self.retry_after = retry_after
        self.max_job_seconds = max_job_seconds
        self._context = multiprocessing.get_context("spawn")
        self._workers: list[_Worker] = []
        self._waiting: deque[JobHandle] = deque()
        self._running = 0
        self._ids = itertools.count(1)
        self._numbers = itertools.count(1)
        self._loop: asyncio.AbstractEventLoop | None = None
        self._closing = False
        self.started = 0
        self.deaths = 0

    # ----------------------------------------------------------------- lifecycle

    def start(self) -> None:
        """Start the worker processes (they warm up on their own; see :attr:`ready_workers`)."""
        self._loop = asyncio.get_running_loop()
        for _ in range(self.size):
            self._workers.append(self._spawn())

    def _spawn(self) -> _Worker:
        ours, theirs = self._context.Pipe(duplex=True)
        process = self._context.Process(
            target=_run_worker,
            args=(
                WORKER_ENTRY,
                theirs,
                str(self.prepared_root),
                self.log_level,
                self.max_job_seconds,
            ),
            name="qtree-planner-worker",
            daemon=True,
        )
        process.start()
        theirs.close()
        worker = _Worker(number=next(self._numbers), process=process, conn=ours)
        self.started += 1
        threading.Thread(target=self._read, args=(worker,), daemon=True).start()
        threading.Thread(target=self._write, args=(worker,), daemon=True).start()
        log.info(
            "planner worker started",
            extra={"fields": {"worker": worker.number, "pid": process.pid}},
        )
        return worker

    async def close(self) -> None:
        """Stop every worker now: the service is stopping and has ended its streams.

        A worker may be inside a long step, and reads its pipe only between
        steps, so it is terminated rather than asked.
        """
        self._closing = True
        workers = list(self._workers)  # a worker's end removes it from the list meanwhile
        for worker in workers:
            worker.send(None)
            worker.process.terminate()
        for worker in workers:
            await asyncio.to_thread(worker.process.join, STOP_TIMEOUT_S)
            if worker.process.is_alive():
                worker.process.kill()
                await asyncio.to_thread(worker.process.join, STOP_TIMEOUT_S)
        self._workers.clear()

    @property
    def ready_workers(self) -> int:
        return sum(worker.ready for worker in self._workers)

    @property
    def running(self) -> int:
        """Jobs holding a slot in a worker."""
        return self._running

    @property
    def queued(self) -> int:
        return len(self._waiting)

    def keys_in_use(self) -> set[str]:
        """The content keys of the maps that running and waiting jobs plan on."""
        handles = [*self._waiting, *(h for w in self._workers for h in w.jobs.values())]
        return {handle.job.key for handle in handles}

    def pids(self) -> list[int]:
        """Process ids of the live workers."""
        return [w.process.pid for w in self._workers if w.process.pid is not None]

    # ----------------------------------------------------------------- jobs

    def submit(self, job: Job) -> JobHandle:
        """Admit a job: run it, or queue it; :class:`PlannersBusyError` when both are full."""
        if self._running + len(self._waiting) >= self.max_running + self.max_queued:
            raise PlannersBusyError(self.max_running + self.max_queued, self.retry_after)
        handle = JobHandle(id=next(self._ids), job=job)
        self._waiting.append(handle)
        self._dispatch()
        return handle

    def submit_background(self, job: Job) -> JobHandle:
        """Start a job beside the planning slots, on the process with fewest jobs: a
        version's write, which a process steps only when it has nothing else to step
        (``app.worker.loop``), so it holds no slot a stream or a plan could have.

        Raises
        ------
        PlannersBusyError
            When no process is ready (they are starting or being replaced).
        """
        ready = self._ready_workers()
        if not ready:
            raise PlannersBusyError(self.max_running + self.max_queued, self.retry_after)
        handle = JobHandle(id=next(self._ids), job=job, holds_slot=False)
        self._start(handle, ready)
        return handle

    async def run(self, job: Job, *, background: bool = False) -> Item:
        """Submit a one-step job (or start one in the background) and wait for its answer
        (its one item)."""
        handle = self.submit_background(job) if background else self.submit(job)
        try:
            return await handle.items.get()
        finally:
            self.cancel(handle)

    def cancel(self, handle: JobHandle) -> None:
        """Stop a job whose answer is no longer wanted (a no-op once it has finished)."""
        if handle.finished:
            return
        handle.finished = True
        if handle.worker is None:
            self._waiting.remove(handle)
            return
        handle.worker.jobs.pop(handle.id, None)
        handle.worker.send(Cancel(handle.id))
        self._release(handle)

    def forget(self, key: str, map_id: str | None = None) -> None:
        """Tell every worker to unmap the maps of a content key (deleted, or evicted from
        disk), or one map's later versions (deleted)."""
        for worker in self._workers:
            worker.send(Forget(key, map_id))

    def patched(self, version: MapVersion) -> None:
        """Tell every worker of a map's new version (its patch is in the prepared files)."""
        for worker in self._workers:
            worker.send(Patched(version))

    def written(self, version: MapVersion) -> None:
        """Tell every worker that a map's version is in the prepared files whole."""
        for worker in self._workers:
            worker.send(Written(version))

    def _dispatch(self) -> None:
        ready = self._ready_workers()
        while self._waiting and self._running < self.max_running and ready:
            handle = self._waiting.popleft()
            self._start(handle, ready)

    def _ready_workers(self) -> list[_Worker]:
        return [worker for worker in self._workers if worker.ready]

    def _start(self, handle: JobHandle, ready: list[_Worker]) -> None:
        """Start a job on the ready process with fewest jobs."""
        worker = min(ready, key=lambda w: len(w.jobs))
        handle.worker = worker
        worker.jobs[handle.id] = handle
        self._running += handle.holds_slot
        worker.send(Start(handle.id, handle.job))

    def _release(self, handle: JobHandle) -> None:
        """A started job is over: its slot, if it held one, goes to the next waiting job."""
        if handle.holds_slot:
            self._running -= 1
            self._dispatch()

    # ------------------------------------------------------- messages from workers

    def _read(self, worker: _Worker) -> None:
        """A reader thread: every message of a worker to the event loop, then its end."""
        assert self._loop is not None
        while True:
            try:
                message = worker.conn.recv()
            except (EOFError, OSError):
                break
            self._post(self._on_message, worker, message)
        self._post(self._on_exit, worker)

    def _post(self, callback: Any, *args: Any) -> None:
        assert self._loop is not None
        with contextlib.suppress(RuntimeError):  # the loop has closed: the service is gone
            self._loop.call_soon_threadsafe(callback, *args)

    def _write(self, worker: _Worker) -> None:
        """A writer thread: the event loop's messages to a worker, in order."""
        while (message := worker.outbox.get()) is not None:
            try:
                worker.conn.send(message)
            except (OSError, ValueError):
                return

    def _on_message(self, worker: _Worker, message: Ready | Reply) -> None:
        match message:
            case Ready(compiled):
                worker.ready = True
                log.info(
                    "planner worker ready",
                    extra={"fields": {"worker": worker.number, "compiled": compiled}},
                )
                self._dispatch()
            case Reply(job_id, item):
                handle = worker.jobs.get(job_id)
                if handle is None:  # cancelled meanwhile
                    return
                handle.items.put_nowait(item)
                if is_final(item):
                    handle.finished = True
                    del worker.jobs[job_id]
                    self._release(handle)

    def _on_exit(self, worker: _Worker) -> None:
        worker.outbox.put(None)
        if worker not in self._workers:
            return
        self._workers.remove(worker)
        if self._closing:
            return
        worker.process.join(0)
        self.deaths += 1
        log.error(
            "planner worker died",
            extra={
                "fields": {
                    "worker": worker.number,
                    "exitcode": worker.process.exitcode,
                    "jobs": len(worker.jobs),
                }
            },
        )
        for handle in worker.jobs.values():
            handle.finished = True
            handle.items.put_nowait(Died(worker.process.exitcode))
            self._running -= handle.holds_slot
        worker.jobs.clear()
        self._workers.append(self._spawn())
        self._dispatch()
