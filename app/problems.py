"""RFC 9457 problem details: every 4xx and 5xx answer is ``application/problem+json``.

Each problem has ``type`` (``about:blank``: the status says what kind of
problem it is), ``title`` (the status phrase), ``status`` and ``detail``.
Validation problems (422) add ``field`` and ``reason`` (of the first invalid
input) and ``errors``, every invalid input found, each with its ``field``,
``location`` (body, query, path or header), a JSON ``pointer`` into the body
where it applies, and the ``reason``.
"""

from __future__ import annotations

import logging
from collections.abc import Iterator, Sequence
from contextlib import contextmanager
from http import HTTPStatus
from typing import Any, Literal

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.datastructures import Headers
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from starlette.types import ASGIApp, Message, Receive, Scope, Send

from app.schemas import POINT_TAGS, FieldError, GridTooLargeError, Problem
from app.store import MapNotFoundError, StoreFullError
from mapio import excerpt
from planner_core import InvalidInputError

PROBLEM_MEDIA_TYPE = "application/problem+json"
MAX_LISTED_ERRORS = 20

Location = Literal["body", "query", "path", "header"]

log = logging.getLogger("qtree.errors")

# RFC 9110 names; Python's http module still has the older 413 and 422 phrases.
_TITLES = {413: "Content Too Large", 422: "Unprocessable Content"}

_POINT_FIELDS = ("start", "goal")


def problem_doc(description: str) -> dict[str, Any]:
    """An OpenAPI response entry for an error (its body is documented as a Problem)."""
    return {"description": description}


MAP_ERRORS: dict[int | str, dict[str, Any]] = {404: problem_doc("No map has this id.")}
INPUT_ERRORS: dict[int | str, dict[str, Any]] = {
    **MAP_ERRORS,
    422: problem_doc("An input is invalid; the problem names the field and the reason."),
}
BODY_ERRORS: dict[int | str, dict[str, Any]] = {
    400: problem_doc("The body cannot be read (not UTF-8 text)."),
    413: problem_doc("The body is larger than the service accepts."),
}
BUSY: dict[int | str, dict[str, Any]] = {
    503: problem_doc("Every planning slot is busy; retry after `Retry-After` seconds."),
}


def title_for(status: int) -> str:
    try:
        return _TITLES.get(status) or HTTPStatus(status).phrase
    except ValueError:
        return "Error"


class ProblemResponse(JSONResponse):
    media_type = PROBLEM_MEDIA_TYPE


def problem(status: int, detail: str, **extra: Any) -> Problem:
    return Problem(title=title_for(status), status=status, detail=detail, **extra)


def problem_response(
    status: int, detail: str, headers: dict[str, str] | None = None, **extra: Any
) -> ProblemResponse:
    body = problem(status, detail, **extra).model_dump(mode="json", exclude_none=True)
    return ProblemResponse(body, status_code=status, headers=headers)


class InputError(Exception):
    """Request inputs that fail a check (answered with 422 naming them)."""

    def __init__(self, errors: list[FieldError]) -> None:
        super().__init__("; ".join(f"{e.field}: {e.reason}" for e in errors))
        self.errors = errors

    @classmethod
    def at(
        cls, field: str, reason: str, location: Location = "body", pointer: str | None = None
    ) -> InputError:
        """One invalid input; a body field's pointer defaults to ``/field``."""
        if pointer is None and location == "body":
            pointer = f"/{field}"
        return cls([FieldError(field=field, location=location, pointer=pointer, reason=reason)])


class PlannersBusyError(Exception):
    """Every planning slot (streams and plans) is taken (answered with 503 and Retry-After)."""

    def __init__(self, capacity: int, retry_after: int) -> None:
        super().__init__(
            f"all {capacity} planning slots (running and queued streams and plans) are busy; "
            f"retry in {retry_after} s"
        )
        self.retry_after = retry_after


class PlanTimeLimitError(Exception):
    """A plan used the planner time a job may take (answered with 503, no Retry-After)."""

    def __init__(self, seconds: float) -> None:
        super().__init__(
            f"the plan used the {seconds:g} s of planner time a job may take "
            "(QTREE_MAX_JOB_SECONDS) before it found its path"
        )


@contextmanager
def planner_inputs(location: Location) -> Iterator[None]:
    """Turn planner_core's :class:`~planner_core.InvalidInputError` into :class:`InputError`.

    The error carries the input's name (``field``) and, for a grid, the first
    offending cell, which becomes the JSON pointer of a body field.
    """
    try:
        yield
    except InvalidInputError as exc:
        pointer = None
        if location == "body":
            pointer = f"/{exc.field}"
            if exc.cell is not None:
                pointer += f"/{exc.cell[0]}/{exc.cell[1]}"
        raise InputError.at(exc.field, exc.reason, location, pointer) from exc


def field_errors(errors: Sequence[Any], location: Location | None = None) -> list[FieldError]:
    """FieldErrors from pydantic errors.

    ``location`` None means the error locations start with it (FastAPI's
    ``("body", "occupancy", 3)``); otherwise they are relative to that part of
    the request (a body validated by hand).
    """
    result = []
    for error in errors:
        loc = list(error.get("loc", ()))
        where: Location = location or (loc.pop(0) if loc else "body")
        if len(loc) > 1 and loc[0] in _POINT_FIELDS and loc[1] in POINT_TAGS:
            del loc[1]  # the member of the cell-or-metres union, not part of the body
        names = [part for part in loc if isinstance(part, str)]
        pointer = None
        if where == "body":
            ctx = error.get("ctx") or {}
            parts = [*loc, *(ctx[key] for key in ("row", "col") if key in ctx)]
            pointer = "/" + "/".join(str(p).replace("~", "~0").replace("/", "~1") for p in parts)
            pointer = "" if pointer == "/" else pointer
        field = names[0] if names else where
        reason = str(error.get("msg", "invalid"))
        kind = error.get("type")
        if kind == "string_pattern_mismatch" and field in _POINT_FIELDS:
            shown = excerpt(error.get("input"))
            reason = f"expected row,col (two non-negative integers), got {shown}"
        elif kind == "string_pattern_mismatch" and field in ("start_xy", "goal_xy"):
            reason = f"expected x,y (two numbers, metres), got {excerpt(error.get('input'))}"
        elif kind == "tuple_type" and field in _POINT_FIELDS and len(loc) == 1:
            reason = (
                'expected [row, col] (two non-negative integers) or {"x": .., "y": ..} '
                f"(metres), got {excerpt(error.get('input'))}"
            )
        result.append(FieldError(field=field, location=where, pointer=pointer, reason=reason))
    return result


def validation_detail(errors: list[FieldError]) -> str:
    """The detail of a validation problem: the first invalid input, and how many more."""
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{first.field}: {first.reason}{more}"


def validation_problem(errors: list[FieldError]) -> ProblemResponse:
    first = errors[0]
    return problem_response(
        422,
        validation_detail(errors),
        field=first.field,
        reason=first.reason,
        errors=errors[:MAX_LISTED_ERRORS],
    )


def body_too_large_response(limit: int) -> ProblemResponse:
    # Connection: close makes the server drop the rest of an unread body.
    return problem_response(
        413,
        f"the request body is larger than the {limit} bytes this service accepts",
        headers={"Connection": "close"},
    )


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


HTTP_METHODS = ("GET", "HEAD", "POST", "PUT", "PATCH", "DELETE", "OPTIONS")


def allowed_methods(app: FastAPI, scope: Scope) -> list[str]:
    """Every method some route of ``app`` takes on the request's path (a 405's ``Allow``).

    Starlette answers a 405 from the first route whose path matches, so its
    ``Allow`` names that route's methods only, while a path such as ``/maps``
    has a GET route and a POST route: each method is tried against every route.
    """
    return [
        method
        for method in HTTP_METHODS
        if any(
            route.matches({**scope, "method": method})[0] is Match.FULL
            for route in app.router.routes
        )
    ]


def install_problem_handlers(app: FastAPI) -> None:
    """Answer every error with a problem body."""

    @app.exception_handler(StarletteHTTPException)
    async def http_error(request: Request, exc: StarletteHTTPException) -> ProblemResponse:
        if exc.status_code == 413:
            return body_too_large_response(request.app.state.settings.max_body_bytes)
        if exc.status_code == 405:
            allowed = allowed_methods(request.app, request.scope)
            return problem_response(
                405,
                f"{request.method} is not allowed here; this path takes {', '.join(allowed)}",
                headers={"Allow": ", ".join(allowed)},
            )
        detail = exc.detail if isinstance(exc.detail, str) else title_for(exc.status_code)
        return problem_response(exc.status_code, detail, headers=exc.headers)

    @app.exception_handler(RequestValidationError)
    async def invalid_request(request: Request, exc: RequestValidationError) -> ProblemResponse:
        return validation_problem(field_errors(exc.errors()))

    @app.exception_handler(InputError)
    async def invalid_input(request: Request, exc: InputError) -> ProblemResponse:
        return validation_problem(exc.errors)

    @app.exception_handler(MapNotFoundError)
    async def map_not_found(request: Request, exc: MapNotFoundError) -> ProblemResponse:
        return problem_response(404, str(exc))

    @app.exception_handler(GridTooLargeError)
    async def grid_too_large(request: Request, exc: GridTooLargeError) -> ProblemResponse:
        return problem_response(413, str(exc))

    @app.exception_handler(StoreFullError)
    async def store_full(request: Request, exc: StoreFullError) -> ProblemResponse:
        return problem_response(507, str(exc))

    @app.exception_handler(PlannersBusyError)
    async def streams_busy(request: Request, exc: PlannersBusyError) -> ProblemResponse:
        return problem_response(503, str(exc), headers={"Retry-After": str(exc.retry_after)})

    @app.exception_handler(PlanTimeLimitError)
    async def plan_too_long(request: Request, exc: PlanTimeLimitError) -> ProblemResponse:
        return problem_response(503, str(exc))

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> ProblemResponse:
        log.error(
            "unhandled error",
            exc_info=exc,
            extra={"fields": {"method": request.method, "path": request.url.path}},
        )
        return problem_response(500, "the service failed to handle the request; see its log")
