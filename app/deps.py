"""Dependencies: the settings, the map store, the stream registry, a map, cost parameters."""

from typing import Annotated

from fastapi import Depends, Path, Request

from app.inputs import cost_query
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


SettingsDep = Annotated[Settings, Depends(get_settings)]
StoreDep = Annotated[MapStore, Depends(get_store)]
StreamsDep = Annotated[StreamRegistry, Depends(get_streams)]
EntryDep = Annotated[MapEntry, Depends(get_entry)]
CostQueryDep = Annotated[CostParameters, Depends(cost_query)]
