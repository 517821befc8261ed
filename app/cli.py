"""Command line entry point ``qtree-planner``: runs the service with uvicorn."""

import argparse
from collections.abc import Sequence

import uvicorn

from app.settings import Settings


def main(argv: Sequence[str] | None = None) -> None:
    """Parse ``--host``/``--port`` and serve ``app.main:app`` with one worker.

    The defaults come from the settings (``QTREE_HOST``, ``QTREE_PORT``); the
    service writes its own JSON access log, so uvicorn's is off.
    """
    settings = Settings()
    parser = argparse.ArgumentParser(
        prog="qtree-planner", description="Run the qtree-planner HTTP service with uvicorn."
    )
    parser.add_argument("--host", default=settings.host, help="bind address (default: %(default)s)")
    parser.add_argument(
        "--port", type=int, default=settings.port, help="TCP port (default: %(default)s)"
    )
    args = parser.parse_args(argv)
    uvicorn.run(
        "app.main:app",
        host=args.host,
        port=args.port,
        workers=1,
        timeout_graceful_shutdown=5,
        log_level=settings.log_level,
        access_log=False,
    )


if __name__ == "__main__":
    main()
