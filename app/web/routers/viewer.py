"""The live viewer: its page at ``/``, its files under ``/static``, and the map as a picture."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

from fastapi import APIRouter, Query, Response
from fastapi.responses import FileResponse

from app.errors import InputError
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
async def map_image(
    record: MapRecordDep,
    planning: PlanningDep,
    z: Annotated[
        int | None,
        Query(
            ge=0,
            description="On a voxel map (required there, refused on a grid): the slice of "
            "voxels at this z, as a grid whose row r and column c are voxel (r, c, z).",
        ),
    ] = None,
) -> FileResponse:
    """The stored grid as a picture, for drawing it once (the viewer's background); on a
    voxel map, one slice of it.

    Made once per version of a map (per slice) by a planner process; its ETag names the
    version, and browsers ask again each time (``no-cache``), since a patch changes the
    picture at the same address.
    """
    if record.depth is None and z is not None:
        raise InputError.at("z", "z is for voxel maps; this map is a 2-D grid", "query")
    if record.depth is not None and (z is None or z >= record.depth):
        raise InputError.at(
            "z",
            f"a voxel map's picture is a slice: give z in [0, {record.depth})"
            + ("" if z is None else f", not {z}"),
            "query",
        )
    await planning.ensure_prepared(record)
    path = await planning.answer(ImageJob(record.at, z), "path")
    return FileResponse(
        path,
        media_type="image/png",
        headers={
            "ETag": f'"{record.key}-{record.version}' + ("" if z is None else f"-{z}") + '"',
            "Cache-Control": "no-cache",
        },
    )
