"""The live viewer: its page at ``/``, its files under ``/static``, and the map as a picture."""

from __future__ import annotations

from pathlib import Path

from fastapi import APIRouter, Response
from fastapi.responses import FileResponse

from app.deps import EntryDep
from app.problems import MAP_ERRORS
from mapio.render import occupancy_png

STATIC_DIR = Path(__file__).resolve().parent.parent / "static"
"""The viewer's files (HTML, JS modules, CSS), served at ``/static`` by :mod:`app.main`."""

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
    },
)
def map_image(entry: EntryDep) -> Response:
    """The stored grid as a picture, for drawing it once (the viewer's background)."""
    return Response(occupancy_png(entry.pmap.grid.occupancy), media_type="image/png")
