"""ASGI application of the qtree-planner service (``app.main:app``).

:func:`create_app` builds the app from :class:`app.settings.Settings` (read
from ``QTREE_*`` environment variables when not given); its lifespan fills
the in-memory store with the demo map under the id ``demo``.
"""

from collections.abc import AsyncIterator
from contextlib import asynccontextmanager

from fastapi import FastAPI
from fastapi.concurrency import run_in_threadpool
from fastapi.staticfiles import StaticFiles

from app.demo import DEMO_ID, DEMO_NAME, demo_occupancy
from app.logs import AccessLogMiddleware, configure_logging
from app.openapi import install_openapi
from app.problems import BodySizeLimit, install_problem_handlers
from app.routers import ROUTERS
from app.routers.viewer import STATIC_DIR
from app.settings import Settings
from app.store import MapStore
from app.streaming import StreamRegistry
from planner_core import PlanningProblem, plan, prepare_map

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


def _load_demo(store: MapStore) -> None:
    pmap = prepare_map(demo_occupancy())
    store.add(pmap, name=DEMO_NAME, map_id=DEMO_ID, source_format="npy")
    # One plan compiles (or loads from numba's cache) the search kernels now,
    # so the first client's stream is not the one that waits for them.
    plan(pmap, PlanningProblem((0, 0), (pmap.grid.height - 1, pmap.grid.width - 1)))


@asynccontextmanager
async def lifespan(app: FastAPI) -> AsyncIterator[None]:
    if len(app.state.store) == 0:
        await run_in_threadpool(_load_demo, app.state.store)
    yield


def create_app(settings: Settings | None = None) -> FastAPI:
    """A new service with an empty store (the lifespan adds the demo map)."""
    settings = settings or Settings()
    configure_logging(settings.log_level)
    app = FastAPI(
        title="qtree-planner",
        version="0.1.0",
        description=DESCRIPTION,
        lifespan=lifespan,
    )
    app.state.settings = settings
    app.state.store = MapStore(cost_cache_size=settings.cost_cache_size)
    app.state.streams = StreamRegistry(
        capacity=settings.max_concurrent_streams,
        retry_after=settings.stream_retry_after_seconds,
    )
    install_problem_handlers(app)
    for router in ROUTERS:
        app.include_router(router)
    app.mount("/static", StaticFiles(directory=STATIC_DIR), name="static")
    # Added last, so they run first: log every request, refuse big bodies unread.
    app.add_middleware(BodySizeLimit, max_body_bytes=settings.max_body_bytes)
    app.add_middleware(AccessLogMiddleware)
    install_openapi(app)
    return app


app = create_app()
