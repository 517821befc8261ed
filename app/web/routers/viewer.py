"""The live viewer: its page at ``/``, its files under ``/static``, and the map as a picture."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Response
from fastapi.responses import FileResponse

from app.inputs import require_grid
from app.protocol import ImageJob
from app.web.deps import MapRecordDep, PlanningDep
from app.web.problems import BUSY, MAP_ERRORS

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
"""The viewer's files (HTML, JS modules, CSS), served at ``/static`` by :mod:`app.web.app`."""

router = APIRouter()


@router.get("/", include_in_schema=False)
async def viewer_page() -> FileResponse:
    """The viewer: pick or upload a map, plan on it and watch the stream."""
    return FileResponse(STATIC_DIR / "index.html", media_type="text/html")


@router.get(
    "/maps/{map_id}/image.png",
    tags=["maps"],
    response_class=Response,
    responses={
        200: {
            "description": "An 8-bit grey PNG, one pixel per cell, row 0 at the top; a cell's "
            "grey is round(255 (1 - p)): p = 0 white, p = 1 black.",
            "content": {"image/png": {"schema": {"type": "string", "format": "binary"}}},
        },
        **MAP_ERRORS,
        **BUSY,
    },
)
async def map_image(record: MapRecordDep, planning: PlanningDep) -> FileResponse:
    """The stored grid as a picture, for drawing it once (the viewer's background).

    Made once per version of a map by a planner process; its ETag names the version, and
    browsers ask again each time (``no-cache``), since a patch changes the picture at
    the same address.
    """
    require_grid(record.geometry, "image.png")
    await planning.ensure_prepared(record)
    path = await planning.answer(ImageJob(record.at), "path")
    return FileResponse(
        path,
        media_type="image/png",
        headers={
            "ETag": f'"{record.key}-{record.version}"',
            "Cache-Control": "no-cache",
        },
    )
