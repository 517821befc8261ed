"""Dependencies: the settings, the planning services, a stored map, cost parameters, the
shape of the paths.

All are ``async def``: FastAPI would run a plain ``def`` in its thread pool, a
thread hop per dependency per request; the one that reads a remote store
hops to a thread itself (:meth:`app.web.planning.Planning.record`).
"""

from typing import Annotated

from fastapi import Depends, Path, Query, Request

from app.inputs import cost_parameters, path_shape
from app.schemas import (
    EPSILON_DOC,
    LAMBDA1_DOC,
    LAMBDA2_DOC,
    Epsilon,
    Lambda1,
    Lambda2,
    PathFormat,
    PathShape,
)
from app.settings import Settings
from app.web.planning import Planning
from app.web.store import MapRecord
from planner_core import CostParameters


async def get_settings(request: Request) -> Settings:
    return request.app.state.settings


async def get_planning(request: Request) -> Planning:
    return request.app.state.planning


async def get_record(
    map_id: Annotated[str, Path(description="The map's id.", examples=["demo"])],
    planning: Annotated[Planning, Depends(get_planning)],
) -> MapRecord:
    """The stored map named in the path (404 when unknown; 503 while the store is unreachable,
    unless this process can plan on the map from what it has prepared)."""
    return await planning.record(map_id)


async def cost_query(
    epsilon: Annotated[Epsilon, Query(description=EPSILON_DOC)] = 0.5,
    lambda1: Annotated[Lambda1, Query(description=LAMBDA1_DOC)] = 0.001,
    lambda2: Annotated[Lambda2, Query(description=LAMBDA2_DOC)] = 1.0,
) -> CostParameters:
    """The cost parameters of a query string (a dependency)."""
    return cost_parameters(epsilon, lambda1, lambda2, "query")


FORMAT_DOC = (
    "plan: each path a list of **Block**; nav_path: each path a nav_msgs/Path (**NavPath**: "
    "a pose at each block's centre, frame 'map'), on maps with a world frame only."
)
WAYPOINTS_DOC = (
    "Send each path as its waypoints: its ends and the blocks where it turns (the same path "
    "and cost; the blocks between two waypoints run straight from one to the other)."
)


async def get_path_shape(
    record: Annotated[MapRecord, Depends(get_record)],
    path_format: Annotated[PathFormat, Query(alias="format", description=FORMAT_DOC)] = "plan",
    waypoints: Annotated[bool, Query(description=WAYPOINTS_DOC)] = False,
) -> PathShape:
    """The shape of the paths a plan or a stream sends (``?format=``, ``?waypoints=``)."""
    return path_shape(record.geometry, path_format, waypoints)


SettingsDep = Annotated[Settings, Depends(get_settings)]
PlanningDep = Annotated[Planning, Depends(get_planning)]
MapRecordDep = Annotated[MapRecord, Depends(get_record)]
CostQueryDep = Annotated[CostParameters, Depends(cost_query)]
PathShapeDep = Annotated[PathShape, Depends(get_path_shape)]
