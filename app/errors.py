"""Errors about a request's inputs, shared by the web process and the command line.

Each error carries its fields (the input at fault, why), so whoever answers
it, an HTTP problem or a line on stderr, reads them and never parses a
message. The store's, the pool's and the planner processes' own errors live
beside their code (:mod:`app.web.store`, :mod:`app.web.pool`,
:mod:`app.web.planning`).
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Any, Literal

from app.schemas import POINT_TAGS, FieldError
from mapio import excerpt

__all__ = [
    "GridTooLargeError",
    "InputError",
    "Location",
    "field_errors",
    "validation_detail",
]

Location = Literal["body", "query", "path", "header"]
"""The part of a request an input came in."""

_POINT_FIELDS = ("start", "goal")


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


class GridTooLargeError(Exception):
    """An uploaded grid has more cells than the service accepts (answered with 413)."""

    @classmethod
    def sized(cls, height: int, width: int, limit: int) -> GridTooLargeError:
        return cls(
            f"the grid has {height} x {width} = {height * width} cells; "
            f"this service accepts at most {limit}"
        )

    @classmethod
    def counted(cls, at_least: int, limit: int) -> GridTooLargeError:
        return cls(
            f"the JSON grid holds at least {at_least} cells (counted by its commas, before "
            f"parsing); this service accepts at most {limit}"
        )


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
            reason = (
                f"expected row,col (two non-negative integers; x,y,z on a voxel map), got {shown}"
            )
        elif kind == "string_pattern_mismatch" and field in ("start_xy", "goal_xy"):
            reason = (
                "expected x,y (two numbers, metres; x,y,z on a voxel map), "
                f"got {excerpt(error.get('input'))}"
            )
        elif kind == "tuple_type" and field in _POINT_FIELDS and len(loc) == 1:
            reason = (
                'expected [row, col] (two non-negative integers) or {"x": .., "y": ..} '
                f"(metres), or three of them on a voxel map, got {excerpt(error.get('input'))}"
            )
        result.append(FieldError(field=field, location=where, pointer=pointer, reason=reason))
    return result


def validation_detail(errors: list[FieldError]) -> str:
    """The detail of a validation problem: the first invalid input, and how many more."""
    first = errors[0]
    more = f" (and {len(errors) - 1} more)" if len(errors) > 1 else ""
    return f"{first.field}: {first.reason}{more}"
