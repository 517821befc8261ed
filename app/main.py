"""ASGI application of the qtree-planner service (``app.main:app``).

:func:`create_app` builds the app from :class:`app.settings.Settings` (read
from ``QTREE_*`` environment variables when not given). Its lifespan returns
at once, so the process answers ``/healthz`` from its first moment, and
starts a thread that loads the demo map (id ``demo``) and compiles the
planner's kernels; ``/readyz`` turns 200 when that is done.
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.middleware.cors import CORSMiddleware
from fastapi.staticfiles import StaticFiles
from fastapi_offline import FastAPIOffline

from app.demo import DEMO_ID, DEMO_NAME, demo_occupancy
from app.logs import AccessLogMiddleware, configure_logging
from app.openapi import install_openapi
from app.problems import BodySizeLimit, install_problem_handlers
from app.readiness import Readiness
from app.routers import ROUTERS
from app.routers.viewer import STATIC_DIR
from app.settings import Settings
from app.store import MapStore
from app.streaming import StreamRegistry
from app.warmup import warm_up
from planner_core import prepare_map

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

DEMO_MAP = "the demo map"
KERNELS = "the planner's kernels (numba compiles them on a cold cache)"


def _start_up(store: MapStore, readiness: Readiness) -> None:
    """Load the demo map and compile the kernels (a thread of its own)."""
    log.info("compiling planner kernels")
    try:
        pmap = prepare_map(demo_occupancy())
        store.add(pmap, name=DEMO_NAME, map_id=DEMO_ID, source_format="npy")
        readiness.done(DEMO_MAP)
        warm_up(pmap)
        readiness.done(KERNELS)
    except Exception:
        log.exception("start-up failed; the service stays unready")
        return
    seconds = round(time.monotonic() - readiness.began, 3)
    log.info(f"ready in {seconds:.1f} s", extra={"fields": {"ready_s": seconds}})


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    threading.Thread(
        target=_start_up, args=(app.state.store, app.state.readiness), name="start-up", daemon=True
    ).start()
    yield


def create_app(settings: Settings | None = None) -> FastAPI:
    """A new service with an empty store (the lifespan adds the demo map)."""
    settings = settings or Settings()
    configure_logging(settings.log_level)
    # Swagger UI and ReDoc from the service itself (fastapi-offline ships their
    # assets), so /docs works on an air-gapped network; no validator badge,
    # which Swagger UI would fetch from another host.
    app = FastAPIOffline(
        title="qtree-planner",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
        swagger_ui_parameters={"validatorUrl": None},
    )
    app.state.settings = settings
    app.state.readiness = Readiness(DEMO_MAP, KERNELS)
    app.state.store = MapStore(
        cost_cache_size=settings.cost_cache_size, max_bytes=settings.max_store_bytes
    )
    app.state.streams = StreamRegistry(
        capacity=settings.max_concurrent_plans,
        retry_after=settings.busy_retry_after_seconds,
    )
    install_problem_handlers(app)
    for router in ROUTERS:
        app.include_router(router)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    # Added last, so they run first: log every request, refuse big bodies unread,
    # and answer CORS preflights before anything else.
    app.add_middleware(BodySizeLimit, max_body_bytes=settings.max_body_bytes)
    app.add_middleware(AccessLogMiddleware)
    if settings.cors_origins:
        app.add_middleware(
            CORSMiddleware,
            allow_origins=list(settings.cors_origins),
            allow_methods=["GET", "POST", "DELETE", "OPTIONS"],
            allow_headers=["Content-Type", "Last-Event-ID"],
            expose_headers=["Location", "Retry-After"],
        )
    install_openapi(app)
    return app


app = create_app()
