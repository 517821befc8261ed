"""The OpenAPI document: problem bodies for errors, and the models routes reference by hand."""

from typing import Any

from fastapi import FastAPI
from fastapi.openapi.utils import get_openapi
from pydantic.json_schema import models_json_schema

from app.schemas import (
    FieldError,
    GridUpdate,
    MapChanged,
    MapFileUpload,
    MapUpload,
    NavPathStreamRefinement,
    ProbabilityPatch,
    Problem,
    StreamDone,
    StreamRefinement,
    StreamSettled,
    WorldPatch,
)
from app.web.problems import PROBLEM_MEDIA_TYPE

_REF = "#/components/schemas/{model}"


def install_openapi(app: FastAPI) -> None:
    """Make ``app.openapi()`` document problem+json errors and the SSE event models."""

    def openapi() -> dict[str, Any]:
        if app.openapi_schema:
            return app.openapi_schema
        schema = get_openapi(
            title=app.title,
            version=app.version,
            description=app.description,
            routes=app.routes,
        )
        schemas = schema.setdefault("components", {}).setdefault("schemas", {})
        _, extra = models_json_schema(
            [
                (MapUpload, "validation"),
                (MapFileUpload, "validation"),
                (GridUpdate, "validation"),
                (ProbabilityPatch, "validation"),
                (WorldPatch, "validation"),
                (StreamRefinement, "serialization"),
                (NavPathStreamRefinement, "serialization"),
                (StreamDone, "serialization"),
                (StreamSettled, "serialization"),
                (MapChanged, "serialization"),
                (Problem, "serialization"),
                (FieldError, "serialization"),
            ],
            ref_template=_REF,
        )
        schemas.update(extra.get("$defs", {}))
        for name in ("HTTPValidationError", "ValidationError"):
            schemas.pop(name, None)
        events = _sse_item_schema()
        problem_content = {PROBLEM_MEDIA_TYPE: {"schema": {"$ref": _REF.format(model="Problem")}}}
        for path_item in schema.get("paths", {}).values():
            for operation in path_item.values():
                for code, response in operation.get("responses", {}).items():
                    stream = response.get("content", {}).get("text/event-stream")
                    if stream is not None:  # the events' schema, not a string's
                        response["content"]["text/event-stream"] = {"itemSchema": events}
                    if code[0] in "45":
                        response["content"] = problem_content
                        response.setdefault("description", "A problem.")
        app.openapi_schema = schema
        return schema

    app.openapi = openapi  # type: ignore[method-assign]


def _sse_item_schema() -> dict[str, Any]:
    """The events of a plan stream: each names its type and its JSON data's schema."""

    def event(name: str, model: str, with_id: bool) -> dict[str, Any]:
        properties: dict[str, Any] = {
            "event": {"const": name},
            "data": {
                "type": "string",
                "contentMediaType": "application/json",
                "contentSchema": {"$ref": _REF.format(model=model)},
            },
        }
        if with_id:
            properties["id"] = {
                "type": "string",
                "description": "`{map_version}-{seq}` (0 for an `event: map`), or "
                "`{map_version}-{seq}-{version}` on a follow-mode version begun from that "
                "version's path: what `Last-Event-ID` gives back to resume.",
            }
        return {
            "type": "object",
            "properties": properties,
            "required": ["event", "data", *(["id"] if with_id else [])],
        }

    return {
        "oneOf": [
            event("refinement", "StreamRefinement", True),
            event("map", "MapChanged", True),
            event("settled", "StreamSettled", False),
            event("done", "StreamDone", False),
            event("error", "Problem", False),
        ]
    }
