"""The web process's ASGI middlewares, outermost first as :func:`app.web.app.create_app` adds them.

- :class:`AccessLogMiddleware`: one log line per request, with its status and
  duration (a stream's when it ends);
- :class:`StreamStarts`: stream requests set up a few at a time, in arrival
  order, so a burst does not hold up everything else;
- :class:`BodySizeLimit`: request bodies refused past ``QTREE_MAX_BODY_BYTES``,
  unread when their length says so.
"""

from __future__ import annotations

import asyncio
import logging
import time

from starlette.datastructures import Headers
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.logs import ROOT
from app.web.problems import body_too_large_response

__all__ = ["AccessLogMiddleware", "BodySizeLimit", "StreamStarts"]

access_log = logging.getLogger(f"{ROOT}.access")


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


STARTS_AT_ONCE = 2
"""Stream requests let through their set-up together (see :class:`StreamStarts`)."""

START_HOLD_S = 0.02
"""A set-up that waits longer (a map being prepared) lets the next one in."""


class StreamStarts:
    """An ASGI middleware: stream requests set up a few at a time, in arrival order.

    A request's set-up (validation, admission, the response's headers) is
    about 1.5 ms of the event loop's time; a burst of clients opening streams
    at once would have all of them set up interleaved, and anything that
    arrives meanwhile, a ``/healthz`` too, waits for the whole burst. In turn,
    it waits for at most STARTS_AT_ONCE of them, and the first streams start
    planning sooner.
    """

    def __init__(self, app: ASGIApp) -> None:
        self.app = app
        self._slots = asyncio.Semaphore(STARTS_AT_ONCE)

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http" or not scope["path"].endswith("/plan/stream"):
            await self.app(scope, receive, send)
            return
        await self._slots.acquire()
        held = True

        def release() -> None:
            nonlocal held
            if held:
                held = False
                self._slots.release()

        timer = asyncio.get_running_loop().call_later(START_HOLD_S, release)

        async def send_and_release(message: Message) -> None:
            if message["type"] == "http.response.start":
                release()
            await send(message)

        try:
            await self.app(scope, receive, send_and_release)
        finally:
            timer.cancel()
            release()


class BodyTooLargeError(StarletteHTTPException):
    """A request body over the limit (answered with 413 like any HTTPException)."""

    def __init__(self) -> None:
        super().__init__(413, "Content Too Large")


class BodySizeLimit:
    """Keeps request bodies within ``max_body_bytes``.

    A Content-Length over the limit is refused at once, before any of the body
    is read. A body without one (chunked) is counted as the app reads it, and
    reading past the limit raises :class:`BodyTooLargeError`, which FastAPI
    passes on as an HTTPException, so it is answered with the same 413.
    """

    def __init__(self, app: ASGIApp, max_body_bytes: int) -> None:
        self.app = app
        self.max_body_bytes = max_body_bytes

    async def __call__(self, scope: Scope, receive: Receive, send: Send) -> None:
        if scope["type"] != "http":
            await self.app(scope, receive, send)
            return
        length = Headers(scope=scope).get("content-length")
        if length is not None and length.isdigit() and int(length) > self.max_body_bytes:
            await body_too_large_response(self.max_body_bytes)(scope, receive, send)
            return
        received = 0

        async def counted_receive() -> Message:
            nonlocal received
            message = await receive()
            if message["type"] == "http.request":
                received += len(message.get("body", b""))
                if received > self.max_body_bytes:
                    raise BodyTooLargeError()
            return message

        await self.app(scope, counted_receive, send)
