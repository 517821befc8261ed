"""Running the service: uvicorn with the service's JSON logs and its shutdown grace."""

from __future__ import annotations

import uvicorn

from app.logs import log_config
from app.settings import Settings


def serve(host: str, port: int, settings: Settings | None = None) -> None:
    """Serve the app of :func:`app.web.app.create_app` on ``host:port`` until SIGINT or SIGTERM.

    One process serves HTTP; uvicorn's own access log is off (the service
    logs every request itself) and its lines are JSON like the service's.
    uvicorn parses with httptools and runs on uvloop, both dependencies,
    where they are installed (its ``auto`` choice).
    """
    settings = settings or Settings()
    config = uvicorn.Config(
        "app.web.app:create_app",
        factory=True,
        host=host,
        port=port,
        workers=1,
        log_config=log_config(settings.log_level),
        log_level=settings.log_level,
        access_log=False,
        timeout_graceful_shutdown=settings.shutdown_grace_seconds,
    )
    uvicorn.Server(config).run()
