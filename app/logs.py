"""Structured logs: one JSON object per line on stderr.

Every logger of the service lives under ``qtree`` (``qtree.access`` for the
access log, ``qtree.stream`` for plan streams). Fields passed as
``extra={"fields": {...}}`` become keys of the JSON object.
"""

import json
import logging
import sys
import time
from datetime import UTC, datetime

from starlette.types import ASGIApp, Message, Receive, Scope, Send

ROOT = "qtree"

access_log = logging.getLogger(f"{ROOT}.access")


class JsonFormatter(logging.Formatter):
    """Formats a record as one JSON line: time, level, logger, message and its fields."""

    def format(self, record: logging.LogRecord) -> str:
        entry = {
            "ts": datetime.fromtimestamp(record.created, UTC).isoformat(timespec="milliseconds"),
            "level": record.levelname.lower(),
            "logger": record.name,
            "msg": record.getMessage(),
        }
        entry.update(getattr(record, "fields", {}))
        if record.exc_info:
            entry["exc"] = self.formatException(record.exc_info)
        return json.dumps(entry, default=str)


def configure_logging(level: str) -> None:
    """Send the ``qtree`` loggers to stderr as JSON lines, at ``level`` (idempotent)."""
    logger = logging.getLogger(ROOT)
    logger.setLevel(level.upper())
    if not any(getattr(h, "_qtree", False) for h in logger.handlers):
        handler = logging.StreamHandler(sys.stderr)
        handler.setFormatter(JsonFormatter())
        handler._qtree = True  # type: ignore[attr-defined]
        logger.addHandler(handler)
    logger.propagate = False


class AccessLogMiddleware:
    """Logs one line per HTTP request: method, path, status and duration in ms.

    A streamed response is logged when it ends, so its duration is the
    stream's. A pure ASGI middleware, so streaming passes through untouched.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        began = time.perf_counter()
        status = 500  # what the client sees if the app fails before answering

        async def send_and_record(message: Message) -> None:
            nonlocal status
            if message["type"] == "http.response.start":
                status = message["status"]
            await send(message)

        try:
            await self.app(scope, receive, send_and_record)
        finally:
            client = scope.get("client")
            access_log.info(
                "request",
                extra={
                    "fields": {
                        "method": scope["method"],
                        "path": scope["path"],
                        "status": status,
                        "duration_ms": round((time.perf_counter() - began) * 1000, 3),
                        "client": f"{client[0]}:{client[1]}" if client else None,
                    }
                },
            )
