"""The qtree-planner service's ASGI application, made by :func:`create_app`.

``uvicorn --factory app.web.app:create_app`` serves it (as ``qtree-planner``
does, :mod:`app.web.server`); importing this module opens no store and starts
nothing. :func:`create_app` builds the app from :class:`app.settings.Settings`
(read from ``QTREE_*`` environment variables when not given). Its lifespan
starts the planner processes (:class:`app.web.pool.PlannerPool`) and returns at once, so
the process answers ``/healthz`` from its first moment; the workers compile
the planner's kernels and the demo map (id ``demo``) is loaded meanwhile, and
``/readyz`` turns 200 when both are done. On SIGTERM or SIGINT every open
stream ends with ``done`` and reason ``shutdown`` before uvicorn stops.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import signal
import tempfile
import threading
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager
from pathlib import Path

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline

import app
from app.demo import DEMO_ID, DEMO_NAME, demo_occupancy
from app.logs import configure_logging
from app.memory import freeze_startup_objects, keep_memory_returnable
from app.prepared import PreparedFiles, content_key
from app.settings import Settings
from app.web.middleware import AccessLogMiddleware, BodySizeLimit, StreamStarts
from app.web.openapi import install_openapi
from app.web.planning import Planning
from app.web.pool import PlannerPool
from app.web.problems import install_problem_handlers
from app.web.readiness import Readiness
from app.web.routers import ROUTERS
from app.web.routers.viewer import STATIC_DIR
from app.web.store import (
    MapIdTakenError,
    MapNotFoundError,
    MapRecord,
    MapStore,
    MemoryStore,
    StoreUnavailableError,
    open_store,
)

log = logging.getLogger("qtree.start")

DESCRIPTION = """\
Anytime path planning on information-theoretic quadtree abstractions.

Upload a probabilistic occupancy grid (JSON) or the map file you already
have (multipart: ROS map_server YAML + PGM/PNG, OccupancyGrid JSON, Moving AI
`.map`, a grayscale image, a NumPy `.npy`), then plan on it once or stream
progressively refined abstract paths over server-sent events. Coordinates
are `[row, col]` of the stored grid, row 0 first (the top row of the
picture). On maps with a resolution, start and goal may be given in metres
(`{"x": .., "y": ..}`) and every path block carries its centre `x`, `y` in the
map frame of ROS map_server. Every error is an RFC 9457 problem
(`application/problem+json`). A demo map (id `demo`) is loaded on start.
"""

READY_POLL_S = 0.05
STORE_CHECK_S = 1.0
"""How often a service on a remote store (Redis) checks that it can reach it."""
START_UP_RETRY_S = 1.0
START_UP_RETRY_MAX_S = 30.0


def _demo_record(store: MapStore) -> MapRecord:
    """The demo map, stored unless the store has it (a restart, another replica)."""
    try:
        return store.get(DEMO_ID)
    except MapNotFoundError:
        occupancy = demo_occupancy()
        with contextlib.suppress(MapIdTakenError):  # another replica stored it meanwhile
            return store.add(
                occupancy, content_key(occupancy), DEMO_NAME, map_id=DEMO_ID, source_format="npy"
            )
        return store.get(DEMO_ID)


async def _load_demo(planning: Planning) -> None:
    """Store the demo map if needed and make it ready in the workers."""
    record = await asyncio.to_thread(_demo_record, planning.store)
    await planning.ensure_prepared(record)


async def _start_up(service: FastAPI) -> None:
    """Load the demo map while the workers warm up; log when the service is ready."""
    log.info("compiling planner kernels")
    retry_s = START_UP_RETRY_S
    while True:
        try:
            await _load_demo(service.state.planning)
            break
        except Exception:
            # Unready for good would leave a replica that is alive but never used.
            log.exception(f"start-up failed; retrying in {retry_s:.0f} s")
            await asyncio.sleep(retry_s)
            retry_s = min(2 * retry_s, START_UP_RETRY_MAX_S)
    service.state.demo_loaded = True
    while not service.state.readiness.ready:
        await asyncio.sleep(READY_POLL_S)
    freeze_startup_objects()
    seconds = round(time.monotonic() - service.state.readiness.began, 3)
    log.info(f"ready in {seconds:.1f} s", extra={"fields": {"ready_s": seconds}})


def _end_streams_on_signals(shutdown: asyncio.Event) -> None:
    """On SIGTERM or SIGINT, tell the streams first, then let uvicorn's handler stop it.

    uvicorn installs its handlers before the lifespan starts, and shuts down
    by waiting for open connections: streams that learn of the shutdown end
    with a ``done`` event a client can resume from, instead of being cut when
    the grace period runs out. Signals can only be handled in the main thread
    (not when the app runs inside a test's portal thread).
    """
    if threading.current_thread() is not threading.main_thread():
        return
    loop = asyncio.get_running_loop()
    for signum in (signal.SIGTERM, signal.SIGINT):
        previous = signal.getsignal(signum)

        def handler(number: int, frame: object, previous: object = previous) -> None:
            loop.call_soon_threadsafe(shutdown.set)
            if callable(previous):
                previous(number, frame)

        signal.signal(signum, handler)


async def _check_store(service: FastAPI) -> None:
    """Keep ``service.state.store_down`` (the store's URL) set while it cannot be reached.

    It makes ``/readyz`` 503, so a load balancer stops sending clients that
    would get 503 anyway; ``/healthz`` stays 200: the process is well, and a
    restart would not bring the store back.
    """
    store: MapStore = service.state.planning.store
    while True:
        try:
            await asyncio.to_thread(store.check)
        except StoreUnavailableError as exc:
            if service.state.store_down is None:
                log.error(str(exc))
            service.state.store_down = exc.store
        else:
            if service.state.store_down is not None:
                log.info("the map store is reachable again")
            service.state.store_down = None
        await asyncio.sleep(STORE_CHECK_S)


def _hear_versions(planning: Planning) -> None:
    """Have the store's listener (a thread) hand each published version to the event loop."""
    loop = asyncio.get_running_loop()

    def heard(map_id: str, version: int) -> None:
        loop.call_soon_threadsafe(
            lambda: asyncio.ensure_future(planning.on_version(map_id, version))
        )

    planning.store.watch(heard)


@asynccontextmanager
async def lifespan(service: FastAPI) -> AsyncIterator[None]:
    planning: Planning = service.state.planning
    planning.pool.start()
    _end_streams_on_signals(service.state.shutdown)
    _hear_versions(planning)
    tasks = [asyncio.create_task(_start_up(service))]
    if planning.store.remote:
        tasks.append(asyncio.create_task(_check_store(service)))
    try:
        yield
    finally:
        service.state.shutdown.set()
        for task in tasks:
            task.cancel()
        planning.close()
        await planning.pool.close()
        planning.store.close()
        if service.state.scratch is not None:
            service.state.scratch.cleanup()


def create_app(settings: Settings | None = None) -> FastAPI:
    """A new service with an empty store (the lifespan adds the demo map)."""
    settings = settings or Settings()
    configure_logging(settings.log_level)
    keep_memory_returnable()
    # Swagger UI and ReDoc from the service itself (fastapi-offline ships their
    # assets), so /docs works on an air-gapped network; no validator badge,
    # which Swagger UI would fetch from another host.
    service = FastAPIOffline(
        title="qtree-planner",
        version=app.__version__,
        description=DESCRIPTION,
        lifespan=lifespan,
        swagger_ui_parameters={"validatorUrl": None},
    )
    service.state.settings = settings
    store = open_store(settings.store_url, settings.data_dir, settings.max_store_bytes)
    # A throwaway store keeps throwaway prepared files; the others keep theirs across restarts.
    service.state.scratch = (
        tempfile.TemporaryDirectory(prefix="qtree-planner-")
        if isinstance(store, MemoryStore)
        else None
    )
    root = settings.data_dir if service.state.scratch is None else Path(service.state.scratch.name)
    pool = PlannerPool(
        workers=settings.workers,
        prepared_root=root / "prepared",
        max_running=settings.max_concurrent_plans,
        max_queued=settings.max_queued_plans,
        retry_after=settings.busy_retry_after_seconds,
        log_level=settings.log_level,
        max_job_seconds=settings.max_job_seconds,
    )
    service.state.planning = Planning(
        store,
        PreparedFiles(pool.prepared_root),
        pool,
        settings.max_prepared_bytes,
        settings.write_versions_after_seconds,
    )
    service.state.shutdown = asyncio.Event()
    service.state.demo_loaded = False
    service.state.store_down = None
    service.state.readiness = Readiness(
        lambda: (
            None
            if pool.ready_workers == pool.size
            else f"the planner processes to compile their kernels ({pool.ready_workers} of "
            f"{pool.size} ready)"
        ),
        lambda: None if service.state.demo_loaded else "the demo map",
        lambda: (
            None
            if service.state.store_down is None
            else f"the map store ({service.state.store_down}) to answer"
        ),
    )
    install_problem_handlers(service)
    for router in ROUTERS:
        service.include_router(router)
    service.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    # Added last, so they run first: log every request, refuse big bodies unread,
    # and answer CORS preflights before anything else.
    service.add_middleware(BodySizeLimit, max_body_bytes=settings.max_body_bytes)
    service.add_middleware(StreamStarts)
    service.add_middleware(AccessLogMiddleware)
    if settings.cors_origins:
        service.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.cors_origins),
            allow_methods=["GET", "POST", "DELETE", "OPTIONS"],
            allow_headers=["Content-Type", "Last-Event-ID"],
            expose_headers=["Location", "Retry-After"],
        )
    install_openapi(service)
    return service
