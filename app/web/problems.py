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
from http import HTTPStatus
from typing import Any

from fastapi import FastAPI, Request
from fastapi.exceptions import RequestValidationError
from fastapi.responses import JSONResponse
from starlette.exceptions import HTTPException as StarletteHTTPException
from starlette.routing import Match
from starlette.types import Scope

from app.errors import GridTooLargeError, InputError, field_errors, validation_detail
from app.files import DiskFullError
from app.schemas import FieldError, Problem
from app.web.planning import PlannerDiedError, PlannerFailedError, PlanTimeLimitError
from app.web.pool import PlannersBusyError
from app.web.store import (
    MapNotFoundError,
    StoreFullError,
    StoreUnavailableError,
    VersionConflictError,
)

PROBLEM_MEDIA_TYPE = "application/problem+json"
STORE_RETRY_AFTER_S = 1
"""Retry-After of the 503 sent while the map store is unreachable (it is checked each second)."""
MAX_LISTED_ERRORS = 20

log = logging.getLogger("qtree.errors")

# RFC 9110 names; Python's http module still has the older 413 and 422 phrases.
_TITLES = {413: "Content Too Large", 422: "Unprocessable Content"}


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

    @app.exception_handler(StoreUnavailableError)
    async def store_unavailable(request: Request, exc: StoreUnavailableError) -> ProblemResponse:
        log.warning(str(exc))
        return problem_response(503, str(exc), headers={"Retry-After": str(STORE_RETRY_AFTER_S)})

    @app.exception_handler(DiskFullError)
    async def disk_full(request: Request, exc: DiskFullError) -> ProblemResponse:
        log.error(f"{exc.strerror}: {exc.filename}")
        return problem_response(507, f"{exc.strerror}; nothing was stored")

    @app.exception_handler(StoreFullError)
    async def store_full(request: Request, exc: StoreFullError) -> ProblemResponse:
        return problem_response(507, str(exc))

    @app.exception_handler(VersionConflictError)
    async def version_conflict(request: Request, exc: VersionConflictError) -> ProblemResponse:
        return problem_response(
            412, str(exc), headers={"ETag": f'"{exc.current}"'}, version=exc.current
        )

    @app.exception_handler(PlannersBusyError)
    async def planners_busy(request: Request, exc: PlannersBusyError) -> ProblemResponse:
        return problem_response(503, str(exc), headers={"Retry-After": str(exc.retry_after)})

    @app.exception_handler(PlannerDiedError)
    async def planner_died(request: Request, exc: PlannerDiedError) -> ProblemResponse:
        return problem_response(503, str(exc), headers={"Retry-After": str(exc.retry_after)})

    @app.exception_handler(PlanTimeLimitError)
    async def plan_too_long(request: Request, exc: PlanTimeLimitError) -> ProblemResponse:
        return problem_response(503, str(exc))

    @app.exception_handler(PlannerFailedError)
    async def planner_failed(request: Request, exc: PlannerFailedError) -> ProblemResponse:
        return problem_response(500, "planning failed; see the service log")

    @app.exception_handler(Exception)
    async def internal_error(request: Request, exc: Exception) -> ProblemResponse:
        log.error(
            "unhandled error",
            exc_info=exc,
            extra={"fields": {"method": request.method, "path": request.url.path}},
        )
        return problem_response(500, "the service failed to handle the request; see its log")
