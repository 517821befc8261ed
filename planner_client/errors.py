"""The one exception the client raises for what the service answers: :class:`ApiError`."""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import httpx

__all__ = ["ApiError"]


class ApiError(Exception):
    """A problem the service answered: an error status, or an ``event: error`` in a stream.

    The service sends RFC 9457 problem details; validation problems (422)
    name the field at fault.

    Attributes
    ----------
    status : int
        The HTTP status (the problem's ``status``).
    detail : str
        What went wrong, for people; also ``str(error)``.
    field : str or None
        The (first) request field at fault, for validation problems.
    problem : dict
        The whole problem body (``errors`` lists every invalid field).
    """

    def __init__(
        self,
        status: int,
        detail: str,
        field: str | None = None,
        problem: Mapping[str, Any] | None = None,
    ) -> None:
        super().__init__(detail)
        self.status = status
        self.detail = detail
        self.field = field
        self.problem = dict(problem or {})

    @classmethod
    def from_problem(cls, problem: Mapping[str, Any], status: int | None = None) -> ApiError:
        """The error of a problem body; ``status`` when the body has none."""
        return cls(
            status=int(problem.get("status") or status or 0),
            detail=str(problem.get("detail") or problem.get("title") or "unknown problem"),
            field=problem.get("field"),
            problem=problem,
        )

    @classmethod
    def from_response(cls, response: httpx.Response) -> ApiError:
        """The error of a read response with an error status (a problem body, or any body)."""
        try:
            body = response.json()
        except ValueError:
            body = None
        if isinstance(body, Mapping):
            return cls.from_problem(body, response.status_code)
        text = response.text.strip().splitlines()
        detail = text[0][:200] if text else response.reason_phrase
        return cls(status=response.status_code, detail=detail)

    def __repr__(self) -> str:
        return f"ApiError(status={self.status}, field={self.field!r}, detail={self.detail!r})"
