"""Dependencies: the settings, the planning services, a stored map, cost parameters."""

from typing import Annotated

from fastapi import Depends, Path, Request

from app.inputs import cost_query
from app.planning import Planning
from app.settings import Settings
from app.store import MapEntry
from planner_core import CostParameters


def get_settings(request: Request) -> Settings:
    return request.app.state.settings


def get_planning(request: Request) -> Planning:
    return request.app.state.planning


async def get_entry(
    map_id: Annotated[str, Path(description="The map's id.", examples=["demo"])],
    planning: Annotated[Planning, Depends(get_planning)],
) -> MapEntry:
    """The stored map named in the path (404 when unknown)."""
    return planning.store.get(map_id)


SettingsDep = Annotated[Settings, Depends(get_settings)]
PlanningDep = Annotated[Planning, Depends(get_planning)]
EntryDep = Annotated[MapEntry, Depends(get_entry)]
CostQueryDep = Annotated[CostParameters, Depends(cost_query)]
