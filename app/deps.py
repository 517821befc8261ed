"""Dependencies: the settings, the map store, the stream registry, a map, cost parameters,
the shape of the paths."""

from typing import Annotated

from fastapi import Depends, Path, Query, Request

from app.inputs import FORMAT_DOC, WAYPOINTS_DOC, cost_query, path_shape
from app.schemas import PathFormat, PathShape
from app.settings import Settings
from app.store import MapEntry, MapStore
from app.streaming import StreamRegistry
from planner_core import CostParameters


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_store(request: Request) -> MapStore:
    return request.app.state.store


def get_streams(request: Request) -> StreamRegistry:
    return request.app.state.streams


async def get_entry(
    map_id: Annotated[str, Path(description="The map's id.", examples=["demo"])],
    store: Annotated[MapStore, Depends(get_store)],
) -> MapEntry:
    """The stored map named in the path (404 when unknown)."""
    return store.get(map_id)


def get_path_shape(
    entry: Annotated[MapEntry, Depends(get_entry)],
    path_format: Annotated[PathFormat, Query(alias="format", description=FORMAT_DOC)] = "plan",
    waypoints: Annotated[bool, Query(description=WAYPOINTS_DOC)] = False,
) -> PathShape:
    """The shape of the paths a plan or a stream sends (``?format=``, ``?waypoints=``)."""
    return path_shape(entry, path_format, waypoints)


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[MapStore, Depends(get_store)]
StreamsDep = Annotated[StreamRegistry, Depends(get_streams)]
EntryDep = Annotated[MapEntry, Depends(get_entry)]
CostQueryDep = Annotated[CostParameters, Depends(cost_query)]
PathShapeDep = Annotated[PathShape, Depends(get_path_shape)]
