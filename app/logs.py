"""Structured logs: one JSON object per line on stderr, the service's and uvicorn's.

Every logger of the service lives under ``qtree`` (``qtree.access`` for the
access log, ``qtree.stream`` for plan streams). Fields passed as
``extra={"fields": {...}}`` become keys of the JSON object. uvicorn's own
loggers (start, stop, errors with their tracebacks), Python warnings and
uncaught exceptions in any thread go through the same formatter
(:func:`log_config`, handed to uvicorn), so every line on stderr parses as JSON.
"""

import json
import logging
import logging.config
import sys
import threading
from datetime import UTC, datetime
from typing import Any

ROOT = "qtree"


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


def log_config(level: str) -> dict[str, Any]:
    """A :func:`logging.config.dictConfig` for uvicorn: every logger writes JSON lines.

    The root logger catches what other libraries log (and Python warnings,
    captured by :func:`configure_logging`); uvicorn's and the service's
    loggers log at ``level``.
    """
    level = level.upper()
    handler = {"class": "logging.StreamHandler", "formatter": "json", "stream": "ext://sys.stderr"}
    own = {"handlers": ["stderr"], "level": level, "propagate": False}
    return {
        "version": 1,
        "disable_existing_loggers": False,
        "formatters": {"json": {"()": JsonFormatter}},
        "handlers": {"stderr": handler},
        # The service logs every request itself (AccessLogMiddleware).
        "loggers": {
            "uvicorn": own,
            "uvicorn.access": {"handlers": [], "propagate": False},
            ROOT: own,
        },
        "root": {"handlers": ["stderr"], "level": "WARNING"},
    }


def _log_uncaught(kind: type[BaseException], value: BaseException, tb: Any) -> None:
    logging.getLogger(ROOT).critical("uncaught exception", exc_info=(kind, value, tb))


def _log_uncaught_in_thread(args: threading.ExceptHookArgs) -> None:
    if args.exc_type is SystemExit:
        return
    logging.getLogger(ROOT).critical(
        "uncaught exception in a thread",
        exc_info=(args.exc_type, args.exc_value, args.exc_traceback),  # type: ignore[arg-type]
        extra={"fields": {"thread": args.thread.name if args.thread else None}},
    )


def configure_logging(level: str) -> None:
    """JSON lines on stderr at ``level``, for the service's loggers and the root (idempotent).

    Also routes Python warnings and uncaught exceptions (main thread and
    others) through logging, so nothing reaches stderr as plain text.
    """
    logging.config.dictConfig({**log_config(level), "incremental": False})
    logging.captureWarnings(True)
    sys.excepthook = _log_uncaught
    threading.excepthook = _log_uncaught_in_thread
